"""Encode-time refinement: each grain's latent optimized through the fixed decoder.

The encoder of :class:`corpus.model.GrainModel` is *amortized*: one forward pass guesses
the latent of any grain. Its guess is good but not the best latent the decoder can turn
into that grain. :func:`refine_with` starts from the guess and takes a fixed number of
Adam steps on the grain's own reconstruction error, through the decoder with its weights
frozen:

``loss_i = angle_i + w_pos * pos_i + w_root * root_i + prior * mean(z_i ** 2)``

* ``angle_i``: mean geodesic angle (radians) between decoded and true rotations of the
  animated joints over the grain's frames: the quantity ``angle_error_deg`` reports;
* ``pos_i``: mean FK joint distance over all joints, in figure heights (root at
  ``(0, height, 0)``, as ``mpjpe_rel``);
* ``root_i``: mean squared error of the normalized root channels (height, velocity, yaw
  rate), so a grain keeps how it travels;
* the prior term keeps refined latents near ``N(0, I)``.

Every grain's loss depends only on its own latent, and Adam's update is per coordinate,
so grains are optimized independently and the batch only sets the speed. No randomness:
the same grains and model give the same latents.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["REFINE_CHUNK_FRAMES", "ReconstructionTarget", "frozen_decoder", "grain_reconstruction_loss", "refine_with", "refine_chunk"]

#: Frames refined together by :meth:`corpus.model.GrainModel.encode`: chunks of
#: ``refine_chunk(L)`` grains, fixed per model so that a grain's latent does not depend on
#: which other grains it is encoded with.
REFINE_CHUNK_FRAMES = 1024


def refine_chunk(grain_length: int) -> int:
    """Grains per refinement chunk for grains of ``grain_length`` frames (128 for 8, 16 for 64)."""
    return max(16, REFINE_CHUNK_FRAMES // max(int(grain_length), 1))


#: Adam's epsilon. Larger than torch's 1e-8 so that a coordinate whose gradient is ~0 (a
#: converged grain) takes small steps instead of full-size ones driven by rounding noise.
ADAM_EPS = 1e-6


class ReconstructionTarget:
    """The parts of a target batch that :func:`grain_reconstruction_loss` needs, computed once.

    Refinement compares many decoder outputs with the same target; its unit quaternions and
    FK positions (half of the loss's forward kinematics) do not change between steps.
    """

    def __init__(self, model, target: torch.Tensor, with_positions: bool = True):
        self.target = target
        qt, _ = model.split_channels(model.denormalize(target))
        self.qt = qt
        hc = 4 * len(model.config.joint_indices)
        self.positions = None
        if with_positions:
            ht = target[..., hc] * model.channel_std[hc] + model.channel_mean[hc]
            self.positions = model.positions(model.full_rotations(qt), ht)


def grain_reconstruction_loss(model, y: torch.Tensor, target: "torch.Tensor | ReconstructionTarget",
                              w_pos: float, w_root: float) -> torch.Tensor:
    """Per-grain reconstruction error ``(N,)`` of decoder output ``y`` vs ``target``.

    ``y``, ``target``: normalized ``(N, L, C)`` grains of ``model`` (a
    :class:`corpus.model.GrainModel`); ``target`` may be a :class:`ReconstructionTarget`
    of them (same result, less work when one target is compared many times). Terms as in
    the module docstring (without the prior).
    """
    if not isinstance(target, ReconstructionTarget):
        target = ReconstructionTarget(model, target, with_positions=bool(w_pos))
    q, _ = model.split_channels(model.denormalize(y))
    qn = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    d = (qn * target.qt).sum(-1).abs()
    # theta = 2 atan2(|sin(theta/2)|, |cos(theta/2)|); the 1e-8 keeps the gradient finite at 0.
    angle = 2.0 * torch.atan2(torch.sqrt((1.0 - d * d).clamp_min(0.0) + 1e-8), d)
    loss = angle.mean(dim=(1, 2))
    hc = 4 * len(model.config.joint_indices)
    if w_pos:
        h = y[..., hc] * model.channel_std[hc] + model.channel_mean[hc]
        p = model.positions(model.full_rotations(qn), h)
        loss = loss + w_pos * (p - target.positions).norm(dim=-1).mean(dim=(1, 2))
    if w_root:
        loss = loss + w_root * ((y[..., hc:] - target.target[..., hc:]) ** 2).mean(dim=(1, 2))
    return loss


@contextmanager
def frozen_decoder(model):
    """The decoder ready for refinement: weights frozen, reference (autograd-safe) path, no dropout.

    Yields the decoder. In eval mode :class:`corpus.model.Decoder` may take a fast
    inference path that works in place and cannot be differentiated; with the module
    flagged as training it takes the reference path, and its dropout layers (and the LSTM's
    inter-layer dropout) are kept in eval mode, so the function is exactly the eval-mode
    decoder. The autoencoder's ``requires_grad`` flags are cleared, so backward passes only
    reach the latents. Flags and modes are restored on exit. These are shared module
    states: enter it once around all the refinement of an encode, not per thread.
    """
    ae = model.autoencoder
    decoder = ae.decoder
    flags = [p.requires_grad for p in ae.parameters()]
    was = decoder.training
    for p in ae.parameters():
        p.requires_grad_(False)
    decoder.train()
    for m in decoder.modules():
        if m is not decoder:
            m.eval()
    try:
        yield decoder
    finally:
        decoder.train(was)
        for p, f in zip(ae.parameters(), flags):
            p.requires_grad_(f)


def refine_with(model, decoder, x: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 0.1,
                prior: float = 1e-3, w_pos: float = 1.0, w_root: float = 0.1) -> torch.Tensor:
    """Latents ``(N, D)`` refined from ``z0`` by ``steps`` Adam steps (see module doc).

    ``x``: the normalized grains ``(N, L, C)`` the latents should reproduce; ``decoder``: what
    :func:`frozen_decoder` yields (call inside it). Touches no shared state, so several
    threads may refine different chunks at once. Returns a detached tensor; ``steps <= 0``
    returns ``z0`` unchanged.
    """
    if steps <= 0 or len(z0) == 0:
        return z0.detach()
    z = z0.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr, eps=ADAM_EPS)
    with torch.no_grad():
        target = ReconstructionTarget(model, x, with_positions=bool(w_pos))
    with torch.enable_grad():
        for _ in range(steps):
            loss = grain_reconstruction_loss(model, decoder(z), target, w_pos, w_root) + prior * (z * z).mean(-1)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()  # a sum: each grain's gradient is its own loss's
            opt.step()
    return z.detach()
