"""``python -m pinn_jax.evaluate MODEL_DIR [--out DIR]``: accuracy of a model directory against
the reference integration (``eval.json`` and figures)."""

from __future__ import annotations

import argparse
import os
import sys as _sys

from pinn_jax import evaluate as E
from pinn_jax.cli.config import EvalConfig
from pinn_jax.io import write_json
from pinn_jax.model import ModelFileError, load_pinn


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pinn_jax.evaluate",
                                 description=E.__doc__.splitlines()[0])
    ap.add_argument("model_dir")
    ap.add_argument("--out", default=None, help="directory for eval.json and figures "
                    "(default: the model directory)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--seed", type=int, default=EvalConfig.seed)
    args = ap.parse_args(argv)
    try:
        model = load_pinn(args.model_dir)
    except ModelFileError as err:
        print(f"error: {err}", file=_sys.stderr)
        return 2
    res = E.evaluate(model, EvalConfig(seed=args.seed))
    out = args.out or args.model_dir
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "eval.json"), E.public(res))
    if not args.no_figures:
        from pinn_jax import plots

        plots.model_figures(model, res, out)
    print(E.format_table(E.public(res), model.system))
    return 0
