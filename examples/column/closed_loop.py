"""The column's closed loop under a feed disturbance: the PINN-MPC against the same MPC on the
true model, noise seeds 0-4.

The case's schedule (x_D 0.99 -> 0.995 -> 0.99 and x_B 0.01 -> 0.005 -> 0.01 at steps 10 and
70 of 120) with, at mid-run (step 60), the feed rate F up 20 % (1.0 -> 1.2 kmol/min) and
its composition zF from 0.5 to 0.6, in the plant only (``closed_loop.run``'s
``plant_params``): the models stay nominal and the offset-free estimate carries the
difference.  The plant is the accurate (adaptive) reference integration.  Written:
``column.json`` (ISE per seed and controller, the ratio summed over the seeds, the largest
bound and move violations, median time per step).

    PYTHONPATH=examples/column python examples/column/closed_loop.py --model models/column
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from pinn_jax.cli import setup
from pinn_jax.io import write_json

HERE = os.path.dirname(os.path.abspath(__file__))
F_FACTOR, ZF_AFTER = 1.2, 0.6
KEYS = ("ise", "iae", "max_bound_violation", "max_move_violation", "fallbacks",
        "not_converged", "solve_time_ms")


def disturbance(exp) -> dict[str, np.ndarray]:
    """F and zF per step (steps,): nominal, then stepped at mid-run."""
    at, p = exp.steps // 2, exp.system.params
    f = np.full(exp.steps, float(p["F"]))
    z = np.full(exp.steps, float(p["zF"]))
    f[at:] *= F_FACTOR
    z[at:] = ZF_AFTER
    return {"F": f, "zF": z}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/column")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=None, help="default: the case's 120")
    ap.add_argument("--guard", action="store_true", help="the PINN-MPC with mpc.guard on")
    ap.add_argument("--out", default=os.path.join("results", "column"))
    args = ap.parse_args(argv)
    if args.seeds < 1 or (args.steps is not None and args.steps < 2):
        print(f"error: --seeds={args.seeds} must be >= 1 and --steps={args.steps} >= 2",
              file=sys.stderr)
        return 2
    over = [f"model_dir={args.model}", "eval.figures=false",
            f"mpc.guard.enabled={str(args.guard).lower()}"]
    if args.steps is not None:
        over.append(f"closed_loop.steps={args.steps}")
    exp = setup.experiment(setup.compose_case("column", over, config_dir=HERE))
    sched = disturbance(exp)
    ctrls = {"pinn": setup.controller(exp, "pinn"), "true": setup.controller(exp, "true")}
    runs = {n: [] for n in ctrls}
    for seed in range(args.seeds):
        for n, c in ctrls.items():
            s = exp.run(c, seed=seed, progress=False, plant_params=sched)["summary"]
            runs[n].append({k: s[k] for k in KEYS})
            print(f"seed {seed} {c.name}: ISE {s['ise']:.4f}, median step "
                  f"{s['solve_time_ms']['median']:.0f} ms", flush=True)
    ise = {n: np.array([r["ise"] for r in v]) for n, v in runs.items()}
    out = {"seeds": args.seeds, "steps": exp.steps, "plant": "accurate reference",
           "disturbance": {"step": exp.steps // 2, "F_factor": F_FACTOR, "zF_after": ZF_AFTER},
           "controllers": {n: c.name for n, c in ctrls.items()},
           "ise": {n: v.tolist() for n, v in ise.items()},
           "ise_ratio_summed": float(ise["pinn"].sum() / ise["true"].sum()),
           "ise_ratio_per_seed": (ise["pinn"] / ise["true"]).tolist(),
           "max_bound_violation": max(r["max_bound_violation"] for v in runs.values() for r in v),
           "max_move_violation": max(r["max_move_violation"] for v in runs.values() for r in v),
           "runs": runs}
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "column.json"), out)
    print(f"PINN/true ISE summed over {args.seeds} seeds: {out['ise_ratio_summed']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
