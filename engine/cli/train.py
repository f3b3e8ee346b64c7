"""``gdance train`` and ``gdance evaluate``: fit a grain model, measure one against PCA."""

from __future__ import annotations

from engine.cli.args import check_positive

import argparse
import json
import os
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a grain autoencoder on BVH recordings",
                       description="Train the recurrent adversarial autoencoder on BVH files or folders. "
                                   "Takes are split 80/20 by take; the best validation weights are kept. "
                                   "Runs unchanged under torchrun (DistributedDataParallel, gloo).")
    p.add_argument("inputs", nargs="+", metavar="BVH_OR_DIR", help="BVH files or folders of them")
    p.add_argument("--preset", default="model8",
                   help="model8, model128, 8 or 64 (default: model8); pca8 or pca64: the linear models of "
                        "'corpus build --quick', fitted in seconds")
    p.add_argument("-o", "--output", required=True, help="model file to write (.safetensors)")
    p.add_argument("--source-fps", type=float, default=None, help="true frame rate of the inputs (CMU salsa: 60)")
    p.add_argument("--fps", type=float, default=None, help="model frame rate (default: the preset's, 50)")
    p.add_argument("--epochs", type=int, default=None, help="maximum epochs (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split, init and data order (default 0)")
    p.add_argument("--resume", metavar="CKPT", default=None, help="continue from a checkpoint exactly")
    p.add_argument("--checkpoint", metavar="CKPT", default=None,
                   help="checkpoint file to write (default: OUTPUT with .ckpt appended)")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="N", help="checkpoint every N epochs (default 1)")
    p.add_argument("--metrics", metavar="FILE.jsonl", default=None, help="append one JSON line per epoch")
    p.add_argument("--all-takes", action="store_true",
                   help="train on every take, none held out: runs exactly --epochs epochs (required; take it "
                        "from a held-out run of the same recipe) and keeps the last weights")
    p.add_argument("--refine-steps", type=int, default=None, metavar="N",
                   help="encode-time refinement steps stored in the model (default: the preset's)")
    p.add_argument("--snapshots", metavar="DIR", default=None,
                   help="also write the model after every epoch to DIR/epoch-NNN.safetensors")
    p.add_argument("--keep-glitches", action="store_true",
                   help="train on the takes as recorded (default: repair tracking glitches first, as corpus build does)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N", help="stop after N steps (for tests)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    p.add_argument("--half", action="store_true", help="store weights as float16")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="reconstruction error and prior fit of a model vs PCA",
                       description="Encode and decode every grain of the given recordings and compare with "
                                   "plain PCA of the animated joints' quaternions (as many components as the "
                                   "latent has dimensions, fit on the model's training grains where known) and "
                                   "with the mean grain for the root; also with the normalized PCA stored in "
                                   "the model.")
    p.add_argument("--corpus", required=True, metavar="CORPUS_OR_MODEL",
                   help="a model file, a corpus file, or 'default' (the embedded default models)")
    p.add_argument("inputs", nargs="+", metavar="BVH", help="BVH files or folders")
    p.add_argument("--source-fps", type=float, default=None, help="true frame rate of the inputs")
    p.add_argument("--refine-steps", type=int, default=None, metavar="N",
                   help="encode-time refinement steps (default: each model's own setting; 0 = encoder only)")
    p.add_argument("--pca-fit", nargs="+", default=None, metavar="BVH",
                   help="recordings the PCA baseline is fit on (default: the grains of the corpus the models come "
                        "from, the training takes for 'default'; for a model file, the recordings evaluated)")
    p.add_argument("--json", action="store_true", help="print {\"scales\": {name: metrics}}")
    p.set_defaults(func=cmd_evaluate)


def cmd_train(args: argparse.Namespace) -> int:
    import torch
    import torch.distributed as dist

    from corpus.errors import GdanceError
    from corpus.model import preset, save_model
    from corpus.train import load_takes, train

    check_positive(args.source_fps, "--source-fps")
    check_positive(args.fps, "--fps")
    check_positive(args.epochs, "--epochs")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        cfg = preset(args.preset)
    except KeyError as e:
        raise GdanceError(str(e.args[0]), path="--preset") from None
    if args.fps is not None:
        cfg = cfg.replace(fps=float(args.fps))
    if args.refine_steps is not None:
        if args.refine_steps < 0:
            raise GdanceError(f"--refine-steps must be 0 or more, got {args.refine_steps}")
        cfg = cfg.replace(refine_steps=int(args.refine_steps))
    if args.all_takes and args.epochs is None:
        raise GdanceError("--all-takes needs --epochs N (there is no held-out take to stop on)")
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("gloo")
    torch.use_deterministic_algorithms(True)
    try:
        takes = load_takes(args.inputs, cfg.fps, args.source_fps, cfg.trim_start, clean=not args.keep_glitches)
        ckpt = args.checkpoint or (args.output + ".ckpt")
        model = train(takes, cfg, seed=args.seed, epochs=args.epochs, resume=args.resume, checkpoint=ckpt,
                      checkpoint_every=args.checkpoint_every, metrics=args.metrics,
                      progress=not args.no_progress, max_steps=args.max_steps, all_takes=args.all_takes,
                      snapshots=args.snapshots)
        rank = dist.get_rank() if distributed else 0
        if rank == 0:
            save_model(model, args.output, half=args.half)
            info = model.info
            print(f"wrote {args.output}: {model!r}, best epoch {info.get('best_epoch')}, "
                  f"val angle error {info.get('best_val_angle_error_deg', float('nan')):.3f} deg, "
                  f"{info.get('train_time_s')} s", file=sys.stderr)
    finally:
        if distributed and dist.is_initialized():
            dist.destroy_process_group()
    return 0


def load_models(spec: str) -> dict:
    """Models by scale name from 'default', a model file, or a corpus file."""
    from pathlib import Path

    from corpus.errors import CorpusError
    from corpus.model import load_default_models, load_model

    if spec == "default":
        return load_default_models()
    path = Path(spec)
    if not path.exists():
        raise CorpusError("no such corpus or model file", path=spec)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(b"\x89HDF"):
        try:
            from corpus import store  # written by the corpus-store contributor
        except ImportError:
            raise CorpusError("corpus files are not supported by this build", path=spec) from None
        return store.load_corpus_models(path)
    m = load_model(path)
    return {m.config.name: m}


def fit_grains(spec: str, models: dict, pca_fit: list[str] | None, source_fps: float | None) -> tuple[dict, str]:
    """The grains the PCA baseline of each scale is fit on, and what they are (``pca_fit``).

    ``pca_fit`` recordings if given ("fit recordings"); else the grains of the corpus the models
    come from ("training takes (default corpus)" for ``default``, whose takes the shipped models
    were trained on; "corpus" for a corpus file); else ``{}`` ("inputs": the recordings evaluated).
    """
    from pathlib import Path

    if pca_fit:
        from corpus.train import load_takes, take_grains

        out = {}
        for name, m in models.items():
            takes = load_takes(pca_fit, m.config.fps, source_fps, m.config.trim_start)
            out[name] = take_grains(takes, m.config.grain_length, m.config.hop)
        return out, "fit recordings"
    is_corpus = spec == "default" or (Path(spec).is_file() and Path(spec).read_bytes()[:4] == b"\x89HDF")
    if not is_corpus:
        return {}, "inputs"
    import numpy as np

    from corpus.store import Corpus

    c = Corpus.open(spec)
    out = {name: c.grain_features(name, np.arange(len(c.scales[name]))) for name in models if name in c.scales}
    return out, "training takes (default corpus)" if spec == "default" else "corpus"


def evaluate_takes(models: dict, inputs: list[str], source_fps: float | None,
                   refine_steps: int | None = None, fit: dict | None = None, fit_source: str = "inputs") -> dict:
    """``{"scales": {name: metrics}}`` for every model on every grain of ``inputs``.

    ``fit``: per scale, the grains the PCA baseline is fit on (:func:`fit_grains`; missing:
    the recordings evaluated), named ``fit_source``.

    Besides :func:`corpus.evaluate.evaluate_model`'s metrics, each scale reports how fast
    1024 random latents move (:func:`corpus.evaluate.random_latent_turns`): against the
    fastest turns of the model's training grains (``random_speed_ratio_*``: the corpus's own
    maximum; ``random_speed_reference`` says ``"training"``) and against those of ``inputs``
    (``random_speed_ratio_inputs_*``). A model file too old to record its training grains'
    turns is measured against ``inputs`` for both (reference ``"inputs"``).
    """
    import numpy as np

    from corpus.evaluate import evaluate_model, joint_turn_speeds, random_latent_turns, speed_ratios
    from corpus.train import load_takes, take_grains

    out = {}
    cache: dict = {}
    for name, model in models.items():
        key = (model.config.fps, model.config.trim_start)
        if key not in cache:
            cache[key] = load_takes(inputs, model.config.fps, source_fps, model.config.trim_start)
        takes = cache[key]
        if not takes[0].motion.skeleton.same_hierarchy(model.skeleton):
            from corpus.errors import CorpusError

            raise CorpusError(f"recordings do not use the skeleton model {name!r} was trained on",
                              path=inputs[0])
        grains = take_grains(takes, model.config.grain_length, model.config.hop)
        f = (fit or {}).get(name)
        out[name] = evaluate_model(model, grains, refine_steps, fit=f, fit_source=fit_source if f is not None else "inputs")
        seen = np.max([joint_turn_speeds(t.features.rotations, t.features.fps).max(axis=0) for t in takes], axis=0)
        seen = seen[np.asarray(model.config.joint_indices)]
        own = model.stats.joint_speed_max
        turns = random_latent_turns(model)
        out[name].update(speed_ratios(turns, seen if own is None else own))
        out[name]["random_speed_reference"] = "inputs" if own is None else "training"
        out[name].update({k.replace("ratio_", "ratio_inputs_"): v for k, v in speed_ratios(turns, seen).items()})
    return {"scales": out}


def cmd_evaluate(args: argparse.Namespace) -> int:
    import torch

    check_positive(args.source_fps, "--source-fps")
    torch.set_num_threads(min(torch.get_num_threads(), 2))
    if args.refine_steps is not None and args.refine_steps < 0:
        from corpus.errors import GdanceError

        raise GdanceError(f"--refine-steps must be 0 or more, got {args.refine_steps}")
    models = load_models(args.corpus)
    fit, fit_source = fit_grains(args.corpus, models, args.pca_fit, args.source_fps)
    result = evaluate_takes(models, args.inputs, args.source_fps, args.refine_steps, fit, fit_source)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for name, m in result["scales"].items():
        print(f"scale {name}: {m['num_grains']} grains, {m['refine_steps']} refinement steps; PCA fit on "
              f"{m['pca_fit']} ({m['pca_fit_grains']} grains)")
        print(f"  angle error   {m['angle_error_deg']:.3f} deg   (plain PCA {m['pca_angle_error_deg']:.3f}, "
              f"ratio {m['angle_error_ratio']:.3f}; normalized PCA {m['pca_normalized_angle_error_deg']:.3f})")
        print(f"  MPJPE/height  {m['mpjpe_rel']:.4f}       (plain PCA {m['pca_mpjpe_rel']:.4f})")
        print(f"  root height   {m['root_height_rmse']:.4f}        (mean grain {m['pca_root_height_rmse']:.4f}), "
              f"velocity {m['root_velocity_rmse']:.4f} /s (mean grain {m['pca_root_velocity_rmse']:.4f}), "
              f"yaw rate {m['yaw_rate_rmse']:.4f} rad/s (mean grain {m['pca_yaw_rate_rmse']:.4f})")
        print(f"  latent        |mean| <= {m['latent_mean_abs_max']:.3f}, std {m['latent_std_min']:.3f}"
              f"..{m['latent_std_max']:.3f}   (whitened PCA |mean| <= {m['pca_latent_mean_abs_max']:.3f}, std "
              f"{m['pca_latent_std_min']:.3f}..{m['pca_latent_std_max']:.3f})")
        if "random_nn_ratio" in m:
            print(f"  random draws  nearest real grain {m['random_nn_median']:.4f} heights (median; PCA samples "
                  f"{m['pca_random_nn_median']:.4f}), random_nn_ratio {m['random_nn_ratio']:.3f}")
        if m["random_speed_reference"] == "training":
            print(f"  random latents fastest joint {m['random_speed_ratio_max']:.2f}x the training grains' fastest "
                  f"(median grain {m['random_speed_ratio_median']:.2f}x, 1024 draws); "
                  f"{m['random_speed_ratio_inputs_max']:.2f}x these recordings' fastest")
        else:
            print(f"  random latents fastest joint {m['random_speed_ratio_max']:.2f}x these recordings' fastest "
                  f"(median grain {m['random_speed_ratio_median']:.2f}x, 1024 draws; the model file does not "
                  f"record its training grains' turns)")
    return 0
