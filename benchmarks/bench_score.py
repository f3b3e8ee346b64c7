"""How long parsing and checking a 1,000-line score takes (target: <= 100 ms together).

Builds a score of about 1,000 lines (many dancers, each with voices that use every kind of
source and value), then times, over several runs, parsing alone and parsing plus checking
against the default corpus's catalog (built by hand, as in the tests). Prints the medians.

    python benchmarks/bench_score.py [--lines 1000] [--runs 15]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from engine.score import compile_score, format_score, load_text, parse  # noqa: E402
from engine.score.parser import get_lark  # noqa: E402
from test_score_support import salsa_catalog  # noqa: E402

HEADER = """corpus default
fps 50
duration 10min
seed 9
tempo 110
let swell = ramp(0 -> 1.5, 10s..40s, curve=exp)
let knob = midi cc 1 ch 1 -> 2..40/s curve exp default 10
"""

DANCER = """
# dancer {i}
dancer d{i} at ({x}, 0, 0) facing {i}deg {{
  scale 8
  window hann(floor=0.05)
  jitter uniform(0..0.2, every=2s)
  voice a {{
    follow take "61_0{t}" 1s..18s rate 1 loop
    offset swell
    resolve match k=4 taboo=2s join=0.5 target(speed_mean=0.8) weights(speed_mean=2)
    density knob
  }}
  voice b {{
    walk from take "61_0{t}" @ 5s step seq(0.1, 0.2, 0.3, every=1 beats) limit 2 smooth velocity
    resolve decode
    density ramp(4/s -> 20/s, 0s..60s, curve=exp)
    gain env(0 @ 0s -> 1 @ 2s -> 0.5 @ 30s, curve=sine)
  }}
  voice c = interpolate(a, b, lfo(sine, 0.1/s, 0..1)) {{
    resolve decode
    hop 2 beats
    gain gauss(0.8, 0.1)
  }}
  voice e {{
    source extrapolate(a, d{i}.b, brown(0..1, step=0.05))
    resolve decode
    overlap 4
  }}
  mix a=0.5, c, e=ramp(0 -> 1, 0s..30s)
}}
"""


def build(lines: int) -> str:
    parts = [HEADER]
    i = 0
    while sum(p.count("\n") for p in parts) < lines:
        parts.append(DANCER.format(i=i, x=i * 0.5, t=1 + i % 7))
        i += 1
    return "".join(parts)


def timed_ms(fn, runs: int) -> tuple[float, float, float]:
    """(median wall, best wall, median CPU) milliseconds of ``runs`` calls."""
    wall, cpu = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1000 * statistics.median(wall), 1000 * min(wall), 1000 * statistics.median(cpu)


def show(label: str, ms: tuple[float, float, float]) -> str:
    return f"{label:<16}{ms[0]:7.1f} ms median, {ms[1]:7.1f} ms best, {ms[2]:7.1f} ms CPU (median)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1000)
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    text = build(args.lines)
    n_lines = text.count("\n")
    catalog = salsa_catalog()
    t = time.perf_counter()
    get_lark()
    load_ms = 1000 * (time.perf_counter() - t)
    prog = compile_score(load_text(text, "bench.gds"), catalog)
    voices = sum(len(d.voices) for d in prog.dancers)
    parse_ms = timed_ms(lambda: parse(text, "bench.gds"), args.runs)
    check_ms = timed_ms(lambda: compile_score(load_text(text, "bench.gds"), catalog), args.runs)
    tree = parse(text)
    fmt_ms = timed_ms(lambda: format_score(tree), args.runs)
    print(f"score: {n_lines} lines, {len(text)} characters, {len(prog.dancers)} dancers, {voices} voices; "
          f"{args.runs} runs each")
    print(f"parser load (cached grammar tables): {load_ms:.1f} ms")
    print(show("parse", parse_ms))
    print(show("parse + check", check_ms) + "   (target: <= 100 ms)")
    print(show("format", fmt_ms))


if __name__ == "__main__":
    main()
