"""The vectorized decimal parser of BVH frame blocks: float()'s bits or no answer at all."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

import corpus.bvh as bvh
from corpus.errors import BVHError
from corpus.numtext import parse_decimal_rows

TAKES = sorted((Path(__file__).resolve().parent / "data" / "cmu_salsa").glob("*.bvh"))


def _frame_block(raw: bytes) -> bytes:
    i = raw.index(b"Frame Time")
    return raw[raw.index(b"\n", i) + 1:]


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.parametrize("path", TAKES[:3], ids=lambda p: p.stem)
def test_real_takes_parse_to_loadtxts_bits(path):
    block = _frame_block(path.read_bytes())
    ref = np.loadtxt(io.BytesIO(block), dtype=np.float64, comments=None, ndmin=2)
    got = parse_decimal_rows(block, *ref.shape)
    assert got is not None and _same_bits(got, ref)


def test_read_bvh_gives_the_same_motion_with_and_without_the_fast_path(monkeypatch):
    fast = bvh.read_bvh(TAKES[0])
    monkeypatch.setattr(bvh, "parse_decimal_rows", lambda *a: None)
    slow = bvh.read_bvh(TAKES[0])
    assert np.array_equal(fast.rotations, slow.rotations) and np.array_equal(fast.root_positions, slow.root_positions)


def test_every_plain_decimal_gets_floats_bits():
    rng = np.random.default_rng(3)
    words = []
    for _ in range(60_000):
        nint, ndec = int(rng.integers(0, 8)), int(rng.integers(0, 8))
        if nint + ndec == 0:
            nint = 1
        digits = "".join(str(d) for d in rng.integers(0, 10, nint + ndec))
        word = digits[:nint] + "." + digits[nint:]
        words.append(str(rng.choice(["", "-", "+"], p=[0.5, 0.4, 0.1])) + word)
    seps = [" ", "  ", "\t", " \t "]
    lines = [seps[int(rng.integers(0, 4))].join(words[i:i + 60]) for i in range(0, len(words), 60)]
    text = ("\r\n".join(lines) + "\n\n").encode()
    got = parse_decimal_rows(text, len(lines), 60)
    assert got is not None and _same_bits(got.ravel(), np.array([float(w) for w in words]))
    assert np.signbit(parse_decimal_rows(b"-0.000 0.0\n", 1, 2)).ravel().tolist() == [True, False]


@pytest.mark.parametrize("text", [
    b"1 2.0\n3.0 4.0\n",            # a number without a point
    b"1.0 2.0\n3.0 4e0\n",          # an exponent
    b"1.0 nan\n3.0 4.0\n",
    b"1.0 2.0\n3.0\n4.0\n",         # a row split over two lines
    b"1.0 2.0 3.0\n4.0\n",
    b"1.0 2.0\n3.0 4.0\n5.0 6.0\n",  # more numbers than rows x cols
    b"1..0 2.0\n3.0 4.0\n",
    b"1.0.0 2.0\n3.0 4.0\n",
    b"1.0 -\n.2 3.0\n4.0 5.0\n",
    b"1.0 2.0-\n3.0 4.0\n",
    b"1.0 --2.0\n3.0 4.0\n",
    b"1.0 . \n3.0 4.0\n",
    b"1.0 12345678.0\n3.0 4.0\n",   # 8 digits before the point
    b"1.0 2.12345678\n3.0 4.0\n",   # 8 after it
    b"1.0 2.0\n3.0 4.0x\n",
])
def test_anything_else_is_left_to_the_general_parser(text):
    assert parse_decimal_rows(text, 2, 2) is None


def test_a_bad_row_deep_in_a_real_take_is_still_named_by_its_line(tmp_path):
    lines = TAKES[0].read_bytes().split(b"\n")
    motion = next(i for i, line in enumerate(lines) if line.strip() == b"MOTION")
    bad = motion + 3 + 1500  # frame 1501
    fields = lines[bad].split()
    fields[7] = fields[7].replace(b".", b".1.")
    lines[bad] = b" ".join(fields)
    path = tmp_path / "bad.bvh"
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(BVHError) as e:
        bvh.read_bvh(path)
    assert f":{bad + 1}" in str(e.value) and "not a number" in str(e.value)
