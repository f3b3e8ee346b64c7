"""Quaternion math and forward kinematics in torch, for training losses.

The same conventions as :mod:`corpus.quat` and :mod:`corpus.fk` (w, x, y, z order;
``multiply(a, b)`` is "first ``b``, then ``a``"), vectorized by tree level like
:func:`corpus.fk.forward_kinematics`, differentiable, and usable on any device/dtype.
"""

from __future__ import annotations

import numpy as np
import torch

from .fk import depth_levels

__all__ = ["qmul", "qrot", "forward_kinematics", "TorchFK"]


def qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of ``(..., 4)`` tensors (broadcasting)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def qrot(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    w = q[..., :1]
    u = q[..., 1:]
    v = v.expand(u.shape[:-1] + (3,))
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def forward_kinematics(
    levels: list[tuple[torch.Tensor, torch.Tensor]],
    rotations: torch.Tensor,
    offsets: torch.Tensor,
    root_positions: torch.Tensor | None = None,
) -> torch.Tensor:
    """World joint positions ``(..., J, 3)`` from local unit quaternions ``(..., J, 4)``.

    ``levels`` is a list of ``(joints, parents)`` index tensors, one per tree depth
    (see :class:`TorchFK`); ``offsets`` is ``(J, 3)``; ``root_positions`` ``(..., 3)``
    (default: the root's offset row). Each tree level is one vectorized gather/scatter.
    """
    lead = rotations.shape[:-2]
    j = rotations.shape[-2]
    root = offsets[0].expand(lead + (3,)) if root_positions is None else root_positions
    # Dense tensors filled level by level with out-of-place index_copy (autograd-safe).
    pos_t = torch.zeros(lead + (j, 3), dtype=rotations.dtype, device=rotations.device)
    glob_t = torch.zeros(lead + (j, 4), dtype=rotations.dtype, device=rotations.device)
    pos_t = pos_t.index_copy(-2, torch.zeros(1, dtype=torch.long, device=rotations.device), root.unsqueeze(-2))
    glob_t = glob_t.index_copy(-2, torch.zeros(1, dtype=torch.long, device=rotations.device), rotations[..., :1, :])
    for joints, parents in levels:
        gp = glob_t.index_select(-2, parents)
        pp = pos_t.index_select(-2, parents)
        p_new = pp + qrot(gp, offsets.index_select(0, joints).expand(lead + (len(joints), 3)))
        g_new = qmul(gp, rotations.index_select(-2, joints))
        pos_t = pos_t.index_copy(-2, joints, p_new)
        glob_t = glob_t.index_copy(-2, joints, g_new)
    return pos_t


class TorchFK(torch.nn.Module):
    """Forward kinematics for one skeleton (parents and rest offsets kept as buffers)."""

    def __init__(self, parents: np.ndarray, offsets: np.ndarray):
        super().__init__()
        parents = np.asarray(parents, dtype=np.int64)
        self.register_buffer("offsets", torch.as_tensor(np.asarray(offsets, dtype=np.float32)), persistent=False)
        self._levels = [
            (torch.as_tensor(lv, dtype=torch.long), torch.as_tensor(parents[lv], dtype=torch.long))
            for lv in depth_levels(parents)
        ]

    def forward(self, rotations: torch.Tensor, root_positions: torch.Tensor | None = None) -> torch.Tensor:
        """``(..., J, 3)`` world positions of local rotations ``(..., J, 4)``."""
        return forward_kinematics(self._levels, rotations, self.offsets.to(rotations.dtype), root_positions)
