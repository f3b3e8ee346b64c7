"""What a score hears in a recording: beats, downbeats, onsets, tempo and five smooth features.

:func:`analyze_signal` turns a mono signal into a :class:`MusicAnalysis` with librosa's
algorithms written in numpy (:mod:`.dsp`: importing librosa itself would take longer than the
analysis). Every feature is a curve over the recording's time, sampled at :data:`FEATURE_RATE`
per second and normalized *per recording* so that 0..1 means something for any track:

=============  =====================================================================================
``onset``      onset strength (spectral flux of the mel spectrogram): 0 = nothing new, 1 = the
               recording's 99th percentile (clipped); spiky by nature
``loudness``   RMS level in dB: 0 at the recording's 5th percentile, 1 at its 95th (clipped),
               smoothed over 0.5 s
``brightness`` spectral centroid on a log-frequency scale, 5th..95th percentile -> 0..1, smoothed
               over 0.5 s (bright cymbals and brass high, bass and pads low)
``percussive`` level of the percussive part (harmonic/percussive separation of the mel
               spectrogram), in dB, 5th..95th percentile -> 0..1, smoothed over 0.5 s
``harmonic``   the same for the harmonic (sustained, pitched) part
``beat``       a pulse: 1 on every beat, decaying with a half-life of 0.1 s
=============  =====================================================================================

Beats come from Ellis's dynamic-programming beat tracker on the onset strength, at the tempo
the onset strength's autocorrelation suggests under a log-normal prior around 120 BPM (both as
librosa's ``beat_track``); the tempo at a time is 60 / the length of the beat interval it falls
in (beats per minute), so a recording whose tempo changes changes ``beats`` and ``/beat`` with
it. Downbeats are every fourth beat,
starting at the beat among the first four whose every-fourth beats carry the most low-frequency
onset energy (kick and bass mark the one in most dance music): a heuristic, stated as such.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from engine.music import dsp

__all__ = ["FEATURES", "FEATURE_RATE", "HOP", "BEATS_PER_BAR", "ANALYSIS_VERSION", "MusicAnalysis",
           "analyze_signal"]

#: Feature names, in the order they are stored.
FEATURES = ("onset", "loudness", "brightness", "percussive", "harmonic", "beat")
#: Samples between feature frames at the analysis rate (22,050 Hz): 23.2 ms.
HOP = 512
#: Feature frames per second.
FEATURE_RATE = 22050 / HOP
#: Beats per bar assumed for downbeats.
BEATS_PER_BAR = 4
#: Bumped whenever the analysis changes what it computes (cached results of older versions are redone;
#: 2: librosa's algorithms in numpy, :mod:`.dsp`).
ANALYSIS_VERSION = 2
_SMOOTH_S = 0.5
_BEAT_HALF_LIFE_S = 0.1


@dataclass
class MusicAnalysis:
    """A recording as a score hears it (module docstring for the features).

    ``features``: name -> ``(n,)`` float32 in 0..1 at :data:`FEATURE_RATE`; ``beats``,
    ``downbeats``, ``onsets``: times in seconds from the start of the file; ``tempo``: the
    median tempo in beats per minute; ``duration``: seconds; ``sha256``: of the file's bytes.
    """

    duration: float
    tempo: float
    beats: np.ndarray
    downbeats: np.ndarray
    onsets: np.ndarray
    features: dict[str, np.ndarray] = field(default_factory=dict)
    sha256: str = ""
    source: str = ""

    # ---- features as functions of time ------------------------------------------------------
    def feature(self, name: str, times) -> np.ndarray:
        """``name``'s value at ``times`` (seconds into the recording, any shape): linear between
        frames, 0 before the start and after the end (the music is silent there)."""
        curve = self.features[name]
        t = np.asarray(times, dtype=np.float64)
        x = t * FEATURE_RATE
        return np.interp(x, np.arange(curve.shape[0]), curve, left=0.0, right=0.0)

    # ---- the beat map ---------------------------------------------------------------------------
    @property
    def beat_period(self) -> float:
        """Median seconds between beats (the tempo the map extrapolates with)."""
        return 60.0 / self.tempo

    def beat_to_time(self, beats) -> np.ndarray:
        """Seconds into the recording of beat number ``beats`` (0 = the first beat, fractions
        between beats linear; before the first and after the last at the median tempo)."""
        b = np.asarray(beats, dtype=np.float64)
        idx = np.arange(self.beats.shape[0], dtype=np.float64)
        t = np.interp(b, idx, self.beats)
        p = self.beat_period
        t = np.where(b < 0, self.beats[0] + b * p, t)
        return np.where(b > idx[-1], self.beats[-1] + (b - idx[-1]) * p, t)

    def time_to_beat(self, times) -> np.ndarray:
        """The beat number at ``times`` seconds (the inverse of :meth:`beat_to_time`)."""
        t = np.asarray(times, dtype=np.float64)
        last = self.beats.shape[0] - 1
        b = np.interp(t, self.beats, np.arange(last + 1, dtype=np.float64))
        p = self.beat_period
        b = np.where(t < self.beats[0], (t - self.beats[0]) / p, b)
        return np.where(t > self.beats[-1], last + (t - self.beats[-1]) / p, b)

    def tempo_at(self, times) -> np.ndarray:
        """Beats per minute at ``times``: 60 / the beat interval each time falls in."""
        t = np.asarray(times, dtype=np.float64)
        intervals = np.diff(self.beats)
        i = np.clip(np.searchsorted(self.beats, t, side="right") - 1, 0, intervals.shape[0] - 1)
        return 60.0 / intervals[i]

    # ---- storage --------------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The analysis as plain arrays (``numpy.savez``)."""
        return {"version": np.array(ANALYSIS_VERSION), "duration": np.array(self.duration),
                "tempo": np.array(self.tempo), "beats": self.beats, "downbeats": self.downbeats,
                "onsets": self.onsets, "features": np.stack([self.features[n] for n in FEATURES]),
                "sha256": np.array(self.sha256)}

    @classmethod
    def from_arrays(cls, a, source: str = "") -> "MusicAnalysis":
        feats = np.asarray(a["features"], np.float32)
        return cls(float(a["duration"]), float(a["tempo"]), np.asarray(a["beats"], np.float64),
                   np.asarray(a["downbeats"], np.float64), np.asarray(a["onsets"], np.float64),
                   {n: feats[i] for i, n in enumerate(FEATURES)}, str(a["sha256"]), source)


def _percentile_scale(x: np.ndarray, lo_q: float = 5.0, hi_q: float = 95.0) -> np.ndarray:
    lo, hi = np.percentile(x, [lo_q, hi_q])
    return np.clip((x - lo) / max(hi - lo, 1e-9), 0.0, 1.0)


def _smooth(x: np.ndarray, seconds: float = _SMOOTH_S) -> np.ndarray:
    n = max(1, int(round(seconds * FEATURE_RATE)))
    kernel = np.hanning(n + 2)[1:-1]
    return np.convolve(np.pad(x, (n // 2, n - 1 - n // 2), mode="edge"), kernel / kernel.sum(), mode="valid")


def _db(power: np.ndarray) -> np.ndarray:
    return 10.0 * np.log10(np.maximum(power, 1e-10))


def analyze_signal(y: np.ndarray, sr: int) -> MusicAnalysis:
    """Analyse the mono signal ``y`` ``(n,)`` at ``sr`` Hz (:func:`engine.music.audio.read_audio`)."""
    y = np.asarray(y, dtype=np.float32)
    spec = dsp.stft_magnitude(y, n_fft=2048, hop=HOP)                           # (1025, n)
    mel = dsp.mel_filters(sr, n_fft=2048, n_mels=128) @ (spec ** 2)            # (128, n) power
    n = spec.shape[1]
    onset_raw = dsp.onset_strength(dsp.power_to_db(mel), n_fft=2048, hop=HOP)
    bpm = dsp.tempo(onset_raw, sr, hop=HOP) if onset_raw.any() else 120.0
    beats = dsp.beat_track(onset_raw, bpm, sr / HOP) * HOP / sr if onset_raw.any() else np.zeros(0)
    if beats.shape[0] < 2:  # no pulse found: a steady grid at the tracker's tempo estimate
        beats = np.arange(0.0, y.shape[0] / sr, 60.0 / bpm)
    onsets = dsp.onset_detect(onset_raw, sr, hop=HOP) * HOP / sr

    # Downbeats: the phase whose every-fourth beats carry the most low-frequency onset energy.
    low = dsp.onset_strength(dsp.power_to_db(mel[:12]), n_fft=2048, hop=HOP)
    frames = np.clip(np.round(beats * FEATURE_RATE).astype(np.int64), 0, n - 1)
    scores = [low[frames[p::BEATS_PER_BAR]].mean() if frames[p::BEATS_PER_BAR].size else -1.0
              for p in range(min(BEATS_PER_BAR, frames.shape[0]))]
    downbeats = beats[int(np.argmax(scores))::BEATS_PER_BAR]

    harmonic, percussive = dsp.hpss(mel, kernel_size=17)
    rms = dsp.rms(spec)
    centroid = dsp.spectral_centroid(spec, sr)
    times = np.arange(n) / FEATURE_RATE
    since = times - beats[np.clip(np.searchsorted(beats, times, side="right") - 1, 0, None)]
    pulse = np.where(times >= beats[0], 0.5 ** (since / _BEAT_HALF_LIFE_S), 0.0)
    feats = {
        "onset": np.clip(onset_raw / max(float(np.percentile(onset_raw, 99)), 1e-9), 0.0, 1.0),
        "loudness": _smooth(_percentile_scale(_db(rms ** 2))),
        "brightness": _smooth(_percentile_scale(np.log2(np.maximum(centroid, 20.0)))),
        "percussive": _smooth(_percentile_scale(_db(percussive.sum(axis=0)))),
        "harmonic": _smooth(_percentile_scale(_db(harmonic.sum(axis=0)))),
        "beat": pulse,
    }
    intervals = np.diff(beats)
    return MusicAnalysis(
        duration=float(y.shape[0] / sr), tempo=float(60.0 / np.median(intervals)), beats=beats.astype(np.float64),
        downbeats=downbeats.astype(np.float64), onsets=np.asarray(onsets, np.float64),
        features={k: np.asarray(v, np.float32) for k, v in feats.items()})
