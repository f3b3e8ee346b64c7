"""Playing a score's music through JACK in sync with the live loop's clock.

:class:`MusicPlayer` is a JACK client with two audio outputs (``out_1``, ``out_2``; a mono
recording goes to both) that plays a recording from a time in it, starting at a moment of the
loop's monotonic clock: :meth:`MusicPlayer.start` maps that moment to a JACK frame, and each
JACK period copies the samples that belong to it, so the music stays locked to the JACK clock
from the first period on (no drift, and never more than one period early or late). The outputs
are connected to the system's playback ports when there are any.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from corpus.errors import GdanceError

__all__ = ["MusicPlayer", "DEFAULT_AUDIO_CLIENT"]

#: JACK client name of the player (never the server's name: see engine.live.midi_ports).
DEFAULT_AUDIO_CLIENT = "gdance-music"


class MusicPlayer:
    """``path`` from ``start`` seconds in, on JACK outputs ``client_name:out_1``/``out_2``."""

    def __init__(self, path: str | os.PathLike, start: float = 0.0, client_name: str = DEFAULT_AUDIO_CLIENT,
                 connect: bool = True):
        import soundfile as sf
        import soxr

        try:
            import jack
        except (ImportError, OSError) as e:  # no JACK-Client, or no libjack
            raise GdanceError(f"playing music live needs JACK (pip install JACK-Client; libjack): {e}") from None
        try:
            data, rate = sf.read(str(path), dtype="float32", always_2d=True)
        except (RuntimeError, sf.LibsndfileError, TypeError) as e:
            raise GdanceError(f"cannot read the music ({str(e).strip()[:200]})", str(path)) from None
        try:
            self.client = jack.Client(client_name, no_start_server=True)
        except jack.JackError as e:
            raise GdanceError(f"cannot play music: no JACK server answered ({e}); start one (docs/live.md)") from None
        self.rate = int(self.client.samplerate)
        stereo = data[:, :2] if data.shape[1] >= 2 else np.repeat(data, 2, axis=1)
        if rate != self.rate:
            stereo = soxr.resample(stereo, rate, self.rate, quality="HQ")
        self.samples = np.ascontiguousarray(stereo, dtype=np.float32)  # (n, 2)
        self.offset = int(round(float(start) * self.rate))  # sample of the recording at the start
        self.start_frame: int | None = None  # JACK frame at which that sample plays
        self.periods = 0
        self._lock = threading.Lock()
        self.outports = [self.client.outports.register(f"out_{i + 1}") for i in range(2)]
        self.client.set_process_callback(self._process)
        self.client.activate()
        if connect:
            for port, target in zip(self.outports, self.client.get_ports(is_physical=True, is_input=True,
                                                                          is_audio=True)):
                try:
                    self.client.connect(port, target)
                except jack.JackError:
                    pass  # playing unconnected is fine: a recorder or mixer may connect later

    def _process(self, frames: int) -> None:
        bufs = [p.get_array() for p in self.outports]
        first = self.start_frame
        if first is None:
            for b in bufs:
                b.fill(0.0)
            return
        pos = self.client.last_frame_time - first + self.offset  # recording sample of this period's first frame
        idx = pos + np.arange(frames)
        ok = (idx >= self.offset) & (idx < self.samples.shape[0])
        for c, b in enumerate(bufs):
            b.fill(0.0)
            if ok.any():
                b[ok] = self.samples[idx[ok], c]
        self.periods += 1

    def start(self, at: float | None = None) -> int:
        """Play the recording's start sample at monotonic time ``at`` (default now); returns the
        JACK frame it falls on."""
        lead = 0.0 if at is None else max(0.0, float(at) - time.monotonic())
        self.start_frame = int(self.client.frame_time + round(lead * self.rate))
        return self.start_frame

    def close(self) -> None:
        try:
            self.client.deactivate()
        finally:
            self.client.close()

    def __enter__(self) -> "MusicPlayer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
