"""The guarded PINN-MPC away from operation: closed loops from starts spread across each state
box, and randomized batched closed loops with the guard on (``make stress`` ->
``results/stress/``).

For each case (the CSTR, the electrode, the four-tank):

- ``starts``: ``--starts`` start states drawn uniformly over the inner 90 % of the box of the
  differential states (seed ``--seed``; a DAE's algebraic states made consistent), the case's
  setpoint schedule over ``--steps`` steps.  Each start runs three controllers on the
  accurate plant with the same noise: the PINN-MPC without the guard, the guarded PINN-MPC
  (``mpc.guard`` of the case, on by default) and the MPC on the true model with the
  error-controlled integrator (``mpc.true_integrator=accurate``, adaptive Dopri8).  Reported:
  the ISE ratios against the true-model MPC (median, p95, max), the share of steps on the
  fallback, predictor failures, bound and move violations and the median time per step.
- ``randomized``: ``--random-n`` scenarios from the steady-state map (``scenarios.randomized``:
  a steady start, three reachable setpoints, fresh noise) of the case's schedule length, run
  batched with the guard on: the share of steps on the fallback, the largest bound over
  tolerance, predictor failures and violations.
- ``coverage``: the shipped model's bound coverage and tightness on the evaluation sets
  (``pinn_jax.evaluate``), raw and calibrated.

    python scripts/stress_study.py [--cases cstr electrochem fourtank] [--starts 8]
    python scripts/stress_study.py --table-only      # rebuild stress.md from stress.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import numpy as np

import pinn_jax as pj
from pinn_jax import closed_loop, evaluate, reference, scenarios
from pinn_jax.cli import setup
from pinn_jax.cli.evaluate import recorded_settings
from pinn_jax.cli.provenance import versions
from pinn_jax.io import write_json, write_text

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # scripts/: docs_results
from docs_results._stress import CONTROLLERS, report  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASES = ("cstr", "electrochem", "fourtank")
CONFIG_DIRS = {"fourtank": os.path.join(ROOT, "examples", "fourtank")}


def experiment(case: str, steps: int) -> Any:
    """The case's closed-loop experiment over ``steps`` steps, the true model on the
    error-controlled integrator."""
    cfg = setup.compose_case(case, [f"closed_loop.steps={steps}", "eval.figures=false",
                                    "mpc.true_integrator=accurate"],
                             config_dir=CONFIG_DIRS.get(case))
    return setup.experiment(cfg)


def start_states(system: pj.System, n: int, seed: int) -> np.ndarray:
    """(n, nx) starts uniform over the inner 90 % of the differential states' box, the
    algebraic states consistent with the nominal input."""
    rng = np.random.default_rng(seed)
    lo, hi = system.x_lo, system.x_hi
    pad = 0.05 * (hi - lo)
    x = rng.uniform(lo + pad, hi - pad, (n, system.nx))
    return np.stack([np.asarray(reference.consistent(system, xi, system.u_nominal)) for xi in x])


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("ise", "guard_steps", "guard_bound_max", "predictor_failures", "fallbacks",
            "max_bound_violation", "max_move_violation")
    return {**{k: summary[k] for k in keys}, "solve_ms_median": summary["solve_time_ms"]["median"]}


def run_starts(exp: Any, model: Any, xs0: np.ndarray) -> list[dict[str, Any]]:
    """Every start under the three controllers: one row per start."""
    ctrls = {"unguarded": closed_loop.pinn_controller(model),
             "guarded": setup.controller(exp, "pinn", model),
             "true": setup.controller(exp, "true")}
    rows = []
    for i, x0 in enumerate(xs0):
        part = exp._replace(x0=x0)
        row = {"x0": x0.tolist()}
        for name, ctrl in ctrls.items():
            row[name] = _row(part.run(ctrl, progress=False)["summary"])
        rows.append(row)
        print(f"  start {i}: x0={np.round(x0, 4).tolist()} ISE "
              + " ".join(f"{n}={row[n]['ise']:.4g}" for n in CONTROLLERS)
              + f" guard steps {row['guarded']['guard_steps']}", flush=True)
    return rows


def ratios(rows: list[dict[str, Any]], name: str) -> dict[str, float]:
    r = np.array([row[name]["ise"] / row["true"]["ise"] for row in rows])
    return {"median": float(np.median(r)), "p95": float(np.percentile(r, 95)),
            "max": float(np.max(r))}


def randomized(exp: Any, model: Any, n: int, seed: int) -> dict[str, Any]:
    """``n`` randomized batched closed loops with the guard on."""
    system = exp.system
    steady = scenarios.steady_state_map(system, 200, seed)
    sc = scenarios.randomized(system, n=n, steps=exp.steps, tracked=exp.tracked, segments=3,
                              seed=seed, steady=steady)
    res = scenarios.run_batch(system, setup.controller(exp, "pinn", model), exp.settings, sc,
                              tracked=exp.tracked, chunk=min(n, 64), progress=False)
    s = res["summary"]
    total = int(s["steps_total"])
    return {"n": n, "steps_total": total, "guard_steps": int(s["guard_steps"]),
            "guard_share": s["guard_steps"] / total, "guard_bound_max": s["guard_bound_max"],
            "predictor_failures": s["predictor_failures"], "fallbacks": s["fallbacks"],
            "max_bound_violation": s["max_bound_violation"],
            "max_move_violation": s["max_move_violation"], "wall_s": s["wall_s"],
            "steps_per_s": s["steps_per_s"]}


def study_case(case: str, args: argparse.Namespace) -> dict[str, Any]:
    exp = experiment(case, args.steps)
    model = setup.load_model(exp)
    t0 = time.perf_counter()
    rows = run_starts(exp, model, start_states(exp.system, args.starts, args.seed))
    steps = sum(r["guarded"]["guard_steps"] for r in rows)
    out = {"steps": exp.steps, "starts": rows, "guard": dict(exp.guard._asdict()),
           "ise_ratio": {n: ratios(rows, n) for n in ("unguarded", "guarded")},
           "guard_share": steps / (len(rows) * exp.steps),
           "solve_ms_median": {n: float(np.median([r[n]["solve_ms_median"] for r in rows]))
                               for n in CONTROLLERS},
           "starts_wall_s": time.perf_counter() - t0}
    if args.random_n > 0:
        out["randomized"] = randomized(exp, model, args.random_n, args.seed)
    full = pj.load_pinn(model.path, system=exp.system)  # float64, as evaluate reads it
    out["coverage"] = evaluate.evaluate(
        full, recorded_settings(full.path, evaluate.EvalSettings.seed))["bound"]
    return out


def _merged(path: str, config: dict[str, Any], cases: dict[str, Any]) -> dict[str, Any]:
    """The record at ``path`` with ``cases`` replaced (the other cases kept when they were run
    with the same ``config``; a record of another config is replaced whole)."""
    import json

    old = {}
    if os.path.isfile(path):
        with open(path) as fh:
            old = json.load(fh)
    kept = old.get("cases", {}) if old.get("config") == config else {}
    order = [c for c in CASES if c in kept or c in cases]
    merged = {**kept, **cases}
    return {"config": config, "versions": versions(), "cases": {c: merged[c] for c in order}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--random-n", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "stress"))
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args(argv)
    path = os.path.join(args.out, "stress.json")
    if args.table_only:
        import json

        with open(path) as fh:
            write_text(os.path.join(args.out, "stress.md"), report(json.load(fh)))
        return 0
    if args.starts < 1 or args.steps < 1 or args.random_n < 0:
        print(f"error: --starts={args.starts} and --steps={args.steps} must be >= 1, "
              f"--random-n={args.random_n} >= 0", file=sys.stderr)
        return 2
    config = {"starts": args.starts, "steps": args.steps, "random_n": args.random_n,
              "seed": args.seed}
    cases = {}
    for case in args.cases:
        print(f"{case}:", flush=True)
        cases[case] = study_case(case, args)
    record = _merged(path, config, cases)
    write_json(path, record)
    write_text(os.path.join(args.out, "stress.md"), report(record))
    print(report(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
