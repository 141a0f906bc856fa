"""``python -m pinn_jax.evaluate MODEL_DIR [--out DIR]``: accuracy of a model directory against
the reference integration (``eval.json`` and figures)."""

from __future__ import annotations

import argparse
import os
import sys

from pinn_jax import evaluate
from pinn_jax.io import write_json
from pinn_jax.model import ModelFileError, load_pinn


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
    args = ap.parse_args(argv)
    try:
        model = load_pinn(args.model_dir, system=args.system)
    except ModelFileError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    res = evaluate.evaluate(model, evaluate.EvalSettings(seed=args.seed))
    out = args.out or model.path
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "eval.json"), evaluate.public(res))
    if not args.no_figures:
        from pinn_jax import plots

        plots.model_figures(model, res, out)
    print(evaluate.format_table(evaluate.public(res), model.system))
    return 0
