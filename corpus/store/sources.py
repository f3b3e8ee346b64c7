"""The models a corpus build encodes with: from the command line, or the ones a corpus embeds."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ..errors import CorpusError
from .corpus import Corpus
from .fileformat import check_model_blob
from .records import ScaleSource

if TYPE_CHECKING:  # heavy imports only for type checkers
    from ..grains import Features
    from ..model import GrainModel
    from ..motion import Skeleton

__all__ = ["QUICK_PRESETS", "QUICK_MAX_GRAINS", "load_corpus_models", "load_scale_sources", "quick_sources"]

#: The linear model presets a quick build fits, one per scale (the default scales' sizes).
QUICK_PRESETS = ("pca8", "pca64")
#: Training grains a quick model's PCA is fitted on at most (evenly spaced over all grains
#: cut with the preset's ``train_hop``): enough for its 16 or 32 components, few enough that
#: the fit of the long scale takes seconds.
QUICK_MAX_GRAINS = 2000


def load_corpus_models(path_or_default: str | os.PathLike) -> dict[str, "GrainModel"]:
    """Every model embedded in a corpus file, by scale name (imports torch)."""
    c = Corpus.open(path_or_default)
    return {name: c.model(name) for name in c.scales}


def load_scale_sources(specs: Sequence[str], hops: dict[str, int] | None = None) -> list[ScaleSource]:
    """Models for a build from command-line values: ``"default"`` (every embedded default
    model) or a path to a model file; the file's bytes are embedded unchanged."""
    from ..limits import MAX_MODEL_BYTES, read_limited
    from ..model import DEFAULT_MODELS, GrainModel

    hops = hops or {}
    out: list[ScaleSource] = []
    for spec in specs or ["default"]:
        if spec == "default":
            files = [p for p in DEFAULT_MODELS.values() if p.exists()]
            if not files:
                raise CorpusError("the default models are not there yet (corpus/data/models/*.safetensors; "
                                  "see docs/models.md), pass --model PATH")
        else:
            files = [Path(spec)]
        for p in files:
            try:
                blob = read_limited(p, MAX_MODEL_BYTES, "model file", CorpusError)
            except FileNotFoundError:
                raise CorpusError("model file not found", path=str(p)) from None
            except OSError as e:
                raise CorpusError(f"cannot read model file: {e.strerror}", path=str(p)) from None
            check_model_blob(blob, hashlib.sha256(blob).hexdigest(), p.stem, str(p))
            model = GrainModel.from_bytes(blob, source=str(p))
            out.append(ScaleSource(model, blob=blob, hop=hops.get(str(model.config.name))))
    unknown = set(hops) - {s.name for s in out}
    if unknown:
        raise CorpusError(f"--hop given for unknown scale(s) {', '.join(sorted(unknown))}")
    return out


def quick_sources(features: Sequence["Features"], skeleton: "Skeleton", fps: float,
                  hops: dict[str, int] | None = None) -> list[ScaleSource]:
    """Linear (PCA) models fitted on ``features`` (the takes of a build, at ``fps``), one per
    preset of :data:`QUICK_PRESETS`: the whitened PCA of every training grain's sign-canonical
    joint quaternions and root channels (:class:`corpus.model.ModelConfig` kind ``"pca"``).

    A scale whose grains are longer than every take is left out; a latent size is cut to the
    number of training grains less one when there are fewer. Raises :class:`CorpusError`
    when no take is long enough for any scale. Deterministic: same features, same bytes.
    """

    import numpy as np

    from ..grains import Grains, cut_grains
    from ..model import GrainModel, preset

    hops = hops or {}
    out: list[ScaleSource] = []
    for name in QUICK_PRESETS:
        cfg = preset(name).replace(fps=float(fps))
        length = int(cfg.grain_length)
        parts = [cut_grains(f, length, int(cfg.train_hop)) for f in features if f.num_frames >= length]
        parts = [g for g in parts if len(g)]
        if not parts:
            continue
        grains = Grains(*(np.concatenate([getattr(g, k) for g in parts]) for k in
                          ("rotations", "root_height", "root_velocity", "yaw_rate", "starts")), float(fps))
        n = len(grains)
        if n > QUICK_MAX_GRAINS:
            pick = np.unique(np.linspace(0, n - 1, QUICK_MAX_GRAINS).round().astype(np.int64))
            grains = Grains(grains.rotations[pick], grains.root_height[pick], grains.root_velocity[pick],
                            grains.yaw_rate[pick], grains.starts[pick], grains.fps)
        cfg = cfg.replace(latent_dim=max(1, min(int(cfg.latent_dim), len(grains) - 1)))
        model = GrainModel.from_training_grains(cfg, skeleton, grains, solver="gram")
        model.info = {"kind": "pca", "train_grains": int(len(grains))}  # no time: same input, same bytes
        out.append(ScaleSource(model, hop=hops.get(str(cfg.name))))
    if not out:
        shortest = min(int(preset(n).grain_length) for n in QUICK_PRESETS)
        raise CorpusError(f"the recordings are too short for a quick model (grains of {shortest} frames at {fps:g} fps)")
    unknown = set(hops) - {s.name for s in out}
    if unknown:
        raise CorpusError(f"--hop given for unknown scale(s) {', '.join(sorted(unknown))}")
    return out
