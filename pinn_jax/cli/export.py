"""``python -m pinn_jax.export MODEL_DIR --format casadi|c|onnx --out DIR``: a trained model as
CasADi functions, generated C or ONNX (``pinn_jax.export``), with a ``model.json`` beside it."""

from __future__ import annotations

import argparse
import os
import sys

from pinn_jax import export
from pinn_jax.model import load_pinn


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pinn_jax.export",
                                 description=export.__doc__.splitlines()[0])
    ap.add_argument("model_dir", help="a model directory written by python -m pinn_jax.train")
    ap.add_argument("--format", required=True, choices=export.FORMATS)
    ap.add_argument("--out", required=True, help="the directory to write (must not exist)")
    ap.add_argument("--force", action="store_true", help="replace an existing --out")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"),
                    help="the ONNX model's float type (casadi and c are float64)")
    ap.add_argument("--system", default=None, help="the model's system (registered name or "
                    "module:function); needed when model.json names an import path")
    args = ap.parse_args(argv)
    if os.path.exists(args.out) and not args.force:
        print(f"error: --out {args.out!r} exists; pass --force to replace it", file=sys.stderr)
        return 2
    try:
        model = load_pinn(args.model_dir, system=args.system)
        path = export.export(model, args.format, args.out, force=args.force, dtype=args.dtype)
    except (ValueError, ImportError) as err:  # ModelFileError, UnsupportedOperation, ...
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{args.format} export of {model.system.name!r} written to {path}: "
          f"{', '.join(sorted(os.listdir(path)))}")
    return 0
