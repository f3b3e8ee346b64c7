"""Encoding a motion as the corpus encodes its takes: a render's grains in the corpus's latent space."""

from __future__ import annotations

import numpy as np

from corpus.errors import CorpusError
from corpus.motion import Motion
from corpus.store import Corpus

__all__ = ["encode_motion"]


def encode_motion(corpus: Corpus, motion: Motion, scale: str | None = None,
                  refine_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cut ``motion`` into grains as the corpus cut its takes and encode them.

    The motion is resampled to the corpus frame rate if needed (no trim: a render has no
    blend-in), turned into heading-free features (:func:`corpus.grains.motion_features`),
    cut into the scale's grain length every ``hop`` frames and encoded with the scale's
    model. Returns latents ``(N, D)`` float32 and each grain's start time ``(N,)`` in
    seconds. The skeleton must have the corpus's joints (a dancer of a render from it).
    ``refine_steps``: the model's encode-time refinement steps (default: the model's, as the
    corpus was encoded; 0: the plain encoder, 20-50x faster).
    """
    from corpus.grains import cut_grains, motion_features
    from corpus.resample import resample

    s = corpus.scale(scale)
    if tuple(motion.skeleton.names) != tuple(corpus.skeleton.names):
        raise CorpusError(f"dancer {motion.name!r} has {motion.skeleton.num_joints} joints that are not the "
                          f"corpus's {corpus.skeleton.num_joints} (render it from this corpus)", path=corpus.source)
    m = motion if abs(motion.fps - corpus.fps) < 1e-9 else resample(motion, corpus.fps)
    grains = cut_grains(motion_features(m), s.length, s.hop)
    if len(grains) == 0:
        return np.zeros((0, s.latent_dim), np.float32), np.zeros(0)
    return corpus.model(s.name).encode(grains, refine_steps=refine_steps), grains.starts / float(corpus.fps)


# --- the report ---------------------------------------------------------------------------
