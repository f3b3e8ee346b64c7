"""Frames out over OSC: one bundle per frame with every joint's world position and rotation.

Each frame is one UDP datagram, an OSC 1.0 bundle (time tag "immediately") holding:

* ``/gdance/frame`` ``i f i``: frame index (int32), score time in seconds (float32), number of
  dancers (int32);
* then per dancer ``d`` = 0, 1, ... (in the score's order):

  - ``/mocap/<d>/joint/pos_world`` with ``3 J`` float32 arguments: ``x0 y0 z0 x1 y1 z1 ...``,
    the world position of every joint in skeleton order (the file's joint order, root first),
    in the BVH's units;
  - ``/mocap/<d>/joint/rot_world`` with ``4 J`` float32 arguments: ``w0 x0 y0 z0 w1 ...``, the
    world rotation of every joint as a unit quaternion (w first).

These are the addresses and the default port (9004) of the paper author's interactive tools, so
visualizers written for them receive the stream unchanged. World transforms come from
:func:`corpus.fk.forward_kinematics`. docs/live.md shows how Max/MSP, TouchDesigner and Unity read it.

Encoding: the float payload is written with numpy (``astype('>f4').tobytes()``) into templates
whose address and type-tag strings are encoded once per skeleton; the bytes are exactly what
python-osc's ``OscMessageBuilder`` / ``OscBundleBuilder`` produce (tests/test_osc.py checks that),
but building a 2-dancer frame with those builders costs about 2.6 ms of Python per frame, more
than half the frame budget, where this costs about 0.004 ms (forward kinematics is then the
cost of a frame: about 1 ms for any number of dancers, see :meth:`FrameEncoder.world`). The
datagram goes out through python-osc's :class:`~pythonosc.udp_client.UDPClient` (non-blocking
UDP); a send that fails (no route, full buffer) is counted in :attr:`OscFrameSender.send_errors`,
never raised.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

from corpus.fk import forward_kinematics
from corpus.motion import Skeleton

__all__ = ["DEFAULT_PORT", "FRAME_ADDRESS", "pos_address", "rot_address", "osc_string", "encode_message",
           "encode_bundle", "FrameEncoder", "OscFrameSender", "parse_host_port", "world_transforms"]

#: Default UDP port, that of the paper author's tools.
DEFAULT_PORT = 9004
FRAME_ADDRESS = "/gdance/frame"
#: Largest UDP payload over IPv4.
MAX_DATAGRAM = 65507
_IMMEDIATELY = b"\x00\x00\x00\x00\x00\x00\x00\x01"


def pos_address(dancer: int) -> str:
    return f"/mocap/{dancer}/joint/pos_world"


def rot_address(dancer: int) -> str:
    return f"/mocap/{dancer}/joint/rot_world"


def osc_string(s: str) -> bytes:
    """An OSC string: ASCII, NUL-terminated, padded with NULs to a multiple of 4 bytes."""
    b = s.encode("ascii") + b"\x00"
    return b + b"\x00" * (-len(b) % 4)


def encode_message(address: str, typetags: str, payload: bytes) -> bytes:
    """An OSC message: address, ``","+typetags``, then the already big-endian ``payload``."""
    return osc_string(address) + osc_string("," + typetags) + payload


def encode_bundle(messages: Sequence[bytes]) -> bytes:
    """An OSC bundle with time tag "immediately" holding ``messages`` (each an encoded message)."""
    parts = [b"#bundle\x00", _IMMEDIATELY]
    for m in messages:
        parts.append(struct.pack(">i", len(m)))
        parts.append(m)
    return b"".join(parts)


def world_transforms(skeleton: Skeleton, root_position: np.ndarray, rotations: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(J, 3)`` and world rotations ``(J, 4)`` (w, x, y, z) of one pose.

    ``root_position``: ``(3,)``; ``rotations``: ``(J, 4)`` local unit quaternions.
    """
    return forward_kinematics(skeleton.parents, np.asarray(rotations), skeleton.offsets,
                              np.asarray(root_position))


class FrameEncoder:
    """Encodes frames of fixed skeletons into bundle datagrams (module docstring layout).

    ``skeletons``: one per dancer, in dancer order (``/mocap/0`` is the first).
    """

    def __init__(self, skeletons: Sequence[Skeleton]):
        self.skeletons = list(skeletons)
        self._heads = []
        size = 16 + 4 + len(encode_message(FRAME_ADDRESS, "ifi", b"\x00" * 12))
        for d, sk in enumerate(self.skeletons):
            j = sk.num_joints
            ph = osc_string(pos_address(d)) + osc_string("," + "f" * (3 * j))
            rh = osc_string(rot_address(d)) + osc_string("," + "f" * (4 * j))
            self._heads.append((struct.pack(">i", len(ph) + 12 * j) + ph, struct.pack(">i", len(rh) + 16 * j) + rh))
            size += 8 + len(ph) + len(rh) + 28 * j
        if size > MAX_DATAGRAM:
            raise ValueError(f"a frame of {len(self.skeletons)} dancers would be {size} bytes, more than one "
                             f"UDP datagram ({MAX_DATAGRAM})")
        self.datagram_size = size
        self._frame_head = b"#bundle\x00" + _IMMEDIATELY
        self._frame_msg_head = osc_string(FRAME_ADDRESS) + osc_string(",ifi")

    def encode(self, frame_index: int, score_time: float, positions: Sequence[np.ndarray],
               world_rotations: Sequence[np.ndarray]) -> bytes:
        """The datagram of one frame. ``positions[d]``: ``(J_d, 3)``; ``world_rotations[d]``: ``(J_d, 4)``."""
        fm = self._frame_msg_head + struct.pack(">ifi", int(frame_index), float(score_time), len(self.skeletons))
        parts = [self._frame_head, struct.pack(">i", len(fm)), fm]
        for (ph, rh), p, r in zip(self._heads, positions, world_rotations):
            parts += [ph, np.asarray(p, dtype=">f4").tobytes(), rh, np.asarray(r, dtype=">f4").tobytes()]
        return b"".join(parts)

    def encode_pose(self, frame_index: int, score_time: float,
                    poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> bytes:
        """Like :meth:`encode` from local poses ``[(root_position (3,), rotations (J, 4)), ...]``."""
        pos, rot = self.world(poses)
        return self.encode(frame_index, score_time, pos, rot)

    def world(self, poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """World positions ``(J_d, 3)`` and rotations ``(J_d, 4)`` of every dancer's pose.

        One :func:`corpus.fk.forward_kinematics` call for all dancers: they hang under a static
        identity root, each dancer's root translated by its root position. FK of a single pose
        costs per tree level, not per joint, so one call for the whole stage is as cheap as one
        for a dancer; the identity root changes no value (1 * q and 0 + p are exact).
        """
        if not hasattr(self, "_stage"):
            self._build_stage()
        parents, trans, rots, bases = self._stage
        for (b, j), (root, local) in zip(bases, poses):
            trans[b] = root
            rots[b:b + j] = local
        p, g = forward_kinematics(parents, rots, trans)
        return [p[b:b + j] for b, j in bases], [g[b:b + j] for b, j in bases]

    def _build_stage(self) -> None:
        parents = [-1]
        offsets = [np.zeros((1, 3), np.float32)]
        bases = []
        for sk in self.skeletons:
            b = len(parents)
            bases.append((b, sk.num_joints))
            parents += [0] + [b + int(p) for p in sk.parents[1:]]
            offsets.append(sk.offsets)
        trans = np.concatenate(offsets).astype(np.float32)
        rots = np.zeros((trans.shape[0], 4), np.float32)
        rots[:, 0] = 1.0
        self._stage = (np.array(parents), trans, rots, bases)


class _Datagram:
    """What python-osc's ``UDPClient.send`` reads from a message or bundle: its bytes."""

    __slots__ = ("dgram",)

    def __init__(self, dgram: bytes):
        self.dgram = dgram

    @property
    def size(self) -> int:
        return len(self.dgram)


class OscFrameSender:
    """Sends one bundle per frame to ``host:port`` over UDP.

    ``skeletons``: one per dancer. :meth:`send_frame` takes local poses and does the forward
    kinematics. Counts ``sent`` datagrams and ``send_errors``.
    """

    def __init__(self, host: str, port: int, skeletons: Sequence[Skeleton]):
        from pythonosc.udp_client import UDPClient

        self.host, self.port = host, int(port)
        self.encoder = FrameEncoder(skeletons)
        self.client = UDPClient(host, self.port)
        self.sent = 0
        self.send_errors = 0

    def send_frame(self, frame_index: int, score_time: float,
                   poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> bool:
        """Send frame ``frame_index`` at ``score_time``; ``poses[d] = (root_position (3,), rotations (J, 4))``.

        Returns False (and counts it) when the datagram could not be sent.
        """
        dgram = self.encoder.encode_pose(frame_index, score_time, poses)
        try:
            self.client.send(_Datagram(dgram))
        except OSError:  # BlockingIOError (buffer full), ECONNREFUSED from an earlier ICMP, no route
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> "OscFrameSender":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def parse_host_port(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST``, ``:PORT`` or ``[IPv6]:PORT`` -> ``(host, port)``.

    The host defaults to ``127.0.0.1`` and the port to :data:`DEFAULT_PORT`. Raises
    ``ValueError`` with a message naming the bad part.
    """
    text = text.strip()
    host, port = text, None
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise ValueError(f"unclosed '[' in {text!r}")
        host, rest = text[1:end], text[end + 1:]
        if rest:
            if not rest.startswith(":"):
                raise ValueError(f"expected ':PORT' after ']' in {text!r}")
            port = rest[1:]
    elif text.count(":") == 1:
        host, port = text.split(":")
    host = host or "127.0.0.1"
    if port is None or port == "":
        return host, default_port
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"port must be a number, got {port!r}") from None
    if not 1 <= p <= 65535:
        raise ValueError(f"port must be 1..65535, got {p}")
    return host, p
