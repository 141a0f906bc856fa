"""``python -m pinn_jax.history export DB --out run.csv [--case NAME]``: a historian's cycles
as the CSV that ``pinn_jax.data`` reads (``train.data=[run.csv]``).  Exit 2 naming the
problem; nothing is written then."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pinn_jax.history")
    sub = ap.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write a historian's cycles as a pinn_jax.data CSV")
    ex.add_argument("db")
    ex.add_argument("--out", required=True)
    ex.add_argument("--case", default=None, help="the system (default: the historian's)")
    ex.add_argument("--config-dir", default=None)
    args = ap.parse_args(argv)
    from pinn_jax import historian
    from pinn_jax.cli import setup
    from pinn_jax.io import write_text

    try:
        case = args.case or historian.system_of(args.db)
        exp = setup.experiment(setup.compose_case(case, config_dir=args.config_dir))
        text = historian.export_csv(args.db, exp.system)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_text(args.out, text)
    print(f"{args.out}: {text.count(chr(10)) - 1} cycles")
    return 0


__all__ = ["main"]
