"""The live loop's timing: frame-clock drift and per-frame compute time over a real-time run.

Targets: over a 60 s run the clock drifts <= 1 frame and the p99 frame compute time is
<= 5 ms. Compute time is everything the loop does for a frame: drain MIDI, apply controllers,
compute the poses, forward kinematics and OSC encoding, the UDP send.

What plays: a duet of two real CMU salsa takes replayed by :class:`engine.live.loop.ReplaySource`
(one per dancer; speed and turn bound to controllers), or a score's
:func:`~engine.live.performance.live_performance` with ``--score``. MIDI: a thread sends a controller sweep (speed and turn,
``--rate`` messages per second) into the loop's input queue, or through a real JACK port with
``--jack`` (needs `source .ci/jack.sh`). OSC: every frame goes to a python-osc server on
loopback, which counts what it receives.

``--rt`` runs the loop with real-time scheduling (``gdance live --rt``): on a busy machine the
wall-clock p99 otherwise mostly measures waiting for the CPU (compare the CPU p99 line).

    python benchmarks/bench_live.py [--seconds 60] [--dancers 2] [--rate 50] [--jack] [--rt] [--score S.gds [--bind-density] [--stepped | --thread]]
        [--burst 2000 [--burst-seconds 3] [--burst-at 5]]

``--burst 2000`` adds 2,000 messages a second of the bound cc 1 for 3 s (issue: a burst is
coalesced per controller and frame, so it costs no deadline); the report adds the missed
deadlines and frame compute times during it.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from corpus import read_bvh
from engine.live import loop as live, midi_ports
from engine.rendering import controllers as midi

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "cmu_salsa"
TAKES = ["61_01", "61_05", "61_02", "61_07"]


class Ensemble:
    """Several :class:`~engine.live.loop.ReplaySource` dancers played as one source (a duet)."""

    def __init__(self, sources: list[live.ReplaySource]):
        self.sources = sources
        self.fps = sources[0].fps
        self.duration = None

    def dancers(self):
        return [(f"d{i}", s.motion.skeleton) for i, s in enumerate(self.sources)]

    def bindings(self):
        return set().union(*(s.bindings() for s in self.sources))

    def set_controller(self, channel, cc, value, time):
        for s in self.sources:
            s.set_controller(channel, cc, value, time)

    def next_frame(self):
        return [s.next_frame()[0] for s in self.sources]

    def motions(self):
        return [s.motions()[0] for s in self.sources]

    def bound_parameters(self):
        return self.sources[0].bound_parameters()


def sweep_messages(rate: float, seconds: float):
    """``(delay, (status, cc, value))`` of a triangle sweep of cc 1 and cc 2 on channel 1."""
    n = int(rate * seconds)
    k = np.arange(n)
    values = (127 - np.abs((k * 3) % 254 - 127)).astype(int)
    return [(1.0 / rate, (0xB0, 1 + (i % 2), int(v))) for i, v in zip(k.tolist(), values.tolist())]


#: A burst's messages go out in groups this far apart (seconds): 10 at a time at 2,000 a second.
BURST_GROUP_S = 0.005


def with_burst(msgs, rate: float, seconds: float, at: float):
    """``msgs`` (``(delay, message)``) with a burst of ``rate`` messages a second of cc 1 on
    channel 1 (a bound controller) for ``seconds`` from ``at`` seconds on, merged in time order;
    the burst is sent in groups :data:`BURST_GROUP_S` apart (a sender cannot sleep 0.5 ms)."""
    times = np.cumsum([d for d, _ in msgs])
    per = max(1, int(round(rate * BURST_GROUP_S)))
    n = int(rate * seconds)
    burst_t = at + (np.arange(n) // per) * BURST_GROUP_S
    events = [(float(t), 0, m) for t, (_, m) in zip(times, msgs)]
    events += [(float(t), 1, (0xB0, 1, (7 * i) % 128)) for i, t in enumerate(burst_t)]
    events.sort(key=lambda e: (e[0], e[1]))
    out, last = [], 0.0
    for t, _, m in events:
        out.append((t - last, m))
        last = t
    return out


class StartedInput(midi_ports.MidiInput):
    """A queue that says when the loop first drains it: the sweep starts with the first frame,
    not while the render process starts (which may take longer than the whole run)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.started = threading.Event()

    def drain(self, time=None):
        self.started.set()
        return super().drain(time)


def feed_queue(inp: StartedInput, msgs, stop: threading.Event) -> None:
    while not inp.started.wait(0.05):
        if stop.is_set():
            return
    t0 = time.monotonic()
    due = 0.0
    for delay, m in msgs:
        due += delay
        if stop.wait(max(0.0, t0 + due - time.monotonic())):
            return
        inp.push(m)


def feed_jack(port_part: str, msgs, stop: threading.Event) -> None:
    import mido

    end = time.monotonic() + 10
    while not [n for n in mido.get_output_names() if port_part in n] and time.monotonic() < end:
        time.sleep(0.05)
    out = mido.open_output([n for n in mido.get_output_names() if port_part in n][0])
    t0 = time.monotonic()
    due = 0.0
    for delay, (status, cc, v) in msgs:
        due += delay
        if stop.wait(max(0.0, t0 + due - time.monotonic())):
            break
        out.send(mido.Message("control_change", channel=status & 0x0F, control=cc, value=v))
    out.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--dancers", type=int, default=2)
    ap.add_argument("--rate", type=float, default=50.0, help="MIDI messages per second")
    ap.add_argument("--jack", action="store_true", help="send the sweep through a JACK port")
    ap.add_argument("--burst", type=float, default=0.0, metavar="RATE",
                    help="also send a burst of RATE messages a second of the bound cc 1 (e.g. 2000)")
    ap.add_argument("--burst-seconds", type=float, default=3.0, help="length of the burst (seconds)")
    ap.add_argument("--burst-at", type=float, default=5.0, help="when the burst starts (seconds into the run)")
    ap.add_argument("--score", help="play this score (engine.rendering.offline.make_live_source)")
    ap.add_argument("--bind-density", action="store_true",
                    help="with --score: bind every `density 4/s` of the score to ch 1 cc 1 (2..8/s), so the "
                         "sweep's cc 1 messages really change what is rendered")
    ap.add_argument("--rt", action="store_true", help="real-time scheduling, as `gdance live --rt`")
    ap.add_argument("--control-delay", type=int, default=None,
                    help="with --score: frames between a change's arrival and its effect (default: the live source's)")
    ap.add_argument("--stepped", action="store_true",
                    help="with --score: render between frames on the loop's thread (Performance.work) instead of "
                         "in the render process")
    ap.add_argument("--thread", action="store_true",
                    help="with --score: render on a thread of the loop's process (Performance(process=False)) "
                         "instead of in a child process")
    args = ap.parse_args()
    if args.rt:
        from engine.live.clock import request_realtime_priority

        why = request_realtime_priority()
        if why:
            raise SystemExit(why)

    from pythonosc.dispatcher import Dispatcher
    from pythonosc.osc_server import ThreadingOSCUDPServer

    if args.score:
        from engine.live.performance import live_performance

        score = args.score
        if args.bind_density:
            text = Path(score).read_text().replace("density 4/s", "density midi cc 1 ch 1 -> 2/s..8/s default 4/s")
            tmp = Path(tempfile.mkdtemp()) / Path(score).name
            tmp.write_text(text)
            score = str(tmp)
        source = live_performance(score, None, None)
        if args.control_delay is not None:
            source.control_delay = args.control_delay
        if args.stepped:
            source.start = None  # run_live then renders with source.work between frames
        if args.thread:
            source.process = False
        what = args.score + (" (density bound to ch 1 cc 1)" if args.bind_density else "")
    else:
        takes = [read_bvh(DATA / f"{TAKES[i % len(TAKES)]}_scaled.bvh", fps=60) for i in range(args.dancers)]
        source = Ensemble([live.ReplaySource(m, start=8) for m in takes])
        what = f"{args.dancers} replayed CMU salsa takes"

    received = [0]
    disp = Dispatcher()
    disp.map("/gdance/frame", lambda *a: received.__setitem__(0, received[0] + 1))
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), disp)
    # socketserver reads at most 8,192 bytes of a datagram unless told otherwise; a frame of six
    # or more dancers is larger (1.6 KB each), so the counter would see none of them.
    server.max_packet_size = 65507
    threading.Thread(target=server.serve_forever, daemon=True).start()

    stop = threading.Event()
    msgs = sweep_messages(args.rate, args.seconds)
    if args.burst > 0:
        msgs = with_burst(msgs, args.burst, args.burst_seconds, args.burst_at)
    if args.jack:
        name = f"gdance-bench-{os.getpid()}"
        inp = midi_ports.open_input(name, virtual=True)
        feeder = threading.Thread(target=feed_jack, args=(name, msgs, stop), daemon=True)
    else:
        inp = StartedInput("queue")
        feeder = threading.Thread(target=feed_queue, args=(inp, msgs, stop), daemon=True)
    feeder.start()
    try:
        from engine.live.clock import FrameClock

        clock = FrameClock(source.fps)
        res = live.run_live(source, duration=args.seconds, midi_in=inp, osc_out=("127.0.0.1", server.server_address[1]),
                            status=False, clock=clock)
    finally:
        stop.set()
        inp.close()
        time.sleep(0.2)
        server.shutdown()
    c = res.clock
    print(f"{what}, {res.fps:g} fps, {args.seconds:g} s, MIDI {'through JACK' if args.jack else 'queue'} at "
          f"{args.rate:g} msg/s, OSC to loopback, {'SCHED_FIFO' if args.rt else 'normal priority'} "
          f"({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f})")
    print(f"  frames            {c.frames} (expected {int(round(args.seconds * res.fps))})")
    print(f"  drift             {c.drift_frames:+.3f} frames at the end "
          f"(elapsed {c.elapsed_s:.4f} s for {(c.frames - 1) / res.fps:.4f} s of deadlines)")
    print(f"  latest frame      {c.lateness_max_ms:.2f} ms after its deadline ({c.lateness_max_ms * res.fps / 1e3:.2f} frames)")
    missed = np.array(clock.missed_frames, np.int64)
    first_s = int(np.count_nonzero(missed < res.fps))
    print(f"  missed deadlines  {c.missed} ({first_s} in the first second, {c.missed - first_s} after)"
          + (f"; frames {missed[:8].tolist()}{' ...' if missed.size > 8 else ''}" if missed.size else ""))
    print(f"  compute per frame p50 {c.compute_p50_ms:.3f} ms  p99 {c.compute_p99_ms:.3f} ms  max {c.compute_max_ms:.3f} ms"
          " (wall)")
    print(f"  CPU per frame     p50 {c.cpu_p50_ms:.3f} ms  p99 {c.cpu_p99_ms:.3f} ms (the loop thread's own work)")
    if args.burst > 0:
        a, b = int(args.burst_at * res.fps), int((args.burst_at + args.burst_seconds) * res.fps) + 1
        during = clock.compute_times[a:b] * 1e3
        cpu = clock.cpu_times[a:b] * 1e3  # the loop thread's own work: what the burst itself costs it
        inside = int(np.count_nonzero((missed >= a) & (missed < b + int(res.fps))))
        print(f"  burst             {args.burst:g} msg/s of ch 1 cc 1 for {args.burst_seconds:g} s from "
              f"{args.burst_at:g} s: {inside} missed deadlines from its start to 1 s after its end"
              + (f"; compute per frame during it p50 {np.percentile(during, 50):.3f} ms "
                 f"p99 {np.percentile(during, 99):.3f} ms (wall), CPU p50 {np.percentile(cpu, 50):.3f} ms "
                 f"p99 {np.percentile(cpu, 99):.3f} ms" if during.size else ""))
    print(f"  MIDI              {res.counts.summary()}")
    print(f"  OSC               {res.osc_sent} sent, {res.osc_errors} failed, {received[0]} received")
    if hasattr(source, "frames_rerendered"):
        changes = max(1, source.renders - 1)
        mode = ("stepped (loop thread)" if args.stepped else "render process" if source.process
                else "render thread")
        print(f"  renderer          {mode}, control delay {source.control_delay} frames "
              f"({source.control_delay / res.fps * 1e3:.0f} ms); {source.blocks} blocks (up to {source.block} frames), "
              f"{source.frames_rendered} timeline frames rendered, {source.frames_rerendered} again after "
              f"{source.renders - 1} changes that re-rendered ({source.frames_rerendered / changes:.1f} per change); "
              f"next_frame waited {getattr(source, 'waits', 0)} times, the renderer paused for the loop "
              f"{getattr(source, 'pauses', 0)} times, gave up {getattr(source, 'superseded', 0)} blocks for a change")
    ok = abs(c.drift_frames) <= 1 and c.compute_p99_ms <= 5.0 and c.missed - first_s == 0
    print("  targets           " + ("met" if ok else "NOT met")
          + " (drift <= 1 frame, p99 <= 5 ms, no missed deadline after the first second)")


if __name__ == "__main__":
    main()
