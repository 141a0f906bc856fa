"""``python -m pinn_jax.evaluate MODEL_DIR [--out DIR]``: accuracy of a model directory against
the reference integration (``eval.json`` and figures)."""

from __future__ import annotations

import argparse
import os
import sys

from pinn_jax import evaluate
from pinn_jax.io import write_json
from pinn_jax.model import ModelFileError, load_pinn, record_bound


def recorded_settings(path: str, seed: int) -> evaluate.EvalSettings:
    """The evaluation settings the model was trained with (the ``eval`` section of its
    ``config.yaml``, checked by ``config.eval_settings``; the defaults where it has none),
    with ``seed``."""
    import dataclasses

    from omegaconf import OmegaConf

    from pinn_jax.cli import config

    cfg_path = os.path.join(path, "config.yaml")
    cfg = OmegaConf.load(cfg_path) if os.path.isfile(cfg_path) else None
    if cfg is None or "eval" not in cfg:
        return evaluate.EvalSettings(seed=seed)
    return dataclasses.replace(config.eval_settings(cfg), seed=seed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pinn_jax.evaluate",
                                 description=evaluate.__doc__.splitlines()[0])
    ap.add_argument("model_dir")
    ap.add_argument("--out", default=None, help="directory for eval.json and figures "
                    "(default: the model directory)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--seed", type=int, default=evaluate.EvalSettings.seed)
    ap.add_argument("--system", default=None, help="the model's system (registered name or "
                    "module:function); needed when model.json names an import path")
    ap.add_argument("--calibrate", action="store_true", help="calibrate the error bound on "
                    "held-out samples of the evaluation seed and record its factor in the "
                    "model's model.json before evaluating")
    ap.add_argument("--alpha", type=float, default=0.005, help="--calibrate: the share of "
                    "held-out samples the calibrated bound may miss (default 0.005)")
    args = ap.parse_args(argv)
    if not 0.0 < args.alpha < 1.0:
        print(f"error: --alpha={args.alpha}: must be in (0, 1)", file=sys.stderr)
        return 2
    try:
        model = load_pinn(args.model_dir, system=args.system)
    except ModelFileError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        settings = recorded_settings(model.path, args.seed)
    except ValueError as err:
        print(f"error: {model.path}/config.yaml: {err}", file=sys.stderr)
        return 2
    if args.calibrate:
        rec = evaluate.calibrate(model, settings, args.alpha)
        record_bound(model.path, rec)
        model = load_pinn(model.path, system=model.system)
        print(f"bound factor {rec['factor']:.4g} (alpha {args.alpha}) recorded in "
              f"{os.path.join(model.path, 'model.json')}")
    res = evaluate.evaluate(model, settings)
    out = args.out or model.path
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "eval.json"), evaluate.public(res))
    if not args.no_figures:
        from pinn_jax import plots

        plots.model_figures(model, res, out)
    print(evaluate.format_table(evaluate.public(res), model.system))
    print(evaluate.format_bound_table(res["bound"], model.system))
    return 0
