"""Frames out over OSC (engine.live.osc): the encoding is python-osc's, and a short live run received
by a python-osc server on loopback matches the take's BVH, frame by frame."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import ThreadingOSCUDPServer

from corpus import fk, quat, read_bvh
from corpus.fk import figure_height
from engine.live import loop as live
from engine.live.osc import (
    FrameEncoder,
    OscFrameSender,
    parse_host_port,
    pos_address,
    rot_address,
    world_transforms,
)
from engine.rendering.output import read_dancers_bvh

DATA = Path(__file__).parent / "data" / "cmu_salsa"


@pytest.fixture(scope="module")
def takes():
    return [read_bvh(DATA / f"61_{k}_scaled.bvh", fps=60).slice(0, 300) for k in ("01", "05")]


def _python_osc_bundle(frame, t, poses_world) -> bytes:
    """The same frame built with python-osc's own builders, argument by argument."""
    b = OscBundleBuilder(IMMEDIATELY)
    m = OscMessageBuilder("/gdance/frame")
    for v, tag in ((frame, "i"), (t, "f"), (len(poses_world), "i")):
        m.add_arg(v, tag)
    b.add_content(m.build())
    for d, (p, g) in enumerate(poses_world):
        for address, values in ((pos_address(d), p), (rot_address(d), g)):
            m = OscMessageBuilder(address)
            for v in np.asarray(values, np.float32).ravel().tolist():
                m.add_arg(v, "f")
            b.add_content(m.build())
    return b.build().dgram


def test_encoding_is_byte_identical_to_python_osc_builders(takes):
    skels = [m.skeleton for m in takes]
    enc = FrameEncoder(skels)
    poses = [(m.root_positions[40], m.rotations[40]) for m in takes]
    world = [world_transforms(sk, r, q) for sk, (r, q) in zip(skels, poses)]
    dgram = enc.encode_pose(40, 40 / 60, poses)
    assert dgram == _python_osc_bundle(40, 40 / 60, world)
    assert len(dgram) == enc.datagram_size
    # and python-osc parses it back to the FK of each dancer
    bundle = OscBundle(dgram)
    msgs = list(bundle)
    assert [m.address for m in msgs] == ["/gdance/frame", "/mocap/0/joint/pos_world", "/mocap/0/joint/rot_world",
                                         "/mocap/1/joint/pos_world", "/mocap/1/joint/rot_world"]
    assert msgs[0].params[0] == 40 and msgs[0].params[2] == 2
    j = skels[0].num_joints
    np.testing.assert_array_equal(np.array(msgs[1].params, np.float32).reshape(j, 3), world[0][0])
    np.testing.assert_array_equal(np.array(msgs[4].params, np.float32).reshape(j, 4), world[1][1])


def test_stage_fk_equals_each_dancers_own_fk(takes):
    enc = FrameEncoder([m.skeleton for m in takes])
    poses = [(m.root_positions[123], m.rotations[123]) for m in takes]
    pos, rot = enc.world(poses)
    for m, p, g in zip(takes, pos, rot):
        p0, g0 = fk.forward_kinematics(m.skeleton.parents, m.rotations[123], m.skeleton.offsets, m.root_positions[123])
        assert np.array_equal(p, p0) and np.array_equal(g, g0)


def test_parse_host_port():
    assert parse_host_port("10.0.0.5:7000") == ("10.0.0.5", 7000)
    assert parse_host_port("studio.local") == ("studio.local", 9004)
    assert parse_host_port(":8000") == ("127.0.0.1", 8000)
    assert parse_host_port("[::1]:9") == ("::1", 9)
    assert parse_host_port("[::1]") == ("::1", 9004)
    for bad in ("host:port", "h:0", "h:70000", "[::1", "[::1]x"):
        with pytest.raises(ValueError):
            parse_host_port(bad)


class _Recorder(Dispatcher):
    """Keeps every datagram (to check one bundle per frame) and dispatches it as usual."""

    def __init__(self):
        super().__init__()
        self.packets: list[bytes] = []
        self.lock = threading.Lock()

    def call_handlers_for_packet(self, data, client_address):
        with self.lock:
            self.packets.append(bytes(data))
        return super().call_handlers_for_packet(data, client_address)


def test_a_live_run_streams_every_frame_and_matches_the_take(tmp_path: Path, takes):
    disp = _Recorder()
    frames_seen: list[tuple] = []
    disp.map("/gdance/frame", lambda address, *args: frames_seen.append(args))
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), disp)  # an ephemeral port
    port = server.server_address[1]
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        src = live.ReplaySource(takes[0], start=8)
        # a turn from the first frame, so the world transforms are not just the recording's
        script = {0: [(0xB0, 2, 100)], 12: [(0xB0, 1, 20)]}

        class Script:
            name = "script"

            def drain(self, t):
                return script.pop(int(round(t * 60)), [])

        res = live.run_live(src, duration=0.5, midi_in=Script(), osc_out=("127.0.0.1", port),
                            take_path=tmp_path / "take.bvh", status=False)
        deadline = 50
        while len(disp.packets) < res.frames and deadline:
            threading.Event().wait(0.05)
            deadline -= 1
    finally:
        server.shutdown()
        server.server_close()
    assert res.frames == 30 and res.osc_sent == 30 and res.osc_errors == 0
    assert len(disp.packets) == 30  # one datagram per frame ...
    bundles = [OscBundle(p) for p in disp.packets]
    assert all(b.num_contents == 3 for b in bundles)  # ... each a bundle: frame, pos_world, rot_world
    got = sorted(bundles, key=lambda b: b.content(0).params[0])
    assert [b.content(0).params[0] for b in got] == list(range(30))
    np.testing.assert_allclose([b.content(0).params[1] for b in got], np.arange(30) / 60, atol=1e-6)
    assert sorted(a[0] for a in frames_seen) == list(range(30))  # the dispatcher saw them too

    # Content against the written take: FK of the BVH's frames.
    dancer = read_dancers_bvh(tmp_path / "take.bvh")["dancer"]
    assert dancer.num_frames == 30
    pos_bvh, rot_bvh = fk.forward_kinematics(dancer.skeleton.parents, dancer.rotations.astype(np.float64),
                                             dancer.skeleton.offsets.astype(np.float64),
                                             dancer.root_positions.astype(np.float64))
    j = dancer.skeleton.num_joints
    pos_osc = np.stack([np.array(b.content(1).params).reshape(j, 3) for b in got])
    rot_osc = np.stack([np.array(b.content(2).params).reshape(j, 4) for b in got])
    h = figure_height(dancer.skeleton)
    assert np.abs(pos_osc - pos_bvh).max() < 1e-4 * h  # BVH text keeps 6 decimals
    angle = np.degrees(quat.angle_between(rot_osc, rot_bvh))
    assert angle.max() < 1e-3
    # the turn really is in the stream: the root is not where the recording had it
    assert np.abs(pos_osc[:, 0, [0, 2]] - takes[0].root_positions[8:38, [0, 2]]).max() > 0.1 * h


def test_unreachable_destination_is_counted_not_raised(takes):
    with OscFrameSender("127.0.0.1", 9, [takes[0].skeleton]) as s:  # discard port: nobody listens
        for k in range(5):
            s.send_frame(k, k / 60, [(takes[0].root_positions[k], takes[0].rotations[k])])
        assert s.sent + s.send_errors == 5
