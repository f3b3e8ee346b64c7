"""Training of :class:`corpus.model.GrainModel`: data, split by take, loop, checkpoints.

* Takes are read, trimmed of their blend-in and resampled to the model's fps
  (:func:`load_takes`), then split 80/20 **by take** (:func:`split_takes`): no grain of a
  validation take is ever trained on. The split is a seeded permutation of the sorted
  take names.
* Training grains are cut with ``config.train_hop``; validation grains with ``config.hop``
  (the hop a corpus uses), so the validation number is what ``gdance evaluate`` reports.
  With ``config.mirror`` every training take is also used mirrored left/right.
* One step = a discriminator update (encodings vs ``N(0, I)`` samples) and an autoencoder
  update (reconstruction terms + adversarial term). All randomness of a step (input noise,
  dropout, prior samples) comes from ``torch.manual_seed`` of (seed, epoch, step, rank), and
  each epoch's order from ``numpy.random.default_rng([seed, epoch])``: a run resumed from a
  checkpoint at any step continues bit-identically.
* With ``config.w_speed`` > 0 each step also decodes random latents and penalizes joints
  turning faster than ``speed_margin`` times the training grains' fastest (see
  :class:`corpus.model.ModelConfig`), so that ``N(0, I)`` draws stay plausible however
  long training runs.
* Early stopping keeps the weights with the lowest validation angle error.
* ``all_takes=True`` (``gdance train --all-takes``) trains on every take with no held-out
  take: it runs the given number of epochs (choose it from a held-out run of the same
  recipe), keeps the last weights, and its per-epoch ``val_*`` metrics are on the training
  takes (a fit check, not a generalization number).
* Under ``torchrun`` (``WORLD_SIZE > 1``) it runs DistributedDataParallel with gloo; each
  rank takes its slice of every global batch, rank 0 writes metrics and checkpoints.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from .atomic import atomic_path
from .bvh import read_bvh
from .errors import GdanceError
from .evaluate import evaluate_model
from .grains import Features, Grains, cut_grains, motion_features, prepare_take
from .model import GrainModel, ModelConfig, detect_animated_joints, grain_channels
from .motion import Motion, Skeleton
from .store import expand_inputs  # noqa: F401  (re-exported: the one way to name inputs)

__all__ = ["Take", "load_takes", "expand_inputs", "take_group", "split_takes", "mirror_features", "mirror_map",
           "concat_grains", "take_grains", "speed_variant", "Trainer", "build_trainer", "load_checkpoint", "train"]


@dataclass
class Take:
    name: str
    motion: Motion      # trimmed and resampled
    features: Features


def load_takes(paths: list[str | os.PathLike], fps: float, source_fps: float | None = None,
               trim_start: int = 8, clean: bool = True) -> list[Take]:
    """Read BVH files/directories; trim ``trim_start`` source frames, resample to ``fps``.

    Every recording goes through the steps ``corpus build`` takes: the layout check
    (:func:`corpus.layout.corpus_motion`: rotation-only joints, an upright rest pose; a
    moving non-root joint is refused), its notes printed on stderr, and with ``clean`` the
    repair of tracking glitches (:func:`corpus.glitches.clean_motion`; one note per take
    with glitches), so a model learns the motion a corpus built from the same files holds.
    All takes must share one skeleton (:class:`GdanceError` naming the odd file otherwise).
    """
    from .layout import corpus_motion
    from .progress import note

    takes: list[Take] = []
    for path in expand_inputs(paths):
        m, notes = corpus_motion(read_bvh(path, fps=source_fps), str(path))
        for n in notes:
            note(f"{path.name}: {n}")
        if clean:
            from .glitches import clean_motion

            m, found = clean_motion(m, start=trim_start)
            if found:
                note(f"{path.name}: repaired {len(found)} tracking glitch{'es' if len(found) != 1 else ''}")
        m = prepare_take(m, fps, trim_start)
        if takes and not takes[0].motion.skeleton.same_hierarchy(m.skeleton):
            raise GdanceError(f"skeleton differs from {takes[0].name}'s", path=str(path))
        takes.append(Take(path.stem, m, motion_features(m)))
    return takes


_CMU_TAKE = re.compile(r"\d{1,3}_(\d{1,3})(?:_|$)")


def take_group(name: str) -> str:
    """The recorded trial a take belongs to: the trial number of a CMU ``SUBJECT_TRIAL``
    name (``60_05_scaled`` -> ``05``), else the name itself.

    Partners of one couple are captured together under one trial number (``60_05`` and
    ``61_05`` share a world frame): holding out one while training on the other leaks the
    held-out recording's partner, so :func:`split_takes` keeps a group on one side.
    """
    m = _CMU_TAKE.match(name)
    return m.group(1) if m else name


def split_takes(names: list[str], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Indices of training and validation takes: a seeded split of the sorted take groups.

    Takes are grouped by :func:`take_group` (the trial number of CMU names: both partners
    of a recorded duet go to the same side) and ``round(val_fraction * groups)`` groups are
    held out, at least one when there are two or more groups and ``val_fraction > 0``; with
    one group, it trains and validates on it. With one take per group (one dancer) this is
    a seeded split of the sorted names.
    """
    keys = sorted({take_group(nm) for nm in names})
    n = len(keys)
    perm = np.random.default_rng([seed, 0x5EED]).permutation(n)
    order = [keys[i] for i in perm]
    k = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        k = min(max(k, 1), n - 1)
    else:
        k = 0
    held = set(order[:k])
    val = [i for i, nm in enumerate(names) if take_group(nm) in held]
    train = [i for i, nm in enumerate(names) if take_group(nm) not in held]
    return train, (val if val else train)


def mirror_map(skeleton: Skeleton, rtol: float = 0.005) -> np.ndarray | None:
    """Left/right joint permutation for mirroring across the x = 0 plane, or None.

    Joints pair by name (:func:`corpus.descriptors.mirror_indices`: ``lX``/``rX``,
    ``left*``/``right*``, ``*Left``/``*Right``, ...). Returns None when paired joints do not
    have paired parents, or the rest offsets are not mirror images within ``rtol`` figure
    heights (mirroring would not be a plausible motion of the same skeleton). The CMU
    skeleton's head and eyes are off by up to 3 mm, well inside the default.
    """
    from .descriptors import mirror_indices
    from .fk import figure_height

    atol = rtol * figure_height(skeleton)
    perm = mirror_indices(skeleton.names)
    if not np.all(skeleton.parents[1:] >= 0) or not np.array_equal(
            np.where(skeleton.parents[perm] >= 0, perm[np.maximum(skeleton.parents[perm], 0)], -1),
            skeleton.parents):
        return None
    mirrored = skeleton.offsets[perm] * np.array([-1.0, 1.0, 1.0], np.float32)
    if not np.allclose(mirrored, skeleton.offsets, atol=atol):
        return None
    return perm


def mirror_features(features: Features, perm: np.ndarray) -> Features:
    """The left/right mirror image (reflection x -> -x) of a take's features."""
    q = features.rotations[:, perm].copy()
    q[..., 2] *= -1  # reflecting x: (w, x, y, z) -> (w, x, -y, -z)
    q[..., 3] *= -1
    vel = features.root_velocity.copy()
    vel[:, 0] *= -1
    return Features(q, features.root_height.copy(), vel, -features.yaw_rate, features.fps)


def speed_variant(take: Take, factor: float) -> Take:
    """``take`` played ``factor`` times as fast (SLERP-resampled, same frame rate)."""
    from .resample import resample

    fps = take.motion.fps
    m = resample(take.motion, fps / factor)
    m.fps = fps
    return Take(f"{take.name}@{factor:g}x", m, motion_features(m))


def concat_grains(parts: list[Grains]) -> Grains:
    return Grains(*(np.concatenate([getattr(g, k) for g in parts]) for k in
                    ("rotations", "root_height", "root_velocity", "yaw_rate", "starts")), parts[0].fps)


def take_grains(takes: list[Take], length: int, hop: int, mirror_perm: np.ndarray | None = None) -> Grains:
    """Grains of every take (and their mirror images when ``mirror_perm`` is given)."""
    parts = []
    for t in takes:
        parts.append(cut_grains(t.features, length, hop))
        if mirror_perm is not None:
            parts.append(cut_grains(mirror_features(t.features, mirror_perm), length, hop))
    parts = [p for p in parts if len(p)]
    if not parts:
        raise GdanceError(f"no take is long enough for grains of {length} frames")
    return concat_grains(parts)


# ----------------------------------------------------------------------------------------

def _dist_info() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _step_seed(seed: int, epoch: int, step: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, step, rank]).generate_state(1, np.uint64)[0] >> 1)


class Trainer:
    """A training run: model, optimizers, data, position, best weights; checkpointable."""

    def __init__(self, model: GrainModel, train_x: np.ndarray, val_grains: Grains, seed: int,
                 info: dict | None = None, keep_last: bool = False):
        self.model = model
        #: no held-out takes: no early stopping, the last weights are the result
        self.keep_last = bool(keep_last)
        self.cfg = model.config
        self.seed = int(seed)
        self.train_x = torch.as_tensor(train_x)  # normalized (N, L, C)
        self.val_grains = val_grains
        self.info = dict(info or {})
        self.rank, self.world = _dist_info()
        ae, disc = model.autoencoder, model.discriminator
        skip = [p for n, p in ae.named_parameters() if ".skip." in n]
        other = [p for n, p in ae.named_parameters() if ".skip." not in n]
        self.opt_ae = torch.optim.AdamW([{"params": other, "weight_decay": self.cfg.weight_decay},
                                         {"params": skip, "weight_decay": 0.0}], lr=self.cfg.lr)
        self.opt_disc = torch.optim.AdamW(disc.parameters(), lr=self.cfg.lr_disc, weight_decay=0.0)
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.ae = DDP(ae)
            self.disc = DDP(disc)
        else:
            self.ae, self.disc = ae, disc
        self.epoch = 0
        self.step = 0          # step within the epoch
        self.global_step = 0
        self.best = math.inf
        self.best_epoch = -1
        self.bad_epochs = 0
        self.best_state: dict[str, torch.Tensor] | None = None
        self.history: list[dict] = []
        #: per animated joint, the fastest it turns in the training grains (rad/s): the
        #: bound of the ``w_speed`` term (computed from the data, so a resumed run agrees)
        self.speed_limit = self._training_speed_limit() if self.cfg.w_speed > 0 else None
        self.elapsed = 0.0
        self.done = False
        #: exponential moving average of the autoencoder's weights (``config.ema > 0``)
        self.ema_state: dict[str, torch.Tensor] | None = (
            {k: v.detach().clone() for k, v in ae.state_dict().items()} if self.cfg.ema > 0 else None)

    def _training_speed_limit(self) -> torch.Tensor:
        # The model's own record of its training grains (GrainModel.from_training_grains) when
        # it has one; a model built otherwise gets it from these grains, and keeps it.
        stats = self.model.stats
        if stats.joint_speed_max is None:
            stats.joint_speed_max = self.model.fastest_turns(self.train_x).numpy()
        return torch.as_tensor(stats.joint_speed_max).clamp_min(1e-3)

    # --- data order -------------------------------------------------------------------------
    @property
    def steps_per_epoch(self) -> int:
        return max(len(self.train_x) // (self.cfg.batch_size * self.world), 1)

    def batch_indices(self, epoch: int, step: int) -> np.ndarray:
        n, b = len(self.train_x), self.cfg.batch_size
        perm = np.random.default_rng([self.seed, epoch]).permutation(n)
        if len(perm) < b * self.world:
            perm = np.resize(perm, b * self.world)
        start = (step * self.world + self.rank) * b
        return perm[start:start + b]

    # --- one step ---------------------------------------------------------------------------
    def train_step(self) -> dict[str, float]:
        cfg, model = self.cfg, self.model
        torch.manual_seed(_step_seed(self.seed, self.epoch, self.step, self.rank))
        x = self.train_x[torch.as_tensor(self.batch_indices(self.epoch, self.step))]
        x_in = x + cfg.input_noise * torch.randn_like(x) if cfg.input_noise > 0 else x
        self.ae.train()
        self.disc.train()
        use_prior = cfg.w_prior > 0
        # Discriminator: encodings are "fake" (0), N(0, I) samples "real" (1).
        if use_prior:
            with torch.no_grad():
                z_fake = model.autoencoder.encoder(x_in)
            z_real = torch.randn_like(z_fake)
            z_both = torch.cat([z_fake, z_real])
            if cfg.disc_noise > 0:
                z_both = z_both + cfg.disc_noise * torch.randn_like(z_both)
            logits = self.disc(z_both)
            labels = torch.cat([torch.zeros(len(z_fake)), torch.ones(len(z_real))])
            loss_d = F.binary_cross_entropy_with_logits(logits, labels)
            self.opt_disc.zero_grad(set_to_none=True)
            loss_d.backward()
            self.opt_disc.step()
        # Autoencoder (and, with w_speed, random latents of std speed_draw_std decoded in the
        # same pass: one forward, so DistributedDataParallel sees nothing unusual).
        z_p = cfg.speed_draw_std * torch.randn(len(x), cfg.latent_dim) if cfg.w_speed > 0 else None
        z, y = self.ae(x_in, cfg.latent_noise, z_p)
        if z_p is not None:
            y, y_p = y[:len(x)], y[len(x):]
        terms = model.loss_terms(y, x)
        total = cfg.w_norm * terms["norm"] + cfg.w_quat * terms["quat"] + cfg.w_pos * terms["pos"] \
            + cfg.w_root * terms["root"]
        if z_p is not None:
            excess = F.relu(model.joint_turn_speeds(y_p) / self.speed_limit - cfg.speed_margin)
            terms["speed"] = (excess ** 2).mean()
            total = total + cfg.w_speed * terms["speed"]
        if use_prior:
            for p in model.discriminator.parameters():
                p.requires_grad_(False)
            z_d = z + cfg.disc_noise * torch.randn_like(z) if cfg.disc_noise > 0 else z
            adv = F.binary_cross_entropy_with_logits(model.discriminator(z_d), torch.ones(len(z)))
            for p in model.discriminator.parameters():
                p.requires_grad_(True)
            total = total + cfg.w_prior * adv
            terms["adv"] = adv
            terms["disc"] = loss_d
        terms["total"] = total
        self.opt_ae.zero_grad(set_to_none=True)
        total.backward()
        self.opt_ae.step()
        if self.ema_state is not None:
            with torch.no_grad():
                for k, v in model.autoencoder.state_dict().items():
                    e = self.ema_state[k]
                    if e.is_floating_point():
                        e.mul_(cfg.ema).add_(v, alpha=1.0 - cfg.ema)
                    else:
                        e.copy_(v)
        self.step += 1
        self.global_step += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    # --- validation -------------------------------------------------------------------------
    def validate(self) -> dict[str, float]:
        """Metrics on the validation grains (of the EMA weights when ``config.ema > 0``).

        Encodings are refined as the model will encode (``config.refine_steps``), so early
        stopping picks the epoch that is best for the encode path that ships: with
        refinement the decoder keeps improving for epochs after the plain encoder starts to
        overfit (docs/models.md). With ``all_takes`` (no held-out take) the check on the
        training takes uses the plain encoder, which is cheaper and selects nothing.
        """
        steps = 0 if self.keep_last else None
        if self.ema_state is None:
            return evaluate_model(self.model, self.val_grains, refine_steps=steps)
        ae = self.model.autoencoder
        current = {k: v.detach().clone() for k, v in ae.state_dict().items()}
        ae.load_state_dict(self.ema_state)
        try:
            return evaluate_model(self.model, self.val_grains, refine_steps=steps)
        finally:
            ae.load_state_dict(current)

    def _selected_weights(self) -> dict[str, torch.Tensor]:
        """The weights a best model keeps: EMA autoencoder weights when enabled."""
        w = self.weights()
        if self.ema_state is not None:
            w.update({"ae." + k: v.clone() for k, v in self.ema_state.items()})
        return w

    # --- state ------------------------------------------------------------------------------
    def weights(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.model.tensors().items() if not k.startswith("stats.")}

    def load_weights(self, state: dict[str, torch.Tensor]) -> None:
        self.model.autoencoder.load_state_dict({k[3:]: v for k, v in state.items() if k.startswith("ae.")})
        self.model.discriminator.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("disc.")})

    def state_dict(self) -> dict:
        return {
            "format": "gdance-train-checkpoint-1",
            "config": self.cfg.to_dict(),
            "seed": self.seed,
            "weights": self.weights(),
            "opt_ae": self.opt_ae.state_dict(),
            "opt_disc": self.opt_disc.state_dict(),
            "stats": self.model.stats.tensors(),
            "epoch": self.epoch,
            "step": self.step,
            "global_step": self.global_step,
            "best": self.best,
            "best_epoch": self.best_epoch,
            "bad_epochs": self.bad_epochs,
            "best_state": self.best_state,
            "history": json.dumps(self.history),
            "info": json.dumps(self.info),
            "elapsed": self.elapsed,
            "done": self.done,
            "world": self.world,
            "torch_rng": torch.get_rng_state(),
            "ema_state": self.ema_state,
        }

    def load_state_dict(self, ck: dict) -> None:
        if ck.get("format") != "gdance-train-checkpoint-1":
            raise GdanceError("not a gdance training checkpoint")
        saved = ModelConfig.from_dict(ck["config"]).to_dict()  # fields it lacks: their defaults
        if saved != self.cfg.to_dict():
            diff = sorted(k for k in saved if saved[k] != self.cfg.to_dict().get(k))
            raise GdanceError(f"checkpoint was made with a different configuration ({', '.join(diff)})")
        if bool(json.loads(ck["info"]).get("all_takes", False)) != self.keep_last:
            raise GdanceError("checkpoint was made " + ("with" if not self.keep_last else "without")
                              + " --all-takes; resume it the same way")
        if ck["world"] != self.world:
            raise GdanceError(f"checkpoint was made with {ck['world']} process(es), this run has {self.world}")
        self.load_weights(ck["weights"])
        self.opt_ae.load_state_dict(ck["opt_ae"])
        self.opt_disc.load_state_dict(ck["opt_disc"])
        for k in ("epoch", "step", "global_step", "best", "best_epoch", "bad_epochs", "best_state",
                  "elapsed", "done"):
            setattr(self, k, ck[k])
        self.seed = int(ck["seed"])
        self.history = json.loads(ck["history"])
        torch.set_rng_state(ck["torch_rng"])
        if self.ema_state is not None:
            self.ema_state = ck["ema_state"]

    def save_checkpoint(self, path: str | os.PathLike) -> None:
        if self.rank != 0:
            return
        with atomic_path(path) as tmp:
            torch.save(self.state_dict(), tmp)

    # --- the loop ---------------------------------------------------------------------------
    def run(self, epochs: int, checkpoint: str | os.PathLike | None = None, checkpoint_every: int = 1,
            metrics: str | os.PathLike | None = None, progress: bool = True,
            max_steps: int | None = None, on_epoch: Callable[[dict], None] | None = None) -> None:
        """Train until ``epochs`` epochs, early stopping, or ``max_steps`` steps in this call.

        Ctrl-C saves a checkpoint (when ``checkpoint`` is given) and re-raises.
        """
        from corpus.progress import progress_bar

        steps_this_call = 0
        try:
            while self.epoch < epochs and not self.done:
                spe = self.steps_per_epoch
                bar = progress_bar(total=spe, initial=self.step, desc=f"epoch {self.epoch + 1}/{epochs}",
                                   unit="step", enabled=progress and self.rank == 0, mininterval=2.0)
                sums: dict[str, float] = {}
                t0 = time.perf_counter()
                while self.step < spe:
                    terms = self.train_step()
                    for k, v in terms.items():
                        sums[k] = sums.get(k, 0.0) + v
                    bar.update(1)
                    if bar.n % 10 == 0:
                        bar.set_postfix(quat=f"{terms['quat']:.4f}", pos=f"{terms['pos']:.4f}",
                                        adv=f"{terms.get('adv', 0):.3f}", refresh=False)
                    steps_this_call += 1
                    if max_steps is not None and steps_this_call >= max_steps and self.step < spe:
                        self.elapsed += time.perf_counter() - t0
                        bar.close()
                        if checkpoint is not None:
                            self.save_checkpoint(checkpoint)
                        return
                bar.close()
                self.elapsed += time.perf_counter() - t0
                self._end_epoch(sums, spe, metrics, on_epoch, progress)
                if checkpoint is not None and (self.epoch % max(checkpoint_every, 1) == 0 or self.done
                                               or self.epoch >= epochs):
                    self.save_checkpoint(checkpoint)
                if max_steps is not None and steps_this_call >= max_steps:
                    return
        except KeyboardInterrupt:
            if checkpoint is not None:
                self.save_checkpoint(checkpoint)
            raise

    def _end_epoch(self, sums, spe, metrics, on_epoch, progress) -> None:
        val = self.validate()
        rec = {"epoch": self.epoch + 1, "global_step": self.global_step, "elapsed_s": round(self.elapsed, 2)}
        rec.update({f"train_{k}": v / spe for k, v in sums.items()})
        rec.update({f"val_{k}": v for k, v in val.items()})
        improved = val["angle_error_deg"] < self.best
        if improved:
            self.best = val["angle_error_deg"]
            self.best_epoch = self.epoch + 1
            self.bad_epochs = 0
            self.best_state = self._selected_weights()
        else:
            self.bad_epochs += 1
            if self.bad_epochs >= self.cfg.patience and not self.keep_last:
                self.done = True
        rec["best_val_angle_error_deg"] = self.best
        rec["best_epoch"] = self.best_epoch
        self.history.append(rec)
        self.epoch += 1
        self.step = 0
        if self.rank == 0:
            if metrics is not None:
                with open(metrics, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
            if progress:
                from tqdm import tqdm

                tqdm.write(f"epoch {rec['epoch']}: val {val['angle_error_deg']:.3f} deg "
                           f"(pca {val['pca_angle_error_deg']:.3f}, ratio {val['angle_error_ratio']:.3f}) "
                           f"train quat {rec.get('train_quat', 0):.4f} latent |mean| "
                           f"{val['latent_mean_abs_max']:.2f} std {val['latent_std_min']:.2f}.."
                           f"{val['latent_std_max']:.2f}{' *' if improved else ''}")
        if on_epoch is not None:
            on_epoch(rec)

    def best_model(self) -> GrainModel:
        """The model with the best validation weights loaded (current weights if none yet)."""
        if self.best_state is not None and not self.keep_last:
            self.load_weights(self.best_state)
        m = self.model
        m.info = dict(self.info, best_epoch=self.epoch if self.keep_last else self.best_epoch, epochs_run=self.epoch,
                      best_val_angle_error_deg=self.best, train_time_s=round(self.elapsed, 1),
                      final_val=self.history[-1] if self.history else None)
        return m


def build_trainer(takes: list[Take], config: ModelConfig, seed: int = 0, all_takes: bool = False) -> Trainer:
    """Split takes, cut grains, fit normalization/PCA on the training grains, build a Trainer.

    ``all_takes``: train on every take, no early stopping, keep the last weights; the
    per-epoch validation metrics are then computed on the training takes.
    """
    names = [t.name for t in takes]
    if all_takes:
        tr = va = list(range(len(names)))
    else:
        tr, va = split_takes(names, config.val_fraction, seed)
    skeleton = takes[0].motion.skeleton
    config = config.replace(num_joints=skeleton.num_joints, fps=float(takes[0].motion.fps))
    if not config.joint_indices:
        config.joint_indices = detect_animated_joints([takes[i].features.rotations for i in tr])
    perm = mirror_map(skeleton) if config.mirror else None
    train_takes = [takes[i] for i in tr]
    train_takes += [speed_variant(t, f) for f in config.speeds for t in train_takes]
    train_g = take_grains(train_takes, config.grain_length, config.train_hop, perm)
    val_g = take_grains([takes[i] for i in va], config.grain_length, config.hop)
    model = GrainModel.from_training_grains(config, skeleton, train_g, seed)
    x = model.normalize(torch.as_tensor(grain_channels(train_g, config.joint_indices))).numpy()
    info = {"train_takes": [names[i] for i in tr], "val_takes": [] if all_takes else [names[i] for i in va],
            "all_takes": bool(all_takes), "seed": seed,
            "train_grains": int(len(train_g)), "val_grains": int(len(val_g)),
            "mirror": perm is not None, "speeds": list(config.speeds)}
    return Trainer(model, x, val_g, seed, info, keep_last=all_takes)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A training checkpoint, loaded with ``weights_only=True`` (no arbitrary pickle code)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise GdanceError("checkpoint not found", path=str(path)) from None
    except Exception as e:
        raise GdanceError(f"cannot read checkpoint: {str(e).splitlines()[0]}", path=str(path)) from None


def train(takes: list[Take], config: ModelConfig, seed: int = 0, epochs: int | None = None,
          resume: str | os.PathLike | None = None, checkpoint: str | os.PathLike | None = None,
          checkpoint_every: int = 1, metrics: str | os.PathLike | None = None,
          progress: bool = True, max_steps: int | None = None, all_takes: bool = False,
          snapshots: str | os.PathLike | None = None) -> GrainModel:
    """Train a model on ``takes`` and return it with its best validation weights.

    ``all_takes``: no held-out takes; trains exactly ``epochs`` epochs and returns the last
    weights (see :func:`build_trainer`). ``snapshots``: a folder that gets the model after
    every epoch, ``epoch-NNN.safetensors`` (to choose an epoch afterwards, for example by its
    random draws or by a held-out run's curve). A config of kind ``"pca"`` is fitted, not
    trained: its validation angle error is reported in ``info``.
    """
    if config.kind == "pca":  # a linear model: the fit is the whole model, nothing to train
        trainer = build_trainer(takes, config, seed, all_takes)
        m = trainer.model
        with torch.no_grad():
            err = evaluate_model(m, trainer.val_grains, refine_steps=0)["angle_error_deg"]
        m.info = dict(trainer.info, kind="pca", best_epoch=0, epochs_run=0, best_val_angle_error_deg=err,
                      train_time_s=0.0)
        return m
    ck = load_checkpoint(resume) if resume is not None else None
    if ck is not None:
        seed = int(ck["seed"])  # the split and data order belong to the checkpointed run
    trainer = build_trainer(takes, config, seed, all_takes)
    if ck is not None:
        trainer.load_state_dict(ck)
    on_epoch = None
    if snapshots is not None:
        from .model import save_model

        folder = os.fspath(snapshots)
        os.makedirs(folder, exist_ok=True)

        def on_epoch(rec: dict) -> None:
            m = trainer.model
            m.info = dict(trainer.info, best_epoch=rec["epoch"], epochs_run=rec["epoch"],
                          train_time_s=round(trainer.elapsed, 1), final_val=rec)
            save_model(m, os.path.join(folder, f"epoch-{rec['epoch']:03d}.safetensors"))

    trainer.run(epochs if epochs is not None else config.epochs, checkpoint, checkpoint_every, metrics,
                progress, max_steps, on_epoch=on_epoch)
    return trainer.best_model()
