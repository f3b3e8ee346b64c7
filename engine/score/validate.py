"""Checking a score's meaning and resolving it into voice programs.

:func:`load` parses a score and the files it includes; :func:`compile_score` checks the merged
score against a corpus :class:`~corpus.catalog.Catalog` and returns a
:class:`~engine.score.program.ScoreProgram`, or raises a
:class:`~engine.score.diagnostics.ScoreError` listing every problem found (exit code 1), each
at its file, line and column. Nothing here imports torch or FAISS.

What is checked: header values (fps 1..1000, 0 < duration <= 24 h, whole seed, tempo), units
(a time where a time belongs, beats only with a tempo), names (lets, voices, dancers, takes,
scales, descriptors), time ranges against takes and the score's duration, the range of every
parameter (a signal's whole static range must fit, e.g. a density ramp may not reach 0),
reference cycles between voices, and that voices that follow each other share a latent space.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from corpus.catalog import Catalog
from engine.score import signals as S
from engine.score.windows import window_params

from . import ast
from . import program as P
from .diagnostics import WARNING, Diagnostic, ScoreError, words
from .loading import Loaded, diagnostic
from .params import (
    ANGLE,
    DEFAULT_OVERLAP,
    DEFAULT_STEP,
    DIMENSION_UNITS,
    NUM,
    PARAMS,
    RATE,
    RATE_KEYS,
    TIME,
    Param,
    dimension_words,
    format_number,
)
from .parser import KEYWORDS

__all__ = ["compile_score"]


class _Fail(Exception):
    """Unwinds out of a value or source whose problem has already been recorded."""



@dataclass
class _VoiceCtx:
    dancer: str | None
    qualname: str | None
    scale: object | None  # ScaleInfo
    grain_seconds: float | None
    edges: list = field(default_factory=list)  # (target qualname, pos)
    performer: str | None = None  # `performer NAME`: only that performer's takes


class _Checker:
    def __init__(self, loaded: Loaded, catalog: Catalog, corpus_override: str | None = None):
        self.loaded = loaded
        self.catalog = catalog
        self.corpus_override = corpus_override
        self.diags: list[Diagnostic] = list(loaded.diagnostics)
        self.tempo: float | None = None
        self.music = None  # engine.music.analysis.MusicAnalysis of the score's `music` line
        self.music_spec: P.MusicSpec | None = None
        self.tempo_music = False  # `tempo music`: beats are the recording's beats
        self.fps: float = float(catalog.fps)
        self.duration: float | None = None
        self.seed = 0
        self.personal_space: float | None = None  # None: the default (from the figure); 0: off
        self.top_root: ast.Root | None = None  # `root ...` at the top: every dancer's default
        self.corpus = "default"
        self.lets: dict[str, ast.Let] = {}
        self.let_values: dict[str, tuple] = {}
        self.let_stack: list[str] = []
        self.voices: dict[str, tuple[str, ast.Voice]] = {}  # qualname -> (dancer, node)
        self.dancer_nodes: dict[str, ast.Dancer] = {}
        self.voice_scale: dict[str, str | None] = {}
        self.edges: dict[str, list] = {}  # voice -> [(followed voice, position of the reference)]
        self.warnings: list[Diagnostic] = []
        self.rate_nodes: dict[str, object] = {}  # voice -> the setting that gives its rate (or the voice)
        self.sections: dict[str, ast.Section] = {}
        self.section_spans: dict[str, tuple[float, float] | None] = {}
        self.section_stack: list[str] = []
        self.repeat_names: set[str] = set()  # index names of repeats (substituted in their copies)
        self.scale_parts: dict[str, list[str]] = {}  # voice whose scale changes -> its per-scale voice names

    # -- reporting
    def error(self, node, message: str, expected: str | None = None) -> None:
        pos = node.pos if hasattr(node, "pos") else node
        self.diags.append(diagnostic(self.loaded.texts, pos, message, expected))

    def warn(self, node, message: str, expected: str | None = None) -> None:
        pos = node.pos if hasattr(node, "pos") else node
        d = diagnostic(self.loaded.texts, pos, message, expected)
        self.warnings.append(Diagnostic(d.message, d.path, d.line, d.column, d.source_line, d.expected, WARNING))

    def coverage_warnings(self, prog: P.ScoreProgram) -> None:
        """Warn where a sounding voice's windows can leave frames uncovered or thinly covered
        (:mod:`engine.score.coverage`): at its widest spacing of onsets, the sum of its window
        amounts falls below 1 on some frames. Voices that share the setting and the numbers
        share one warning."""
        from .coverage import voice_coverage

        found: dict[tuple, list[str]] = {}
        nodes: dict[tuple, object] = {}
        for d in prog.dancers:
            heard = {m.voice for m in d.mix if m.weight.bounds()[1] > 0}
            for v in d.voices:
                node = self.rate_nodes.get(v.qualname)
                if v.name not in heard or node is None:
                    continue
                cov = voice_coverage(v, self.fps)
                if cov is None or cov.least >= 1.0:
                    continue
                jitter = v.jitter.bounds()[1]
                key = (id(node), v.grain_frames, v.window.family, cov, jitter if jitter > 0 else 0.0)
                found.setdefault(key, []).append(v.qualname)
                nodes[key] = node
        for key, names in found.items():
            _, length, family, cov, jitter = key
            who = f"voice {names[0]}" if len(names) == 1 else f"voices {words(names, 'and')}"
            rate = f"at {cov.density:.3g} grains/s" if cov.density is not None else "between its farthest onsets"
            if jitter > 0:
                rate += f" and jitter {jitter:.3g}"
            its = "its" if len(names) == 1 else "their"
            if cov.least <= 0:
                what = f"leave gaps (onsets up to {cov.hop} frames apart)"
            else:
                what = f"cover some frames thinly (amounts adding up to {cov.least:.2f}, onsets up to {cov.hop} frames apart)"
            msg = (f"{who}: {rate} {its} {length}-frame {family} windows {what}; the dancer holds the grains so far "
                   "there and eases into each new grain")
            if cov.covering_density is not None and cov.density is not None:
                expected = (f"at least {cov.covering_density:.3g} grains/s (onsets at most {cov.covering_hop} frames "
                            "apart) to cover every frame")
            else:
                expected = "onsets closer together, or longer grains, to cover every frame"
            self.warn(nodes[key], msg, expected)

    def fail(self, node, message: str, expected: str | None = None):
        self.error(node, message, expected)
        raise _Fail

    def suggest(self, name: str, options) -> str:
        options = list(options)
        if not options:
            return "(there are none)"
        close = difflib.get_close_matches(name, options, n=1)
        listing = _listing(options)
        return f"{listing} (did you mean {close[0]}?)" if close else listing

    # -- whole score
    def run(self) -> P.ScoreProgram | None:
        items = self.loaded.items
        headers: dict[str, ast.Header] = {}
        top: dict[str, ast.Setting] = {}
        dancers: list[ast.Dancer] = []
        for it in items:
            if isinstance(it, ast.Header):
                if it.key in headers:
                    self.error(it, f"{it.key} is set twice",
                               f"one {it.key} line (first at {_where(headers[it.key].pos)})")
                else:
                    headers[it.key] = it
            elif isinstance(it, ast.Let):
                if it.name in self.lets:
                    self.error(it, f"let {it.name} is defined twice",
                               f"one definition (first at {_where(self.lets[it.name].pos)})")
                elif it.name in KEYWORDS:
                    self.error(it, f"'{it.name}' is a keyword of the language and cannot name a let",
                               "another name")
                else:
                    self.lets[it.name] = it
            elif isinstance(it, ast.Setting):
                self.layer_add(top, it)
            elif isinstance(it, ast.Root):
                if self.top_root is not None:
                    self.error(it, "root is set twice at the top", f"one root line (first at {_where(self.top_root.pos)})")
                else:
                    self.top_root = it
            elif isinstance(it, ast.Dancer):
                if it.index is not None:
                    self.error(it, f"dancer {it.name}[{it.index}] outside a repeat",
                               f"repeat {it.index} in 1..N {{ dancer {it.name}[{it.index}] ... }}, or a plain name")
                    continue
                if it.name in self.dancer_nodes:
                    self.error(it, f"dancer {it.name} is defined twice",
                               f"distinct dancer names (first at {_where(self.dancer_nodes[it.name].pos)})")
                    continue
                self.dancer_nodes[it.name] = it
                dancers.append(it)
            elif isinstance(it, ast.Group):
                dancers.append(it)
            elif isinstance(it, ast.Section):
                if it.name in self.sections:
                    self.error(it, f"section {it.name} is defined twice",
                               f"one definition (first at {_where(self.sections[it.name].pos)})")
                else:
                    self.sections[it.name] = it
            elif isinstance(it, ast.Repeat):
                for copy in self.repeat(it):
                    if copy.name in self.dancer_nodes:
                        self.error(copy, f"dancer {copy.name} is defined twice",
                                   f"distinct dancer names (first at {_where(self.dancer_nodes[copy.name].pos)})")
                        continue
                    self.dancer_nodes[copy.name] = copy
                    dancers.append(copy)
        for name in self.repeat_names & set(self.lets):
            self.error(self.lets[name], f"let {name} has the name of a repeat's index",
                       "another name: inside the repeat the index would hide it")
        self.header(headers)
        dancers = self.expand_groups(dancers)
        self.register_voices(dancers)
        for name, let in self.lets.items():
            clash = [q for q in self.voices if q.split(".", 1)[1] == name]
            if clash:
                self.error(let, f"let {name} has the same name as voice {clash[0]}", "a let name that no voice uses")
        for name, sec in self.sections.items():  # check every section, used or not
            try:
                self.section_span(name, sec)
            except _Fail:
                pass
        for name, let in self.lets.items():  # check every let, used or not
            if not self.is_source(let.value):
                try:
                    self.let_value(name, let)
                except _Fail:
                    pass
            else:
                self.source_safe(let.value, _VoiceCtx(None, None, None, None), unused_let=True)
        if not dancers and not any(isinstance(it, ast.Group) for it in items):  # (a failed group said why)
            self.error(self.loaded.main.pos, "the score has no dancer",
                       "at least one `dancer NAME at (x, y, z) { voice ... }`")
        for d in dancers:
            self.voice_scales(d, top)
        progs = [self.member_dancer(d, top) for d in dancers]
        groups = self.finish_groups(progs)
        order = self.voice_order(progs)
        if self.diags:
            return None
        return P.ScoreProgram(self.loaded.path, self.corpus, self.fps, self.duration or 0.0, self.seed,
                              self.tempo, tuple(progs), tuple(order), self.personal_space, self.music_spec,
                              groups=tuple(groups))

    # -- groups (engine/score/groups.py)
    def expand_groups(self, items: list) -> list[ast.Dancer]:
        """Dancers, each group replaced by its members (in written order)."""
        from .groups import expand_group

        self.group_infos = []
        self.member_of: dict[str, tuple] = {}  # member dancer -> (group info, index)
        out = []
        for it in items:
            if not isinstance(it, ast.Group):
                out.append(it)
                continue
            members, info = expand_group(self, it)
            if info is not None:
                self.group_infos.append(info)
            for k, d in enumerate(members):
                if d.name in self.dancer_nodes:
                    self.error(it, f"group {it.name}'s member {d.name} has the name of another dancer",
                               f"distinct dancer names (dancer {d.name} at {_where(self.dancer_nodes[d.name].pos)})")
                    continue
                self.dancer_nodes[d.name] = d
                self.member_of[d.name] = (info, k)
                out.append(d)
        return out

    def member_dancer(self, d: ast.Dancer, top: dict) -> P.DancerProgram:
        """A dancer's program; a group member's problems are said once for the group (the first
        member's), not once per member, where they are at the same place."""
        where = getattr(self, "member_of", {}).get(d.name)
        if where is None or where[1] == 0:
            n0 = len(self.diags)
            prog = self.dancer(d, top)
            if where is not None:
                self._group_diag_places = getattr(self, "_group_diag_places", set())
                self._group_diag_places.update((x.path, x.line, x.column) for x in self.diags[n0:])
            return prog
        n0 = len(self.diags)
        prog = self.dancer(d, top)
        seen = getattr(self, "_group_diag_places", set())
        self.diags[n0:] = [x for x in self.diags[n0:] if (x.path, x.line, x.column) not in seen]
        return prog

    def finish_groups(self, progs: list[P.DancerProgram]) -> list[P.GroupProgram]:
        from .groups import finish_group

        infos = getattr(self, "group_infos", [])
        if not infos:
            return []
        by_name = {d.name: d for d in progs}
        out = []
        for info in infos:
            g = finish_group(self, info, by_name)
            if g is not None:
                out.append(g)
        progs[:] = [by_name[d.name] for d in progs]
        return out

    def header(self, headers: dict[str, ast.Header]) -> None:
        if "music" in headers:
            self.music_header(headers["music"])
        if "tempo" in headers:
            h = headers["tempo"]
            if h.value == "music":
                if "music" not in headers:
                    self.error(h, "`tempo music` needs a music line", 'a header line such as `music "song.ogg"`')
                elif self.music is not None:
                    self.tempo_music = True
                    self.tempo = self.music.tempo
            else:
                self.tempo = self.constant(h.value, PARAMS["tempo"])
        if "fps" in headers:
            fps = self.constant(headers["fps"].value, PARAMS["fps"])
            if fps is not None:
                self.fps = fps
        if "duration" in headers:
            self.duration = self.constant(headers["duration"].value, PARAMS["duration"])
        else:
            self.error(self.loaded.main.pos, "the score has no duration", "a header line such as `duration 60s`")
        if "personal space" in headers:
            v = headers["personal space"].value
            self.personal_space = 0.0 if v == "off" else self.constant(v, PARAMS["personal space"])
        if "seed" in headers:
            seed = self.constant(headers["seed"].value, PARAMS["seed"])
            self.seed = int(seed) if seed is not None else 0
        if self.corpus_override is not None:
            self.corpus = self.corpus_override
        elif "corpus" in headers and headers["corpus"].value is not None:
            h = headers["corpus"]
            base = os.path.dirname(h.pos.path) if h.pos.path else ""
            self.corpus = os.path.normpath(os.path.join(base, h.value)) if not os.path.isabs(h.value) else h.value

    def music_header(self, h: ast.Header) -> None:
        """Read the score's music (analysed once, cached by content: engine.music)."""
        from corpus.errors import GdanceError
        from engine.music.cache import analyze

        m: ast.MusicSource = h.value
        base = os.path.dirname(h.pos.path) if h.pos.path else ""
        path = m.path if os.path.isabs(m.path) else os.path.normpath(os.path.join(base, m.path))
        start = 0.0
        if m.start is not None:
            start = self.constant(m.start, PARAMS["music start"]) or 0.0
        try:
            analysis = analyze(path)
        except GdanceError as e:
            self.error(h, f"music {m.path!r}: {e.message}",
                       "a readable recording (WAV, FLAC, Ogg, MP3) beside the score")
            return
        if start >= analysis.duration:
            self.error(m.start, f"the music is {format_number(round(analysis.duration, 2))} s long; it cannot start "
                                f"{format_number(start)} s into it", "a start inside the recording")
            return
        self.music, self.music_start = analysis, start
        self.music_spec = P.MusicSpec(os.path.abspath(path), analysis.sha256, start, analysis.duration)

    def need_music(self, node, what: str) -> None:
        if self.music is None:
            self.fail(node, f"{what} needs the score's music", 'a header line such as `music "song.ogg"`')

    # -- layers of settings (top, dancer, voice)
    def layer_add(self, layer: dict, s: ast.Setting) -> None:
        if s.key in layer:
            self.error(s, f"{s.key} is set twice here", f"one {s.key} (first at {_where(layer[s.key].pos)})")
            return
        if s.key in RATE_KEYS:
            other = [k for k in RATE_KEYS if k in layer]
            if other:
                self.error(s, f"{s.key} and {other[0]} are both set here",
                           f"one of density, hop, overlap or on ({other[0]} at {_where(layer[other[0]].pos)})")
                return
        layer[s.key] = s

    def effective(self, layers: list[dict], key: str):
        for layer in layers:  # innermost first
            if key in layer:
                return layer[key]
        return None

    # -- lets
    def let_value(self, name: str, let: ast.Let) -> tuple:
        if name in self.let_values:
            if self.let_values[name] is None:
                raise _Fail  # its problem is already reported
            return self.let_values[name]
        if name in self.let_stack:
            cycle = self.let_stack[self.let_stack.index(name):] + [name]
            self.fail(let, f"let {name} is defined in terms of itself: {' -> '.join(cycle)}",
                      "lets that do not refer back to themselves")
        self.let_stack.append(name)
        try:
            result = self.val(let.value)
        except _Fail:
            result = None
        finally:
            self.let_stack.pop()
        self.let_values[name] = result
        if result is None:
            raise _Fail
        return result

    # -- composing: sections, repeats, delays
    def is_source(self, node) -> bool:
        """Whether a let's (or a delay's) node is a latent source rather than a value."""
        if isinstance(node, ast.Delay):
            op = node.operand
            if isinstance(op, ast.Name):
                let = self.lets.get(op.name)
                if let is not None:
                    return self.is_source(let.value)
                return any(q.split(".", 1)[1] == op.name for q in self.voices)
            if isinstance(op, ast.Dotted):
                return op.name not in self.sections and op.name not in self.repeat_names
            return self.is_source(op)
        return _is_source(node)

    def range_ends(self, rng):
        """The ends of a range as nodes; a section's name gives its span in seconds."""
        if isinstance(rng, ast.SectionRef):
            lo, hi = self.section_span(rng.name, rng)
            return ast.Number(lo, "s", pos=rng.pos), ast.Number(hi, "s", pos=rng.pos)
        return _range_ends(rng)

    def section_span(self, name: str, node) -> tuple[float, float]:
        sec = self.sections.get(name)
        if sec is None:
            self.fail(node, f"unknown section {name}", "a section: " + self.suggest(name, self.sections)
                      + " (`section NAME START..END` at the top)")
        if name in self.section_spans:
            if self.section_spans[name] is None:
                raise _Fail
            return self.section_spans[name]
        if name in self.section_stack:
            cycle = self.section_stack[self.section_stack.index(name):] + [name]
            self.fail(sec, f"section {name} is defined in terms of itself: {' -> '.join(cycle)}",
                      "sections that do not refer back to themselves")
        self.section_stack.append(name)
        try:
            if isinstance(sec.span, ast.SectionRef):
                span = self.section_span(sec.span.name, sec.span)
            else:
                span = self.span(sec.span, f"section {name}")
        except _Fail:
            span = None
        finally:
            self.section_stack.pop()
        self.section_spans[name] = span
        if span is None:
            raise _Fail
        return span

    def v_Dotted(self, n: ast.Dotted):
        if n.name in self.sections:
            lo, hi = self.section_span(n.name, n)
            attrs = {"start": lo, "end": hi, "length": hi - lo}
            if n.attr not in attrs:
                self.fail(n, f"a section has no {n.attr}", f"{n.name}.start, {n.name}.end or {n.name}.length")
            return S.Const(attrs[n.attr]), TIME
        if n.name in self.repeat_names:
            self.fail(n, f"a repeat's index has no {n.attr}", f"{n.name} (the index) or {n.name}.count")
        if any(q.split(".", 1)[0] == n.name for q in self.voices):
            self.fail(n, f"{n.name}.{n.attr} is a voice, a latent source, not a value", "a number or a signal")
        self.fail(n, f"unknown section {n.name}", "a section: " + self.suggest(n.name, self.sections)
                  + " (`section NAME START..END` at the top), then NAME.start, NAME.end or NAME.length")

    def v_Trig(self, n: ast.Trig):
        sig, dim = self.val(n.operand)
        if dim not in (ANGLE, NUM):
            self.fail(n.operand, f"{n.fn} takes an angle, but this is {dimension_words(dim)}", "an angle (deg or rad)")
        if isinstance(sig, S.Const):
            r = math.radians(sig.value)
            return S.Const(math.cos(r) if n.fn == "cos" else math.sin(r)), NUM
        return S.Trig(n.fn, sig), NUM

    def delay_time(self, node: ast.Delay) -> float:
        sig, dim = self.val(node.time)
        if dim not in (TIME, NUM) or not isinstance(sig, S.Const):
            self.fail(node.time, "a delay must be a constant time", "a time such as 4s or 2 beats")
        d = sig.value
        if abs(d) > PARAMS["duration"].hi:
            self.fail(node.time, f"a delay of {format_number(d)}s is longer than any score", "a delay of at most 24 h")
        return d

    def v_Delay(self, n: ast.Delay):
        if self.is_source(n.operand):
            self.fail(n, "this delays a latent source, not a value", "a value here; a delayed source goes where a "
                      "source goes (voice v = delay(a, 4s))")
        sig, dim = self.val(n.operand)
        d = self.delay_time(n)
        if d < 0 and sig.midi_bindings():
            self.fail(n.time, f"a negative delay reads a MIDI controller {format_number(-d)}s ahead, before it is played",
                      "a delay of 0s or more for a value bound to MIDI")
        if d == 0 or isinstance(sig, S.Const):
            return sig, dim
        return S.Delay(sig, d, self.duration if self.duration is not None else math.inf), dim

    def delay_source(self, node: ast.Delay, ctx: _VoiceCtx, unused_let: bool):
        op = node.operand
        if isinstance(op, ast.Name):
            op = ast.Ref(op.name, pos=op.pos)
        elif isinstance(op, ast.Dotted):
            op = ast.Ref(op.attr, op.name, pos=op.pos)
        d = self.delay_time(node)
        if d < 0:
            self.fail(node.time, "a latent source can only be delayed, not read ahead", "a delay of 0s or more")
        src = self.source(op, ctx, unused_let)
        return self.shifted(src, d, node)

    def shifted(self, src, d: float, node):
        """``src`` ``d`` seconds later (a program source tree)."""
        end = self.duration if self.duration is not None else math.inf

        def later(sig):
            return sig if isinstance(sig, S.Const) or d == 0 else S.Delay(sig, d, end)

        if isinstance(src, P.FollowSource):  # waits d longer at its start, then runs the same way
            return dataclasses.replace(src, rate=later(src.rate), at=src.at + d)
        if isinstance(src, (P.PointSource, P.OriginSource)):
            return src
        if isinstance(src, P.VoiceSource):
            return P.VoiceSource(src.voice, src.delay + d)
        if isinstance(src, P.OffsetSource):
            amount = tuple(later(a) for a in src.amount) if isinstance(src.amount, tuple) else later(src.amount)
            return P.OffsetSource(self.shifted(src.source, d, node), amount)
        if isinstance(src, P.InterpolateSource):
            return P.InterpolateSource(self.shifted(src.a, d, node), self.shifted(src.b, d, node), later(src.t),
                                       src.written_as)
        self.fail(node, "a walk takes its random steps at its voice's own events and cannot be delayed",
                  "a delayed voice that walks: voice echo = delay(walker, 4s)")

    def repeat(self, r: ast.Repeat) -> list[ast.Dancer]:
        """The dancers of ``repeat i in LO..HI { ... }``, one copy per whole number, ``i`` (and
        ``i.count``) replaced by numbers and ``d[i]`` named ``d_<i>``."""
        self.repeat_names.add(r.name)
        try:
            if isinstance(r.span, ast.SectionRef):
                self.fail(r.span, "a repeat counts whole numbers, not a section", "a range such as 1..4")
            ends = []
            for end in (r.span.lo, r.span.hi):
                sig, dim = self.val(end)
                if dim != NUM or not isinstance(sig, S.Const) or not float(sig.value).is_integer():
                    self.fail(end, "a repeat counts whole numbers", "a range of whole numbers such as 1..4")
                ends.append(int(sig.value))
        except _Fail:
            return []
        lo, hi = ends
        count = hi - lo + 1
        if not 1 <= count <= 1000:
            self.error(r.span, f"repeat {r.name} in {lo}..{hi} makes {count} copies", "1 to 1000 copies, low..high")
            return []
        out = []
        for d in r.body:
            if d.index is None:
                self.error(d, f"dancer {d.name} in a repeat needs its copies named apart",
                           f"dancer {d.name}[{r.name}] (named {d.name}_{lo}, {d.name}_{lo + 1}, ...)")
                continue
            if d.index != r.name:
                self.error(d, f"dancer {d.name}[{d.index}]: the repeat's index is {r.name}", f"dancer {d.name}[{r.name}]")
                continue
            for k in range(lo, hi + 1):
                copy = _substitute(d, r.name, float(k), float(count))
                out.append(dataclasses.replace(copy, name=f"{d.name}_{k}", index=None))
        return out

    # -- values
    def value(self, node, param: Param, as_int: bool = False) -> S.Signal | None:
        """A checked, clipped signal for a parameter, or None (problem recorded)."""
        try:
            sig, dim = self.val(node)
            self.coerce(node, dim, param)
            return self.in_range(node, sig, param)
        except _Fail:
            return None

    def constant(self, node, param: Param) -> float | None:
        sig = self.value(node, param)
        if sig is None:
            return None
        if not isinstance(sig, S.Const):
            self.error(node, f"{param.what} must be a constant",
                       f"{dimension_words(param.dim)} that does not change over time")
            return None
        return sig.value

    def coerce(self, node, dim, param: Param) -> None:
        if dim == param.dim or dim == NUM:
            return
        hint = ""
        if param.dim == TIME and dim == RATE:
            hint = " (a rate such as 8/s belongs in density)"
        elif param.dim == RATE and dim == TIME:
            hint = " (a time between grains belongs in hop)"
        self.fail(node, f"{param.what} needs {dimension_words(param.dim)}, but this is {dimension_words(dim)}{hint}",
                  f"{dimension_words(param.dim)} ({DIMENSION_UNITS.get(param.dim, 'a unit')})")

    def in_range(self, node, sig: S.Signal, p: Param) -> S.Signal:
        lo, hi = sig.bounds()
        if isinstance(sig, S.Const):
            v = sig.value
            bad = (v < p.lo or (p.lo_open and v <= p.lo) or v > p.hi or (p.hi_open and v >= p.hi)
                   or not math.isfinite(v))
            if bad:
                self.fail(node, f"{p.what} must be {p.words()}, got {format_number(v)}", f"{p.what} {p.words()}")
            if p.whole and not float(v).is_integer():
                self.fail(node, f"{p.what} must be a whole number, got {format_number(v)}", "a whole number")
            return sig
        too_low = math.isfinite(lo) and (lo < p.lo or (p.lo_open and lo <= p.lo))
        too_high = math.isfinite(hi) and (hi > p.hi or (p.hi_open and hi >= p.hi))
        if too_low or too_high:
            self.fail(node, f"{p.what} must stay {p.words()}, but this can reach {format_number(lo if too_low else hi)} "
                            f"(its range is {format_number(lo)}..{format_number(hi)})", f"values {p.words()}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            c = p.clip or (p.lo, p.hi)
            sig = S.Clip(sig, c[0], c[1])
        if p.whole:
            sig = S.Round(sig)
        return sig

    def val(self, node) -> tuple[S.Signal, tuple]:
        """(signal in base units, dimension) of a value node; raises _Fail after recording a problem."""
        m = getattr(self, "v_" + type(node).__name__, None)
        if m is None:
            self.fail(node, "this is a latent source, not a value", "a number or a signal")
        return m(node)

    def v_Number(self, n: ast.Number, unit: str | None = None):
        unit = n.unit if unit is None else unit
        v = n.value
        if unit is None:
            return S.Const(v), NUM
        if unit in ("s",):
            return S.Const(v), TIME
        if unit == "ms":
            return S.Const(v / 1000.0), TIME
        if unit == "min":
            return S.Const(v * 60.0), TIME
        if unit == "h":
            return S.Const(v * 3600.0), TIME
        if unit in ("frame", "frames"):
            return S.Const(v / self.fps), TIME
        if unit in ("beat", "beats", "/beat", "/beats") and self.tempo_music:
            m, t0 = self.music, self.music_start
            if unit[0] == "/":  # the recording's local tempo, beats per second
                return S.BinOp("*", S.Music(m, "tempo", t0), S.Const(v / 60.0)), RATE
            b0 = float(m.time_to_beat(t0))  # a time in beats counts the recording's beats from score time 0
            return S.Const(float(m.beat_to_time(b0 + v) - m.beat_to_time(b0))), TIME
        if unit in ("beat", "beats", "/beat", "/beats"):
            if self.tempo is None:
                self.fail(n, f"'{unit}' needs a tempo", "a header line such as `tempo 120` (beats per minute)")
            return (S.Const(v * 60.0 / self.tempo), TIME) if unit[0] != "/" else (S.Const(v * self.tempo / 60.0), RATE)
        if unit == "/s":
            return S.Const(v), RATE
        if unit == "/min":
            return S.Const(v / 60.0), RATE
        if unit == "deg":
            return S.Const(v), ANGLE
        if unit == "rad":
            return S.Const(math.degrees(v)), ANGLE
        self.fail(n, f"unknown unit '{unit}'", DIMENSION_UNITS[TIME])  # pragma: no cover (the grammar stops it)

    def v_Name(self, n: ast.Name):
        let = self.lets.get(n.name)
        if let is None:
            self.fail(n, f"unknown name '{n.name}'", "a let name: " + self.suggest(n.name, self.lets))
        if self.is_source(let.value):
            self.fail(n, f"'{n.name}' is a latent source, not a value", "a let name that holds a value")
        return self.let_value(n.name, let)

    def v_Neg(self, n: ast.Neg):
        sig, dim = self.val(n.operand)
        return (S.Const(-sig.value) if isinstance(sig, S.Const) else S.Neg(sig)), dim

    def v_BinOp(self, n: ast.BinOp):
        a, da = self.val(n.left)
        b, db = self.val(n.right)
        if n.op in "+-":
            dim = self.unify(n, [(n.left, da), (n.right, db)], f"'{n.op}'")
        elif n.op == "*":
            dim = (da[0] + db[0], da[1] + db[1])
        else:
            dim = (da[0] - db[0], da[1] - db[1])
            lo, hi = b.bounds()
            if lo <= 0 <= hi:
                self.fail(n.right, "this divides by something that can be 0" if not isinstance(b, S.Const)
                          else "division by 0", "a divisor that never reaches 0")
        if isinstance(a, S.Const) and isinstance(b, S.Const):
            v = {"+": a.value + b.value, "-": a.value - b.value, "*": a.value * b.value}.get(n.op)
            if v is None:
                v = a.value / b.value
            if not math.isfinite(v):
                self.fail(n, "this value is too large", "a finite number")
            return S.Const(v), dim
        return S.BinOp(n.op, a, b), dim

    def unify(self, node, parts: list, what: str):
        """One dimension for values that are combined (a bare number takes the others' unit)."""
        dims = {d for _, d in parts if d != NUM}
        if len(dims) > 1:
            (n1, d1), (n2, d2) = [(x, d) for x, d in parts if d != NUM][:2]
            self.fail(node, f"{what} mixes {dimension_words(d1)} and {dimension_words(d2)}", "values of one kind")
        return dims.pop() if dims else NUM

    def time_const(self, node, what: str, allow_after_end: bool = False) -> float:
        sig, dim = self.val(node)
        if dim not in (TIME, NUM):
            self.fail(node, f"{what} must be a time, but this is {dimension_words(dim)}", f"a time ({DIMENSION_UNITS[TIME]})")
        if not isinstance(sig, S.Const):
            self.fail(node, f"{what} must be a constant time", "a time such as 10s or 4 beats")
        v = sig.value
        if v < 0:
            self.fail(node, f"{what} must not be negative, got {format_number(v)}s", "a time of 0s or later")
        if self.duration is not None and v > self.duration + 1e-9 and not allow_after_end:
            self.fail(node, f"{what} {format_number(v)}s is after the end of the score ({format_number(self.duration)}s)",
                      f"a time between 0s and {format_number(self.duration)}s")
        return v

    def span(self, rng: ast.Range, what: str) -> tuple[float, float]:
        lo_node, hi_node = self.range_ends(rng)
        lo = self.time_const(lo_node, f"the start of {what}")
        hi = self.time_const(hi_node, f"the end of {what}")
        if hi < lo:
            self.fail(rng, f"{what} ends ({format_number(hi)}s) before it starts ({format_number(lo)}s)", "start..end with start <= end")
        return lo, hi

    def curve(self, c: ast.Curve | None) -> S.Curve:
        if c is None:
            return S.Curve()
        param = None
        if c.param is not None:
            sig, dim = self.val(c.param)
            if dim != NUM or not isinstance(sig, S.Const):
                self.fail(c.param, f"the {c.kind} curve's parameter must be a constant number", "a number")
            param = sig.value
            if c.kind == "exp" and not -50 <= param <= 50:
                self.fail(c.param, f"exp curvature must be between -50 and 50, got {format_number(param)}",
                          "a curvature -50..50")
            if c.kind == "step" and (not param.is_integer() or not 1 <= param <= 1000):
                self.fail(c.param, f"step count must be a whole number 1..1000, got {format_number(param)}", "a count of stairs")
        return S.Curve(c.kind, param)

    def v_Ramp(self, n: ast.Ramp):
        a, da = self.val(n.start)
        b, db = self.val(n.end)
        dim = self.unify(n, [(n.start, da), (n.end, db)], "ramp")
        t0, t1 = self.span(n.span, "the ramp") if n.span is not None else (0.0, self.duration or 0.0)
        return S.Env((t0, t1), (a, b), self.curve(n.curve)), dim

    def v_Env(self, n: ast.Env):
        times, levels, parts = [], [], []
        for bp in n.points:
            t = self.time_const(bp.time, "an envelope breakpoint")
            if times and t < times[-1]:
                self.fail(bp.time, f"envelope breakpoints must not go back in time ({format_number(t)}s after "
                                   f"{format_number(times[-1])}s)", "breakpoint times in order")
            sig, dim = self.val(bp.level)
            times.append(t)
            levels.append(sig)
            parts.append((bp.level, dim))
        dim = self.unify(n, parts, "env")
        return S.Env(tuple(times), tuple(levels), self.curve(n.curve)), dim

    def every(self, e: ast.Every | None) -> float | None:
        if e is None or e.time is None:
            return None
        v = self.time_const(e.time, "every", allow_after_end=True)
        if v < 1e-3:
            self.fail(e.time, f"every must be at least 1ms, got {format_number(v)}s", "a span of 1ms or more, or event")
        return v

    def v_Seq(self, n: ast.Seq):
        sigs, parts = [], []
        for it in n.items:
            s, d = self.val(it)
            sigs.append(s)
            parts.append((it, d))
        dim = self.unify(n, parts, "seq")
        order = n.order or "cycle"
        if order == "norepeat" and len(sigs) < 2:
            self.fail(n, "seq(order=norepeat) needs at least two values", "two or more values")
        return S.Seq(tuple(sigs), order, self.every(n.every)), dim

    def range_vals(self, rng: ast.Range, what: str):
        lo_node, hi_node = self.range_ends(rng)
        lo, dl = self.val(lo_node)
        hi, dh = self.val(hi_node)
        dim = self.unify(rng, [(lo_node, dl), (hi_node, dh)], what)
        if isinstance(lo, S.Const) and isinstance(hi, S.Const) and hi.value < lo.value:
            self.fail(rng, f"{what}'s range goes down ({format_number(lo.value)}..{format_number(hi.value)})", "low..high")
        return lo, hi, dim

    def v_Uniform(self, n: ast.Uniform):
        lo, hi, dim = self.range_vals(n.range, "uniform")
        return S.Uniform(lo, hi, self.every(n.every)), dim

    def v_Gauss(self, n: ast.Gauss):
        mean, dm = self.val(n.mean)
        dev, dd = self.val(n.deviation)
        dim = self.unify(n, [(n.mean, dm), (n.deviation, dd)], "gauss")
        if dev.bounds()[0] < 0:
            self.fail(n.deviation, "gauss's deviation must not be negative", "a deviation of 0 or more")
        return S.Gauss(mean, dev, self.every(n.every)), dim

    def v_Brown(self, n: ast.Brown):
        lo, hi, dim = self.range_vals(n.range, "brown")
        if not (isinstance(lo, S.Const) and isinstance(hi, S.Const)):
            self.fail(n.range, "brown's bounds must be constants", "constant bounds such as 0..1")
        if hi.value <= lo.value:
            self.fail(n.range, "brown needs a range with room to walk", "low..high with low < high")
        if n.step is None:
            step = S.Const((hi.value - lo.value) / 20.0)
        else:
            step, ds = self.val(n.step)
            self.unify(n.step, [(n.range, dim), (n.step, ds)], "brown's step")
            if step.bounds()[0] < 0:
                self.fail(n.step, "brown's step must not be negative", "a step of 0 or more")
        start = None
        if n.start is not None:
            s, d = self.val(n.start)
            self.unify(n.start, [(n.range, dim), (n.start, d)], "brown's start")
            if not isinstance(s, S.Const) or not lo.value <= s.value <= hi.value:
                self.fail(n.start, "brown's start must be a constant inside its range",
                          f"a value between {format_number(lo.value)} and {format_number(hi.value)}")
            start = s.value
        return S.Brown(lo.value, hi.value, step, start, self.every(n.every)), dim

    def v_Lfo(self, n: ast.Lfo):
        rate, dr = self.val(n.rate)
        if dr not in (RATE, NUM) or not isinstance(rate, S.Const):
            self.fail(n.rate, "lfo's rate must be a constant rate", "a rate such as 0.5/s or 2/beat")
        if not 0 < rate.value <= 1000:
            self.fail(n.rate, f"lfo's rate must be greater than 0 and at most 1000/s, got {format_number(rate.value)}",
                      "a rate 0..1000/s")
        lo, hi, dim = self.range_vals(n.range, "lfo")
        phase = 0.0
        if n.phase is not None:
            ph, dp = self.val(n.phase)
            if dp != NUM or not isinstance(ph, S.Const) or not 0 <= ph.value <= 1:
                self.fail(n.phase, "lfo's phase must be a constant between 0 and 1 (cycles)", "a phase 0..1")
            phase = ph.value
        return S.Lfo(n.shape, rate.value, lo, hi, phase), dim

    def v_Midi(self, n: ast.Midi):
        cc = n.cc.value
        if not cc.is_integer() or not 0 <= cc <= 127:
            self.fail(n.cc, f"a controller number must be a whole number 0..127, got {format_number(cc)}", "cc 0..127")
        ch = 1.0 if n.channel is None else n.channel.value
        if not ch.is_integer() or not 1 <= ch <= 16:
            self.fail(n.channel, f"a MIDI channel must be a whole number 1..16, got {format_number(ch)}", "ch 1..16")
        lo_node, hi_node = self.range_ends(n.range)
        lo, dl = self.val(lo_node)
        hi, dh = self.val(hi_node)
        dim = self.unify(n.range, [(lo_node, dl), (hi_node, dh)], "the controller's range")
        default = None
        if n.default is not None:
            unit = n.default.unit if n.default.unit is not None else (hi_node.unit if isinstance(hi_node, ast.Number)
                                                                       else None)
            d, dd = self.v_Number(n.default, unit)
            self.unify(n.default, [(n.range, dim), (n.default, dd)], "the controller's default")
            a, b = sorted((lo.value, hi.value))
            if not a - 1e-12 <= d.value <= b + 1e-12:
                self.fail(n.default, f"the default {format_number(d.value)} is outside the controller's range "
                                     f"{format_number(lo.value)}..{format_number(hi.value)}", "a default inside the range")
            default = d.value
        return S.Midi(int(ch), int(cc), lo.value, hi.value, self.curve(n.curve), default), dim

    def v_MusicValue(self, n: ast.MusicValue):
        from engine.music.analysis import FEATURES

        self.need_music(n, f"music {n.feature}")
        names = FEATURES + ("tempo",)
        if n.feature not in names:
            self.fail(n, f"the music has no feature {n.feature!r}", self.suggest(n.feature, names))
        if n.feature == "tempo":
            if n.range is not None or n.curve is not None:
                self.fail(n, "music tempo is in beats per minute and takes no range", "music tempo")
            return S.Music(self.music, "tempo", self.music_start), NUM
        if n.range is None:
            return S.Music(self.music, n.feature, self.music_start, 0.0, 1.0, self.curve(n.curve)), NUM
        lo_node, hi_node = self.range_ends(n.range)
        lo, dl = self.val(lo_node)
        hi, dh = self.val(hi_node)
        if not isinstance(lo, S.Const) or not isinstance(hi, S.Const):
            self.fail(n.range, "the range of a music feature must be constant", "numbers such as 2/s..8/s")
        dim = self.unify(n.range, [(lo_node, dl), (hi_node, dh)], "the music feature's range")
        return S.Music(self.music, n.feature, self.music_start, lo.value, hi.value, self.curve(n.curve)), dim

    def music_onsets(self, s: ast.Setting) -> tuple[float, ...] | None:
        """Score times of ``on beats|downbeats|onsets [every N]`` within the score's duration."""
        on: ast.OnEvents = s.value
        try:
            self.need_music(s, f"on {on.events}")
        except _Fail:
            return None
        every = 1
        if on.every is not None:
            e = on.every.value
            if not e.is_integer() or not 1 <= e <= 1024:
                self.error(on.every, f"every takes a whole number of {on.events} 1..1024, got {format_number(e)}",
                           "every 2")
                return None
            every = int(e)
        events = {"beats": self.music.beats, "downbeats": self.music.downbeats, "onsets": self.music.onsets}[on.events]
        times = events[::every] - self.music_start
        end = self.duration if self.duration else math.inf
        times = times[(times >= 0) & (times < end)]
        if times.size == 0:
            self.error(s, f"the music has no {on.events} within the score's time", "a music start and duration that "
                          "overlap the recording")
            return None
        return tuple(float(x) for x in times)

    # -- voices
    def register_voices(self, dancers: list[ast.Dancer]) -> None:
        for d in dancers:
            names: dict[str, ast.Voice] = {}
            for item in d.body:
                if isinstance(item, ast.Voice):
                    if item.name in names:
                        self.error(item, f"dancer {d.name} has two voices named {item.name}",
                                   f"distinct voice names (first at {_where(names[item.name].pos)})")
                        continue
                    names[item.name] = item
                    self.voices[f"{d.name}.{item.name}"] = (d.name, item)

    def voice_scales(self, d: ast.Dancer, top: dict) -> None:
        """Each voice's scale name, known before sources are resolved (references compare scales)."""
        dl: dict = {}
        for item in d.body:
            if isinstance(item, ast.Setting) and item.key == "scale" and "scale" not in dl:
                dl["scale"] = item
        for item in d.body:
            if isinstance(item, ast.Voice):
                own = next((s for s in item.body if isinstance(s, ast.Setting) and s.key == "scale"), None)
                chosen = own or dl.get("scale") or top.get("scale")
                self.voice_scale[f"{d.name}.{item.name}"] = chosen.value if chosen else None

    def dancer(self, d: ast.Dancer, top: dict) -> P.DancerProgram:
        layer: dict = {}
        mixes = []
        roots = []
        for item in d.body:
            if isinstance(item, ast.Setting):
                self.layer_add(layer, item)
            elif isinstance(item, ast.Mix):
                mixes.append(item)
            elif isinstance(item, ast.Root):
                roots.append(item)
        if len(roots) > 1:
            self.error(roots[1], f"dancer {d.name} has two root lines", f"one root (first at {_where(roots[0].pos)})")
        root = self.root(roots[0] if roots else self.top_root)
        if d.placement is not None:
            pl = d.placement
            pos = tuple(self.value(c, PARAMS["position"]) or S.Const(0.0) for c in (pl.x, pl.y, pl.z))
            facing = (self.value(pl.facing, PARAMS["facing"]) if pl.facing is not None else None) or S.Const(0.0)
        else:
            pos, facing = (S.Const(0.0), S.Const(0.0), S.Const(0.0)), S.Const(0.0)
        voices = []
        for item in d.body:
            if isinstance(item, ast.Voice) and self.voices.get(f"{d.name}.{item.name}", (None, None))[1] is item:
                v = self.voice(d, item, [layer, top])
                if isinstance(v, list):  # a voice whose scale changes: one program per scale
                    voices.extend(v)
                elif v is not None:
                    voices.append(v)
        names = [item.name for item in d.body if isinstance(item, ast.Voice)]
        if not names:
            self.error(d, f"dancer {d.name} has no voices", "at least one `voice NAME { ... }`")
        if len(mixes) > 1:
            self.error(mixes[1], f"dancer {d.name} has two mix lines", f"one mix (first at {_where(mixes[0].pos)})")
        mix = []
        if mixes:
            seen = set()
            for e in mixes[0].entries:
                if e.name not in names:
                    self.error(e, f"dancer {d.name} has no voice {e.name}", "a voice of this dancer: "
                               + self.suggest(e.name, names))
                    continue
                if e.name in seen:
                    self.error(e, f"voice {e.name} is in the mix twice", "each voice once")
                    continue
                seen.add(e.name)
                w = S.Const(1.0) if e.weight is None else self.value(e.weight, PARAMS["weight"])
                mix.append(P.MixEntry(e.name, w or S.Const(1.0)))
        else:
            mix = [P.MixEntry(n, S.Const(1.0)) for n in names]
        # a voice whose scale changes sounds through each of its scales' programs, at its weight
        mix = [P.MixEntry(part, m.weight) for m in mix
               for part in self.scale_parts.get(f"{d.name}.{m.voice}", [m.voice])]
        return P.DancerProgram(d.name, pos, facing, tuple(voices), tuple(mix), root)

    def root(self, r: ast.Root | None) -> P.RootMode:
        """The dancer's root mode (``root travel|in place|tether R``; default: tether at the default radius)."""
        if r is None:
            return P.RootMode()
        if r.mode != "tether":
            return P.RootMode(r.mode)
        return P.RootMode("tether", self.value(r.radius, PARAMS["tether"]))

    def voice(self, d: ast.Dancer, v: ast.Voice, outer: list[dict]) -> P.VoiceProgram | None:
        qual = f"{d.name}.{v.name}"
        layer: dict = {}
        sources = [] if v.source is None else [("=", v.source, v)]
        offsets = []
        for s in v.body:
            if isinstance(s, ast.Setting):
                self.layer_add(layer, s)
            elif isinstance(s, ast.SourceStmt):
                sources.append(("stmt", s.source, s))
            elif isinstance(s, ast.OffsetStmt):
                offsets.append(s)
        layers = [layer] + outer
        n_before = len(self.diags)
        # scale
        scale_name = self.voice_scale.get(qual)
        scale = None
        scale_signal, scale_options = None, ()
        if scale_name is not None and not isinstance(scale_name, str):  # a value: the scale of each event
            picked = self.scale_value(scale_name)
            if isinstance(picked, str):
                scale_name = picked
            elif picked is not None:
                scale_signal, scale_options = picked
                scale_name = scale_options[-1][0]  # the longest grain: take ranges must hold one
            else:
                scale_name = ""
        if scale_name == "":
            pass
        elif scale_name is None:
            if len(self.catalog.scales) == 1:
                scale = next(iter(self.catalog.scales.values()))
            else:
                self.error(v, f"voice {qual} has no scale",
                           f"`scale NAME` in the voice, its dancer or at the top; the corpus has "
                           f"{_listing(self.catalog.scales, 'scale')}")
        else:
            scale = self.catalog.scales.get(scale_name)
            if scale is None:
                node = self.effective(layers, "scale")
                self.error(node, f"unknown scale {scale_name}", "a scale of the corpus: "
                           + self.suggest(scale_name, self.catalog.scales))
        grain_seconds = scale.length / self.catalog.fps if scale is not None else None
        ctx = _VoiceCtx(d.name, qual, scale, grain_seconds, performer=self.performer(layers))
        # source
        source = None
        if not sources:
            in_group = d.name in getattr(self, "member_of", {})
            self.error(v, f"voice {qual} has no latent source",
                       "follow take \"...\", walk from ..., or source ... in the voice"
                       + (", or `around SOURCE` in the group" if in_group else ""))
        else:
            if len(sources) > 1:
                self.error(sources[1][2], f"voice {qual} has two latent sources",
                           f"one source (the first is at {_where(sources[0][2].pos)})")
            source = self.source_safe(sources[0][1], ctx)
        if len(offsets) > 1:
            self.error(offsets[1], f"voice {qual} has two offset lines", "one offset (combine them with +)")
        if offsets and source is not None:
            amount = self.amount(offsets[0].amount, ctx)
            source = P.OffsetSource(source, amount) if amount is not None else None
        self.edges[qual] = ctx.edges
        # rate of events
        rate_setting = next((layer_[k] for layer_ in layers for k in RATE_KEYS if k in layer_), None)
        self.rate_nodes[qual] = rate_setting if rate_setting is not None else v
        onsets = None
        if rate_setting is None:
            rate_from = "default"
            density = S.Const(DEFAULT_OVERLAP / grain_seconds) if grain_seconds else S.Const(1.0)
        elif rate_setting.key == "on":
            rate_from = "on"
            onsets = self.music_onsets(rate_setting)
            span = self.duration or 1.0
            density = S.Const(len(onsets) / span) if onsets else None  # the mean rate, for what reads a density
        else:
            rate_from = rate_setting.key
            sig = self.value(rate_setting.value, PARAMS[rate_setting.key])
            if sig is None:
                density = None
            elif rate_setting.key == "density":
                density = sig
            elif rate_setting.key == "hop":
                density = S.Const(1.0 / sig.value) if isinstance(sig, S.Const) else S.BinOp("/", S.Const(1.0), sig)
            else:
                g = grain_seconds or 1.0
                density = S.Const(sig.value / g) if isinstance(sig, S.Const) else S.BinOp("*", sig, S.Const(1.0 / g))
                if isinstance(density, S.Const) and density.value > 1000:
                    self.error(rate_setting.value, f"overlap {format_number(sig.value)} makes {format_number(density.value)} grains "
                               "per second, more than 1000", "a smaller overlap")
        jitter = self.param_setting(layers, "jitter", S.Const(0.0))
        gain = self.param_setting(layers, "gain", S.Const(1.0))
        window = self.window(self.effective(layers, "window"))
        resolve = self.resolve(self.effective(layers, "resolve"), ctx)
        if scale_signal is not None:
            self.changing_scale(v, qual, ctx, source, rate_setting, layers)
        if len(self.diags) > n_before or scale is None or source is None or density is None:
            return None
        if scale_signal is not None:  # one program per scale the voice can take, on one schedule
            parts = [P.VoiceProgram(d.name, f"{v.name}@{name}", name, self.catalog.scales[name].length,
                                    self.catalog.scales[name].latent_dim, density, rate_from, jitter, window, gain,
                                    source, resolve, onsets, scale_signal=scale_signal,
                                    scale_options=scale_options, seed_name=qual)
                     for name, _ in scale_options]
            self.scale_parts[qual] = [p.name for p in parts]
            return parts
        return P.VoiceProgram(d.name, v.name, scale.name, scale.length, scale.latent_dim, density, rate_from,
                              jitter, window, gain, source, resolve, onsets)

    def scale_value(self, node):
        """A scale written as a value: a scale name (a constant), ``(signal, options)`` for a scale
        that changes, or None (problem recorded). Values are grain lengths in frames; constants
        must be the length of one of the corpus's scales, other values snap to the nearest."""
        by_length = sorted(((sc.length, name) for name, sc in self.catalog.scales.items()))
        lengths = {length: name for length, name in by_length}
        listing = _listing([str(n) for _, n in by_length])
        try:
            sig, dim = self.val(node)
            if dim != NUM:
                self.fail(node, f"a scale is a grain length in frames, a plain number, but this is {dimension_words(dim)}",
                          f"a scale of the corpus: {listing}")
            consts = [sig] if isinstance(sig, S.Const) else [
                c for c in (sig.items if isinstance(sig, S.Seq) else sig.levels if isinstance(sig, S.Env) else ())
                if isinstance(c, S.Const)]
            for c in consts:
                if c.value not in lengths:
                    self.fail(node, f"the corpus has no scale {format_number(c.value)}", f"a scale of the corpus: {listing}")
        except _Fail:
            return None
        if isinstance(sig, S.Const):
            return lengths[sig.value]
        options = tuple((name, length) for length, name in by_length)
        lo, hi = sig.bounds()
        probe = np.array([lo if math.isfinite(lo) else 0.0, hi if math.isfinite(hi) else 1e9])
        first, last = P.snap_scales(probe, options)
        options = options[first:last + 1]
        if len(options) == 1:
            return options[0][0]
        return sig, options

    def changing_scale(self, v: ast.Voice, qual: str, ctx, source, rate_setting, layers) -> None:
        """What a voice whose scale changes cannot do: follow voices or be followed (they live in one
        latent space each), offset by vectors (one length per scale), or count its rate in grains."""
        node = self.effective(layers, "scale")
        if ctx.edges:
            self.error(ctx.edges[0][1], f"voice {qual} changes its scale, so it cannot follow a voice",
                       "a source of its own (follow take, walk from a take, ...), or one scale")
        stack = [source]
        while stack:
            s_ = stack.pop()
            if isinstance(s_, P.OffsetSource):
                if isinstance(s_.amount, tuple):
                    self.error(node, f"voice {qual} changes its scale, so its offset cannot be a vector "
                               "(each scale has its own number of latent dimensions)", "an offset along the diagonal")
                stack.append(s_.source)
            elif isinstance(s_, P.WalkSource):
                stack.append(s_.origin)
            elif isinstance(s_, P.InterpolateSource):
                stack += [s_.a, s_.b]
        if rate_setting is None or rate_setting.key == "overlap":
            self.error(rate_setting.value if rate_setting is not None else node,
                       f"voice {qual} changes its scale, so its events need a rate in time",
                       "density RATE, hop TIME or on beats (overlap counts grains of one length)")

    def param_setting(self, layers, key: str, default: S.Signal) -> S.Signal:
        s = self.effective(layers, key)
        if s is None:
            return default
        return self.value(s.value, PARAMS[key]) or default

    def window(self, s: ast.Setting | None) -> P.WindowSpec:
        if s is None:
            return P.WindowSpec("hann", {k: S.Const(p.default) for k, p in window_params("hann").items()})
        w: ast.Window = s.value
        spec = window_params(w.family)
        given = dict(w.options)
        for name, val in w.options:
            if name not in spec:
                self.error(val, f"window {w.family} has no parameter {name}",
                           f"{words(list(spec))}" if spec else "no parameters: rectangle takes none")
        params = {}
        for name, p in spec.items():
            if name not in given:
                params[name] = S.Const(p.default)
                continue
            hi = p.high if math.isfinite(p.high) else 1e6
            param = Param(f"{w.family}'s {name}", NUM, p.low, hi, p.low_open, p.high_open and math.isfinite(p.high),
                           clip=(p.low + (1e-3 if p.low_open else 0.0), hi - (1e-3 if p.high_open else 0.0)))
            sig = self.value(given[name], param)
            params[name] = sig if sig is not None else S.Const(p.default)
        return P.WindowSpec(w.family, params)

    def resolve(self, s: ast.Setting | None, ctx: _VoiceCtx) -> P.MatchSpec | P.DecodeSpec:
        if s is None:
            own = None if ctx.performer is None else self.catalog.performers[ctx.performer]
            return P.MatchSpec(takes=own)
        r = s.value
        if isinstance(r, ast.Decode):
            if ctx.performer is not None:
                self.warn(s, f"voice {ctx.qualname} decodes its grains: performer {ctx.performer} restricts "
                          "its takes, but the model's poses are no one performer's",
                          "resolve match for only the performer's own grains")
            return P.DecodeSpec()
        kw = {}
        for name, val in r.options:
            sig = self.value(val, PARAMS[name])
            if sig is not None:
                kw[name] = sig
        descriptors = tuple(self.catalog.descriptors)
        targets, weights = {}, {}
        for name, val in (r.targets or ()):
            if name not in descriptors:
                self.error(val, f"unknown descriptor {name}", "a descriptor: " + self.suggest(name, descriptors))
                continue
            sig = self.value(val, PARAMS["target"])
            if sig is not None:
                targets[name] = sig
        for name, val in (r.weights or ()):
            if name not in descriptors:
                self.error(val, f"unknown descriptor {name}", "a descriptor: " + self.suggest(name, descriptors))
                continue
            if r.targets is None or name not in dict(r.targets):
                self.error(val, f"a weight for {name}, which has no target", f"target({name}=...) as well")
                continue
            sig = self.value(val, PARAMS["dweight"])
            if sig is not None:
                weights[name] = sig
        for name in targets:
            weights.setdefault(name, S.Const(1.0))
        takes = None
        if r.takes is not None:
            for t in r.takes:
                if t not in self.catalog.takes:
                    self.error(r, f"unknown take \"{t}\" in takes(...)", "a take of the corpus: "
                               + self.suggest(t, self.catalog.takes))
            takes = tuple(r.takes)
        if ctx.performer is not None:  # only the performer's grains are candidates
            own = self.catalog.performers[ctx.performer]
            if takes is not None and not set(takes) & set(own):
                self.error(r, f"takes(...) names no take of performer {ctx.performer}",
                           f"a take of {ctx.performer}: " + self.suggest(takes[0], own))
            takes = own if takes is None else tuple(t for t in takes if t in own)
        return P.MatchSpec(targets=targets, weights=weights, takes=takes, **kw)

    # -- latent sources
    def source_safe(self, node, ctx: _VoiceCtx, unused_let: bool = False):
        try:
            return self.source(node, ctx, unused_let)
        except _Fail:
            return None

    def source(self, node, ctx: _VoiceCtx, unused_let: bool = False):
        if isinstance(node, ast.Ref):
            return self.ref(node, ctx, unused_let)
        if isinstance(node, ast.Delay):
            return self.delay_source(node, ctx, unused_let)
        if isinstance(node, ast.Follow):
            take = self.take(node, node.take, ctx)
            if isinstance(node.span, ast.SectionRef):
                self.fail(node.span, "a take range is in the take's own time; a section is score time",
                          "a take range such as 10s..30s")
            if node.span is not None:
                lo_node, hi_node = self.range_ends(node.span)
                start = self.take_time(lo_node, take, "the start of the take range")
                end = self.take_time(hi_node, take, "the end of the take range")
            else:
                start, end = 0.0, take.duration
            if end <= start:
                self.fail(node.span, f"the take range ends ({format_number(end)}s) before it starts ({format_number(start)}s)",
                          "start..end with start < end")
            if ctx.grain_seconds is not None and end - start < ctx.grain_seconds - 1e-9:
                self.fail(node.span or node, f"the take range is {format_number(end - start)}s, shorter than one grain of "
                          f"scale {ctx.scale.name} ({format_number(ctx.grain_seconds)}s)", "a longer range")
            rate = S.Const(1.0) if node.rate is None else self.value(node.rate, PARAMS["rate"])
            at = 0.0 if node.at is None else self.time_const(node.at, "at")
            if rate is None:
                raise _Fail
            return P.FollowSource(take.name, start, end, rate, at, node.loop)
        if isinstance(node, ast.Point):
            take = self.take(node, node.take, ctx)
            return P.PointSource(take.name, self.take_time(node.time, take, "the grain's time"))
        if isinstance(node, ast.Origin):
            return P.OriginSource()
        if isinstance(node, ast.Walk):
            origin = self.source(node.origin, ctx, unused_let)
            step = S.Const(DEFAULT_STEP) if node.step is None else self.value(node.step, PARAMS["step"])
            limit = None if node.limit is None else self.value(node.limit, PARAMS["limit"])
            if step is None or (node.limit is not None and limit is None):
                raise _Fail
            return P.WalkSource(origin, step, limit, node.smooth or "position")
        if isinstance(node, ast.Interpolate):
            a = self.source_safe(node.a, ctx, unused_let)
            b = self.source_safe(node.b, ctx, unused_let)
            t = self.value(node.t, PARAMS["t"])
            if a is None or b is None or t is None:
                raise _Fail
            if node.extrapolate:
                t = S.Const(1.0 + t.value) if isinstance(t, S.Const) else S.BinOp("+", S.Const(1.0), t)
            return P.InterpolateSource(a, b, t, "extrapolate" if node.extrapolate else "interpolate")
        if isinstance(node, ast.Offset):
            src = self.source(node.source, ctx, unused_let)
            amount = self.amount(node.amount, ctx)
            if amount is None:
                raise _Fail
            return P.OffsetSource(src, amount)
        self.fail(node, "this is a value, not a latent source", "a voice name, follow take ..., walk from ..., "
                  "take \"...\" @ time, origin, interpolate(...), extrapolate(...) or offset(...)")

    def amount(self, node, ctx: _VoiceCtx):
        if isinstance(node, ast.Vector):
            dim = ctx.scale.latent_dim if ctx.scale is not None else None
            if dim is not None and len(node.items) != dim:
                self.error(node, f"the offset vector has {len(node.items)} values, but scale {ctx.scale.name} "
                           f"has {dim} latent dimensions", f"{dim} values, or one value for every dimension")
                return None
            sigs = [self.value(x, PARAMS["offset"]) for x in node.items]
            return None if any(s is None for s in sigs) else tuple(sigs)
        return self.value(node, PARAMS["offset"])

    def take(self, node, name: str, ctx: _VoiceCtx | None = None):
        take = self.catalog.takes.get(name)
        if take is None:
            self.fail(node, f"unknown take \"{name}\"",
                      "a take of the corpus: " + self.suggest(name, self.catalog.takes))
        if ctx is not None and ctx.performer is not None and take.performer != ctx.performer:
            own = self.catalog.performers.get(ctx.performer, ())
            self.fail(node, f"take \"{name}\" is {take.performer or 'of an unknown performer'}'s, but voice "
                      f"{ctx.qualname} dances only {ctx.performer}'s takes (performer {ctx.performer})",
                      f"a take of {ctx.performer}: " + self.suggest(name, own))
        return take

    def performer(self, layers) -> str | None:
        """The performer a voice is restricted to (``performer NAME``), checked once per setting."""
        s = self.effective(layers, "performer")
        if s is None:
            return None
        known = self.catalog.performers
        checked = self.__dict__.setdefault("_performers_checked", {})
        if id(s) not in checked:
            ok = s.value in known
            if not ok and known:
                self.error(s, f"the corpus has no performer {s.value}",
                           "a performer of the corpus: " + self.suggest(s.value, known))
            elif not ok:
                self.error(s, f"the corpus has no performer {s.value}: its takes name no performers",
                           "a corpus built with performers (gdance corpus build --performer NAME, or a "
                           "takes.csv beside the recordings; docs/corpus.md)")
            checked[id(s)] = ok
        return s.value if checked[id(s)] else None

    def take_time(self, node, take, what: str) -> float:
        sig, dim = self.val(node)
        if dim not in (TIME, NUM) or not isinstance(sig, S.Const):
            self.fail(node, f"{what} must be a constant time", "a time such as 12s")
        v = sig.value
        if not 0 <= v <= take.duration + 1e-9:
            self.fail(node, f"{what} {format_number(v)}s is outside take {take.name} (0s..{format_number(round(take.duration, 3))}s)",
                      f"a time between 0s and {format_number(round(take.duration, 3))}s")
        return v

    def ref(self, node: ast.Ref, ctx: _VoiceCtx, unused_let: bool):
        if node.dancer is not None:
            qual = f"{node.dancer}.{node.name}"
            if qual not in self.voices:
                if node.dancer not in self.dancer_nodes:
                    self.fail(node, f"unknown dancer {node.dancer}", "a dancer: " + self.suggest(node.dancer,
                                                                                                 self.dancer_nodes))
                options = [q.split(".", 1)[1] for q in self.voices if q.startswith(node.dancer + ".")]
                self.fail(node, f"dancer {node.dancer} has no voice {node.name}",
                          f"a voice of {node.dancer}: " + self.suggest(node.name, options))
            return self.voice_ref(node, qual, ctx)
        if ctx.dancer is not None and f"{ctx.dancer}.{node.name}" in self.voices:
            return self.voice_ref(node, f"{ctx.dancer}.{node.name}", ctx)
        let = self.lets.get(node.name)
        if let is not None:
            if not self.is_source(let.value):
                self.fail(node, f"'{node.name}' is a value, not a latent source",
                          "a voice or a let that holds a source")
            if node.name in self.let_stack:
                cycle = self.let_stack[self.let_stack.index(node.name):] + [node.name]
                self.fail(node, f"let {node.name} refers to itself: {' -> '.join(cycle)}", "lets without cycles")
            self.let_stack.append(node.name)
            try:
                return self.source(let.value, ctx, unused_let)
            finally:
                self.let_stack.pop()
        if unused_let or ctx.dancer is None:
            raise _Fail  # a let nobody uses: its bare voice names can only be resolved where it is used
        options = [q.split(".", 1)[1] for q in self.voices if q.startswith(ctx.dancer + ".")]
        self.fail(node, f"unknown voice or source '{node.name}'",
                  f"a voice of {ctx.dancer} ({_listing(options) or 'none'}), dancer.voice, or a let name")

    def voice_ref(self, node, qual: str, ctx: _VoiceCtx):
        if qual == ctx.qualname:
            self.fail(node, f"voice {qual} follows itself", "another voice")
        theirs = self.voice_scale.get(qual)
        if theirs is not None and not isinstance(theirs, str):
            self.fail(node, f"voice {qual} changes its scale, so it cannot be followed",
                      "a voice of one scale (each scale has its own latent space)")
        if ctx.scale is not None and theirs is not None and theirs != ctx.scale.name:
            self.fail(node, f"voice {ctx.qualname} (scale {ctx.scale.name}) follows {qual}, whose scale is {theirs}: "
                            "different scales have different latent spaces", f"a voice of scale {ctx.scale.name}")
        ctx.edges.append((qual, node.pos))
        return P.VoiceSource(qual)

    def voice_order(self, progs: list[P.DancerProgram]) -> list[str]:
        """Voices in an order where each comes after the voices it follows; reports cycles."""
        edges = self.edges
        order: list[str] = []
        state: dict[str, int] = {}  # 1 visiting, 2 done
        reported = set()

        def visit(q: str, path: list[tuple[str, ast.Pos | None]]):
            if state.get(q) == 2:
                return
            if state.get(q) == 1:
                names = [p[0] for p in path]
                cycle = names[names.index(q):]
                key = frozenset(cycle)
                if key not in reported:
                    reported.add(key)
                    pos = path[-1][1]
                    self.error(pos, f"voices follow each other in a circle: {' -> '.join(cycle)}",
                               "voices that do not come back to themselves through what they follow")
                return
            state[q] = 1
            for target, pos in edges.get(q, []):
                visit(target, path + [(target, pos)])
            state[q] = 2
            order.append(q)

        for q in self.voices:
            visit(q, [(q, None)])
        built = {v.qualname for d in progs for v in d.voices}
        order = [p for q in order for p in ([f"{q.split('.', 1)[0]}.{n}" for n in self.scale_parts[q]]
                                            if q in self.scale_parts else [q])]
        return [q for q in order if q in built]


def _substitute(node, name: str, value: float, count: float):
    """``node`` with every value name ``name`` replaced by ``value`` and ``name.count`` by ``count``
    (a copy of a repeat's dancer); everything else, positions included, is kept."""
    if isinstance(node, ast.Name) and node.name == name:
        return ast.Number(value, None, pos=node.pos)
    if isinstance(node, ast.Dotted) and node.name == name and node.attr == "count":
        return ast.Number(count, None, pos=node.pos)
    if isinstance(node, tuple):
        items = tuple(_substitute(x, name, value, count) for x in node)
        return items if any(a is not b for a, b in zip(items, node)) else node
    if isinstance(node, ast.Node):
        changes = {}
        for f in dataclasses.fields(node):
            if f.name == "pos":
                continue
            old = getattr(node, f.name)
            new = _substitute(old, name, value, count)
            if new is not old:
                changes[f.name] = new
        return dataclasses.replace(node, **changes) if changes else node
    return node


def _is_source(node) -> bool:
    return isinstance(node, (ast.Ref, ast.Follow, ast.Point, ast.Origin, ast.Walk, ast.Interpolate, ast.Offset))


def _range_ends(rng: ast.Range):
    """The ends of a range; a unit written only on the upper end applies to the lower one too."""
    lo, hi = rng.lo, rng.hi
    if isinstance(lo, ast.Number) and lo.unit is None and isinstance(hi, ast.Number) and hi.unit is not None:
        lo = ast.Number(lo.value, hi.unit, pos=lo.pos)
    return lo, hi


def _where(pos: ast.Pos) -> str:
    return f"{os.path.basename(pos.path) if pos.path else '<score>'}:{pos.line}"


def _natural(name: str):
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", str(name))]


def _listing(names, what: str = "") -> str:
    names = sorted(names, key=_natural)
    if len(names) > 16:
        names = names[:15] + [f"... ({len(names)} in all)"]
    return words([str(n) for n in names], "and" if what else "or")


def compile_score(loaded: Loaded, catalog: Catalog, corpus: str | None = None) -> P.ScoreProgram:
    """Check a loaded score against ``catalog``; return its program or raise ScoreError with every problem.

    ``corpus`` overrides the score's ``corpus`` line in the program (``--corpus`` on the command line).
    """
    checker = _Checker(loaded, catalog, corpus)
    try:
        prog = checker.run()
    except RecursionError:
        checker.error(loaded.main.pos, "the score is nested too deeply to check", "a flatter score")
        prog = None
    diags = _dedupe(checker.diags, loaded)
    if diags:
        raise ScoreError(diags)
    assert prog is not None
    checker.coverage_warnings(prog)
    if checker.warnings:
        prog = dataclasses.replace(prog, warnings=tuple(_dedupe(checker.warnings, loaded)))
    return prog


def _dedupe(diags: list[Diagnostic], loaded: Loaded) -> list[Diagnostic]:
    order = {p: i for i, p in enumerate(loaded.files)}
    seen, out = set(), []
    for d in diags:
        key = (d.path, d.line, d.column, d.message)
        if key not in seen:
            seen.add(key)
            out.append(d)
    out.sort(key=lambda d: (order.get(d.path, len(order)), d.line or 0, d.column or 0))
    return out
