"""Drive a performance from a Python loop (density from a sine) and stream every frame over OSC.

    python examples/04_live_from_python.py [OUT_DIR] [--port 9004] [--seconds 4] [--realtime]

A score written inline binds its density to a MIDI controller (``midi cc 1 ch 1 -> 2..40/s``).
No MIDI device is needed: the loop sets that parameter itself, from a sine (a 2 s period,
8 to 30 grains per second), at a control rate of 5 Hz, pulls each frame with
:meth:`engine.Performance.next_frame` and sends it as one OSC bundle to 127.0.0.1:PORT
(:class:`engine.live.osc.OscFrameSender`: ``/mocap/<d>/joint/pos_world`` and ``rot_world``, the
addresses of docs/live.md). It writes

* ``OUT_DIR/take.bvh``: every frame it sent;
* ``OUT_DIR/take.mid``: the controller changes, so ``gdance render SCORE --midi-file take.mid``
  (with the score below saved as SCORE) replays the take;
* ``OUT_DIR/summary.json``: frames, OSC bundles sent, renders made.

``--realtime`` waits for each frame's deadline (50 fps); by default it runs as fast as it can.
OUT_DIR defaults to a new temporary folder.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import engine
from engine.rendering.controllers import write_midi_file
from engine.live.osc import DEFAULT_PORT, OscFrameSender

SCORE = """\
corpus default
fps 50
duration {seconds}s
seed 4

dancer soloist at (0, 0, 0) {{
  voice steps {{
    scale 8
    follow take "61_13" 0s..36s loop
    density midi cc 1 ch 1 -> 2..40/s curve exp default 10
    resolve match k=4 join=1
  }}
}}
"""
DENSITY = (1, 1)  # (channel, cc) the score binds the density to


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", nargs="?", help="output folder (default: a new temporary folder)")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT, help="UDP port on 127.0.0.1 to send OSC to")
    ap.add_argument("--seconds", type=float, default=4.0, help="length of the performance")
    ap.add_argument("--realtime", action="store_true", help="pace the loop at the score's frame rate")
    args = ap.parse_args(argv)
    out = Path(args.out_dir or tempfile.mkdtemp(prefix="gdance-example-"))
    out.mkdir(parents=True, exist_ok=True)

    perf = engine.Performance(SCORE.format(seconds=f"{args.seconds:g}"))
    # control rate 5 Hz: each change re-renders only from the block it falls in (a few frames,
    # plus what was rendered ahead), never the whole score
    every = max(1, round(perf.fps / 5))
    started = time.perf_counter()
    with OscFrameSender("127.0.0.1", args.port, [sk for _, sk in perf.dancers()]) as osc:
        while not perf.done:
            k, t = perf.frame, perf.time
            if k % every == 0:
                perf.set(DENSITY, 19 + 11 * math.sin(2 * math.pi * t / 2.0))  # grains per second
            poses = perf.next_frame()
            osc.send_frame(k, t, poses)
            if args.realtime:
                time.sleep(max(0.0, started + (k + 1) / perf.fps - time.perf_counter()))
        sent, errors = osc.sent, osc.send_errors
    seconds = time.perf_counter() - started

    take = dict(zip([n for n, _ in perf.dancers()], perf.motions()))
    engine.write_output(out / "take.bvh", take)
    write_midi_file(out / "take.mid", perf.timeline, perf.fps, duration=perf.time)
    summary = {"frames": perf.frame, "fps": perf.fps, "osc_port": args.port, "osc_sent": sent, "osc_errors": errors,
               "controller_changes": len(perf.timeline), "renders": perf.renders, "seconds": round(seconds, 3)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{perf.frame} frames, {sent} OSC bundles to 127.0.0.1:{args.port}, {perf.renders} renders "
          f"in {seconds:.1f} s; wrote {out / 'take.bvh'}, {out / 'take.mid'}, {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
