"""Whitespace-separated decimal numbers to float64, vectorized over the whole text.

BVH frame lines are plain decimals written with ``%f`` (``-12.345678``): a sign, digits, a
point, digits. For those, :func:`parse_decimal_rows` reads every number of a block at once
with numpy, from its decimal point: the 8 bytes on either side of each point are read as one
64-bit word each, the digits that run outwards from the point are found and turned into
integers eight at a time with SWAR multiplications (no loop over characters), and the value
is ``mantissa / 10**decimals`` -- one division of two exactly represented doubles (at most 14
digits), so the correctly rounded result: the same bits as ``float()`` and ``numpy.loadtxt``.
About 4x faster than ``numpy.loadtxt``, whose per-number conversion dominates reading a take.

Anything else -- a number without a point, exponents, ``nan``/``inf``, 8 or more digits on
one side of the point, any other character, a line whose count of numbers is not the row's
-- returns ``None``: the caller's general (slower) parser reads the block and names the bad
line.
"""

from __future__ import annotations

import numpy as np

__all__ = ["parse_decimal_rows"]

#: The bytes a frame block may hold: separators (space, tab, CR, LF), digits, point, signs.
_ALLOWED = b" \t\r\n0123456789.+-"
_MARGIN = b" " * 16
_U = np.uint64
_ZEROS = _U(0x3030303030303030)  # eight ASCII '0'
_ONES = _U(0x0101010101010101)
_HIGH = _U(0x8080808080808080)


def _digit_run(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For words of 8 ASCII bytes (every byte below 0x80): ``(run, unit)`` -- the count of digits
    at the start (lowest bytes) of each word, 0..8, and ``0x01`` in the byte after the run
    (0 where all eight bytes are digits)."""
    flags = v ^ _ZEROS
    flags += _U(0x7676767676767676)
    flags &= _HIGH                      # 0x80 in each byte that is not 0..9 (no carries)
    low = ~flags
    low += _U(1)
    low &= flags                        # the lowest flag: 0x80 << 8 * run
    run = low - _U(1)
    run &= _HIGH
    run >>= _U(7)
    run *= _ONES
    run >>= _U(56)                      # the flags below it, summed
    low >>= _U(7)
    return run.view(np.int64), low


def _eight_digits(v: np.ndarray) -> np.ndarray:
    """Words of eight ASCII digits, the first at the lowest byte, to their integers (SWAR);
    works in place on ``v``."""
    v -= _ZEROS
    v &= _U(0x0F0F0F0F0F0F0F0F)
    v *= _U(2561)
    v >>= _U(8)
    v &= _U(0x00FF00FF00FF00FF)
    v *= _U(6553601)
    v >>= _U(16)
    v &= _U(0x0000FFFF0000FFFF)
    v *= _U(42949672960001)
    v >>= _U(32)
    return v


def _padded(v: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The integers of words ``v`` whose bytes outside ``keep`` are taken as '0'."""
    out = v & keep
    keep ^= _U(0xFFFFFFFFFFFFFFFF)
    keep &= _ZEROS
    out |= keep
    return _eight_digits(out)


#: Numbers decoded per pass: the words of a chunk stay in the core's cache (64 KiB each).
_CHUNK = 8192


def _decode(words: np.ndarray, points: np.ndarray, out: np.ndarray) -> int | None:
    """Decode the numbers around ``points`` into ``out``; their bytes other than the points
    (digits and signs), or None where one is not a plain decimal bounded by separators."""
    after = words[points + 1]     # the 8 bytes after each point
    left = words[points - 8]      # the 8 bytes before it
    before = left.byteswap()      # the same, the nearest byte lowest
    ndec, end = _digit_run(after)      # end: 0x01 in the byte after the decimals
    nint, start = _digit_run(before)   # start: 0x01 in the byte before the integer digits
    if (ndec == 8).any() or (nint == 8).any() or ((ndec + nint) == 0).any():
        return None
    # What bounds each number: a separator after the decimals; before the integer digits, a
    # separator or a sign with a separator before it.
    if not ((after & (end * _U(0xFF))) <= end * _U(32)).all():
        return None
    first = before & (start * _U(0xFF))
    minus = first == start * _U(45)
    signed = minus | (first == start * _U(43))
    if not (signed | (first <= start * _U(32))).all():
        return None
    beyond = points[signed] - nint[signed] - 2  # the byte before a sign
    if not ((words[beyond] & _U(0xFF)) <= _U(32)).all():
        return None
    # The digits padded with '0' to eight each side: decimals * 10**(8 - ndec) and the
    # integer part; mantissa = the number * 10**8, an exact integer below 2**53.
    frac = _padded(after, end - _U(1))                  # keep the decimals' bytes
    whole = _padded(left, (start - _U(1)).byteswap())  # keep the integer digits' bytes
    whole *= _U(100_000_000)
    whole += frac
    np.divide(whole.view(np.int64), 1e8, out=out)  # one correctly rounded division of exact doubles
    np.negative(out, out=out, where=minus)
    return int(nint.sum() + ndec.sum() + np.count_nonzero(signed))


def parse_decimal_rows(data: bytes | memoryview, rows: int, cols: int) -> np.ndarray | None:
    """``(rows, cols)`` float64 of ``data`` (ASCII), or None where the fast path does not apply.

    ``data`` must hold exactly ``rows`` non-blank lines of ``cols`` numbers each (blank lines
    anywhere are fine), every number of the form ``[+-]digits.digits`` (at most 7 digits
    before the point, 7 after; either run may be empty, not both). The values are bit for bit
    ``float()``'s.
    """
    if rows < 1 or cols < 1:
        return None
    # Separators around the text, so that every word below stays inside the array (one copy).
    raw = b"".join((_MARGIN, data, _MARGIN))
    if raw.translate(None, _ALLOWED):
        return None  # a byte no plain decimal has (letters: exponents, nan, inf, junk)
    n = rows * cols
    pad = np.frombuffer(raw, np.uint8)
    points = np.flatnonzero(pad == 46)
    if points.size != n:
        return None
    # The 8 bytes at every offset as one (unaligned) little-endian word; gathered at the points.
    words = np.ndarray((pad.size - 7,), dtype="<u8", buffer=pad, strides=(1,))
    out = np.empty(n)
    used = n
    for a in range(0, n, _CHUNK):
        b = min(a + _CHUNK, n)
        got = _decode(words, points[a:b], out[a:b])
        if got is None:
            return None
        used += got
    # Every byte that is not a separator belongs to a number (none without a point): the
    # numbers' lengths add up to them. Each number is bounded by separators, so the numbers
    # are disjoint and each holds exactly one point.
    if used != np.count_nonzero(pad > 32):
        return None
    # Each row on one line, rows on lines in order (blank lines between are fine).
    newlines = np.flatnonzero(pad == 10)
    line = np.searchsorted(newlines, points[0::cols])
    if not np.array_equal(line, np.searchsorted(newlines, points[cols - 1::cols])) or (
            rows > 1 and not (line[1:] > line[:-1]).all()):
        return None
    return out.reshape(rows, cols)
