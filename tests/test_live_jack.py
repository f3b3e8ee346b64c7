"""``gdance live`` with a real MIDI port: JACK (dummy driver) + python-rtmidi's UNIX_JACK API.

This machine has no ALSA sequencer; a JACK server gives real ports; see CONTRIBUTING.md.
`source .ci/jack.sh` installs and starts one (server ``gdance``) and exports
``JACK_DEFAULT_SERVER`` / ``MIDO_BACKEND``. Without a reachable server these tests are skipped
with a message, unless ``GDANCE_REQUIRE_JACK=1`` (CI), where that is a failure.

The end-to-end test starts ``gdance live ... --virtual`` as a subprocess, sends a controller
sweep from another process through JACK, and checks the recording, that the bound parameter
moved the frames, and that rendering the recorded ``.mid`` offline gives the live take's bytes.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from corpus import read_bvh
from engine.rendering.controllers import ControllerTimeline, read_midi_file, write_midi_file

pytestmark = pytest.mark.jack

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "tests" / "data" / "cmu_salsa" / "61_01_scaled.bvh"

#: What plays. None: the test source (a real take replayed, speed and turn on ch 1 cc 1 / cc 2).
#: Once the renderer provides engine.rendering.offline.make_live_source, set this to a score with MIDI
#: bindings (e.g. ROOT / "scores" / "live.gds") -- the one line to change.
SCORE: Path | None = ROOT / "tests" / "data" / "live.gds"


def live_source_args() -> list[str]:
    """Arguments of `gdance live` naming what to play."""
    return [str(SCORE)] if SCORE else ["--replay-bvh", str(TAKE), "--replay-fps", "60", "--replay-start", "8"]


def offline_render_args(mid: Path, out: Path) -> list[str]:
    """The offline render of a recorded take: `gdance render SCORE --midi-file take.mid --duration T`
    (the take's length: without it the score's whole duration is rendered)."""
    if SCORE:
        seconds = read_midi_file(mid).duration
        return ["render", str(SCORE), "--midi-file", str(mid), "--duration", repr(seconds), "-o", str(out)]
    return ["live", *live_source_args(), "--offline", "--midi-file", str(mid), "-o", str(out)]


def _jack_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("JACK_DEFAULT_SERVER", "gdance")
    if "UNIX_JACK" not in env.get("MIDO_BACKEND", ""):
        env["MIDO_BACKEND"] = "mido.backends.rtmidi/UNIX_JACK"
    env["JACK_NO_START_SERVER"] = "1"  # never let a client start a server of its own
    return env


@pytest.fixture(scope="module")
def jack_env() -> dict[str, str]:
    env = _jack_env()
    probe = "import rtmidi; rtmidi.MidiOut(rtmidi.API_UNIX_JACK, name='gdance-probe').delete()"
    r = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        why = (f"no JACK server {env['JACK_DEFAULT_SERVER']!r} reachable (`source .ci/jack.sh` starts one): "
               f"{r.stderr.strip().splitlines()[-1] if r.stderr.strip() else 'rtmidi failed'}")
        if os.environ.get("GDANCE_REQUIRE_JACK", "") == "1":
            pytest.fail(f"GDANCE_REQUIRE_JACK=1 but {why}", pytrace=False)
        pytest.skip(why + "; set GDANCE_REQUIRE_JACK=1 to make this a failure")
    return env


class Lines:
    """A subprocess whose stdout a thread reads line by line (a pipe's buffering would hide
    lines from select()), so a test can wait for a line and still get the whole output."""

    def __init__(self, argv: list[str], env: dict[str, str], cwd: Path | None = None):
        self.proc = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            if line is None:
                break
            self.seen.append(line)
            m = re.search(pattern, line)
            if m:
                return m
        self.proc.kill()
        raise AssertionError(f"no line matching {pattern!r}; stdout: {''.join(self.seen)}\n"
                             f"stderr: {self.proc.stderr.read()}")

    def finish(self, timeout: float) -> tuple[int, str, str]:
        """Wait for the exit; returns (exit status, all of stdout, stderr)."""
        rc = self.proc.wait(timeout=timeout)
        self._thread.join(timeout)
        while True:
            line = self.lines.get()
            if line is None:
                break
            self.seen.append(line)
        return rc, "".join(self.seen), self.proc.stderr.read()


#: Another process: waits for the port, sends a sweep of one controller, then one unbound
#: controller, one note and one malformed message (raw bytes through python-rtmidi).
SENDER = r"""
import json, sys, time
import mido, rtmidi
port_part, ch, cc, uch, ucc = sys.argv[1], *map(int, sys.argv[2:6])
end = time.monotonic() + 20
while True:
    names = [n for n in mido.get_output_names() if port_part in n]
    if names or time.monotonic() > end:
        break
    time.sleep(0.05)
out = mido.open_output(names[0])
sweep = list(range(0, 128, 2)) + list(range(127, -1, -3))
for v in sweep:
    out.send(mido.Message("control_change", channel=ch - 1, control=cc, value=v))
    time.sleep(0.004)
out.send(mido.Message("control_change", channel=uch - 1, control=ucc, value=5))
out.send(mido.Message("note_on", channel=0, note=60, velocity=100))
raw = rtmidi.MidiOut(rtmidi.API_UNIX_JACK, name="gdance-test-raw")
raw.open_port([i for i, n in enumerate(raw.get_ports()) if port_part in n][0])
raw.send_message([0xB0, 200, 5])  # a data byte above 127: no MIDI message
time.sleep(0.3)
print(json.dumps({"port": names[0], "sweep": sweep}))
"""


def _frames(path: Path) -> np.ndarray:
    m = read_bvh(path)
    return np.concatenate([m.root_positions, m.rotations.reshape(m.num_frames, -1)], axis=1)


def test_live_take_with_controller_sweep_records_and_replays_exactly(tmp_path: Path, gdance_cmd, jack_env):
    port = f"gdance-test-{os.getpid()}"
    take, mid = tmp_path / "take.bvh", tmp_path / "take.mid"
    proc = Lines([*gdance_cmd, "live", *live_source_args(), "--midi-in", port, "--virtual", "--duration", "3",
                  "-o", str(take), "--record", str(mid)], env=jack_env, cwd=tmp_path)
    started = proc.wait_for(r"started .*fps.*listening to (.*)\)", timeout=60)
    bound = [(int(c), int(n)) for c, n in re.findall(r"ch (\d+) cc (\d+)", started.group(1))]
    assert bound, "the source binds no controller"
    ch, cc = bound[0]
    unbound = next((c, n) for c in range(16, 0, -1) for n in range(119, -1, -1) if (c, n) not in bound)
    sender = subprocess.run([sys.executable, "-c", SENDER, port, str(ch), str(cc), *map(str, unbound)],
                            env=jack_env, capture_output=True, text=True, timeout=60)
    assert sender.returncode == 0, sender.stderr
    sweep = json.loads(sender.stdout)["sweep"]
    rc, out, err = proc.finish(timeout=60)
    assert rc == 0, err
    assert "Traceback" not in err
    summary = re.search(r"MIDI: (\d+) applied, (\d+) unbound, (\d+) other, (\d+) malformed", out)
    assert summary, out
    assert [int(x) for x in summary.groups()] == [len(sweep), 1, 1, 1]
    assert "stopped by duration" in out

    # The .mid holds the changes that took effect: per frame the last value of the controller
    # (messages of one frame are coalesced), in order, at frame times.
    fps = read_bvh(take).fps
    recorded = read_midi_file(mid, fps=fps)
    counts = recorded.counts
    mine = [(t, v) for t, c, n, v in recorded if (c, n) == (ch, cc)]
    values = [v for _, v in mine]
    assert counts.applied == len(mine) and 1 <= len(mine) <= len(sweep)
    assert recorded.duration == pytest.approx(3.0)
    rest = iter(sweep)
    assert all(v in rest for v in values) and values[-1] == sweep[-1]  # a subsequence, ending as the sweep
    times = np.array([t for t, _ in mine])
    np.testing.assert_array_equal(times, np.round(times * fps) / fps)  # exactly frame index / fps
    assert np.unique(times).size == times.size  # one change per frame

    # The bound parameter changed the motion: identical to a render without controllers up to
    # the first message, different after it.
    still = tmp_path / "still.mid"
    write_midi_file(still, ControllerTimeline(duration=recorded.duration), fps)
    base = tmp_path / "base.bvh"
    r = subprocess.run([*gdance_cmd, *offline_render_args(still, base)], env=jack_env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    a, b = _frames(take), _frames(base)
    assert a.shape == b.shape
    first = int(round(mine[0][0] * fps))
    assert np.array_equal(a[:first], b[:first])
    assert np.abs(a[first + 2:] - b[first + 2:]).max() > 1e-2

    # Offline replay of the recording: byte-identical to the live take.
    replay = tmp_path / "replay.bvh"
    r = subprocess.run([*gdance_cmd, *offline_render_args(mid, replay)], env=jack_env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert replay.read_bytes() == take.read_bytes()

    # Played again in real time from the recording (the render thread re-rendering after each
    # change while the loop plays): the same bytes again.
    again = tmp_path / "again.bvh"
    r = subprocess.run([*gdance_cmd, "live", *live_source_args(), "--midi-file", str(mid), "--duration", "3", "-o", str(again),
                        "--no-status"], env=jack_env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "stopped by" in r.stdout and f"{len(mine)} applied" in r.stdout
    assert again.read_bytes() == take.read_bytes()


def test_missing_port_is_a_clear_error_listing_the_ports(tmp_path: Path, gdance_cmd, jack_env, monkeypatch):
    import mido

    for var in ("JACK_DEFAULT_SERVER", "JACK_NO_START_SERVER"):  # this process opens a JACK port too
        monkeypatch.setenv(var, jack_env[var])
    backend = mido.Backend("mido.backends.rtmidi/UNIX_JACK")
    keyboard = f"gdance-test-keys-{os.getpid()}"
    with backend.open_output(keyboard, virtual=True, client_name="gdance-test-src"):  # a port to list
        r = subprocess.run([*gdance_cmd, "live", *live_source_args(), "--midi-in", "no-such-controller"],
                           env=jack_env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
        listing = subprocess.run([*gdance_cmd, "midi", "list"], env=jack_env, capture_output=True, text=True,
                                 timeout=60)
    assert r.returncode == 1
    assert "no MIDI input port matches 'no-such-controller'" in r.stderr
    assert "available input ports:" in r.stderr and keyboard in r.stderr
    assert "Traceback" not in r.stderr
    assert listing.returncode == 0 and "UNIX_JACK" in listing.stdout and keyboard in listing.stdout


def test_midi_learn_prints_controllers_as_they_move_until_ctrl_c(gdance_cmd, jack_env):
    port = f"gdance-learn-{os.getpid()}"
    proc = Lines([*gdance_cmd, "midi", "learn", "--midi-in", port, "--virtual", "--duration", "60"], env=jack_env)
    proc.wait_for(r"listening on", timeout=60)
    send = ("import mido, sys, time\n"
            "n = [x for x in mido.get_output_names() if sys.argv[1] in x][0]\n"
            "o = mido.open_output(n)\n"
            "o.send(mido.Message('control_change', channel=2, control=74, value=99))\n"
            "o.send(mido.Message('control_change', channel=0, control=1, value=0))\n"
            "time.sleep(0.3)\n")
    s = subprocess.run([sys.executable, "-c", send, port], env=jack_env, capture_output=True, text=True, timeout=60)
    assert s.returncode == 0, s.stderr
    proc.wait_for(r"ch\s+3\s+cc\s+74\s+value\s+99\s+score: midi cc 74 ch 3", timeout=30)
    proc.wait_for(r"ch\s+1\s+cc\s+1\s+value\s+0\b", timeout=30)
    proc.proc.send_signal(signal.SIGINT)
    rc, _, err = proc.finish(timeout=60)
    assert rc == 0, err
    assert "Traceback" not in err and "2 messages: 2 applied" in err


#: Another process: a burst of RATE messages a second for SECONDS on one controller (groups of
#: 10 every 5 ms, values stepping so nearly every frame sees a new one).
BURST = r"""
import json, sys, time
import mido
port_part, ch, cc, rate, seconds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
end = time.monotonic() + 20
while True:
    names = [n for n in mido.get_output_names() if port_part in n]
    if names or time.monotonic() > end:
        break
    time.sleep(0.05)
out = mido.open_output(names[0])
n, group = int(rate * seconds), 10
t0 = time.monotonic()
for i in range(0, n, group):
    time.sleep(max(0.0, t0 + i / rate - time.monotonic()))
    for j in range(i, min(i + group, n)):
        out.send(mido.Message("control_change", channel=ch - 1, control=cc, value=(7 * j) % 128))
took = time.monotonic() - t0
time.sleep(0.3)
print(json.dumps({"sent": n, "seconds": took}))
"""


def test_a_burst_of_2000_controller_messages_a_second_re_renders_at_most_once_a_frame(tmp_path: Path, gdance_cmd,
                                                                                     jack_env):
    port = f"gdance-burst-{os.getpid()}"
    take, mid = tmp_path / "take.bvh", tmp_path / "take.mid"
    proc = Lines([*gdance_cmd, "live", *live_source_args(), "--midi-in", port, "--virtual", "--duration", "6",
                  "-o", str(take), "--record", str(mid), "--no-status"], env=jack_env, cwd=tmp_path)
    started = proc.wait_for(r"started .*fps.*listening to (.*)\)", timeout=60)
    ch, cc = [(int(c), int(n)) for c, n in re.findall(r"ch (\d+) cc (\d+)", started.group(1))][0]
    sender = subprocess.run([sys.executable, "-c", BURST, port, str(ch), str(cc), "2000", "3"], env=jack_env,
                            capture_output=True, text=True, timeout=60)
    assert sender.returncode == 0, sender.stderr
    sent = json.loads(sender.stdout)
    assert sent["sent"] == 6000 and sent["seconds"] < 3.5, sent  # the burst was one: 2,000 a second
    rc, out, err = proc.finish(timeout=180)
    assert rc == 0 and "Traceback" not in err, err
    summary = re.search(r"MIDI: (\d+) applied.*\((\d+) applied ones superseded within a frame\).*; (\d+) re-renders",
                        out)
    assert summary, out
    applied, superseded, rerenders = map(int, summary.groups())
    # Every message that arrived is counted; JACK drops the events of periods a client misses,
    # which a loaded machine makes happen (~7 % seen at load 10 on 2 cores).
    assert 5000 <= applied <= 6000
    # What took effect: one change per frame at most (the rest superseded within their frame) ...
    fps = read_bvh(take).fps
    changes = [t for t, c, n, _ in read_midi_file(mid, fps=fps) if (c, n) == (ch, cc)]
    frames = np.round(np.array(changes) * fps).astype(int)
    # (on a quiet machine the burst reaches ~150 frames; on a loaded one late frames drain more at once)
    assert np.unique(frames).size == frames.size and applied - superseded == len(changes)
    assert 1 <= len(changes) <= int(3.5 * fps)
    # ... and each re-rendered at most once: no more re-renders than frames that saw a change.
    assert 1 <= rerenders <= len(changes)
    # The take is still the offline render of what was recorded.
    replay = tmp_path / "replay.bvh"
    r = subprocess.run([*gdance_cmd, *offline_render_args(mid, replay)], env=jack_env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert replay.read_bytes() == take.read_bytes()
