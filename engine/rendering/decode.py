"""Decoding latents in batches whose bits do not depend on the batch.

A decode event's frames must not depend on which other events share its model call, so that a
render in one block, in many blocks, or live gives the same bits: calls have at least
:data:`DECODE_MIN_ROWS` rows (padded with zero latents) and at most :data:`DECODE_BATCH`.
"""

from __future__ import annotations

import numpy as np

from corpus.grains import Grains

__all__ = ["DECODE_BATCH", "DECODE_MIN_ROWS", "decode_latents", "slice_grains"]


#: Latents decoded per model call at most.
DECODE_BATCH = 256
#: Rows decoded per model call at least (a decoder whose kernels depend on the batch size,
#: as torch's do below 12 rows, is then bit-exact). A render decodes with
#: :class:`corpus.model.NumpyDecoder`, which keeps every row's bits whatever the call's size
#: (it pads inside; tests/test_numpy_decoder.py checks it), so a live performance decodes its
#: few events per block in calls as small as its
#: :meth:`~corpus.model.NumpyDecoder.invariant_rows` (1). So an event decodes to the same
#: frames in a block of one event as in the whole render's batches (tests/test_stream.py).
DECODE_MIN_ROWS = 16


def decode_latents(model, z: np.ndarray, full: bool = True, least: int = DECODE_MIN_ROWS):
    """Decode ``z`` ``(E, D)`` in calls of ``least`` .. :data:`DECODE_BATCH` rows (fewer are
    padded with zero latents; ``full=False``: the model's joints only, see
    :meth:`corpus.model.NumpyDecoder.decode`)."""
    e = z.shape[0]
    rest = e % DECODE_BATCH
    rows = e + (least - rest if 0 < rest < least else 0)
    padded = np.zeros((rows, z.shape[1]), np.float32)
    padded[:e] = z
    g = model.decode(padded, batch_size=DECODE_BATCH, full=full)  # calls of DECODE_BATCH rows, the last >= least
    return slice_grains(g, 0, e)


def slice_grains(g: Grains, a: int, b: int) -> Grains:
    """Grains ``a`` .. ``b`` of ``g``."""
    return Grains(g.rotations[a:b], g.root_height[a:b], g.root_velocity[a:b], g.yaw_rate[a:b], g.starts[a:b], g.fps)
