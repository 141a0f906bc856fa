"""The results pages of the docs (``docs/results/*.md``), generated from the committed records
(``results/**/*.json`` and the shipped models' ``metrics.json``): ``python scripts/docs_results``
writes them, ``--check`` only says which are out of date (exit code 1)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from pinn_jax.io import write_text

from . import (
    _accuracy,
    _closed_loop,
    _estimation,
    _export,
    _index,
    _mismatch,
    _mpc_study,
    _plant,
    _scenarios,
    _speed,
    _stress,
    _tuning,
)
from ._format import ROOT

OUT = os.path.join("docs", "results")  # relative to the repository root
PAGES: dict[str, Callable[[], str]] = {
    "index.md": _index.render,
    "accuracy.md": _accuracy.render,
    "closed_loop.md": _closed_loop.render,
    "mpc_study.md": _mpc_study.render,
    "speed.md": _speed.render,
    "export.md": _export.render,
    "estimation.md": _estimation.render,
    "scenarios.md": _scenarios.render,
    "tuning.md": _tuning.render,
    "mismatch.md": _mismatch.render,
    "stress.md": _stress.render,
    "plant.md": _plant.render,
}

__all__ = ["OUT", "PAGES", "main", "render_all", "stale"]


def render_all() -> dict[str, str]:
    """{file name: markdown} of every results page."""
    return {name: render() for name, render in PAGES.items()}


def stale(out: str = OUT) -> list[str]:
    """The pages under ``out`` that differ from what the records give (or are missing)."""
    bad = []
    for name, text in render_all().items():
        path = os.path.join(ROOT, out, name)
        if not os.path.isfile(path) or open(path).read() != text:
            bad.append(os.path.join(out, name))
    return bad


def main(argv: list[str] | None = None) -> int:
    """``python scripts/docs_results [--check] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="python scripts/docs_results", description=__doc__)
    ap.add_argument("--out", default=OUT, help="folder of the pages, relative to the repository")
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 naming the pages that are out of date")
    args = ap.parse_args(argv)
    if args.check:
        bad = stale(args.out)
        for path in bad:
            print(f"out of date: {path} (run python scripts/docs_results)", file=sys.stderr)
        return 1 if bad else 0
    for name, text in render_all().items():
        write_text(os.path.join(ROOT, args.out, name), text)
    print(f"wrote {len(PAGES)} pages to {args.out}")
    return 0
