"""Numpy inference of a trained model's decoder: latents -> grains without importing torch.

:class:`NumpyDecoder` reads a model file's decoder weights, statistics and config with
numpy alone and decodes with exactly :meth:`corpus.model.GrainModel.decode`'s contract, for
the three decoders (:mod:`corpus.model.networks`): ``"parts"`` (one LSTM per body part,
one-way or both ways, any depth, with or without torso context), ``"body"`` (dense layers,
one LSTM over the whole body) and kind ``"pca"`` (the linear path alone). A render decodes
with it, so a score that decodes needs no torch (training, encoding and refinement still do).

The work is laid out for few numpy calls (time-major, ``(L, B, ...)``):

* the linear path is one call for all latents;
* a layer's input projections for all frames are one call per part (both directions at
  once);
* the recurrences of every part and direction that run together are one stacked call per
  frame, ``(S, B, 1, H) x (S, 1, H, 4H)`` (a backward direction reads its inputs stored
  time-reversed, so all ``S`` step at once); with torso context the torso runs first, then
  every limb together.

Bits: numpy's float32 BLAS (OpenBLAS) sums a row of a matrix product differently depending
on the row's position in the call and on the call's size (measured: rows 0-5 and 6-11 of
every 12 differ, and the last rows again), so a grain would decode differently alone and in
a batch. So no product here has grains as its rows: the products over a grain's frames are
one ``(L, K) x (K, M)`` call per grain, and the products of one vector per grain (the
linear path, the body decoder's dense layers, the recurrent step of every part and
direction) one vector-matrix call per grain, all stacked in single ``np.matmul`` calls.
Every grain then goes through the same calls whatever else is decoded with it, and decodes
to the same bytes alone or among any others, on any number of threads
(tests/test_numpy_decoder.py checks it). Results agree with torch's decoder to float32
rounding (not bit for bit: sums and sigmoids are formed differently).
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CorpusError
from ..fk import figure_height
from ..grains import Grains
from ..motion import Skeleton
from .config import ModelConfig
from .fileformat import read_model_file, read_model_metadata, skeleton_from_dict
from .stats import ModelStats, decoded_grain_buffers, grains_from_buffers

__all__ = ["CHUNK_FLOATS", "NumpyDecoder", "load_numpy_decoder", "part_channel_groups"]

#: Gate pre-activations one chunk holds at most (float32 values, 16 MiB): the chunk's rows
#: follow from the model's size (``L * S * 4H`` per latent), so that a long grain's decode
#: stays in cache and in memory.
CHUNK_FLOATS = 1 << 22


def _part_of_channels(config: ModelConfig) -> np.ndarray:
    """``(C,)`` the body part of every channel of a frame; the root channels belong to the
    root joint's part (part 0 when the root is not modelled)."""
    c, ja = config.channels, list(config.joint_indices)
    if len(config.parts) != len(ja):
        raise CorpusError(f"model config has {len(config.parts)} part labels for {len(ja)} animated joints")
    root_part = config.parts[ja.index(0)] if 0 in ja else 0
    return np.concatenate([np.repeat(np.asarray(config.parts, np.int64), 4),
                           np.full(c - 4 * len(ja), root_part, np.int64)])


def part_channel_groups(config: ModelConfig) -> list[np.ndarray]:
    """Per body part of a ``"parts"`` decoder (label order, the torso first), the indices of
    its channels in a frame of ``C`` channels (:class:`corpus.model.PartsDecoder`'s parts)."""
    part_of = _part_of_channels(config)
    return [np.nonzero(part_of == b)[0] for b in sorted(set(part_of.tolist()))]


def part_context_width(config: ModelConfig) -> int:
    """Torso-context numbers per frame each limb reads: ``config.part_context`` when part 0 is
    the torso and there are limbs to give it to, else 0."""
    labels = sorted(set(_part_of_channels(config).tolist()))
    return config.part_context if labels[0] == 0 and len(labels) > 1 else 0


def _gate_order(hidden: int) -> np.ndarray:
    """Gate rows reordered from torch's (i, f, g, o) to (i, f, o, g)."""
    h = hidden
    return np.concatenate([np.arange(0, 2 * h), np.arange(3 * h, 4 * h), np.arange(2 * h, 3 * h)])


def _gate_scale(hidden: int) -> np.ndarray:  # float32 factors: exact in either precision
    """``(4H,)`` factors every gate row is multiplied by at load time: -1 for i, f, o, -2 for g.

    Then ``1 / (1 + exp(pre))`` over all four gates at once gives ``sigmoid`` of i, f, o and
    ``sigmoid(2 g)``, and ``tanh(g) = 2 sigmoid(2 g) - 1``: one exponential for the whole
    gate block instead of a sigmoid and a tanh (numpy's tanh costs twice its exp). The
    factors are powers of two, so the products are as exact as unscaled ones.
    """
    return np.concatenate([np.full(3 * hidden, -1.0, np.float32), np.full(hidden, -2.0, np.float32)])


def _sigmoid_of_neg_(x: np.ndarray) -> None:
    """``x = 1 / (1 + exp(x))`` in place (``sigmoid(-x)``; ``exp`` may overflow to inf: 0)."""
    np.exp(x, out=x)
    np.add(x, 1.0, out=x)
    np.reciprocal(x, out=x)


def _grains_product(x: np.ndarray, w: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """``x @ w (+ b)`` float32 for ``x (B, K)``: one vector-matrix product per grain, the same
    call whichever grains are decoded with it (see the module doc)."""
    out = np.matmul(x[:, None, :], w)[:, 0]
    if b is not None:
        out += b
    return out


def _frames_product(x: np.ndarray, w: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """``x @ w (+ b)`` float32 for time-major ``x (L, B, K)`` -> ``(L, B, M)`` (a view): one
    ``(L, K) x (K, M)`` product per grain, the same call whichever grains are decoded with it."""
    out = np.matmul(x.transpose(1, 0, 2), w)  # (B, L, M)
    if b is not None:
        out += b
    return out.transpose(1, 0, 2)


class _Recurrence:
    """The LSTM layers of ``S`` stacked recurrences (parts x directions) that step together.

    ``w_ih[l][s]`` ``(in_l, 4H)``, ``b[l][s]`` ``(4H,)`` (both biases), ``w_hh[l][s]``
    ``(H, 4H)``: transposed, gates in :func:`_gate_order`, scaled by :func:`_gate_scale`.
    Float32 throughout; the recurrent step is one vector-matrix product per grain and stack
    entry (see the module doc). Stack entry ``s`` is part ``s // dirs``, direction ``s % dirs`` (1: backward).
    """

    def __init__(self, w_ih: list[list[np.ndarray]], b: list[list[np.ndarray]], w_hh: list[list[np.ndarray]],
                 dirs: int, hidden: int):
        self.dirs, self.hidden = dirs, hidden
        self.parts = len(w_hh[0]) // dirs
        # One input product per part for both directions: the directions' weights side by side.
        self.w_in = [[np.ascontiguousarray(np.concatenate(w[p * dirs:(p + 1) * dirs], axis=1))
                      for p in range(self.parts)] for w in w_ih]
        self.b_in = [[np.concatenate(bb[p * dirs:(p + 1) * dirs]) for p in range(self.parts)] for bb in b]
        self.w_hh = [np.stack(w)[:, None] for w in w_hh]  # (S, 1, H, 4H) per layer

    def run(self, inputs: list[np.ndarray]) -> list[np.ndarray]:
        """Per part, input ``(L, B, in)`` -> the last layer's output ``(L, B, dirs * H)``
        float32 (forward then backward halves, each at its frame)."""
        for layer in range(len(self.w_hh)):
            inputs = self._layer(layer, inputs)
        return inputs

    def _layer(self, layer: int, inputs: list[np.ndarray]) -> list[np.ndarray]:
        length, rows = inputs[0].shape[:2]
        h, dirs, s = self.hidden, self.dirs, self.parts * self.dirs
        pre = np.empty((length, s, rows, 4 * h), np.float32)
        for p, x in enumerate(inputs):  # one product over all frames per part, both directions
            proj = _frames_product(x, self.w_in[layer][p], self.b_in[layer][p])  # (L, B, dirs * 4H)
            pre[:, p * dirs] = proj[..., :4 * h]
            if dirs == 2:  # the backward direction steps through its frames last to first
                pre[:, p * dirs + 1] = proj[::-1, :, 4 * h:]
        w_hh = self.w_hh[layer]
        out = np.empty((length, s, rows, h), np.float32)
        c = np.zeros((s, rows, h), np.float32)
        gates = np.empty((s, rows, 4 * h), np.float32)
        tmp = np.empty((s, rows, h), np.float32)
        i, f, o, g = (gates[..., k * h:(k + 1) * h] for k in range(4))
        with np.errstate(over="ignore"):  # exp(large) = inf gives the sigmoid's limit 0
            for t in range(length):  # the recurrence: one stacked product and a few ufuncs per frame
                if t:
                    # One vector-matrix product per grain and stack entry: the same call
                    # whatever the batch (a matrix product's rows would not be).
                    np.matmul(out[t - 1][:, :, None], w_hh, out=gates[:, :, None])
                    np.add(gates, pre[t], out=gates)
                else:
                    gates[:] = pre[0]  # h_0 = 0
                _sigmoid_of_neg_(gates)  # i, f, o and sigmoid(2 g)
                np.multiply(g, 2.0, out=g)
                np.subtract(g, 1.0, out=g)  # tanh(g)
                np.multiply(c, f, out=c)
                np.multiply(g, i, out=g)
                np.add(c, g, out=c)
                np.multiply(c, -2.0, out=tmp)
                _sigmoid_of_neg_(tmp)  # sigmoid(2 c)
                np.multiply(tmp, 2.0, out=tmp)
                np.subtract(tmp, 1.0, out=tmp)  # tanh(c)
                np.multiply(o, tmp, out=out[t])
        if dirs == 1:
            return [out[:, p] for p in range(self.parts)]
        return [np.concatenate([out[:, 2 * p], out[::-1, 2 * p + 1]], axis=-1) for p in range(self.parts)]


class NumpyDecoder:
    """A model's decoder, statistics and config, decoding with numpy (see the module doc).

    Attributes
    ----------
    config : ModelConfig
    skeleton : Skeleton the model was trained on.
    stats : ModelStats (normalization, constant rotations).
    info : the model file's free-form facts.
    figure_height : float, as :attr:`corpus.model.GrainModel.figure_height`.
    """

    def __init__(self, config: ModelConfig, skeleton: Skeleton, stats: ModelStats,
                 tensors: dict[str, np.ndarray], source: str = "<model>"):
        self.config = config
        self.skeleton = skeleton
        self.stats = stats
        self.info: dict[str, Any] = {}
        self.figure_height = figure_height(skeleton)
        self._mean = np.asarray(stats.mean, np.float32)
        self._std = np.asarray(stats.std, np.float32)
        self._source = source
        t = {k[len("ae.decoder."):]: v for k, v in tensors.items() if k.startswith("ae.decoder.")}
        self._get = lambda name, shape: _tensor(t, name, shape, source)
        c, length, d = config.channels, config.grain_length, config.latent_dim
        self._skip_w = self._skip_b = None
        if config.pca_skip:
            self._skip_w = np.ascontiguousarray(self._get("skip.weight", (length * c, d)).T)
            self._skip_b = self._get("skip.bias", (length * c,))
        if config.kind == "pca":
            self._kind = "linear"
        elif config.decoder == "parts":
            self._kind = "parts"
            self._init_parts()
        else:
            self._kind = "body"
            self._init_body()

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_bytes(cls, data: bytes, source: str = "<model bytes>") -> NumpyDecoder:
        """The decoder of a model file's bytes (:meth:`corpus.model.GrainModel.to_bytes`);
        :class:`CorpusError` on anything else, or on tensors that do not fit the config."""
        meta = read_model_metadata(data, source)
        from safetensors.numpy import load

        try:
            config = ModelConfig.from_dict(json.loads(meta["config"]))
            skeleton = skeleton_from_dict(json.loads(meta["skeleton"]))
            t = load(bytes(data))
        except CorpusError as e:
            raise CorpusError(e.message, path=source) from None
        except Exception as e:  # corrupt header/tensors: one clear message
            raise CorpusError(f"corrupt model file: {e}", path=source) from None
        if meta.get("kind", "raae") != config.kind:
            raise CorpusError(f"corrupt model file: kind {meta.get('kind', 'raae')!r} but its config says "
                              f"{config.kind!r}", path=source)
        names = [f.name for f in fields(ModelStats)]
        missing = [n for f, n in zip(fields(ModelStats), names)
                   if f"stats.{n}" not in t and f.default is not None]
        if missing:
            raise CorpusError(f"corrupt model file: no tensor stats.{missing[0]}", path=source)
        stats = ModelStats(**{n: np.asarray(t[f"stats.{n}"], np.float32) for n in names if f"stats.{n}" in t})
        model = cls(config, skeleton, stats, t, source)
        try:
            model.info = json.loads(meta.get("info", "{}"))
        except json.JSONDecodeError:
            model.info = {}
        return model

    def _init_parts(self) -> None:
        cfg = self.config
        groups = part_channel_groups(cfg)
        self._groups = groups
        ctx = part_context_width(cfg)
        dirs = 2 if cfg.part_bidirectional else 1
        h, layers = cfg.part_hidden, cfg.part_layers or cfg.layers
        width = dirs * h
        self._outs = [(np.ascontiguousarray(self._get(f"outs.{p}.weight", (len(g), width)).T),
                       self._get(f"outs.{p}.bias", (len(g),))) for p, g in enumerate(groups)]
        self._context = None
        if ctx:
            self._context = (np.ascontiguousarray(self._get("context.weight", (ctx, width)).T),
                             self._get("context.bias", (ctx,)))
        in0 = [len(g) + (ctx if p else 0) for p, g in enumerate(groups)]
        parts = list(range(len(groups)))
        # With context the torso steps first (the limbs read its output), then every limb at once.
        self._stacks = [self._recurrence(parts[:1], in0, dirs, h, layers),
                        self._recurrence(parts[1:], in0, dirs, h, layers)] if ctx else \
            [self._recurrence(parts, in0, dirs, h, layers)]

    def _recurrence(self, parts: list[int], in0: list[int], dirs: int, h: int, layers: int) -> _Recurrence:
        """The stacked LSTM of ``parts`` (``lstms.{p}``)."""
        return self._lstm_stack([f"lstms.{p}." for p in parts], [in0[p] for p in parts], dirs, h, layers)

    def _lstm_stack(self, prefixes: list[str], in0: list[int], dirs: int, h: int, layers: int) -> _Recurrence:
        order, scale = _gate_order(h), _gate_scale(h)
        w_ih, b, w_hh = [], [], []
        for layer in range(layers):
            wl, bl, hl = [], [], []
            for prefix, n_in in zip(prefixes, in0):
                n_in = n_in if layer == 0 else dirs * h
                for suffix in ("", "_reverse")[:dirs]:
                    key = f"{prefix}{{}}_l{layer}{suffix}"
                    w = self._get(key.format("weight_ih"), (4 * h, n_in))
                    wl.append(np.ascontiguousarray((w[order] * scale[:, None]).T, np.float32))
                    w = self._get(key.format("weight_hh"), (4 * h, h))
                    hl.append((w[order] * scale[:, None]).T)
                    bias = (self._get(key.format("bias_ih"), (4 * h,))
                            + self._get(key.format("bias_hh"), (4 * h,)))
                    bl.append((bias[order] * scale).astype(np.float32))
            w_ih.append(wl)
            b.append(bl)
            w_hh.append(hl)
        return _Recurrence(w_ih, b, w_hh, dirs, h)

    def _init_body(self) -> None:
        cfg = self.config
        d, dense, c, h = cfg.latent_dim, cfg.dense, cfg.channels, cfg.hidden
        self._fc = [(np.ascontiguousarray(self._get(f"fc{k}.weight", (dense, n)).T),
                     self._get(f"fc{k}.bias", (dense,))) for k, n in ((1, d), (2, dense))]
        self._body = self._lstm_stack(["lstm."], [dense + (c if cfg.pca_skip else 0)], 1, h, cfg.layers)
        self._out = (np.ascontiguousarray(self._get("out.weight", (c, h)).T), self._get("out.bias", (c,)))

    # --- decoding ---------------------------------------------------------------------------
    def chunk_rows(self) -> int:
        """Latents one chunk decodes at most (:data:`CHUNK_FLOATS`)."""
        cfg = self.config
        if self._kind == "linear":
            per = cfg.grain_length * cfg.channels
        elif self._kind == "parts":
            per = cfg.grain_length * len(self._groups) * (2 if cfg.part_bidirectional else 1) * 4 * cfg.part_hidden
        else:
            per = cfg.grain_length * 4 * cfg.hidden
        return max(1, min(1024, CHUNK_FLOATS // per))

    def invariant_rows(self, most: int = 16) -> int:
        """The fewest latents a :meth:`decode` call may hold for every latent to decode to the
        same bits as in any other call: 1 (no product has grains as its rows); ``most`` is
        not needed and kept for :meth:`corpus.model.GrainModel.invariant_rows`'s signature."""
        return 1

    def decode_arrays(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latent ``(N, D)`` float32 -> unit animated-joint quaternions ``(N, L, Ja, 4)`` and raw
        root channels ``(N, L, 5)`` float32, as :meth:`corpus.model.GrainModel.decode_tensor`."""
        y = self._forward(np.ascontiguousarray(z, np.float32))  # (L, N, C) normalized
        raw = y * self._std + self._mean
        ja = len(self.config.joint_indices)
        q = raw[..., :4 * ja].reshape(raw.shape[:2] + (ja, 4))
        q /= np.maximum(np.sqrt(np.einsum("...i,...i->...", q, q))[..., None], np.float32(1e-8))
        return q.transpose(1, 0, 2, 3), raw[..., 4 * ja:].transpose(1, 0, 2)

    def _forward(self, z: np.ndarray) -> np.ndarray:
        """Latents ``(B, D)`` float32 -> normalized grain channels, time-major ``(L, B, C)`` float32."""
        cfg = self.config
        b, length, c = len(z), cfg.grain_length, cfg.channels
        lin = None
        if self._skip_w is not None:
            lin = _grains_product(z, self._skip_w, self._skip_b).reshape(b, length, c).transpose(1, 0, 2)  # (L, B, C)
        if self._kind == "linear":
            return lin
        if self._kind == "body":
            return self._forward_body(z, lin)
        return self._forward_parts(lin)

    def _forward_parts(self, lin: np.ndarray) -> np.ndarray:
        inputs = [np.ascontiguousarray(lin[..., g]) for g in self._groups]  # (L, B, Cp) per part
        if self._context is None:
            outs = self._stacks[0].run(inputs)
        else:
            # The torso first: every limb also reads one linear map of its output.
            torso = self._stacks[0].run(inputs[:1])[0]
            ctx = _frames_product(torso, *self._context)
            outs = [torso] + self._stacks[1].run([np.concatenate([x, ctx], axis=-1) for x in inputs[1:]])
        y = np.array(lin)
        for g, out, (w, bias) in zip(self._groups, outs, self._outs):
            y[..., g] += _frames_product(out, w, bias)
        return y

    def _forward_body(self, z: np.ndarray, lin: np.ndarray | None) -> np.ndarray:
        cfg = self.config
        (w1, b1), (w2, b2) = self._fc
        h = np.tanh(_grains_product(np.tanh(_grains_product(z, w1, b1)), w2, b2))  # (B, dense), every frame
        seq = np.broadcast_to(h, (cfg.grain_length,) + h.shape)
        x = seq if lin is None else np.concatenate([seq, lin], axis=-1)
        out = _frames_product(self._body.run([np.ascontiguousarray(x)])[0], *self._out)
        return out if lin is None else lin + out

    def decode(self, z: np.ndarray, batch_size: int = 1024, full: bool = True) -> Grains:
        """Grains ``(N, L, J, 4)`` decoded from latent vectors ``z (N, D)`` (or ``(D,)``), as
        :meth:`corpus.model.GrainModel.decode`: all joints filled (constant joints get their
        constant rotation), unit quaternions, ``starts`` zeros, ``fps`` the model's;
        ``full=False``: only the modelled joints, ``(N, L, Ja, 4)`` in ``config.joint_indices``
        order. Latents go through in chunks of at most ``batch_size`` and
        :meth:`chunk_rows`, spread over :func:`corpus.model.threads.decode_workers` threads."""
        from .threads import decode_workers, single_blas_thread

        z, rot, root, joints = decoded_grain_buffers(self.config, self.stats, self.skeleton.num_joints, z, full)
        n = len(z)
        # Chunks of at most batch_size and chunk_rows latents, of even sizes (no short last one).
        most = max(1, min(int(batch_size), self.chunk_rows()))
        count = -(-n // most)
        step = -(-n // count) if n else 1
        starts = range(0, n, step)

        def work(i: int) -> None:
            q, r = self.decode_arrays(z[i:i + step])
            rot[i:i + step, :, joints] = q
            root[i:i + step] = r

        workers = min(len(starts), decode_workers())
        with single_blas_thread():
            if workers > 1:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(max_workers=workers) as pool:
                    list(pool.map(work, starts))
            else:
                for i in starts:
                    work(i)
        return grains_from_buffers(rot, root, self.config.fps)

    def __repr__(self) -> str:
        c = self.config
        return (f"NumpyDecoder(name={c.name!r}, kind={c.kind!r}, decoder={self._kind!r}, L={c.grain_length}, "
                f"latent={c.latent_dim}, joints={len(c.joint_indices)}/{c.num_joints})")


def _tensor(t: dict[str, np.ndarray], name: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    """``t[name]`` as float32, checked against the ``shape`` the config implies."""
    if name not in t:
        raise CorpusError(f"model tensors do not match its config: no decoder tensor {name!r}", path=source)
    v = t[name]
    if tuple(v.shape) != tuple(shape):
        raise CorpusError(f"model tensors do not match its config: decoder tensor {name!r} has shape "
                          f"{tuple(v.shape)}, its config implies {tuple(shape)}", path=source)
    return np.asarray(v, np.float32)


def load_numpy_decoder(path: str | Path) -> NumpyDecoder:
    """:class:`NumpyDecoder` of a model file; :class:`CorpusError` if missing or invalid."""
    return NumpyDecoder.from_bytes(read_model_file(path), source=str(path))
