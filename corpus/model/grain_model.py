""":class:`GrainModel`: a grain model's networks and statistics, and everything done with them
(encode, decode, the PCA baseline, the loss terms, its bytes)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from .. import quat
from ..errors import CorpusError
from ..fk import figure_height
from ..grains import Grains
from ..motion import Skeleton
from ..torch_fk import TorchFK
from .config import ModelConfig
from .fileformat import (MODEL_FORMAT, MODEL_FORMAT_VERSION, read_model_metadata, skeleton_from_dict,
                         skeleton_to_dict)
from .networks import Autoencoder, Discriminator, limb_parts
from .stats import (ModelStats, angle_metric_weights, decoded_grain_buffers, detect_animated_joints, fit_stats,
                    grain_channels, grains_from_buffers, pca_basis)
from .threads import on_worker_threads

__all__ = ["GrainModel"]

#: :meth:`GrainModel.invariant_rows` answers, by decoder architecture (measured once per process).
_INVARIANT_ROWS: dict = {}


class GrainModel:
    """A trained (or freshly initialized) RAAE plus everything needed to use it.

    Attributes
    ----------
    config : ModelConfig
    skeleton : Skeleton the model was trained on (for FK and for checking recordings).
    stats : ModelStats (normalization, constant rotations, PCA baseline).
    channel_mean, channel_std : ``(C,)`` tensors of ``stats.mean``/``stats.std``, the
        per-channel normalization (:meth:`normalize`, :meth:`denormalize`).
    autoencoder, discriminator : the torch modules.
    """

    def __init__(self, config: ModelConfig, skeleton: Skeleton, stats: ModelStats,
                 autoencoder: Autoencoder, discriminator: Discriminator):
        self.config = config
        self.skeleton = skeleton
        self.stats = stats
        self.autoencoder = autoencoder
        self.discriminator = discriminator
        self.fk = TorchFK(skeleton.parents, skeleton.offsets)
        self.figure_height = figure_height(skeleton)
        self.channel_mean = torch.as_tensor(stats.mean)
        self.channel_std = torch.as_tensor(stats.std)
        self._joints = torch.as_tensor(config.joint_indices, dtype=torch.long)
        self._const = torch.as_tensor(stats.constant_rotations)
        #: free-form JSON-serializable facts stored with the model (training run, metrics)
        self.info: dict[str, Any] = {}

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, config: ModelConfig, skeleton: Skeleton, stats: ModelStats | None = None,
               seed: int = 0) -> "GrainModel":
        """A new model with seeded random weights; the skip paths start at the PCA of ``stats``.

        Without ``stats`` (tests, benchmarks) the normalization is the identity and the PCA
        basis a seeded random orthonormal one. ``config.joint_indices`` empty means all joints.
        """
        config = config.replace()
        if not config.joint_indices:
            config.joint_indices = list(range(skeleton.num_joints))
        config.num_joints = skeleton.num_joints
        if config.decoder == "parts" and not config.parts:
            config.parts = limb_parts(skeleton, config.joint_indices)
        if stats is None:
            stats = _placeholder_stats(config, skeleton, seed)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            ae = Autoencoder(config)
            disc = Discriminator(config)
        model = cls(config, skeleton, stats, ae, disc)
        model.reset_skip_to_pca()
        return model

    @classmethod
    def from_training_grains(cls, config: ModelConfig, skeleton: Skeleton, grains: Grains,
                             seed: int = 0, solver: str = "eigh") -> "GrainModel":
        """Detect animated joints (if ``config.joint_indices`` is empty), fit stats, create.

        ``solver``: how the PCA is computed (:func:`corpus.model.fit_stats`). A model of kind
        ``"pca"`` made so is complete: its encoder and decoder are that PCA.
        """
        config = config.replace(num_joints=skeleton.num_joints)
        if not config.joint_indices:
            config.joint_indices = detect_animated_joints(grains.rotations)
        stats = fit_stats(config, grains, solver=solver)
        model = cls.create(config, skeleton, stats, seed)
        x = model.normalize(torch.as_tensor(grain_channels(grains, config.joint_indices)))
        model.start_linear_path_at_quaternion_pca(x, solver)
        stats.joint_speed_max = model.fastest_turns(x).numpy()
        return model

    def start_linear_path_at_quaternion_pca(self, x: torch.Tensor, solver: str = "eigh") -> None:
        """Set the linear skip paths to whitened PCA of normalized grains ``x`` ``(N, L, C)``
        in the angle error's metric (:func:`corpus.model.stats.angle_metric_weights`).

        That is plain PCA of the raw quaternions -- the strongest linear model of the angle
        error with as many components as the latent has dimensions, the baseline
        ``gdance evaluate`` measures against -- with the root channels at an average
        quaternion channel's weight. PCA of the normalized channels (the stored
        ``stats.pca_*``, kept as the ``pca_normalized_*`` reference) spends components on
        channels that move little and reconstructs the angles 25-40 % worse, so a model
        started there first has to unlearn it (docs/models.md). Training grains encode to
        mean 0, std 1 per dimension; the nonlinear corrections are left as they are (zero
        when fresh).
        """
        if not self.config.pca_skip:
            return
        ja4 = 4 * len(self.config.joint_indices)
        w = np.tile(angle_metric_weights(self.stats.std, ja4), self.config.grain_length)
        flat = x.detach().double().flatten(1).numpy() * w
        pmean, comps, scale = pca_basis(flat, self.config.latent_dim, solver)
        enc, dec = self.autoencoder.encoder, self.autoencoder.decoder
        with torch.no_grad():
            enc.skip.weight.copy_(torch.as_tensor(comps * w[None, :] / scale[:, None]))
            enc.skip.bias.copy_(torch.as_tensor(-(comps @ pmean) / scale))
            dec.skip.weight.copy_(torch.as_tensor(comps.T * scale[None, :] / w[:, None]))
            dec.skip.bias.copy_(torch.as_tensor(pmean / w))

    def reset_skip_to_pca(self) -> None:
        """Set the linear skip paths to the whitened PCA projection and its inverse, and the
        nonlinear branches' last layers to zero, so the model starts exactly at PCA."""
        if not self.config.pca_skip:
            return
        comps = torch.as_tensor(self.stats.pca_components)
        scale = torch.as_tensor(self.stats.pca_scale)
        pmean = torch.as_tensor(self.stats.pca_mean)
        enc, dec = self.autoencoder.encoder, self.autoencoder.decoder
        with torch.no_grad():
            enc.skip.weight.copy_(comps / scale[:, None])
            enc.skip.bias.copy_(-(comps @ pmean) / scale)
            dec.skip.weight.copy_(comps.T * scale[None, :])
            dec.skip.bias.copy_(pmean)
            if hasattr(enc, "fc2"):  # kind "pca" has the linear path only
                enc.fc2.weight.zero_()
                enc.fc2.bias.zero_()
        dec.zero_corrections()

    # --- array plumbing ---------------------------------------------------------------------
    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self.channel_mean) / self.channel_std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.channel_std + self.channel_mean

    def split_channels(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw channels ``(..., L, C)`` -> joint quaternions ``(..., L, Ja, 4)`` and root ``(..., L, 5)``."""
        ja = len(self.config.joint_indices)
        return raw[..., : 4 * ja].unflatten(-1, (ja, 4)), raw[..., 4 * ja:]

    def full_rotations(self, q: torch.Tensor) -> torch.Tensor:
        """Animated-joint quaternions ``(..., Ja, 4)`` -> all joints ``(..., J, 4)``."""
        full = self._const.to(q.dtype).expand(q.shape[:-2] + self._const.shape).clone()
        return full.index_copy(-2, self._joints, q)

    def grain_tensor(self, grains: Grains) -> torch.Tensor:
        """Normalized ``(N, L, C)`` float32 tensor of ``grains``."""
        self._check_grains(grains)
        return self.normalize(torch.as_tensor(grain_channels(grains, self.config.joint_indices)))

    def _check_grains(self, grains: Grains) -> None:
        if grains.rotations.ndim != 4 or grains.rotations.shape[1] != self.config.grain_length:
            raise CorpusError(
                f"model {self.config.name!r} takes grains of {self.config.grain_length} frames, "
                f"got shape {tuple(grains.rotations.shape)}")
        if grains.rotations.shape[2] != self.skeleton.num_joints:
            raise CorpusError(f"model {self.config.name!r} has {self.skeleton.num_joints} joints, "
                              f"the grains have {grains.rotations.shape[2]}")

    # --- public inference -------------------------------------------------------------------
    def encode(self, grains: Grains, batch_size: int = 1024, refine_steps: int | None = None) -> np.ndarray:
        """Latent vectors ``(N, D)`` float32 of ``grains`` (deterministic, no dropout/noise).

        ``refine_steps`` (default ``config.refine_steps``): Adam steps of encode-time
        refinement through the fixed decoder (:mod:`corpus.refine`); 0 = the encoder's output.
        Each grain is refined on its own, so a grain's latent does not depend on the others;
        with refinement grains go through in chunks of ``corpus.refine.refine_chunk(L)``
        whatever ``batch_size`` says (see there). Not usable under ``torch.inference_mode``
        when refining (it needs autograd); ``torch.no_grad`` is fine.
        """
        from ..refine import frozen_decoder, refine_chunk, refine_with

        steps = self.config.refine_steps if refine_steps is None else int(refine_steps)
        cfg = self.config
        x = self.grain_tensor(grains)
        n = len(x)
        if n == 0:
            return np.zeros((0, cfg.latent_dim), np.float32)
        self.autoencoder.eval()
        if steps <= 0:
            with torch.no_grad():
                z = torch.cat([self.autoencoder.encoder(x[i:i + batch_size]) for i in range(0, n, batch_size)])
            return z.numpy().astype(np.float32)
        chunk = refine_chunk(cfg.grain_length)
        if n % chunk:
            # Fixed-size chunks: float rounding in the batched products depends on the batch
            # shape, and refinement amplifies it, so every grain is refined in a chunk of the
            # same size (padded with copies of the last grain) and gets the same latent
            # whichever other grains it is encoded with.
            x = torch.cat([x, x[-1:].expand((chunk - n % chunk,) + x.shape[1:])])
        out = torch.empty(len(x), cfg.latent_dim)

        def work(decoder, i: int) -> None:
            xb = x[i:i + chunk]
            with torch.no_grad():
                z0 = self.autoencoder.encoder(xb)
            out[i:i + chunk] = refine_with(self, decoder, xb, z0, steps, cfg.refine_lr, cfg.refine_prior,
                                           cfg.refine_w_pos, cfg.refine_w_root)

        # Chunks in parallel, one torch thread each, as in decode: the result of a chunk is
        # the same on any thread, so latents do not depend on the machine's core count.
        with frozen_decoder(self) as decoder:
            on_worker_threads(lambda i: work(decoder, i), range(0, len(x), chunk))
        return out[:n].numpy().astype(np.float32)

    def invariant_rows(self, most: int = 16) -> int:
        """The fewest latents a :meth:`decode` call may hold (shorter calls padded with zero
        latents) for every latent to decode to the same bits as in any call of up to 256.

        Matrix-product and LSTM kernels are chosen by the number of rows, and a kernel for few
        rows may sum in another order: on one machine the whole decoder needs 12 rows,
        another with the dense layers on latents padded (:data:`DENSE_MIN_ROWS`) needs 1.
        So it is measured here, on this machine, once per decoder architecture and process
        (0.25 s for the default short scale, 0.6 s for the long one on a 2 GHz core):
        ``2 * most`` probe latents are decoded in one call, in two orders (a row's bits must
        not depend on its position), then the first ``s`` of them alone for ``s = most - 1,
        ..., 1``; the answer is the smallest ``s`` from which every call size agrees.
        ``most`` is returned when even the larger calls disagree (calls of ``most`` rows and
        more are the ones every decode uses anyway; tests/test_stream.py checks them).
        """
        key = (type(self.autoencoder.decoder).__name__, int(most),
               tuple((n, tuple(p.shape)) for n, p in self.autoencoder.decoder.named_parameters()))
        if key in _INVARIANT_ROWS:
            return _INVARIANT_ROWS[key]
        rng = np.random.default_rng(0)
        z = torch.from_numpy(rng.standard_normal((2 * most, self.config.latent_dim)).astype(np.float32))
        answer = [most]

        def probe(_: int) -> None:
            self.autoencoder.eval()
            with torch.no_grad():
                ref = self.decode_tensor(z)
                swapped = self.decode_tensor(torch.cat([z[most:], z[:most]]))
                if not all(torch.equal(a[:most], b[most:]) for a, b in zip(ref, swapped)):
                    return
                rows = most
                for s in range(most - 1, 0, -1):
                    got = self.decode_tensor(z[:s])
                    if not all(torch.equal(a[:s], b) for a, b in zip(ref, got)):
                        break
                    rows = s
                answer[0] = rows

        on_worker_threads(probe, range(1))  # one torch thread, as every decode batch runs
        _INVARIANT_ROWS[key] = answer[0]
        return answer[0]

    def decode_tensor(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent ``(N, D)`` -> unit animated-joint quaternions ``(N, L, Ja, 4)``, raw root ``(N, L, 5)``."""
        raw = self.denormalize(self.autoencoder.decoder(z))
        q, root = self.split_channels(raw)
        return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8), root

    def decode(self, z: np.ndarray, batch_size: int = 1024, full: bool = True) -> Grains:
        """Grains ``(N, L, J, 4)`` decoded from latent vectors ``z (N, D)`` (or ``(D,)``).

        All joints are filled (constant joints get their constant rotation), quaternions
        are unit length, ``starts`` are zeros, ``fps`` is the model's. ``full=False`` returns
        only the modelled joints, ``(N, L, Ja, 4)`` in ``config.joint_indices`` order.
        """
        # Written in place by the batches: no concatenation of the (N, L, J, 4) result.
        z, rot, root, joints = decoded_grain_buffers(self.config, self.stats, self.skeleton.num_joints, z, full)
        self.autoencoder.eval()
        zt = torch.from_numpy(z)
        n = len(z)

        def work(i: int) -> None:
            with torch.no_grad():
                q, r = self.decode_tensor(zt[i:i + batch_size])
            rot[i:i + batch_size, :, joints] = q.numpy()
            root[i:i + batch_size] = r.numpy()

        on_worker_threads(work, range(0, n, batch_size))
        return grains_from_buffers(rot, root, self.config.fps)

    def pca_reconstruct(self, grains: Grains) -> Grains:
        """The linear baseline: grains rebuilt from their ``latent_dim`` PCA coefficients."""
        x = self.grain_tensor(grains).double().flatten(1)
        comps = torch.as_tensor(self.stats.pca_components).double()
        pmean = torch.as_tensor(self.stats.pca_mean).double()
        rec = ((x - pmean) @ comps.T @ comps + pmean).view(len(grains), self.config.grain_length, -1)
        raw = self.denormalize(rec.float())
        q, root = self.split_channels(raw)
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        return Grains(self.full_rotations(q).numpy(), root[..., 0].numpy(), root[..., 1:4].numpy(),
                      root[..., 4].numpy(), np.asarray(grains.starts).copy(), float(grains.fps))

    def loss_terms(self, y: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """Reconstruction loss terms of decoder output ``y`` against ``target`` (both normalized ``(N, L, C)``).

        ``norm``: mean squared deviation of the raw quaternions from unit length;
        ``quat``: mean ``sin(theta / 2)`` of the geodesic angle ``theta`` per joint and frame
        (about half the angle in radians for small errors, smooth at 0);
        ``pos``: mean FK joint-position distance over all joints, in figure heights;
        ``root``: mean squared error of the normalized root channels.
        """
        q, _ = self.split_channels(self.denormalize(y))
        qt, _ = self.split_channels(self.denormalize(target))
        qn = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        d = (qn * qt).sum(-1)
        height_ch = 4 * len(self.config.joint_indices)
        h = y[..., height_ch] * self.channel_std[height_ch] + self.channel_mean[height_ch]
        ht = target[..., height_ch] * self.channel_std[height_ch] + self.channel_mean[height_ch]
        p = self.positions(self.full_rotations(qn), h)
        pt = self.positions(self.full_rotations(qt), ht)
        return {
            "norm": ((q.norm(dim=-1) - 1.0) ** 2).mean(),
            "quat": self._quat_term(d),
            "pos": (p - pt).norm(dim=-1).mean(),
            "root": ((y[..., height_ch:] - target[..., height_ch:]) ** 2).mean(),
        }

    def joint_turn_speeds(self, y: torch.Tensor) -> torch.Tensor:
        """Angular speeds (rad/s) ``(N, L - 1, Ja)`` of the animated joints of normalized grains ``y`` ``(N, L, C)``."""
        q, _ = self.split_channels(self.denormalize(y))
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        d = (q[:, 1:] * q[:, :-1]).sum(-1).abs()
        s = torch.sqrt((1.0 - d * d).clamp_min(0.0) + 1e-12)
        return 2.0 * torch.atan2(s, d) * self.config.fps

    def fastest_turns(self, y: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
        """``(Ja,)``: the fastest each animated joint turns in normalized grains ``y`` ``(N, L, C)``, rad/s."""
        with torch.no_grad():
            per = [self.joint_turn_speeds(y[i:i + chunk]).amax(dim=(0, 1)) for i in range(0, len(y), chunk)]
        return torch.stack(per).amax(0)

    def _quat_term(self, d: torch.Tensor) -> torch.Tensor:
        """The ``quat`` loss from the dot products ``d`` of unit quaternions (``config.quat_loss``)."""
        s = torch.sqrt((1.0 - d * d).clamp_min(0.0) + 1e-8)  # sin(theta / 2), smooth at 0
        if self.config.quat_loss == "angle":
            return (2.0 * torch.atan2(s, d.abs())).mean()
        if self.config.quat_loss != "sin_half":
            raise CorpusError(f"unknown quat_loss {self.config.quat_loss!r}; use 'sin_half' or 'angle'")
        return s.mean()

    def positions(self, rotations: torch.Tensor, root_height: torch.Tensor) -> torch.Tensor:
        """FK joint positions ``(..., J, 3)`` in figure heights, root at ``(0, height, 0)``."""
        root = torch.zeros(root_height.shape + (3,), dtype=rotations.dtype)
        root = root.index_copy(-1, torch.tensor([1]), root_height.unsqueeze(-1).to(rotations.dtype))
        return self.fk(rotations, root) / self.figure_height

    # --- serialization ----------------------------------------------------------------------
    def tensors(self, half: bool = False) -> dict[str, torch.Tensor]:
        t: dict[str, torch.Tensor] = {}
        for prefix, mod in (("ae.", self.autoencoder), ("disc.", self.discriminator)):
            for k, v in mod.state_dict().items():
                v = v.detach().contiguous()
                t[prefix + k] = v.half() if half and v.is_floating_point() else v.clone()
        t.update(self.stats.tensors())
        return t

    def metadata(self) -> dict[str, str]:
        """The safetensors metadata: format, version, config, skeleton, info, and ``kind``
        for a model that is not the autoencoder (``"pca"``; absent means ``"raae"``)."""
        meta = {
            "format": MODEL_FORMAT,
            "format_version": str(MODEL_FORMAT_VERSION),
            "config": json.dumps(self.config.to_dict()),
            "skeleton": json.dumps(skeleton_to_dict(self.skeleton)),
            "info": json.dumps(self.info),
        }
        if self.config.kind != "raae":
            meta["kind"] = self.config.kind
        return meta

    def to_bytes(self, half: bool = False) -> bytes:
        """The model as a safetensors blob (``half``: network weights in float16); the same
        model gives the same bytes (:func:`corpus.model.fileformat.canonical_safetensors`)."""
        from safetensors.torch import save

        from .fileformat import canonical_safetensors

        return canonical_safetensors(save(self.tensors(half), metadata=self.metadata()))

    @classmethod
    def from_bytes(cls, data: bytes, source: str = "<model bytes>") -> "GrainModel":
        """Load a model from :meth:`to_bytes` output; :class:`CorpusError` on anything else."""
        meta = read_model_metadata(data, source)
        from safetensors.torch import load

        try:
            config = ModelConfig.from_dict(json.loads(meta["config"]))
            skeleton = skeleton_from_dict(json.loads(meta["skeleton"]))
            t = load(bytes(data))
            stats = ModelStats.from_tensors(t)
        except CorpusError as e:
            raise CorpusError(e.message, path=source) from None
        except Exception as e:  # corrupt header/tensors: one clear message
            raise CorpusError(f"corrupt model file: {e}", path=source) from None
        if meta.get("kind", "raae") != config.kind:
            raise CorpusError(f"corrupt model file: kind {meta.get('kind', 'raae')!r} but its config says "
                              f"{config.kind!r}", path=source)
        with torch.random.fork_rng():
            ae, disc = Autoencoder(config), Discriminator(config)
        try:
            ae.load_state_dict({k[3:]: v.float() for k, v in t.items() if k.startswith("ae.")})
            disc.load_state_dict({k[5:]: v.float() for k, v in t.items() if k.startswith("disc.")})
        except RuntimeError as e:
            raise CorpusError(f"model tensors do not match its config: {str(e).splitlines()[0]}", path=source) from None
        model = cls(config, skeleton, stats, ae, disc)
        try:
            model.info = json.loads(meta.get("info", "{}"))
        except json.JSONDecodeError:
            model.info = {}
        model.autoencoder.eval()
        model.discriminator.eval()
        return model

    def __repr__(self) -> str:
        c = self.config
        if c.kind == "pca":
            return (f"GrainModel(name={c.name!r}, kind='pca', L={c.grain_length}, latent={c.latent_dim}, "
                    f"joints={len(c.joint_indices)}/{c.num_joints})")
        return (f"GrainModel(name={c.name!r}, L={c.grain_length}, latent={c.latent_dim}, "
                f"joints={len(c.joint_indices)}/{c.num_joints}, hidden={c.hidden})")


def _placeholder_stats(config: ModelConfig, skeleton: Skeleton, seed: int) -> ModelStats:
    c, length = config.channels, config.grain_length
    rng = np.random.default_rng(seed)
    comps, _ = np.linalg.qr(rng.standard_normal((length * c, config.latent_dim)))
    return ModelStats(np.zeros(c, np.float32), np.ones(c, np.float32),
                      quat.identity((skeleton.num_joints,)), np.zeros(length * c, np.float32),
                      comps.T.astype(np.float32), np.ones(config.latent_dim, np.float32))
