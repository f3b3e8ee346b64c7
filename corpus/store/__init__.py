"""The corpus file: one HDF5 file holding every take, grain, latent code, descriptor and model.

Layout, units and the format-version policy are in ``docs/corpus-format.md``; in short::

    /                 attrs: format, format_version, fps, trim_start, up_axis, figure_height, writer
    /skeleton/        names, parents, offsets, channels, end_site_parents, end_site_offsets
    /takes/           name, source_file, source_sha256, source_fps, frame_offset, frame_count,
                      floor, constant_rotations
    /frames/          animated_joints, rotations, root_height, root_velocity, yaw_rate,
                      root_position, root_heading              (gzip, all takes end to end)
    /descriptor_joints
    /scales/<name>/   attrs: length, hop, latent_dim, model_sha256, model_config
                      take, start, latents, descriptors (+ names, units), descriptor_mean,
                      descriptor_std, model (safetensors bytes)

Rules the format keeps:

* **Data, never code.** Model weights are the model's safetensors blob stored as bytes;
  nothing in a corpus is ever unpickled. A blob that is not safetensors (a pickle, a
  ``torch.save`` zip) is refused when the corpus is opened.
* **Integrity.** Every dataset is chunked with a Fletcher-32 checksum and the file's
  metadata is checksummed (HDF5 1.10 object headers), so flipped or overwritten bytes raise
  :class:`~corpus.errors.CorpusError` when the file is read, instead of giving wrong numbers.
  Strings are fixed-length (stored inside the checksummed chunks, not in a global heap).
* **Atomic writes.** Files are written beside the target and moved into place
  (:mod:`corpus.atomic`); ``kill -9`` leaves the previous file intact.
* **Whole reads.** :meth:`Corpus.open` reads every table into memory at once (row-wise reads
  of compressed chunks are 20-40x slower) and closes the file.
* **Cheap catalog.** :func:`read_catalog` reads only attributes and the small take tables,
  with h5py alone (no torch, no FAISS), for ``gdance check``.
* **Reproducible.** No timestamps (``track_times=False``), fixed write order, deterministic
  gzip: the same inputs and models give a byte-identical file.

The package, one idea per module:

* :mod:`~corpus.store.paths` -- what names a corpus or a recording (``"default"``, take names, input folders);
* :mod:`~corpus.store.fileformat` -- the format's name and version, and the model-blob check;
* :mod:`~corpus.store.records` -- the in-memory records of one take, one scale, one build source;
* :mod:`~corpus.store.corpus` -- :class:`Corpus`, a corpus held in memory, and what it derives;
* :mod:`~corpus.store.read` -- reading and validating a file (whole, or only its catalog);
* :mod:`~corpus.store.write` -- writing a file, atomically and reproducibly;
* :mod:`~corpus.store.build` -- building a corpus from recordings, and adding recordings to one;
* :mod:`~corpus.store.sources` -- the models a build encodes with (or fits: quick linear models).
"""

from __future__ import annotations

from .build import CONSTANT_TOLERANCE_DEG, DEFAULT_FPS, add_takes, build_corpus, check_add_target
from .corpus import Corpus
from .fileformat import FORMAT_NAME, FORMAT_VERSION
from .paths import DEFAULT_CORPUS, expand_inputs, resolve_corpus, take_name
from .read import read_catalog, read_info
from .records import Scale, ScaleSource, Take
from .sources import QUICK_PRESETS, load_corpus_models, load_scale_sources, quick_sources
from .write import write_corpus

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "DEFAULT_CORPUS",
    "DEFAULT_FPS",
    "CONSTANT_TOLERANCE_DEG",
    "resolve_corpus",
    "read_catalog",
    "read_info",
    "take_name",
    "Take",
    "Scale",
    "ScaleSource",
    "Corpus",
    "build_corpus",
    "add_takes",
    "check_add_target",
    "load_corpus_models",
    "load_scale_sources",
    "quick_sources",
    "QUICK_PRESETS",
    "expand_inputs",
    "write_corpus",
]
