"""Reading a music file as one mono float32 signal, with one clear error for what cannot be used.

soundfile (libsndfile) reads WAV, FLAC, Ogg Vorbis/Opus and MP3; the channels are averaged and
the signal is resampled (soxr, high quality) to :data:`ANALYSIS_RATE`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError

__all__ = ["ANALYSIS_RATE", "MIN_SECONDS", "MAX_SECONDS", "read_audio"]

#: Sample rate of the analysed signal, Hz: beats, onsets and features need nothing above 11 kHz.
ANALYSIS_RATE = 22050
#: Shortest recording worth analysing (a beat tracker needs a few bars), seconds.
MIN_SECONDS = 2.0
#: Longest recording read (about 60 MB of float32 at the analysis rate), seconds.
MAX_SECONDS = 3 * 3600.0
#: Peak amplitude below which a recording counts as silent (-80 dBFS).
SILENCE_PEAK = 1e-4


def read_audio(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """``(signal (n,) float32 mono, ANALYSIS_RATE)`` of the music file ``path``.

    Raises :class:`GdanceError` naming the file when it is missing, unreadable, empty, shorter
    than :data:`MIN_SECONDS`, longer than :data:`MAX_SECONDS`, silent, or in a layout the reader
    refuses (no channels, an absurd sample rate).
    """
    import soundfile as sf
    import soxr

    p = Path(path)
    if not p.is_file():
        raise GdanceError("music file not found", str(path))
    try:
        info = sf.info(str(p))
    except (RuntimeError, sf.LibsndfileError, TypeError) as e:
        raise GdanceError(f"cannot read this as audio ({_reason(e)})", str(path)) from None
    if info.channels < 1 or not 1000 <= info.samplerate <= 768_000:
        raise GdanceError(f"unusable audio layout: {info.channels} channels at {info.samplerate} Hz", str(path))
    seconds = info.frames / info.samplerate if info.frames > 0 else 0.0
    if seconds > MAX_SECONDS:
        raise GdanceError(f"the recording is {seconds / 3600:.1f} h long; at most {MAX_SECONDS / 3600:g} h is analysed",
                          str(path))
    try:
        data, rate = sf.read(str(p), dtype="float32", always_2d=True)
    except (RuntimeError, sf.LibsndfileError, TypeError, ValueError) as e:
        raise GdanceError(f"cannot decode the audio ({_reason(e)})", str(path)) from None
    if data.shape[0] == 0:
        raise GdanceError("the audio file holds no samples", str(path))
    # The channels' mean, summed channel by channel: the same numbers as data.mean(axis=1) at a
    # sixth of its time (numpy's reduction over a short inner axis is slow).
    mono = data[:, 0].copy()
    for k in range(1, data.shape[1]):
        mono += data[:, k]
    mono /= np.float32(data.shape[1])
    if mono.shape[0] / rate < MIN_SECONDS:
        raise GdanceError(f"the recording is {mono.shape[0] / rate:.2f} s long; a score needs at least "
                          f"{MIN_SECONDS:g} s to find its beats", str(path))
    if not np.isfinite(mono).all():
        raise GdanceError("the audio holds samples that are not numbers", str(path))
    if float(np.max(np.abs(mono))) < SILENCE_PEAK:
        raise GdanceError("the recording is silent (its peak is below -80 dBFS)", str(path))
    if rate != ANALYSIS_RATE:
        mono = soxr.resample(mono, rate, ANALYSIS_RATE, quality="HQ").astype(np.float32)
    return mono, ANALYSIS_RATE


def _reason(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return (text[-1] if text else type(e).__name__)[:200]
