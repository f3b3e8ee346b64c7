"""A performance rendered in a child process: the live loop keeps a core and the GIL to itself.

:meth:`engine.live.performance.Performance.start` with ``process=True`` (what ``gdance live``
uses) renders in a child process instead of on a thread of the loop's process. Why: the
block renderer is mostly Python (scheduling, signals, mixing: many small numpy calls), and a
render thread shares the interpreter lock with the frame loop. On a fast machine the thread
keeps up anyway; on a 2.0 GHz server core (AMD EPYC Zen 1) it does not -- the loop must have
the lock to compute every frame on time, the renderer pauses around the deadlines to let it,
and what remains of the core renders the duet with its density on a MIDI knob at 0.7x real
time. A process has its own interpreter and core.

Protocol (one duplex pipe; messages are tuples, in order on each side):

parent -> child
    ``("set", time, channel, cc, value, gen)``  a controller change, as set in the parent
    (every change, in order, numbered ``gen`` = 1, 2, ...); ``("pulled", k)``  the parent has
    played frames up to ``k - 1``; ``("stop",)``.
child -> parent
    ``("frames", gen, k0, roots (n, D, 3), rotations (n, D, J, 4), counters)``  output frames
    ``k0 .. k0 + n - 1`` rendered with the changes up to ``gen``; ``("started",)`` once it
    caught up with the parent; ``("error", is_gdance_error, type_name, message)``.

The child runs an ordinary stepped :class:`~engine.live.performance.Performance` of the same
program, corpus, seed and changes, so its frames are the frames the parent would render
(tests compare them with the offline render). Each side invalidates frames the same way: a
change at score time ``t`` drops the output frames that read timeline frames at or after
``t``. The parent drops its copies when it sets the change; a frame still in flight, rendered
before the child read that change, carries the older ``gen`` and is accepted only if no later
change reaches it. The child sends again every frame from the first one it dropped.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time as _time

import numpy as np

from corpus.errors import GdanceError

__all__ = ["RenderProcess", "RenderChild"]

#: Timeline frames of the child's urgent blocks (fewer than URGENT frames ready; the render
#: thread's are 1). A block costs ~6 ms plus ~2 ms a frame on a 2 GHz core: one-frame blocks
#: after every change kept the child at its limit, two-frame ones are ready as soon and leave it
#: time (bench_live with the density on a knob, 40 s: 2-4 missed deadlines against 9-103 per 60 s).
URGENT_BLOCK = 2

#: Seconds :meth:`RenderProcess.start` waits for the child to load the corpus and models and
#: render its first frames (a fresh interpreter imports numpy, torch and the engine first).
START_TIMEOUT_S = 120.0


def _serve(conn, spec: dict) -> None:
    """The child: render ``spec``'s performance ahead of the parent, answer its messages."""
    try:
        # Ctrl-C in a terminal reaches the whole process group: the loop stops the child itself
        # (after saving the take), so the child must not die of it first.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        # Under `gdance live --rt` the parent is SCHED_FIFO and a spawned child inherits it: a
        # real-time process that renders without pause would take a core from everything else.
        if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        perf = spec["performance"](spec["program"], spec["corpus"], seed=spec["seed"], duration=spec["duration"],
                                   block=spec["block"], control_delay=spec["control_delay"],
                                   ahead=spec["live_ahead"], live_ahead=spec["live_ahead"])
        for t, ch, cc, v in spec["changes"]:
            perf.set_controller(ch, cc, v, t)
        while perf.frame < spec["frame"]:
            perf.next_frame()
        perf.prepare()
        RenderChild(conn, perf, spec["gen"]).run()
    except BaseException as e:  # noqa: BLE001 -- reported to the parent, which raises it
        try:
            conn.send(("error", isinstance(e, GdanceError), type(e).__name__, str(e)))
        except (OSError, EOFError):
            pass
    finally:
        conn.close()


class _Superseded(Exception):
    """Raised between the stages of a block that a change has made useless (:meth:`RenderChild.between_stages`)."""


class RenderChild:
    """The child's side: steps ``perf`` ahead of the parent, sends its frames, applies the parent's
    changes between the stages of a block (module docstring)."""

    def __init__(self, conn, perf, gen: int):
        self.conn, self.perf, self.gen = conn, perf, gen
        self.sent = perf.frame  # frames perf.frame .. sent - 1 were sent with the current changes
        self.started = False
        self.pulled = perf.frame  # the parent's position, as last heard (applied between blocks)
        self.stopping = False
        self.aborted = 0          # blocks given up because a change reached them
        self.catching_up = False  # a block rendered inside catch_up is never given up
        perf.stream.pause = self.between_stages
        perf.urgent_block = URGENT_BLOCK

    def between_stages(self) -> None:
        """StreamRender.pause: between the stages of a block, read what the parent sent. A
        change that reaches the block in flight ends it at once: its frames would be dropped,
        and finishing it first -- a block with a decode takes 30 ms on a 2 GHz core -- would
        leave the frame the change reaches too little of the control delay to be re-rendered."""
        self.receive(0.0, in_block=True)
        first = self.perf.pending
        if first is not None and first < self.perf.block_span[1] and not self.catching_up:
            raise _Superseded

    def run(self) -> None:
        perf = self.perf
        while True:
            self.send_frames()
            busy = perf.pending is not None or (not perf.stream.done and len(perf.ready) < perf.live_ahead)
            if not self.started and not busy:
                self.conn.send(("started",))
                self.started = True
            # Wait for the parent only when there is nothing to render.
            if not self.receive(0.0 if busy else None):
                return
            if perf.stream.done and perf.finished_after_changes():
                continue
            if perf.pending is not None or len(perf.ready) < perf.live_ahead:
                try:
                    perf.render_block(None)
                except _Superseded:
                    # Back to the block's start (its snapshot); the next block takes the change
                    # and goes back as far as it reaches.
                    _, _, state = perf.snapshots.pop()
                    perf.stream.restore(state)
                    self.aborted += 1
                self.catch_up()
            if self.stopping:
                return

    def receive(self, timeout: float | None, in_block: bool = False) -> bool:
        """Apply every message that arrived (waiting up to ``timeout`` for the first; None:
        until one comes); False once the parent said stop or went away. Changes apply at once
        (they only drop frames and mark where to go back to); the parent's position is applied
        between blocks (:meth:`catch_up`), never inside one."""
        perf = self.perf
        while self.conn.poll(timeout):
            timeout = 0.0
            try:
                msg = self.conn.recv()
            except EOFError:
                self.stopping = True
                break
            kind = msg[0]
            if kind == "set":
                _, t, ch, cc, v, gen = msg
                perf.set_controller(ch, cc, v, t)
                self.gen = gen
                k = perf.frame
                while k in perf.ready:
                    k += 1
                self.sent = min(self.sent, k)
            elif kind == "pulled":
                self.pulled = max(self.pulled, msg[1])
            elif kind == "stop":
                self.stopping = True
                break
        if not in_block:
            self.catch_up()
        return not self.stopping

    def catch_up(self) -> None:
        """Play (drop) the frames the parent has played."""
        perf = self.perf
        self.catching_up = True
        try:
            while perf.frame < self.pulled:
                perf.next_frame()  # ready: the parent played it (a block is rendered if not)
        finally:
            self.catching_up = False
        self.sent = max(self.sent, perf.frame)

    def send_frames(self) -> None:
        perf = self.perf
        k = self.sent = max(self.sent, perf.frame)
        while k in perf.ready:
            k += 1
        if k == self.sent:
            return
        poses = [perf.ready[i] for i in range(self.sent, k)]
        roots = np.stack([np.stack([p[0] for p in pose]) for pose in poses])
        rots = np.stack([np.stack([p[1] for p in pose]) for pose in poses])
        counters = (perf.renders, perf.blocks, perf.frames_rendered, perf.frames_rerendered, self.aborted)
        self.conn.send(("frames", self.gen, self.sent, roots, rots, counters))
        self.sent = k


def _child_error(msg: tuple) -> BaseException:
    """The exception the parent raises for the child's ``("error", ...)`` message."""
    _, is_gdance, name, message = msg
    return GdanceError(message) if is_gdance else RuntimeError(f"the render process failed: {name}: {message}")


class RenderProcess:
    """The parent's end of a performance rendered in a child process (module docstring).

    Owned by a :class:`~engine.live.performance.Performance` (``perf``): frames arrive in
    ``perf.ready``; ``perf``'s own stream only maps times to frames here.
    """

    def __init__(self, perf):
        self.perf = perf
        self.gen = 0
        self.reaches: list[tuple[int, int]] = []  # (gen, first timeline frame) of invalidating changes
        self.proc = None
        self.conn = None
        self.error: BaseException | None = None
        self.error_raised = False
        self._started = False

    def start(self, wait: bool = True) -> None:
        perf = self.perf
        path = getattr(perf.corpus, "source", None)
        if not path or not os.path.exists(str(path)):
            raise GdanceError("rendering in a process needs a corpus file (this corpus was built in memory)")
        ctx = multiprocessing.get_context("spawn")  # fork would copy torch's and the loop's threads
        parent, child = ctx.Pipe()
        # The child builds the same kind of Performance: the class travels by reference (its
        # module is imported in the child), so this module, used by that class, needs no import of it.
        spec = {"performance": type(perf), "program": perf.program, "corpus": str(path), "seed": perf.seed, "duration": perf.duration,
                "block": perf.block, "control_delay": perf.control_delay, "live_ahead": perf.live_ahead,
                "changes": list(perf.timeline), "frame": perf.frame, "gen": self.gen}
        self.proc = ctx.Process(target=_serve, args=(child, spec), name="gdance-render", daemon=True)
        self.proc.start()
        child.close()
        self.conn = parent
        perf.ready.clear()  # the child sends every frame from the next one on
        if wait:
            end = _time.monotonic() + START_TIMEOUT_S
            try:
                while not self._started:
                    if _time.monotonic() > end:
                        raise GdanceError(f"the render process did not start within {START_TIMEOUT_S:g} s")
                    self.receive(0.5)
                    if not self._started and not self.proc.is_alive():
                        self.receive(0.0)
                        self._died()
            except BaseException:
                self.stop()  # joined (or killed): no child left behind
                raise

    def change(self, t: float, channel: int, cc: int, value: int, first: int | None) -> None:
        """Send a change the parent has set (``first``: the first timeline frame it
        invalidated, None if it changed nothing)."""
        self.gen += 1
        if first is not None:
            self.reaches.append((self.gen, first))
        self._send(("set", t, channel, cc, value, self.gen))

    def pulled(self, k: int) -> None:
        self._send(("pulled", k))

    def _send(self, msg) -> None:
        try:
            self.conn.send(msg)
        except (OSError, EOFError):
            self._died()

    def receive(self, timeout: float = 0.0) -> None:
        """File every message that arrived (waiting up to ``timeout`` s for the first)."""
        perf = self.perf
        try:
            while self.conn.poll(timeout):
                timeout = 0.0
                msg = self.conn.recv()
                kind = msg[0]
                if kind == "frames":
                    _, gen, k0, roots, rots, counters = msg
                    (perf.renders, perf.blocks, perf.frames_rendered, perf.frames_rerendered,
                     perf.superseded) = counters
                    later = [first for g, first in self.reaches if g > gen]
                    reach = min(later) if later else None
                    for i in range(roots.shape[0]):
                        k = k0 + i
                        if k < perf.frame or (reach is not None and perf.last_timeline_frame(k) >= reach):
                            continue
                        perf.ready[k] = [(roots[i, d], rots[i, d]) for d in range(roots.shape[1])]
                    # Changes the child has read no longer decide about frames in flight.
                    self.reaches = [(g, f) for g, f in self.reaches if g > gen]
                elif kind == "started":
                    self._started = True
                elif kind == "error":
                    self.error = _child_error(msg)
                    self._raise()
        except (OSError, EOFError):
            self._died()

    def _died(self) -> None:
        if self.error is None:
            # The pipe broke: the child's last words, if it sent any, say why.
            try:
                while self.conn.poll(1.0):
                    msg = self.conn.recv()
                    if msg[0] == "error":
                        self.error = _child_error(msg)
                        break
            except (OSError, EOFError):
                pass
        if self.error is None:
            if self.proc is not None:
                self.proc.join(1.0)
            code = self.proc.exitcode if self.proc is not None else None
            self.error = RuntimeError(f"the render process stopped (exit code {code})")
        self._raise()

    def _raise(self) -> None:
        self.error_raised = True
        raise self.error

    def wait_for(self, k: int) -> None:
        """Receive until output frame ``k`` is ready (raises if the child failed or died)."""
        perf = self.perf
        while k not in perf.ready:
            if self.error is not None:
                self._raise()
            self.receive(0.5)
            if k not in perf.ready and not self.proc.is_alive():
                self.receive(0.0)
                self._died()

    def stop(self) -> None:
        """Ask the child to stop and wait for it (a few seconds at most, then it is killed)."""
        if self.proc is None:
            return
        try:
            self.conn.send(("stop",))
        except (OSError, EOFError):
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()
        self.proc = None
