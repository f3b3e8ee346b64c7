"""The signal processing behind :mod:`.analysis`, in numpy alone.

Each function is the librosa 0.11 function of the same name reduced to the arguments the
analysis uses: the same algorithm, constants and edge handling, so results agree with librosa's
to float rounding (tests/test_music.py compares the beats with ``librosa.beat.beat_track``).
They live here because importing librosa costs about 10 s on two cores (numba compiles its
kernels at import, and scipy.signal comes with it), four times the analysis itself.

Spectrograms are ``(bins, frames)`` like librosa's; frame ``j`` is centred on sample
``j * hop``. The one sequential step, the beat tracker's dynamic program, runs in blocks of
half a beat period (no beat can follow its predecessor sooner), so it loops over blocks, not
frames.
"""

from __future__ import annotations

import numpy as np

__all__ = ["stft_magnitude", "mel_filters", "power_to_db", "onset_strength", "tempo", "beat_track",
           "onset_detect", "hpss", "rms", "spectral_centroid"]

_TINY32 = float(np.finfo(np.float32).tiny)
_STFT_BLOCK = 256  # frames per FFT call: 4 MB of float64 frames (cache-sized), whatever the recording's length
_BLOCK_ELEMENTS = 1 << 19  # values per block of the tempo's autocorrelations and the median filters


# ---- spectrograms ---------------------------------------------------------------------------------
def stft_magnitude(y: np.ndarray, n_fft: int = 2048, hop: int = 512) -> np.ndarray:
    """``|STFT|`` of the signal ``y`` ``(n,)``: ``(1 + n_fft // 2, 1 + n // hop)`` float32
    (bins x frames, stored frame by frame).

    Periodic Hann window of ``n_fft`` samples, frames centred (the signal zero-padded by
    ``n_fft // 2`` at both ends), as ``librosa.stft(y, n_fft, hop)`` with its defaults.
    """
    y = np.asarray(y, dtype=np.float32)
    padded = np.pad(y, n_fft // 2, mode="constant")
    frames = np.lib.stride_tricks.sliding_window_view(padded, n_fft)[::hop]     # (frames, n_fft) view
    window = np.hanning(n_fft + 1)[:-1]                                          # periodic: cos(2 pi k / n_fft)
    n = 1 + y.shape[0] // hop
    out = np.empty((n, 1 + n_fft // 2), dtype=np.float32)
    for s in range(0, n, _STFT_BLOCK):
        block = frames[s:s + _STFT_BLOCK] * window                              # float64, as librosa
        out[s:s + block.shape[0]] = np.abs(np.fft.rfft(block, axis=1))
    return out.T  # a view, Fortran-ordered: matmul and the reductions over bins read it as fast


def _hz_to_mel(f: np.ndarray) -> np.ndarray:
    # Slaney's mel scale: linear below 1 kHz (200/3 Hz per mel), logarithmic above.
    f = np.asarray(f, dtype=np.float64)
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    min_log_mel, logstep = min_log_hz / f_sp, np.log(6.4) / 27.0
    safe = np.maximum(f, min_log_hz)
    return np.where(f >= min_log_hz, min_log_mel + np.log(safe / min_log_hz) / logstep, f / f_sp)


def _mel_to_hz(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    min_log_mel, logstep = min_log_hz / f_sp, np.log(6.4) / 27.0
    return np.where(m >= min_log_mel, min_log_hz * np.exp(logstep * (m - min_log_mel)), f_sp * m)


def mel_filters(sr: float, n_fft: int = 2048, n_mels: int = 128) -> np.ndarray:
    """Slaney-normalized triangular mel filters from 0 Hz to ``sr / 2``: ``(n_mels, 1 + n_fft // 2)``
    float32, as ``librosa.filters.mel(sr=sr, n_fft=n_fft, n_mels=n_mels)`` (each filter's area is
    constant, so a mel band's power is a power density)."""
    fft_freqs = np.fft.rfftfreq(n_fft, d=1.0 / sr)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(0.0), _hz_to_mel(sr / 2.0), n_mels + 2))
    fdiff = np.diff(mel_f)
    ramps = mel_f[:, None] - fft_freqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    weights *= (2.0 / (mel_f[2:] - mel_f[:-2]))[:, None]
    return weights.astype(np.float32)


def power_to_db(power: np.ndarray, top_db: float = 80.0) -> np.ndarray:
    """``10 log10(power)`` (floor 1e-10), then clipped to ``top_db`` below its maximum, as
    ``librosa.power_to_db(power)``; keeps the input's float dtype."""
    db = 10.0 * np.log10(np.maximum(power, np.asarray(1e-10, dtype=power.dtype)))
    return np.maximum(db, db.max() - np.asarray(top_db, dtype=db.dtype))


def onset_strength(db: np.ndarray, n_fft: int = 2048, hop: int = 512) -> np.ndarray:
    """Spectral flux of the log spectrogram ``db`` ``(bins, frames)``: the mean over bins of the
    increase from the previous frame (decreases count 0), ``(frames,)`` in dB, as
    ``librosa.onset.onset_strength(S=db)``. Delayed by one frame plus ``n_fft // (2 hop)``
    frames so that a value sits on the frame whose window centre the onset reaches."""
    flux = np.maximum(0.0, db[:, 1:] - db[:, :-1]).mean(axis=0)
    pad = 1 + n_fft // (2 * hop)
    return np.concatenate([np.zeros(pad, dtype=flux.dtype), flux])[:db.shape[1]]


def rms(spec: np.ndarray) -> np.ndarray:
    """RMS level of each frame from its magnitude spectrum ``spec`` ``(1 + n_fft // 2, frames)``
    (Parseval; the window's own energy not divided out), ``(frames,)``, as
    ``librosa.feature.rms(S=spec)``."""
    n_fft = 2 * (spec.shape[0] - 1)
    x = np.square(spec, dtype=np.float32)
    x[0] *= 0.5   # DC and Nyquist bins appear once in a real spectrum, the others twice
    x[-1] *= 0.5
    return np.sqrt(2.0 * x.sum(axis=0) / n_fft ** 2)


def spectral_centroid(spec: np.ndarray, sr: float) -> np.ndarray:
    """Magnitude-weighted mean frequency of each frame, Hz, ``(frames,)`` (0 for a silent frame),
    as ``librosa.feature.spectral_centroid(S=spec, sr=sr)``."""
    n_fft = 2 * (spec.shape[0] - 1)
    freqs = np.fft.rfftfreq(n_fft, d=1.0 / sr)
    total = spec.sum(axis=0, dtype=np.float64)
    weighted = np.empty(spec.shape[1])
    for s in range(0, spec.shape[1], _STFT_BLOCK):  # float64 products, as librosa, a block at a time
        weighted[s:s + _STFT_BLOCK] = freqs @ spec[:, s:s + _STFT_BLOCK].astype(np.float64)
    return weighted / np.where(total < _TINY32, 1.0, total)


# ---- harmonic / percussive ------------------------------------------------------------------------
def _median_filter(x: np.ndarray, size: int, axis: int) -> np.ndarray:
    # Running median of the 2-D `x` along `axis` with mirrored edges (d c b a | a b c d | d c b a),
    # which is scipy.ndimage.median_filter(..., mode="reflect"); exact, since an odd median is an
    # element. In slabs across the other axis, so the windows' copy stays a few MB.
    half = size // 2
    pad = [(0, 0), (0, 0)]
    pad[axis] = (half, size - 1 - half)
    padded = np.pad(x, pad, mode="symmetric")
    other = 1 - axis
    step = max(1, _BLOCK_ELEMENTS // (size * x.shape[axis]))
    out = np.empty_like(x)
    for s in range(0, x.shape[other], step):
        cut = [slice(None), slice(None)]
        cut[other] = slice(s, s + step)
        windows = np.lib.stride_tricks.sliding_window_view(padded[tuple(cut)], size, axis=axis)
        out[tuple(cut)] = np.partition(windows, half, axis=-1)[..., half]
    return out


def _softmask(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    # x^2 / (x^2 + ref^2), 0.5 where both are (numerically) zero: librosa.util.softmask(power=2).
    z = np.maximum(x, ref)
    bad = z < np.finfo(x.dtype).tiny
    z[bad] = 1
    a, b = (x / z) ** 2, (ref / z) ** 2
    mask = a / np.where(bad, 1, a + b)
    mask[bad] = 0.5
    return mask


def hpss(spec: np.ndarray, kernel_size: int = 17) -> tuple[np.ndarray, np.ndarray]:
    """Harmonic and percussive parts of the non-negative spectrogram ``spec`` ``(bins, frames)``,
    each its shape: a sustained sound is smooth along time, a hit along frequency, so ``spec``
    is split by soft masks from a median filter of ``kernel_size`` along each axis (Fitzgerald
    2010), as ``librosa.decompose.hpss(spec, kernel_size)``."""
    harm = _median_filter(spec, kernel_size, axis=1)
    perc = _median_filter(spec, kernel_size, axis=0)
    return spec * _softmask(harm, perc), spec * _softmask(perc, harm)


# ---- tempo and beats ------------------------------------------------------------------------------
def _next_fast_len(n: int) -> int:
    # Smallest 2^a 3^b 5^c >= n: a length pocketfft transforms quickly (scipy.fft.next_fast_len).
    m = n
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def tempo(onset: np.ndarray, sr: float, hop: int = 512, start_bpm: float = 120.0, std_bpm: float = 1.0,
          ac_size: float = 8.0, max_tempo: float = 320.0) -> float:
    """Global tempo estimate of the onset strength ``onset`` ``(frames,)``, beats per minute, as
    ``librosa.feature.tempo(onset_envelope=onset, sr=sr, hop_length=hop)``.

    The onset strength's autocorrelation over ``ac_size`` seconds (Hann-windowed, centred
    frames, each normalized to its peak, averaged over the recording) is weighted by a
    log-normal prior around ``start_bpm`` (``std_bpm`` octaves) and the best lag below
    ``max_tempo`` wins; the result is one of ``60 sr / (hop k)`` for a whole lag ``k``.
    """
    win = int(np.floor(ac_size * sr)) // hop
    n = onset.shape[0]
    padded = np.pad(np.asarray(onset, np.float64), win // 2, mode="linear_ramp", end_values=0)
    frames = np.lib.stride_tricks.sliding_window_view(padded, win)[:n]
    window = np.hanning(win + 1)[:-1]
    n_pad = _next_fast_len(2 * win - 1)
    step = max(1, _BLOCK_ELEMENTS // n_pad)
    total = np.zeros(win)
    for s in range(0, n, step):  # in blocks of frames: the autocorrelations stay a few MB
        spectrum = np.fft.rfft(frames[s:s + step] * window, n=n_pad, axis=1)
        ac = np.fft.irfft(spectrum.real ** 2 + spectrum.imag ** 2, n=n_pad, axis=1)[:, :win]   # (frames, lags)
        peak = np.abs(ac).max(axis=1, keepdims=True)
        total += (ac / np.where(peak < np.finfo(np.float64).tiny, 1.0, peak)).sum(axis=0)
    mean_ac = total / n
    with np.errstate(divide="ignore"):
        bpms = np.concatenate([[np.inf], 60.0 * sr / (hop * np.arange(1.0, win))])
        logprior = -0.5 * ((np.log2(bpms) - np.log2(start_bpm)) / std_bpm) ** 2
    logprior[:int(np.argmax(bpms < max_tempo))] = -np.inf
    return float(bpms[int(np.argmax(np.log1p(1e6 * mean_ac) + logprior))])


def beat_track(onset: np.ndarray, bpm: float, frame_rate: float, tightness: float = 100.0) -> np.ndarray:
    """Frame numbers of the beats in the onset strength ``onset`` ``(frames,)`` at about ``bpm``,
    ascending: Ellis's dynamic programming (2007), as ``librosa.beat.beat_track(onset_envelope=
    onset, bpm=bpm)``.

    Each frame's score is the onset strength (over its standard deviation) smoothed by a
    Gaussian of a sixteenth of the beat period; a beat's cumulative score adds the best
    predecessor 0.5..2 periods back, less ``tightness`` times the squared log-ratio of the gap
    to the period. The path is read back from the last strong local maximum, and beats in the
    weak lead-in and tail (score under half the beats' smoothed RMS) are dropped.
    """
    fpb = float(np.round(frame_rate * 60.0 / bpm))
    x = np.asarray(onset, np.float64)
    x = x / (x.std(ddof=1) + _TINY32)
    window = np.exp(-0.5 * (np.arange(-fpb, fpb + 1) * 32.0 / fpb) ** 2)
    x[0] = 0.0  # librosa's convolution leaves out the first frame (always 0 in an onset strength)
    local = np.convolve(x, window, mode="same")
    n = local.shape[0]

    # The dynamic program, a block of `near` frames at a time: every predecessor of a frame in
    # the block lies before the block, so the block's scores depend only on finished ones.
    near, far = max(1, int(np.round(fpb / 2))), int(2 * fpb)
    gaps = np.arange(near, far + 1)                       # nearest first: ties go to the nearest, as librosa
    penalty = tightness * (np.log(gaps) - np.log(fpb)) ** 2
    cumscore = np.zeros(n)
    backlink = np.full(n, -1, dtype=np.int64)
    for s in range(0, n, near):
        i = np.arange(s, min(s + near, n))
        loc = i[:, None] - gaps[None, :]
        cand = np.where(loc >= 0, cumscore[np.maximum(loc, 0)] - penalty, -np.inf)
        best = np.argmax(cand, axis=1)
        score = cand[np.arange(i.shape[0]), best]
        found = np.isfinite(score)
        cumscore[i] = local[i] + np.where(found, score, 0.0)
        backlink[i] = np.where(found, loc[np.arange(i.shape[0]), best], -1)
    strong = local >= 0.01 * local.max()
    backlink[:int(np.argmax(strong)) if strong.any() else n] = -1   # no beat before the first strong frame

    # The last beat: the last local maximum of the cumulative score above half their median.
    peaks = np.zeros(n, dtype=bool)
    peaks[1:-1] = (cumscore[1:-1] > cumscore[:-2]) & (cumscore[1:-1] >= cumscore[2:])
    peaks[-1] = cumscore[-1] > cumscore[-2]
    tail = n - 1
    if peaks.any():
        ok = np.flatnonzero(peaks & (cumscore >= 0.5 * np.median(cumscore[peaks])))
        tail = int(ok[-1]) if ok.size else n - 1
    path = []
    b = tail
    while b >= 0:  # one step per beat
        path.append(b)
        b = int(backlink[b])
    beats = np.array(path[::-1], dtype=np.int64)

    # Trim the weak lead-in and tail: frames before the first (after the last) whose score
    # passes half the RMS of the beats' Hann-smoothed scores carry no beat.
    smooth = np.convolve(local[beats], np.hanning(5))[2:n + 2]
    threshold = 0.5 * np.sqrt(np.mean(smooth ** 2))
    above = np.flatnonzero(local > threshold)
    if above.size == 0:
        return beats[:0]
    return beats[(beats >= above[0]) & (beats <= above[-1])]


def onset_detect(onset: np.ndarray, sr: float, hop: int = 512) -> np.ndarray:
    """Frame numbers of the onsets: peaks of the onset strength ``onset`` ``(frames,)``, as
    ``librosa.onset.onset_detect(onset_envelope=onset, sr=sr, hop_length=hop)``.

    The strength is scaled to 0..1; a frame is an onset when it is the maximum of the 30 ms
    before it, stands 0.07 above the mean of the 100 ms around it, and comes more than 30 ms
    after the previous onset.
    """
    x = np.asarray(onset, np.float32)
    x = x - x.min()
    x = x / (x.max() + _TINY32)
    if not x.any():
        return np.zeros(0, dtype=np.int64)
    pre_max = int(np.ceil(0.03 * sr // hop))
    post_max = int(np.ceil(0.0 * sr // hop + 1))
    pre_avg = int(np.ceil(0.10 * sr // hop))
    post_avg = int(np.ceil(0.10 * sr // hop + 1))
    wait = int(np.ceil(0.03 * sr // hop))
    n = x.shape[0]
    xmax = np.lib.stride_tricks.sliding_window_view(
        np.pad(x, (pre_max, post_max - 1), constant_values=-np.inf), pre_max + post_max).max(axis=1)
    csum = np.concatenate([[0.0], np.cumsum(x, dtype=np.float64)])
    idx = np.arange(n)
    lo, hi = np.maximum(0, idx - pre_avg), np.minimum(n, idx + post_avg)
    mean = (csum[hi] - csum[lo]) / (hi - lo)
    candidates = np.flatnonzero((x == xmax) & (x >= mean + 0.07))
    picked = []
    last = -wait - 1
    for c in candidates:  # greedy, one step per candidate peak: at most one onset per `wait + 1` frames
        if c > last + wait:
            picked.append(c)
            last = c
    return np.asarray(picked, dtype=np.int64)
