"""``python -m pinn_jax.export MODEL_DIR --format casadi|c|onnx|rti --out DIR``: a trained model
as CasADi functions, generated C or ONNX, or the rti MPC step of a case's settings on it as
generated C (``pinn_jax.export``), with a ``model.json`` beside it."""

from __future__ import annotations

import argparse
import os
import sys

from pinn_jax import export
from pinn_jax.model import load_pinn


def _settings(args: argparse.Namespace, model):
    """The MPC settings of ``--case`` (default: the model's system) for the rti format."""
    from hydra.errors import HydraException

    from pinn_jax.cli import setup

    case = args.case or model.system.name
    try:
        cfg = setup.compose_case(case, config_dir=args.config_dir)
    except HydraException as err:
        raise ValueError(f"--case {case!r}: no such case config ({str(err).splitlines()[0]})"
                         ) from err
    return setup.experiment(cfg).settings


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
    ap.add_argument("--case", default=None, help="rti: the case whose MPC settings the step "
                    "takes (default: the model's system name)")
    ap.add_argument("--config-dir", default=None, help="rti: a directory with more "
                    "case/<name>.yaml files")
    args = ap.parse_args(argv)
    if os.path.exists(args.out) and not args.force:
        print(f"error: --out {args.out!r} exists; pass --force to replace it", file=sys.stderr)
        return 2
    try:
        model = load_pinn(args.model_dir, system=args.system)
        settings = _settings(args, model) if args.format == "rti" else None
        path = export.export(model, args.format, args.out, force=args.force, dtype=args.dtype,
                             settings=settings)
    except (ValueError, ImportError) as err:  # ModelFileError, UnsupportedOperation, ...
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{args.format} export of {model.system.name!r} written to {path}: "
          f"{', '.join(sorted(os.listdir(path)))}")
    return 0
