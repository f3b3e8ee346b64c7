"""MIDI controllers over time: the :class:`ControllerTimeline`, incoming messages sorted, MIDI files.

A score's ``midi cc N ch C -> lo..hi`` bindings read controller values (0..127). Live or offline,
those values come from one place: a :class:`ControllerTimeline`, the sorted list of control
changes ``(score_time, channel, cc, value)`` that have taken effect. A live run appends every
message at the score time of the frame it took effect in (``frame_index / fps``); an offline
render reads the same timeline from a ``.mid`` file. Because both evaluate the same timeline at
the same score times, a recorded take re-rendered offline gives the same frames.

Conventions
-----------
* Channels are **1..16** (as in the score language); mido's channels are 0..15 and are
  converted at the edges (:func:`classify_message`, :func:`write_midi_file`).
* A control change stamped at time ``t`` holds from ``t`` on (inclusive) until the next one for
  the same controller; several at the same time: the last one wins.
* Before a controller's first event its value is *unknown*: :meth:`ControllerTimeline.value_at`
  returns ``NaN`` there (``None`` when the controller never moves), and the binding's
  ``default`` applies.

MIDI files
----------
:func:`write_midi_file` writes a type-0 file at a fixed tempo of 120 bpm (500000 us per beat)
with ``ticks_per_beat = 60 * fps`` when that is a whole number <= 32767 (so one frame is exactly
120 ticks: 24 fps -> 1440, 60 fps -> 3600), otherwise 30000 ticks per beat (one tick = 1/60000 s;
frame times are rounded to the nearest tick). :func:`read_midi_file` follows every tempo change
of any file; given ``fps`` it snaps each event to the first frame time at or after it
(``ceil(t * fps - 0.01) / fps``: the tolerance absorbs tick rounding), so reading back a file
this module wrote gives exactly the timeline that was written -- times bit-identical to
``frame / fps`` -- and the end of the take (its ``end_of_track``) as ``duration``.

"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from corpus.atomic import atomic_path
from corpus.errors import GdanceError

__all__ = [
    "ControllerTimeline", "MessageCounts", "classify_message", "read_midi_file", "write_midi_file",
    "midi_ticks_per_beat", "snap_to_frames", "RECORD_TEMPO", "MAX_MIDI_BYTES",
]

#: Tempo of files written by :func:`write_midi_file`, microseconds per beat (120 bpm).
RECORD_TEMPO = 500_000
#: Ticks per beat when ``60 * fps`` is not a usable whole number.
_FALLBACK_TPB = 30_000
#: Snapping tolerance in frames (absorbs tick rounding; see the module docstring).
_SNAP_TOLERANCE = 0.01
_TEXT_PREFIX = "gdance controllers fps="


# ---- the timeline --------------------------------------------------------------------------------

class ControllerTimeline:
    """Control changes over score time, sorted by time (stable: equal times keep their order).

    Parameters
    ----------
    events : iterable of ``(time, channel, cc, value)``
        ``time`` in seconds (score time), ``channel`` 1..16, ``cc`` 0..127, ``value`` 0..127.
    duration : float or None
        Length of the take in seconds, when known (a recording's end; ``None`` otherwise).

    ``counts``: for a timeline read from a file, what reading it kept and skipped
    (:class:`MessageCounts`); ``None`` otherwise.

    Live recording appends with :meth:`append` (times must not decrease) in amortized O(1):
    events live in growing arrays, and each controller keeps its own growing series, so
    :meth:`value_at` stays one ``searchsorted`` however long the take.
    """

    def __init__(self, events: Iterable[tuple[float, int, int, int]] = (), duration: float | None = None):
        rows = [(float(t), int(c), int(n), int(v)) for t, c, n, v in events]
        for t, c, n, v in rows:
            _check_event(t, c, n, v)
        rows.sort(key=lambda r: r[0])  # stable
        a = np.array(rows, dtype=np.float64).reshape(len(rows), 4)
        self.duration = None if duration is None else float(duration)
        self.counts: MessageCounts | None = None
        self._n = len(rows)
        cap = max(16, self._n)
        self._t = np.zeros(cap, np.float64)
        self._ch = np.zeros(cap, np.int16)
        self._cc = np.zeros(cap, np.int16)
        self._v = np.zeros(cap, np.int16)
        self._t[: self._n] = a[:, 0]
        self._ch[: self._n] = a[:, 1]
        self._cc[: self._n] = a[:, 2]
        self._v[: self._n] = a[:, 3]
        #: (channel, cc) -> [times buffer, values buffer (float64), length]
        self._series: dict[tuple[int, int], list] = {}
        key = self._ch[: self._n].astype(np.int32) * 128 + self._cc[: self._n]
        for k in np.unique(key).tolist():
            sel = key == k
            ts, vs = self._t[: self._n][sel], self._v[: self._n][sel].astype(np.float64)
            self._series[(k // 128, k % 128)] = [ts.copy(), vs.copy(), ts.shape[0]]

    # -- building --
    def append(self, time: float, channel: int, cc: int, value: int) -> None:
        """Add an event at ``time`` (not earlier than the last event)."""
        time = float(time)
        _check_event(time, channel, cc, value)
        if self._n and time < self._t[self._n - 1]:
            raise ValueError(f"events must be appended in time order ({time} < {self._t[self._n - 1]})")
        if self._n == self._t.shape[0]:
            self._t, self._ch, self._cc, self._v = (_grown(b) for b in (self._t, self._ch, self._cc, self._v))
        i = self._n
        self._t[i], self._ch[i], self._cc[i], self._v[i] = time, channel, cc, value
        self._n += 1
        s = self._series.get((int(channel), int(cc)))
        if s is None:
            s = self._series[(int(channel), int(cc))] = [np.zeros(16), np.zeros(16), 0]
        if s[2] == s[0].shape[0]:
            s[0], s[1] = _grown(s[0]), _grown(s[1])
        s[0][s[2]], s[1][s[2]] = time, float(value)
        s[2] += 1

    @classmethod
    def from_arrays(cls, times, channels, ccs, values, duration: float | None = None) -> "ControllerTimeline":
        """A timeline from four equal-length 1-D arrays."""
        return cls(zip(np.asarray(times, np.float64).tolist(), np.asarray(channels).tolist(),
                       np.asarray(ccs).tolist(), np.asarray(values).tolist()), duration)

    # -- arrays (views: copy before keeping them across appends) --
    @property
    def times(self) -> np.ndarray:
        """``(N,)`` float64 event times in seconds, non-decreasing."""
        return self._t[: self._n]

    @property
    def channels(self) -> np.ndarray:
        """``(N,)`` int16 channels 1..16."""
        return self._ch[: self._n]

    @property
    def ccs(self) -> np.ndarray:
        """``(N,)`` int16 controller numbers 0..127."""
        return self._cc[: self._n]

    @property
    def values(self) -> np.ndarray:
        """``(N,)`` int16 values 0..127."""
        return self._v[: self._n]

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[tuple[float, int, int, int]]:
        return zip(self.times.tolist(), self.channels.tolist(), self.ccs.tolist(), self.values.tolist())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ControllerTimeline):
            return NotImplemented
        return (self._n == other._n and np.array_equal(self.times, other.times)
                and np.array_equal(self.channels, other.channels) and np.array_equal(self.ccs, other.ccs)
                and np.array_equal(self.values, other.values))

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        dur = "" if self.duration is None else f", duration={self.duration:g}"
        return f"ControllerTimeline({len(self)} events, controllers={self.controllers_used()}{dur})"

    def controllers_used(self) -> list[tuple[int, int]]:
        """Sorted ``(channel, cc)`` pairs that have at least one event."""
        return sorted(self._series)

    # -- evaluation --
    def value_at(self, channel: int, cc: int, times) -> np.ndarray | None:
        """Value (0..127, float64) of controller ``(channel, cc)`` at each of ``times`` (seconds).

        ``times``: scalar or array of any shape; the result has its shape (0-d for a scalar).
        ``NaN`` where no event of that controller has taken effect yet (``t`` before its first
        event); ``None`` if the controller has no events at all. One ``searchsorted``.
        """
        s = self._series.get((int(channel), int(cc)))
        if s is None:
            return None
        ts, vs = s[0][: s[2]], s[1][: s[2]]
        t = np.asarray(times, dtype=np.float64)
        i = np.searchsorted(ts, t, side="right") - 1
        return np.where(i >= 0, vs[np.maximum(i, 0)], np.nan)

    def controllers(self, times) -> Callable[[int, int], np.ndarray | None]:
        """The ``controllers`` argument of :meth:`engine.score.signals.Signal.evaluate` for ``times``.

        ``f(channel, cc)`` gives :meth:`value_at` (an array shaped like ``times``), or ``None``
        when the controller has no value at any of those times, so the binding's default
        applies. Where only some times precede the first event the array holds ``NaN`` there.
        """
        return _Bound(self, np.asarray(times, dtype=np.float64))

    def snapshot(self, time: float) -> dict[tuple[int, int], int]:
        """``{(channel, cc): value}`` of every controller that has a value at ``time``."""
        out = {}
        for key, (ts, vs, n) in self._series.items():
            i = int(np.searchsorted(ts[:n], time, side="right")) - 1
            if i >= 0:
                out[key] = int(vs[i])
        return out

    def end_time(self) -> float:
        """``duration`` if known, else the last event's time (0 for an empty timeline)."""
        if self.duration is not None:
            return self.duration
        return float(self._t[self._n - 1]) if self._n else 0.0


class _Bound:
    """A timeline read at fixed times: ``f(channel, cc)`` as :meth:`ControllerTimeline.controllers`
    describes; ``at(times)`` reads the same timeline at other times (a delayed binding)."""

    __slots__ = ("timeline", "times")

    def __init__(self, timeline: ControllerTimeline, times: np.ndarray):
        self.timeline, self.times = timeline, times

    def __call__(self, channel: int, cc: int):
        v = self.timeline.value_at(channel, cc, self.times)
        if v is None or np.isnan(v).all():
            return None
        return v

    def at(self, times) -> _Bound:
        return _Bound(self.timeline, np.asarray(times, dtype=np.float64))


def _grown(buf: np.ndarray) -> np.ndarray:
    out = np.zeros(2 * buf.shape[0], buf.dtype)
    out[: buf.shape[0]] = buf
    return out


def _check_event(t: float, channel: int, cc: int, value: int) -> None:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"event time must be a finite number >= 0, got {t}")
    if not 1 <= int(channel) <= 16:
        raise ValueError(f"MIDI channel must be 1..16, got {channel}")
    if not 0 <= int(cc) <= 127:
        raise ValueError(f"controller number must be 0..127, got {cc}")
    if not 0 <= int(value) <= 127:
        raise ValueError(f"controller value must be 0..127, got {value}")


def snap_to_frames(times, fps: float) -> np.ndarray:
    """Frame index each time takes effect at: the first frame at or after it, ``ceil(t*fps - 0.01)``.

    ``times``: seconds (array); returns int64 frame indices (>= 0). The 0.01-frame tolerance
    absorbs the rounding of a time stored in MIDI ticks.
    """
    t = np.asarray(times, dtype=np.float64)
    return np.maximum(np.ceil(t * float(fps) - _SNAP_TOLERANCE), 0).astype(np.int64)


# ---- classifying incoming messages ----------------------------------------------------------------

@dataclass
class MessageCounts:
    """What happened to incoming messages.

    * ``applied``: control changes of a bound controller (all of them when no binding filter).
    * ``unbound``: control changes no binding listens to (ignored).
    * ``other``: valid MIDI that is not a control change (notes, program changes, ...; ignored).
    * ``malformed``: byte sequences that are no MIDI message (ignored).
    * ``coalesced``: applied control changes that a later one of the same controller, arrived
      before the same frame, superseded (the live loop applies one value per controller per
      frame: the last).
    """

    applied: int = 0
    unbound: int = 0
    other: int = 0
    malformed: int = 0
    coalesced: int = 0

    @property
    def total(self) -> int:
        return self.applied + self.unbound + self.other + self.malformed

    @property
    def ignored(self) -> int:
        return self.unbound + self.other + self.malformed

    def add(self, kind: str) -> None:
        setattr(self, kind, getattr(self, kind) + 1)

    def summary(self) -> str:
        return (f"{self.applied} applied, {self.unbound} unbound, {self.other} other, "
                f"{self.malformed} malformed" + (f" ({self.coalesced} applied ones superseded within a frame)"
                                                 if self.coalesced else ""))


def classify_message(item: Any, bound: Collection[tuple[int, int]] | None = None
                     ) -> tuple[str, tuple[int, int, int] | None]:
    """Sort one incoming message into ``applied`` / ``unbound`` / ``other`` / ``malformed``.

    ``item``: a ``mido.Message`` or raw bytes (``bytes``, list or tuple of ints, as python-rtmidi
    delivers them). ``bound``: the ``(channel, cc)`` pairs that are listened to (channels 1..16);
    ``None`` accepts every control change. Returns ``(kind, (channel, cc, value))`` for control
    changes (channel 1..16), ``(kind, None)`` otherwise. Never raises. System messages
    (sysex, MIDI clock, active sensing, ...) are ``other``.
    """
    if type(item) is tuple and len(item) == 3 and type(item[0]) is int and 0xB0 <= item[0] <= 0xBF:
        # the common case, fast (a burst of thousands a second): a control change as raw bytes
        _, cc, value = item
        if type(cc) is int and type(value) is int and 0 <= cc < 128 and 0 <= value < 128:
            event = ((item[0] & 0x0F) + 1, cc, value)
            if bound is not None and (event[0], event[1]) not in bound:
                return "unbound", event
            return "applied", event
    import mido

    msg = item
    if not isinstance(item, mido.Message):
        try:
            data = list(item)
            msg = mido.Message.from_bytes(data)
        except (TypeError, ValueError, KeyError, IndexError):
            return "malformed", None
    if msg.type != "control_change":
        return "other", None
    event = (msg.channel + 1, msg.control, msg.value)
    if bound is not None and (event[0], event[1]) not in bound:
        return "unbound", event
    return "applied", event


# ---- MIDI files ------------------------------------------------------------------------------------

def midi_ticks_per_beat(fps: float) -> int:
    """Ticks per beat :func:`write_midi_file` uses at ``fps``: ``60 * fps`` if whole and <= 32767."""
    tpb = 60.0 * float(fps)
    if abs(tpb - round(tpb)) < 1e-9 and 1 <= round(tpb) <= 32767:
        return int(round(tpb))
    return _FALLBACK_TPB


def write_midi_file(path: str | os.PathLike, timeline: ControllerTimeline, fps: float,
                    duration: float | None = None) -> Path:
    """Write ``timeline`` as a type-0 MIDI file at ``path``, atomically (module docstring layout).

    Each event is stored at the frame it takes effect in (:func:`snap_to_frames`), so
    ``read_midi_file(path, fps)`` gives back exactly the events of ``timeline`` whenever their
    times are frame times (as a live recording's are). ``duration`` (default
    ``timeline.duration``, else the last event's time) becomes the file's ``end_of_track``, so
    the reader knows how long the take was. Returns the path.
    """
    import mido

    fps = float(fps)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, got {fps}")
    tpb = midi_ticks_per_beat(fps)
    seconds_per_tick = RECORD_TEMPO / 1e6 / tpb
    frames = snap_to_frames(timeline.times, fps)
    ticks = np.rint(frames / fps / seconds_per_tick).astype(np.int64)
    end = timeline.end_time() if duration is None else float(duration)
    end_tick = int(np.rint(snap_to_frames([end], fps)[0] / fps / seconds_per_tick))
    if len(ticks):
        end_tick = max(end_tick, int(ticks[-1]))
    track = mido.MidiTrack()
    track.append(mido.MetaMessage("track_name", name="gdance controllers", time=0))
    track.append(mido.MetaMessage("text", text=f"{_TEXT_PREFIX}{fps!r}", time=0))
    track.append(mido.MetaMessage("set_tempo", tempo=RECORD_TEMPO, time=0))
    deltas = np.diff(ticks, prepend=0).tolist()
    for d, ch, cc, v in zip(deltas, timeline.channels.tolist(), timeline.ccs.tolist(), timeline.values.tolist()):
        track.append(mido.Message("control_change", channel=ch - 1, control=cc, value=v, time=int(d)))
    last = int(ticks[-1]) if len(ticks) else 0
    track.append(mido.MetaMessage("end_of_track", time=end_tick - last))
    mid = mido.MidiFile(type=0, ticks_per_beat=tpb)
    mid.tracks.append(track)
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise GdanceError("output folder does not exist", str(parent))
    with atomic_path(path) as tmp:
        mid.save(filename=str(tmp))
    return path


#: Largest MIDI file read (a day of controller data at 50 messages a second is about 20 MB).
MAX_MIDI_BYTES = 256 << 20


def read_midi_file(path: str | os.PathLike, fps: float | None = None,
                   bound: Collection[tuple[int, int]] | None = None) -> ControllerTimeline:
    """The control changes of a MIDI file as a timeline, following its tempo map.

    ``fps``: if given, every event moves to the first frame time at or after it
    (:func:`snap_to_frames`: time ``frame / fps`` exactly) -- the score's frame resolution.
    ``bound``: ``(channel, cc)`` pairs to keep (channels 1..16); others are counted ``unbound``
    and dropped. Non-controller messages are counted ``other``; the counts are the timeline's
    ``counts`` (:class:`MessageCounts`). The timeline's ``duration`` is the file's length (its
    last ``end_of_track``). A file that cannot be read raises :class:`GdanceError` naming it.
    """
    import io

    import mido

    from corpus.limits import read_limited

    path = Path(path)
    try:
        data = read_limited(path, MAX_MIDI_BYTES, "MIDI file")
        mid = mido.MidiFile(file=io.BytesIO(data))
    except FileNotFoundError:
        raise GdanceError("MIDI file not found", str(path)) from None
    except (OSError, EOFError, ValueError, KeyError, IndexError) as e:
        raise GdanceError(f"not a readable MIDI file ({e})", str(path)) from None
    tpb = int(mid.ticks_per_beat)
    if mid.type == 2:
        raise GdanceError("type 2 MIDI files (independent sequences) are not supported", str(path))
    if tpb <= 0 or tpb >= 0x8000:
        raise GdanceError("SMPTE time division is not supported: save the file with ticks per beat",
                          str(path))
    # Absolute ticks of every message of every track; a stable sort keeps track order at equal ticks.
    rows: list[tuple[int, int, Any]] = []
    end_tick = 0
    for ti, track in enumerate(mid.tracks):
        tick = 0
        for msg in track:
            tick += int(msg.time)
            rows.append((tick, ti, msg))
        end_tick = max(end_tick, tick)
    rows.sort(key=lambda r: r[0])
    tempo_ticks = [0]
    tempos = [500_000]  # the MIDI default: 120 bpm until the first set_tempo
    counts = MessageCounts()
    ev_ticks: list[int] = []
    events: list[tuple[int, int, int]] = []
    for tick, _, msg in rows:
        if msg.is_meta:
            if msg.type == "set_tempo":
                if tick == tempo_ticks[-1]:
                    tempos[-1] = int(msg.tempo)
                else:
                    tempo_ticks.append(tick)
                    tempos.append(int(msg.tempo))
            continue
        kind, ev = classify_message(msg, bound)
        counts.add(kind)
        if kind == "applied":
            ev_ticks.append(tick)
            events.append(ev)
    times = _ticks_to_seconds(np.array(ev_ticks, dtype=np.int64), tempo_ticks, tempos, tpb)
    duration = float(_ticks_to_seconds(np.array([end_tick]), tempo_ticks, tempos, tpb)[0])
    if fps is not None:
        times = snap_to_frames(times, fps) / float(fps)
        duration = float(snap_to_frames([duration], fps)[0] / float(fps))
    arr = np.array(events, dtype=np.int64).reshape(-1, 3)
    timeline = ControllerTimeline.from_arrays(times, arr[:, 0], arr[:, 1], arr[:, 2], duration)
    timeline.counts = counts
    return timeline


def _ticks_to_seconds(ticks: np.ndarray, tempo_ticks: list[int], tempos: list[int], tpb: int) -> np.ndarray:
    """Seconds of absolute ``ticks`` under a piecewise-constant tempo map (us per beat)."""
    tt = np.asarray(tempo_ticks, dtype=np.int64)
    sec_per_tick = np.asarray(tempos, dtype=np.float64) / 1e6 / tpb
    starts = np.concatenate([[0.0], np.cumsum(np.diff(tt) * sec_per_tick[:-1])])
    seg = np.searchsorted(tt, ticks, side="right") - 1
    return starts[seg] + (ticks - tt[seg]) * sec_per_tick[seg]
