"""The score's syntax tree: what was written, as typed frozen dataclasses.

The parser (:mod:`engine.score.parser`) builds these nodes; :mod:`engine.score.format` prints
them back canonically; :mod:`engine.score.validate` resolves them into voice programs. A node
keeps what the author wrote (numbers with their units, names unresolved); meaning is added
later. Every node carries a :class:`Pos` that takes no part in equality, so two trees compare
equal when they say the same thing, wherever it was written: ``parse(print(tree)) == tree``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

__all__ = [
    "Pos", "NOPOS", "Node",
    # values
    "Number", "Name", "Neg", "BinOp", "Range", "Curve", "Ramp", "Breakpoint", "Env", "Every",
    "Seq", "Uniform", "Gauss", "Brown", "Lfo", "Midi", "Value",
    # sources
    "Ref", "Follow", "Point", "Origin", "Walk", "Interpolate", "Offset", "Vector", "Source",
    # statements
    "Window", "Decode", "Match", "Setting", "SourceStmt", "OffsetStmt", "Voice", "MixEntry", "Mix",
    "Placement", "Root", "Dancer", "Header", "Let", "Include", "Comment", "Score",
    "Dotted", "Trig", "Delay", "Section", "SectionRef", "Repeat",
    "Formation", "Around", "Flock", "EnsembleMode", "Member", "Group", "FLOCK_KEYS",
    "SETTING_KEYS", "HEADER_KEYS", "ROOT_MODES",
]


@dataclass(frozen=True)
class Pos:
    """Where a node was written: 1-based line and column of its first and last character."""

    path: str | None
    line: int
    column: int
    end_line: int
    end_column: int


NOPOS = Pos(None, 0, 0, 0, 0)


@dataclass(frozen=True)
class Node:
    pos: Pos = field(default=NOPOS, compare=False, repr=False, kw_only=True)


# ---- values: numbers and signals ---------------------------------------------------------------

@dataclass(frozen=True)
class Number(Node):
    """A literal number with an optional unit as written (``s``, ``ms``, ``/s``, ``deg`` ...)."""

    value: float
    unit: str | None = None


@dataclass(frozen=True)
class Name(Node):
    """A reference to a ``let`` name."""

    name: str


@dataclass(frozen=True)
class Neg(Node):
    operand: "Value"


@dataclass(frozen=True)
class BinOp(Node):
    op: str  # one of + - * /
    left: "Value"
    right: "Value"


@dataclass(frozen=True)
class Range(Node):
    """``lo..hi``; a unit written on ``hi`` alone applies to both ends."""

    lo: "Value"
    hi: "Value"


@dataclass(frozen=True)
class Curve(Node):
    kind: str  # linear | exp | sine | step
    param: "Value | None" = None  # exp(curvature), step(count)


@dataclass(frozen=True)
class Ramp(Node):
    start: "Value"
    end: "Value"
    span: Range | None = None  # score-time range; None: the whole score
    curve: Curve | None = None


@dataclass(frozen=True)
class Breakpoint(Node):
    level: "Value"
    time: "Value"


@dataclass(frozen=True)
class Env(Node):
    points: tuple[Breakpoint, ...]
    curve: Curve | None = None


@dataclass(frozen=True)
class Every(Node):
    """How often a random value or a sequence moves on: per grain event (``time`` None) or per span."""

    time: "Value | None" = None


@dataclass(frozen=True)
class Seq(Node):
    items: tuple["Value", ...]
    order: str | None = None  # cycle | random | norepeat
    every: Every | None = None


@dataclass(frozen=True)
class Uniform(Node):
    range: Range
    every: Every | None = None


@dataclass(frozen=True)
class Gauss(Node):
    mean: "Value"
    deviation: "Value"
    every: Every | None = None


@dataclass(frozen=True)
class Brown(Node):
    range: Range
    step: "Value | None" = None
    start: "Value | None" = None
    every: Every | None = None


@dataclass(frozen=True)
class Lfo(Node):
    shape: str  # sine | triangle | saw | square
    rate: "Value"
    range: Range
    phase: "Value | None" = None


@dataclass(frozen=True)
class Midi(Node):
    """``midi cc 1 ch 1 -> 2..40/s curve exp default 10``."""

    cc: Number
    range: Range  # of Numbers
    channel: Number | None = None
    curve: Curve | None = None
    default: Number | None = None


@dataclass(frozen=True)
class MusicValue(Node):
    """``music loudness -> 2/s..8/s curve exp``: a feature of the score's music (0..1), mapped onto a range."""

    feature: str
    range: Range | None = None  # of Numbers; None: the feature's own 0..1
    curve: Curve | None = None


@dataclass(frozen=True)
class Dotted(Node):
    """``verse.start``, ``verse.end``, ``verse.length`` (a section's times) or ``i.count`` (a repeat's)."""

    name: str
    attr: str


@dataclass(frozen=True)
class Trig(Node):
    """``cos(ANGLE)`` or ``sin(ANGLE)``."""

    fn: str  # cos | sin
    operand: "Value"


@dataclass(frozen=True)
class Delay(Node):
    """``delay(VALUE, TIME)``: at score time t, the value (or latent source) at t - TIME."""

    operand: "Value | Source"
    time: "Value"


Value = Union[Number, Name, Neg, BinOp, Ramp, Env, Seq, Uniform, Gauss, Brown, Lfo, Midi, MusicValue, Dotted, Trig,
              Delay]


# ---- latent sources --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Ref(Node):
    """A voice of the same dancer (``a``), of another dancer (``lead.phrase``), or a let name."""

    name: str
    dancer: str | None = None


@dataclass(frozen=True)
class Follow(Node):
    """``follow take "61_03" 10s..40s rate 1 at 0s loop``: a take's latent trajectory."""

    take: str
    span: Range | None = None
    rate: "Value | None" = None
    at: "Value | None" = None
    loop: bool = False


@dataclass(frozen=True)
class Point(Node):
    """``take "61_03" @ 12s``: the latent code of the grain of a take at a time."""

    take: str
    time: "Value"


@dataclass(frozen=True)
class Origin(Node):
    """``origin``: the centre of latent space."""


@dataclass(frozen=True)
class Walk(Node):
    origin: "Source"
    step: "Value | None" = None
    limit: "Value | None" = None
    smooth: str | None = None  # position | velocity | acceleration


@dataclass(frozen=True)
class Interpolate(Node):
    """``interpolate(a, b, t)`` or, with ``extrapolate`` True, ``extrapolate(a, b, x)``."""

    a: "Source"
    b: "Source"
    t: "Value"
    extrapolate: bool = False


@dataclass(frozen=True)
class Vector(Node):
    items: tuple["Value", ...]


@dataclass(frozen=True)
class Offset(Node):
    """``offset(source, amount)``: a source shifted by a value (every dimension) or a vector."""

    source: "Source"
    amount: "Value | Vector"


Source = Union[Ref, Follow, Point, Origin, Walk, Interpolate, Offset]


# ---- statements ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Window(Node):
    family: str  # hann | tukey | triangle | gaussian | rectangle
    options: tuple[tuple[str, "Value"], ...] = ()  # (floor|alpha|sigma, value) in written order


@dataclass(frozen=True)
class Decode(Node):
    pass


@dataclass(frozen=True)
class Match(Node):
    """``resolve match k=4 taboo=2s target(speed_mean=0.8) weights(speed_mean=2) takes("61_01")``."""

    options: tuple[tuple[str, "Value"], ...] = ()  # (k|radius|taboo|join|latent, value)
    targets: tuple[tuple[str, "Value"], ...] | None = None
    weights: tuple[tuple[str, "Value"], ...] | None = None
    takes: tuple[str, ...] | None = None


#: Settings a voice takes, also allowed in a dancer (defaults for its voices) and at the top.
SETTING_KEYS = ("scale", "density", "hop", "overlap", "on", "jitter", "window", "resolve", "gain", "performer")
HEADER_KEYS = ("corpus", "fps", "duration", "seed", "tempo", "personal space", "music")


@dataclass(frozen=True)
class Setting(Node):
    """One setting; ``value`` is a scale name (str), a Window, a Decode/Match, or a value."""

    key: str
    value: object


@dataclass(frozen=True)
class OnEvents(Node):
    """``on beats``, ``on downbeats every 2``, ``on onsets``: a voice's onsets on the music's events."""

    events: str  # "beats" | "downbeats" | "onsets"
    every: "Number | None" = None


@dataclass(frozen=True)
class MusicSource(Node):
    """``music "salsa.ogg" from 10s``: the recording, relative to the score, and where in it score time 0 is."""

    path: str
    start: "Value | None" = None


@dataclass(frozen=True)
class SourceStmt(Node):
    """The voice's latent source, written ``follow ...``, ``walk ...`` or ``source ...``."""

    source: Source


@dataclass(frozen=True)
class OffsetStmt(Node):
    amount: "Value | Vector"


@dataclass(frozen=True)
class Voice(Node):
    """``voice name { ... }`` or ``voice name = source { ... }``."""

    name: str
    source: Source | None = None
    body: tuple = ()


@dataclass(frozen=True)
class MixEntry(Node):
    name: str
    weight: "Value | None" = None


@dataclass(frozen=True)
class Mix(Node):
    entries: tuple[MixEntry, ...]


@dataclass(frozen=True)
class Placement(Node):
    x: "Value"
    y: "Value"
    z: "Value"
    facing: "Value | None" = None


#: How a dancer's root follows the takes' own travel (``root travel|in place|tether R``).
ROOT_MODES = ("travel", "in place", "tether")


@dataclass(frozen=True)
class Root(Node):
    """``root travel``, ``root in place`` or ``root tether VALUE`` (in a dancer, or at the top for all)."""

    mode: str  # one of ROOT_MODES
    radius: "Value | None" = None  # tether only


@dataclass(frozen=True)
class Dancer(Node):
    name: str
    placement: Placement | None = None
    body: tuple = ()  # Voice, Mix, Root, Setting
    index: str | None = None  # ``dancer d[i]`` inside ``repeat i in ...``: the copy's name is d_<i>


#: The flock settings of a group, in the order ``gdance fmt`` prints them.
FLOCK_KEYS = ("cohesion", "alignment", "separation", "spread")


@dataclass(frozen=True)
class Formation(Node):
    """``place circle radius R [center (x, z)]``, ``place line from (x, z) to (x, z)``, ``place grid
    COLS [spacing S] [center (x, z)]``, ``place scatter (x0..x1, z0..z1)`` or ``place at (x, y, z), ...``,
    each with an optional ``facing VALUE|center|out``."""

    kind: str  # circle | line | grid | scatter | at
    radius: "Value | None" = None        # circle
    center: "tuple | None" = None        # circle, grid: (x, z)
    start: "tuple | None" = None         # line: (x, z)
    end: "tuple | None" = None           # line: (x, z)
    columns: "Value | None" = None       # grid
    spacing: "Value | None" = None       # grid
    xrange: "Range | None" = None        # scatter
    zrange: "Range | None" = None        # scatter
    spots: tuple = ()                    # at: Placements (x, y, z; facing None)
    facing: "Value | str | None" = None  # a value, "center" or "out"


@dataclass(frozen=True)
class Around(Node):
    """``around SOURCE``: the latent source a group's members flock around."""

    source: "Source"


@dataclass(frozen=True)
class Flock(Node):
    """``cohesion V``, ``alignment V``, ``separation V`` or ``spread V`` in a group."""

    key: str  # one of FLOCK_KEYS
    value: "Value"
    stage: bool = False  # ``stage cohesion R``, ``stage alignment A``: the members' spots on the floor


@dataclass(frozen=True)
class EnsembleMode(Node):
    """``unison`` or ``canon STEP`` (member k starts (k - 1) x STEP later)."""

    mode: str  # unison | canon
    step: "Value | None" = None


@dataclass(frozen=True)
class Member(Node):
    """``member K [at (x, y, z) [facing F]] { ... }``: overrides for member K (1-based) of a group."""

    index: float
    placement: Placement | None = None
    body: tuple = ()


@dataclass(frozen=True)
class Group(Node):
    """``group NAME N { ... }``: N dancers ``NAME_1`` .. ``NAME_N`` from one description."""

    name: str
    size: "Value"
    body: tuple = ()  # Formation, Around, Flock, EnsembleMode, Member, Voice, Mix, Root, Setting


@dataclass(frozen=True)
class Header(Node):
    """``corpus``/``fps``/``duration``/``seed``/``tempo``/``personal space``/``music``; corpus: a path
    string or None (default); personal space: a value or the string ``"off"``; tempo: a value or the
    string ``"music"``; music: a :class:`MusicSource`."""

    key: str
    value: object


@dataclass(frozen=True)
class Let(Node):
    name: str
    value: "Value | Source"


@dataclass(frozen=True)
class Section(Node):
    """``section verse 0s..16 beats``: a named span of score time."""

    name: str
    span: "Range"


@dataclass(frozen=True)
class SectionRef(Node):
    """A section's name where a range goes (``ramp(0 -> 1, verse)``)."""

    name: str


@dataclass(frozen=True)
class Repeat(Node):
    """``repeat i in 1..4 { dancer d[i] ... }``: the dancers once per whole number of the range,
    ``i`` standing for that number inside them."""

    name: str
    span: "Range"
    body: tuple = ()  # Dancer


@dataclass(frozen=True)
class Include(Node):
    path: str


@dataclass(frozen=True)
class Comment:
    line: int
    column: int
    text: str  # including the leading '#'
    standalone: bool  # alone on its line (else it trails code)


@dataclass(frozen=True)
class Score(Node):
    items: tuple  # Header, Let, Include, Dancer, Root, Setting in written order
    comments: tuple[Comment, ...] = field(default=(), compare=False)
    path: str | None = field(default=None, compare=False)
