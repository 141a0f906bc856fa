"""Benchmark: speed (and the accuracy that comes with it) of the PINN against numerical
integration, inside and outside the MPC.  ``make bench`` / ``python scripts/benchmark``.

Every timed call is jitted, warmed up (compile time reported separately) and wrapped in
``block_until_ready``; each figure is the median (and spread) of several repeats, and every
comparison is a ratio of two measurements taken side by side in the same run.  Writes
``results/benchmark.json``, ``results/benchmark.md``, ``results/benchmark_scaling.png`` and,
with the ``state_scaling`` section, ``results/benchmark_states.png``.

``SECTIONS`` is the one table of sections, in the order of a full run; ``--only NAME ...``
reruns some of them and merges them into an existing ``benchmark.json``.  A section is a
function of one ``Case`` that returns its JSON block (None: not run on that case).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from typing import Any

from pinn_jax.io import write_json, write_text

from ._batch import batch, batch_rti, closed_loop_gradient
from ._case import Case
from ._estimation import estimation_update
from ._export import export_section
from ._export_loops import export_closed_loops
from ._export_rti import export_rti
from ._guard import guard_section
from ._mpc import mpc_runs, plain_command, step_breakdown
from ._numerics import gradient, prediction, rk4, scaling
from ._report import markdown, scaling_plot, states_plot
from ._states import state_scaling
from ._timing import latency, machine, timeit, updated
from ._training import accuracy, adam_throughput, recipes

__all__ = ["SECTIONS", "Case", "latency", "main", "markdown", "timeit"]

SECTIONS: dict[str, Callable[[Case], Any]] = {
    "prediction": prediction,
    "gradient": gradient,
    "rk4": rk4,
    "mpc": mpc_runs,
    "step_breakdown": step_breakdown,
    "guard": guard_section,
    "plain_command": plain_command,
    "scaling": scaling,
    "state_scaling": state_scaling,
    "training": adam_throughput,
    "recipes": recipes,
    "accuracy": accuracy,
    "estimation": estimation_update,
    "batch": batch,
    "batch_rti": batch_rti,
    "closed_loop_gradient": closed_loop_gradient,
    "export": export_section,
    "export_closed_loops": export_closed_loops,
    "export_rti": export_rti,
}


def parser() -> argparse.ArgumentParser:
    """The command line of ``python scripts/benchmark``."""
    ap = argparse.ArgumentParser(prog="python scripts/benchmark",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--cases", nargs="+", default=["cstr", "electrochem", "fourtank"])
    ap.add_argument("--config-dir", default="examples/fourtank",
                    help="a directory with more case/<name>.yaml files")
    ap.add_argument("--mpc-steps", type=int, default=None,
                    help="closed-loop steps per MPC row (default: the case's full schedule)")
    ap.add_argument("--scaling-steps", type=int, default=20,
                    help="closed-loop steps per row of the state_scaling section")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides for every case (model_dir=models/column)")
    ap.add_argument("--train-steps", type=int, default=200)
    ap.add_argument("--recipes", nargs="*", default=["fourtank"],
                    help="the cases whose default and Adam-only recipes are trained side by "
                         "side (section recipes; minutes each)")
    ap.add_argument("--quick", action="store_true",
                    help="skip the accurate (adaptive) reference at batch 4096, the slowest row")
    ap.add_argument("--only", nargs="+", choices=list(SECTIONS), default=None,
                    help="run only these sections and merge them into an existing "
                         "OUT/benchmark.json (the other sections are kept as they are)")
    return ap


def run_case(case: Case, names: list[str]) -> dict[str, Any]:
    """The sections ``names`` of one case, in ``SECTIONS`` order: {name: block}, without the
    sections that do not apply to the case."""
    out = {}
    for name in [n for n in SECTIONS if n in names]:
        block = SECTIONS[name](case)
        if block is not None:
            out[name] = block
    return out


def _write(out: str, results: dict, plot: bool) -> str:
    write_json(os.path.join(out, "benchmark.json"), results)
    md = markdown(results)
    write_text(os.path.join(out, "benchmark.md"), md + "\n")
    if plot:
        scaling_plot(results, os.path.join(out, "benchmark_scaling.png"))
    if any("state_scaling" in r for r in results["cases"].values()):
        states_plot(results, os.path.join(out, "benchmark_states.png"))
    return md


def run_all(args: argparse.Namespace) -> int:
    """Every section of every case: a new ``benchmark.json``, ``.md`` and scaling figure."""
    t0 = time.perf_counter()
    results = machine()
    for name in args.cases:
        case = Case(name, args)
        results["cases"][name] = {"P": case.exp.settings.P, **run_case(case, list(SECTIONS))}
        print(f"{name}: done ({time.perf_counter() - t0:.0f} s)")
    results["wall_time_s"] = time.perf_counter() - t0
    print(_write(args.out, results, plot=True))
    return 0


def update_sections(args: argparse.Namespace) -> int:
    """The sections ``args.only`` of every case, merged into ``OUT/benchmark.json`` (each with
    the runtime it ran under, in ``updated``); ``benchmark.md`` rewritten."""
    path = os.path.join(args.out, "benchmark.json")
    if not os.path.isfile(path):
        raise SystemExit(f"--only needs an existing {path}: run the full benchmark first")
    with open(path) as fh:
        results = json.load(fh)
    t0 = time.perf_counter()
    for name in args.cases:
        case = results["cases"].setdefault(name, {})
        for sec, block in run_case(Case(name, args), args.only).items():
            case[sec] = block
            case.setdefault("updated", {})[sec] = updated()
        print(f"{name}: {', '.join(args.only)} done ({time.perf_counter() - t0:.0f} s)")
    print(_write(args.out, results, plot=False))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python scripts/benchmark [--only SECTION ...] [--out DIR] ...``."""
    args = parser().parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    return update_sections(args) if args.only else run_all(args)
