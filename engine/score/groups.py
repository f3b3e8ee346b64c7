"""Groups: one ``group NAME N { ... }`` statement checked and expanded into N dancers.

:func:`expand_group` turns a group into the dancer nodes of its members ``NAME_1`` ..
``NAME_N`` (:class:`engine.score.ast.Dancer`, placed by the formation, with the group's
voices, settings, ``root`` and ``mix`` and each member's overrides), so that every check a
dancer gets applies to each member; the group's own problems (its size, formation, flock
settings, members named that do not exist) are reported at their place. :func:`finish_group`
then makes the members' voices flock (:class:`engine.score.program.FlockSource`), delays a
canon's sources, shares a unison's random streams, and returns the
:class:`engine.score.program.GroupProgram`.

Member overrides: settings in ``member K { ... }`` replace the group's of the same key (a
rate -- density, hop, overlap, on -- replaces the group's rate), a voice replaces the group's
voice of its name (or adds one), ``root`` and ``mix`` replace the group's; ``at (x, y, z)
[facing F]`` replaces the member's spot.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np

from engine.score import signals as S

from . import ast
from . import formation as F
from . import program as P
from .params import FLOCK_DEFAULTS, PARAMS, RATE_KEYS, format_number

__all__ = ["GroupInfo", "expand_group", "finish_group", "member_name"]


def member_name(group: str, k: int) -> str:
    """The dancer name of member ``k`` (0-based) of ``group``: ``chorus_1`` for k = 0."""
    return f"{group}_{k + 1}"


@dataclasses.dataclass
class GroupInfo:
    node: ast.Group
    members: list[str]
    flock: dict  # key -> ast value node
    mode: ast.EnsembleMode | None


def _num(v: float, pos: ast.Pos) -> ast.Number:
    return ast.Number(float(v), None, pos=pos)


def _lin(base, coef: float, value, pos: ast.Pos):
    """The AST of ``base + coef x value`` (``base`` None: 0), kept short where coef is 0 or 1."""
    term = None
    if coef != 0.0 and value is not None:
        term = value if coef == 1.0 else ast.BinOp("*", _num(coef, pos), value, pos=pos)
    if base is None:
        return term if term is not None else _num(0.0, pos)
    if term is None:
        return base
    return ast.BinOp("+", base, term, pos=pos)


def expand_group(ck, g: ast.Group) -> tuple[list[ast.Dancer], GroupInfo | None]:
    """The member dancers of ``g`` and what :func:`finish_group` needs (``ck``: the checker)."""
    n = ck.constant(g.size, PARAMS["group size"])
    if n is None:
        return [], None
    n = int(n)
    formation = around = mode = None
    flock: dict = {}
    members: dict[int, ast.Member] = {}
    base: list = []
    for item in g.body:
        if isinstance(item, ast.Formation):
            if formation is not None:
                ck.error(item, f"group {g.name} has two place lines", f"one place (first at line {formation.pos.line})")
            else:
                formation = item
        elif isinstance(item, ast.Around):
            if around is not None:
                ck.error(item, f"group {g.name} has two around lines", f"one around (first at line {around.pos.line})")
            else:
                around = item
        elif isinstance(item, ast.Flock) and item.stage:
            if item.key not in ("cohesion", "alignment"):
                ck.error(item, f"stage {item.key} is not a setting of a group: on the floor members keep the "
                               "personal space apart and drift with their takes' travel",
                         "stage cohesion R or stage alignment A (and `personal space` for the distance)")
            elif "stage " + item.key in flock:
                ck.error(item, f"stage {item.key} is set twice in group {g.name}",
                         f"one stage {item.key} (first at line {flock['stage ' + item.key].pos.line})")
            else:
                flock["stage " + item.key] = item
        elif isinstance(item, ast.Flock):
            if item.key in flock:
                ck.error(item, f"{item.key} is set twice in group {g.name}",
                         f"one {item.key} (first at line {flock[item.key].pos.line})")
            else:
                flock[item.key] = item
        elif isinstance(item, ast.EnsembleMode):
            if mode is not None:
                ck.error(item, f"group {g.name} is given two of unison and canon",
                         f"one of them (first at line {mode.pos.line})")
            else:
                mode = item
        elif isinstance(item, ast.Member):
            k = item.index
            if not float(k).is_integer() or not 1 <= k <= n:
                names = f"{member_name(g.name, 0)}" + (f" .. {member_name(g.name, n - 1)}" if n > 1 else "")
                near = min(max(int(round(k)), 1), n) if math.isfinite(k) else n
                ck.error(item, f"group {g.name} has no member {format_number(k)}: it has {n} "
                               f"member{'s' * (n != 1)} ({names})",
                         f"a member 1..{n} (did you mean member {near}?)")
                continue
            if int(k) in members:
                ck.error(item, f"member {int(k)} of group {g.name} is overridden twice",
                         f"one member {int(k)} block (first at line {members[int(k)].pos.line})")
                continue
            members[int(k)] = item
        else:
            base.append(item)
    spots = _spots(ck, g, n, formation)
    dancers = []
    for k in range(n):
        body = list(base)
        over = members.get(k + 1)
        placement = spots[k] if spots is not None else None
        if over is not None:
            body = _override(body, over.body)
            if over.placement is not None:  # its own spot; the group's facing unless it gives one
                keep = placement.facing if placement is not None and over.placement.facing is None else None
                placement = over.placement if keep is None else dataclasses.replace(over.placement, facing=keep)
        if around is not None:  # voices without a source of their own flock around the group's
            body = [dataclasses.replace(v, source=around.source)
                    if isinstance(v, ast.Voice) and v.source is None
                    and not any(isinstance(s, ast.SourceStmt) for s in v.body) else v for v in body]
        dancers.append(ast.Dancer(member_name(g.name, k), placement, tuple(body), pos=g.pos))
    return dancers, GroupInfo(g, [d.name for d in dancers], flock, mode)


def _override(body: list, over: tuple) -> list:
    """The group's dancer items with a member's overrides (module docstring)."""
    keys = {s.key for s in over if isinstance(s, ast.Setting)}
    if keys & set(RATE_KEYS):
        keys |= set(RATE_KEYS)
    voices = {v.name: v for v in over if isinstance(v, ast.Voice)}
    has_root = any(isinstance(s, ast.Root) for s in over)
    has_mix = any(isinstance(s, ast.Mix) for s in over)
    out = []
    for item in body:
        if isinstance(item, ast.Setting) and item.key in keys:
            continue
        if (isinstance(item, ast.Root) and has_root) or (isinstance(item, ast.Mix) and has_mix):
            continue
        if isinstance(item, ast.Voice) and item.name in voices:
            out.append(voices.pop(item.name))
            continue
        out.append(item)
    out.extend(s for s in over if not (isinstance(s, ast.Voice) and s.name not in voices))
    return out


def _const(ck, node, param_key: str) -> float | None:
    return ck.constant(node, PARAMS[param_key])


def _spots(ck, g: ast.Group, n: int, f: ast.Formation | None) -> list[ast.Placement] | None:
    """Each member's placement (AST values) from the formation (no formation: a line along x,
    one unit apart, centred on the origin)."""
    pos = f.pos if f is not None else g.pos
    if f is None:
        f = ast.Formation("line", start=(_num(-(n - 1) / 2.0, pos), _num(0.0, pos)),
                          end=(_num((n - 1) / 2.0, pos), _num(0.0, pos)), pos=pos)
    y = _num(0.0, pos)
    xz: list[tuple] = []
    dirs = None  # (n, 2) the direction from the formation's centre to each member, where known
    if f.kind == "circle":
        unit = F.circle_unit(n)
        cx, cz = f.center if f.center is not None else (None, None)
        xz = [(_lin(cx, float(u[0]), f.radius, pos), _lin(cz, float(u[1]), f.radius, pos)) for u in unit]
        dirs = unit
    elif f.kind == "line":
        fr = F.line_fractions(n)
        (x0, z0), (x1, z1) = f.start, f.end
        dx = ast.BinOp("-", x1, x0, pos=pos)
        dz = ast.BinOp("-", z1, z0, pos=pos)
        xz = [(_lin(x0, float(a), dx, pos), _lin(z0, float(a), dz, pos)) for a in fr]
        ends = [_const(ck, v, "position") for v in (x0, z0, x1, z1)]
        if None not in ends:
            p = np.array([[ends[0] + a * (ends[2] - ends[0]), ends[1] + a * (ends[3] - ends[1])] for a in fr])
            dirs = p - p.mean(axis=0)
    elif f.kind == "grid":
        cols = _const(ck, f.columns, "columns")
        spacing = f.spacing if f.spacing is not None else _num(1.0, pos)
        if f.spacing is not None and ck.value(f.spacing, PARAMS["spacing"]) is None:
            return None
        if cols is None:
            return None
        cells = F.grid_cells(n, int(cols))
        cx, cz = f.center if f.center is not None else (None, None)
        xz = [(_lin(cx, float(c[0]), spacing, pos), _lin(cz, float(c[1]), spacing, pos)) for c in cells]
        dirs = cells
    elif f.kind == "scatter":
        rngs = []
        for r in (f.xrange, f.zrange):
            if isinstance(r, ast.SectionRef):  # a name where a range goes: a section, a span of time
                ck.error(r, "a scatter's ranges are positions, not a section of time", "x0..x1 in scene units")
                return None
            lo, hi = _const(ck, r.lo, "position"), _const(ck, r.hi, "position")
            if lo is None or hi is None:
                return None
            if hi < lo:
                ck.error(r, f"the scatter's range goes down ({format_number(lo)}..{format_number(hi)})", "low..high")
                return None
            rngs.append((lo, hi))
        # At least the default personal distance apart where the area allows (the stage keeps
        # the score's own personal space in any case); drawn from the score's seed and the group.
        gap = 2.0 * (ck.personal_space if ck.personal_space else 0.3)
        ss = np.random.SeedSequence(entropy=int(ck.seed) & (2**63 - 1),
                                    spawn_key=(zlib.crc32(g.name.encode()), zlib.crc32(b"place scatter")))
        p = F.scatter_points(n, rngs[0], rngs[1], gap, np.random.Generator(np.random.PCG64(ss)))
        xz = [(_num(round(float(a), 9), pos), _num(round(float(b), 9), pos)) for a, b in p]
        dirs = p - p.mean(axis=0)
    elif f.kind == "at":
        if len(f.spots) != n:
            ck.error(f, f"place at gives {len(f.spots)} spot{'s' * (len(f.spots) != 1)} for the {n} members of "
                        f"group {g.name}", f"{n} spots (x, y, z), one per member")
            return None
        vals = [[_const(ck, c, "position") for c in (s.x, s.z)] for s in f.spots]
        if all(None not in v for v in vals):
            p = np.array(vals, dtype=np.float64)
            dirs = p - p.mean(axis=0)
        out = [ast.Placement(s.x, s.y, s.z, None, pos=s.pos) for s in f.spots]
        return [dataclasses.replace(p, facing=_facing(ck, f, dirs, k, pos)) for k, p in enumerate(out)]
    return [ast.Placement(x, y, z, _facing(ck, f, dirs, k, pos), pos=pos) for k, (x, z) in enumerate(xz)]


def _facing(ck, f: ast.Formation, dirs, k: int, pos: ast.Pos):
    if f.facing is None or not isinstance(f.facing, str):
        return f.facing
    if dirs is None:
        ck.error(f, f"facing {f.facing} needs a formation of constant spots", "facing ANGLE, or constant positions")
        return None
    dx, dz = float(dirs[k][0]), float(dirs[k][1])
    if f.facing == "center":
        dx, dz = -dx, -dz
    return ast.Number(round(F.facing_toward(dx, dz), 9), "deg", pos=pos)


def finish_group(ck, info: GroupInfo, progs: dict[str, P.DancerProgram]) -> P.GroupProgram | None:
    """Make the members of a checked group flock; the group's program (None if a member failed)."""
    g = info.node
    sigs = {}
    for key in ast.FLOCK_KEYS:
        node = info.flock.get(key)
        sigs[key] = S.Const(FLOCK_DEFAULTS[key]) if node is None else ck.value(node.value, PARAMS[key])
    mode, step = "free", 0.0
    if info.mode is not None:
        mode = info.mode.mode
        if mode == "canon":
            step = ck.constant(info.mode.step, PARAMS["canon"])
    stage = {}
    for key in ("stage cohesion", "stage alignment"):
        node = info.flock.get(key)
        if node is not None:
            stage[key] = ck.value(node.value, PARAMS[key])
            if stage[key] is None:
                return None
    if any(s is None for s in sigs.values()) or step is None:
        return None
    for k, name in enumerate(info.members):
        d = progs.get(name)
        if d is None:
            return None
        voices = []
        for v in d.voices:
            src = v.source if step == 0 else _delayed(v.source, k * step)
            seed_name = f"{g.name}.{v.name}" if mode == "unison" else None
            voices.append(dataclasses.replace(v, source=P.FlockSource(src, g.name, k), seed_name=seed_name))
        progs[name] = dataclasses.replace(d, voices=tuple(voices))
    return P.GroupProgram(g.name, tuple(info.members), sigs["cohesion"], sigs["alignment"], sigs["separation"],
                          sigs["spread"], mode, float(step), stage.get("stage cohesion"), stage.get("stage alignment"))


def _delayed(src, delay: float):
    """A source tree read ``delay`` seconds late: followed takes start moving later, followed
    voices are read in the past; fixed points and random walks (which step per event) as they are."""
    if isinstance(src, P.FollowSource):
        return dataclasses.replace(src, at=src.at + delay)
    if isinstance(src, P.VoiceSource):
        return dataclasses.replace(src, delay=src.delay + delay)
    if isinstance(src, P.WalkSource):
        return dataclasses.replace(src, origin=_delayed(src.origin, delay))
    if isinstance(src, P.OffsetSource):
        return dataclasses.replace(src, source=_delayed(src.source, delay))
    if isinstance(src, P.InterpolateSource):
        return dataclasses.replace(src, a=_delayed(src.a, delay), b=_delayed(src.b, delay))
    return src
