"""Voice programs: a checked score, resolved into what the scheduler runs.

Everything here is plain data: names are resolved, units converted (times in seconds, rates
per second, angles in degrees), defaults filled in, and every parameter is a
:class:`engine.score.signals.Signal` that is safe to evaluate (a value that could leave its
parameter's range, such as a Gaussian draw, is wrapped in a :class:`~engine.score.signals.Clip`).

Shape of a program::

    ScoreProgram (personal_space: each dancer's radius on the stage, None: from the figure, 0: off)
      dancers: DancerProgram (name, position x/y/z, facing, root mode, voices, mix)
        voices: VoiceProgram (scale, density, jitter, window, gain, source tree, resolve)
      voice_order: every voice's qualified name, each after the voices its source follows
      midi_bindings(): the controllers the live engine must listen to

Latent source trees (``VoiceProgram.source``) are made of :class:`FollowSource`,
:class:`PointSource`, :class:`OriginSource`, :class:`WalkSource`, :class:`OffsetSource`,
:class:`InterpolateSource` and :class:`VoiceSource` (another voice's trajectory).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np

from engine.score.signals import Const, Midi, Signal

__all__ = [
    "FollowSource", "PointSource", "OriginSource", "WalkSource", "OffsetSource", "InterpolateSource",
    "VoiceSource", "SourceSpec", "WindowSpec", "MatchSpec", "DecodeSpec", "VoiceProgram", "MixEntry",
    "RootMode", "DancerProgram", "MidiBinding", "ScoreProgram", "source_voices", "snap_scales", "FlockSource", "GroupProgram",
]


# ---- latent sources ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FollowSource:
    """A take's latent trajectory: the codes of its consecutive grains over take time ``start..end``.

    At score time ``t >= at`` the trajectory is at take time ``start + integral of rate`` from
    ``at`` to ``t``; before ``at`` it waits at ``start``. Past ``end`` it holds the last grain, or
    with ``loop`` wraps back to ``start`` (a negative rate runs backwards and wraps or holds at
    ``start``).
    """

    take: str
    start: float  # take time, seconds
    end: float
    rate: Signal = field(default_factory=lambda: Const(1.0))
    at: float = 0.0  # score time the trajectory starts moving
    loop: bool = False


@dataclass(frozen=True, eq=False)
class PointSource:
    """One grain's latent code: the grain of ``take`` that starts nearest ``time`` (take seconds)."""

    take: str
    time: float


@dataclass(frozen=True, eq=False)
class OriginSource:
    """The centre of latent space (the zero vector, the mean of the Gaussian prior)."""


@dataclass(frozen=True, eq=False)
class WalkSource:
    """A random walk around ``origin`` (a fixed point or a moving trajectory).

    The walk is ``origin`` plus an offset that starts at 0 and takes one random step per grain
    event of the walking voice (``engine.rendering.navigate.random_walk`` from the zero vector): ``step``
    is the RMS distance moved per event in latent units of the scale (:mod:`corpus.latent_units`;
    the renderer multiplies by the unit), in a uniformly random direction.
    ``smooth`` says what the randomness changes: ``position`` (a plain random walk, jagged),
    ``velocity`` (the walk keeps its direction for a while) or ``acceleration`` (smoother
    still). A step that would take the walk farther than ``limit`` from the origin (at that
    moment) is reflected back toward it; ``limit`` None: unbounded.
    """

    origin: "SourceSpec"
    step: Signal
    limit: Signal | None
    smooth: str = "position"


@dataclass(frozen=True, eq=False)
class OffsetSource:
    """``source`` shifted by ``amount`` latent units: one signal along the diagonal (every
    dimension by ``amount x unit / sqrt(D)``), or one per dimension (each ``x unit``)."""

    source: "SourceSpec"
    amount: Signal | tuple[Signal, ...]


@dataclass(frozen=True, eq=False)
class InterpolateSource:
    """``a + t * (b - a)``; ``t`` outside 0..1 extrapolates. ``extrapolate(a, b, x)`` is stored
    as ``t = 1 + x`` with ``written_as`` 'extrapolate'."""

    a: "SourceSpec"
    b: "SourceSpec"
    t: Signal
    written_as: str = "interpolate"


@dataclass(frozen=True, eq=False)
class VoiceSource:
    """The latent trajectory of another voice (``dancer.voice``): where its events aim, ``delay``
    seconds later (``delay(lead.phrase, 4s)``: at ``t`` the target its latest event at or before
    ``t - delay`` aimed at; its first event's before it has any)."""

    voice: str
    #: Seconds the trajectory is read late (``delay(lead.phrase, 4s)``; a canon's member ``k``
    #: reads ``(k - 1) x step`` late).
    delay: float = 0.0


@dataclass(frozen=True, eq=False)
class FlockSource:
    """A group member's source: ``source`` plus the member's place in its group's flock
    (:class:`GroupProgram`; the renderer's :mod:`engine.rendering.flock` moves it, in latent
    units of the voice's scale). ``member``: 0-based."""

    source: "SourceSpec"
    group: str
    member: int


SourceSpec = Union[FollowSource, PointSource, OriginSource, WalkSource, OffsetSource, InterpolateSource,
                   VoiceSource, FlockSource]


def snap_scales(values: np.ndarray, options: tuple[tuple[str, int], ...]) -> np.ndarray:
    """Index into ``options`` ((name, grain frames), by length) of the scale each value picks:
    the nearest grain length as a ratio (between 8 and 64 the choice turns at 22.6). ``values``
    ``(E,)`` float64 grain lengths in frames; returns ``(E,)`` int64."""
    lengths = np.log(np.array([n for _, n in options], dtype=np.float64))
    v = np.log(np.maximum(np.asarray(values, dtype=np.float64), 1e-9))
    # the boundaries between neighbouring lengths, at their geometric means
    edges = (lengths[1:] + lengths[:-1]) / 2
    return np.searchsorted(edges, v, side="right").astype(np.int64)


def source_voices(src: SourceSpec) -> list[str]:
    """Qualified names of the voices a source tree follows, in order."""
    out: list[str] = []
    stack = [src]
    while stack:
        s = stack.pop()
        if isinstance(s, VoiceSource):
            out.append(s.voice)
        elif isinstance(s, WalkSource):
            stack.append(s.origin)
        elif isinstance(s, (OffsetSource, FlockSource)):
            stack.append(s.source)
        elif isinstance(s, InterpolateSource):
            stack.extend([s.b, s.a])
    return out


# ---- windows and resolution ---------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class WindowSpec:
    """A grain window (see :mod:`engine.score.windows`): its family and a signal per parameter.

    ``params`` holds every parameter the family takes (``floor``, ``alpha``, ``sigma``), defaults
    filled in; evaluate them at an event's time and pass the values to :meth:`shape`.
    """

    family: str  # hann | tukey | triangle | gaussian | rectangle
    params: dict[str, Signal] = field(default_factory=dict)

    def shape(self, length: int, **values: float) -> np.ndarray:
        """The window over ``length`` frames, ``(length,)`` float32 in 0..1 (``engine.score.windows.window``)."""
        from engine.score.windows import window

        return window(self.family, length, **values)


@dataclass(frozen=True, eq=False)
class MatchSpec:
    """Best-match lookup: the ``k`` latent nearest neighbours of the target, re-ranked by cost.

    cost = ``latent`` * latent distance + sum of ``weights[d]`` * |descriptor d - ``targets[d]``|
    + ``join`` * join cost (pose distance from the end of the voice's previous grain). Grains of
    the voice's own last ``taboo`` seconds are excluded; candidates farther than ``radius`` in
    latent space are refused (the event is skipped); ``takes`` restricts the search.
    """

    k: Signal = field(default_factory=lambda: Const(8.0))
    radius: Signal | None = None
    taboo: Signal = field(default_factory=lambda: Const(0.0))
    join: Signal = field(default_factory=lambda: Const(0.0))
    latent: Signal = field(default_factory=lambda: Const(1.0))
    targets: dict[str, Signal] = field(default_factory=dict)
    weights: dict[str, Signal] = field(default_factory=dict)
    takes: tuple[str, ...] | None = None


@dataclass(frozen=True, eq=False)
class DecodeSpec:
    """The autoencoder's decoder turns the latent target into frames."""


# ---- voices, dancers, the score -------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class VoiceProgram:
    """One stream of grain events.

    Events: onsets ``1 / density(t)`` seconds apart, each moved by up to ``jitter(t) / 2`` of that
    interval either way (uniformly). Each event aims at ``source`` at its time, is resolved by
    ``resolve``, and blends ``scale``'s grain (``grain_frames`` corpus frames) onto the dancer
    with ``window`` times ``gain(t)`` times the voice's mix weight.
    """

    dancer: str
    name: str
    scale: str
    grain_frames: int
    latent_dim: int
    density: Signal  # grains per second
    rate_from: str  # what the score gave: density | hop | overlap | on | default (overlap 4)
    jitter: Signal  # 0..1, fraction of the interval between onsets
    window: WindowSpec
    gain: Signal  # 0..1
    source: SourceSpec
    resolve: MatchSpec | DecodeSpec
    #: ``on beats|downbeats|onsets``: the score times of the voice's onsets, sorted (seconds);
    #: None: onsets from ``density``.
    onsets: tuple[float, ...] | None = None
    #: A scale that changes (``scale seq(8, 64)``): the written voice is one program per scale it
    #: can take, all on one schedule; each keeps the events whose ``scale_signal`` at the onset
    #: snaps (:func:`snap_scales`) to its own ``scale`` among ``scale_options`` ((name, grain
    #: frames) of those scales, by length). None: the scale is ``scale`` throughout.
    scale_signal: Signal | None = None
    scale_options: tuple[tuple[str, int], ...] = ()
    #: The name the voice's random streams are derived from (None: its qualified name). The
    #: members of a group in unison share their group's voice name, hence every draw; the
    #: programs of a voice whose scale changes share the written voice's (one schedule).
    seed_name: str | None = None

    @property
    def qualname(self) -> str:
        return f"{self.dancer}.{self.name}"

    def signals(self) -> list[Signal]:
        """Every signal of this voice (parameters, window, resolve and source tree)."""
        out = [self.density, self.jitter, self.gain] + list(self.window.params.values())
        if self.scale_signal is not None:
            out.append(self.scale_signal)
        r = self.resolve
        if isinstance(r, MatchSpec):
            out += [r.k, r.taboo, r.join, r.latent] + ([r.radius] if r.radius is not None else [])
            out += list(r.targets.values()) + list(r.weights.values())
        stack = [self.source]
        while stack:
            s = stack.pop()
            if isinstance(s, FollowSource):
                out.append(s.rate)
            elif isinstance(s, WalkSource):
                out += [s.step] + ([s.limit] if s.limit is not None else [])
                stack.append(s.origin)
            elif isinstance(s, OffsetSource):
                out += list(s.amount) if isinstance(s.amount, tuple) else [s.amount]
                stack.append(s.source)
            elif isinstance(s, InterpolateSource):
                out.append(s.t)
                stack += [s.a, s.b]
            elif isinstance(s, FlockSource):
                stack.append(s.source)
        return out


@dataclass(frozen=True, eq=False)
class MixEntry:
    voice: str  # voice name within the dancer
    weight: Signal  # 0..1


@dataclass(frozen=True, eq=False)
class RootMode:
    """How the takes' own travel moves a dancer (``root travel``, ``root in place``, ``root tether R``).

    ``travel``: the root goes where the mixed grains' velocities take it, from the dancer's spot.
    ``in place``: the takes' travel is removed, the root stays on the spot (turns are kept).
    ``tether``: the travel is kept but steered back so the root stays within ``radius`` (scene
    units) of the spot; ``radius`` None: the default, half the corpus figure's height
    (:mod:`engine.rendering.stage`).
    """

    mode: str = "tether"  # travel | in place | tether
    radius: Signal | None = None


@dataclass(frozen=True, eq=False)
class DancerProgram:
    """A body on the stage: where it stands and which voices move it.

    ``position``: x, y, z in scene units (y up), the dancer's spot at each moment; ``facing``:
    degrees about the vertical axis, counter-clockwise seen from above, 0 keeping the corpus's
    own heading, added to the heading the takes' turns give; ``root``: how the takes' own
    travel moves the dancer from its spot. ``mix``: the voices that sound, with weights (every
    voice at 1 when the score has no ``mix``); the others still run so that other voices can
    follow them.
    """

    name: str
    position: tuple[Signal, Signal, Signal]
    facing: Signal
    voices: tuple[VoiceProgram, ...]
    mix: tuple[MixEntry, ...]
    root: RootMode = field(default_factory=RootMode)

    def voice(self, name: str) -> VoiceProgram:
        for v in self.voices:
            if v.name == name:
                return v
        raise KeyError(name)


@dataclass(frozen=True, eq=False)
class GroupProgram:
    """A group of dancers (``group NAME N { ... }``): its members' dancer names and its flock.

    The flock (:mod:`engine.rendering.flock`) moves each member's latent targets around the
    shared source, in latent units of each voice's scale: ``cohesion`` the radius members stay
    within around the group's centre, ``alignment`` (0..1) how much their latent velocities
    agree, ``separation`` the distance below which two members push apart, ``spread`` each
    member's own drift (latent units per second). ``mode``: ``free`` (each member its own
    random streams), ``unison`` (members share their voices' random streams) or ``canon``
    (member ``k`` reads its source ``(k - 1) x step`` seconds late).
    """

    name: str
    members: tuple[str, ...]
    cohesion: Signal
    alignment: Signal
    separation: Signal
    spread: Signal
    mode: str = "free"
    step: float = 0.0
    #: Flocking on the floor (``stage cohesion R``, ``stage alignment A``; None: not given):
    #: members stay within ``R`` scene units of the group's centre on the floor, their travel
    #: as alike as ``A`` says (:class:`engine.rendering.flock.StageFlock`).
    stage_cohesion: Signal | None = None
    stage_alignment: Signal | None = None

    def signals(self) -> dict[str, Signal]:
        """The latent flock's settings."""
        return {"cohesion": self.cohesion, "alignment": self.alignment, "separation": self.separation,
                "spread": self.spread}

    def stage_signals(self) -> dict[str, Signal]:
        """The stage flock's settings that the score gives."""
        return {k: s for k, s in (("stage cohesion", self.stage_cohesion), ("stage alignment", self.stage_alignment))
                if s is not None}


@dataclass(frozen=True)
class MidiBinding:
    """A controller the score listens to, and which parameters it moves."""

    channel: int
    cc: int
    used_by: tuple[str, ...]  # e.g. "follow.a density"
    signals: tuple[Midi, ...] = field(compare=False, repr=False, default=())


@dataclass(frozen=True)
class MusicSpec:
    """The score's music: the file (absolute path), its content hash, and the time in the
    recording at score time 0 (seconds)."""

    path: str
    sha256: str
    start: float = 0.0
    duration: float = 0.0  # of the whole recording, seconds


@dataclass(frozen=True, eq=False)
class ScoreProgram:
    path: str | None
    corpus: str  # "default" or an absolute/relative-to-cwd path of the corpus file
    fps: float
    duration: float  # seconds
    seed: int
    tempo: float | None  # beats per minute, if the score gave one
    dancers: tuple[DancerProgram, ...]
    voice_order: tuple[str, ...]  # qualified voice names; followed voices first
    #: Each dancer's radius on the stage (scene units): hips stay at least twice this apart.
    #: None: the default, a quarter of the corpus figure's height; 0: off (``personal space off``).
    personal_space: float | None = None
    #: The recording the score dances to (``music "..." from T``), or None.
    music: MusicSpec | None = None
    #: What the checker warns about (:data:`engine.score.diagnostics.WARNING` diagnostics): the
    #: score renders, but perhaps not as meant (e.g. windows that leave frames thinly covered).
    warnings: tuple = ()
    #: The score's groups (``group NAME N { ... }``); their members are among ``dancers``.
    groups: tuple = ()

    def voices(self) -> list[VoiceProgram]:
        return [v for d in self.dancers for v in d.voices]

    def voice(self, qualname: str) -> VoiceProgram:
        dancer, _, name = qualname.partition(".")
        for d in self.dancers:
            if d.name == dancer:
                return d.voice(name)
        raise KeyError(qualname)

    def midi_bindings(self) -> tuple[MidiBinding, ...]:
        """Every (channel, cc) the score binds, in order of first use, with what it moves."""
        found: dict[tuple[int, int], tuple[list[str], list[Midi]]] = {}

        def visit(sig: Signal, where: str) -> None:
            for m in sig.midi_bindings():
                users, sigs = found.setdefault((m.channel, m.cc), ([], []))
                if where not in users:
                    users.append(where)
                if m not in sigs:
                    sigs.append(m)

        for d in self.dancers:
            for i, s in enumerate(d.position):
                visit(s, f"{d.name} position {'xyz'[i]}")
            visit(d.facing, f"{d.name} facing")
            if d.root.radius is not None:
                visit(d.root.radius, f"{d.name} tether")
            for v in d.voices:
                for s in v.signals():
                    visit(s, f"{v.qualname}")
            for m in d.mix:
                visit(m.weight, f"{d.name} mix {m.voice}")
        for g in self.groups:
            for key, s in (g.signals() | g.stage_signals()).items():
                visit(s, f"group {g.name} {key}")
        return tuple(MidiBinding(ch, cc, tuple(u), tuple(s)) for (ch, cc), (u, s) in found.items())
