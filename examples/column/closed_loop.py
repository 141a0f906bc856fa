"""The column's closed loop under a feed disturbance: the PINN-MPC against the same MPC on the
true model, seeds 0-4, batched (``pinn_jax.scenarios``).

The case's schedule (x_D 0.99 -> 0.995 -> 0.99 and x_B 0.01 -> 0.005 -> 0.01 at steps 10 and
70 of 120) with, at mid-run (step 60), the feed rate F up 20 % (1.0 -> 1.2 kmol/min) and
its composition zF from 0.5 to 0.6, in the plant only: the models stay nominal and the
offset-free estimate carries the difference.  The plant is RK4 with 64 substeps per minute,
checked against the accurate integrator on visited steps.  Written: ``column.json`` (ISE per
seed and controller, the ratio summed over the seeds, violations, median time per step).

    PYTHONPATH=examples/column python examples/column/closed_loop.py --model models/column
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from pinn_jax import reference, scenarios
from pinn_jax.cli import setup
from pinn_jax.io import write_json

HERE = os.path.dirname(os.path.abspath(__file__))
F_FACTOR, ZF_AFTER = 1.2, 0.6
PLANT = reference.Integrator(solver="rk4", fixed_steps=64, throw=False)


def scenario_set(exp, seeds: int) -> scenarios.ScenarioSet:
    """The case's start and schedule under ``seeds`` noise seeds, F and zF stepped at
    mid-run in the plant."""
    system, steps = exp.system, exp.steps
    at = steps // 2
    f = np.full((seeds, steps), float(system.params["F"]))
    z = np.full((seeds, steps), float(system.params["zF"]))
    f[:, at:] *= F_FACTOR
    z[:, at:] = ZF_AFTER
    return scenarios.ScenarioSet(
        np.tile(exp.x0, (seeds, 1)), np.tile(exp.u_prev, (seeds, 1)),
        np.tile(exp.setpoint[None], (seeds, 1, 1)),
        np.stack([scenarios.noise_of_seed(system, s, steps) for s in range(seeds)]),
        {"F": f, "zF": z}, np.arange(seeds))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/column")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=None, help="default: the case's 120")
    ap.add_argument("--chunk", type=int, default=None,
                    help="scenarios solved together (default: all; 1: one at a time)")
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
    cfg = setup.compose_case("column", over, config_dir=HERE)
    exp = setup.experiment(cfg)
    sc = scenario_set(exp, args.seeds)
    ctrls = {"pinn": setup.controller(exp, "pinn"), "true": setup.controller(exp, "true")}
    runs = {n: scenarios.run_batch(exp.system, c, exp.settings, sc, tracked=exp.tracked,
                                   plant=PLANT, plant_check=16, chunk=args.chunk,
                                   progress=True)["summary"]
            for n, c in ctrls.items()}
    ise = {n: np.asarray(r["ise"]) for n, r in runs.items()}
    out = {"seeds": args.seeds, "steps": exp.steps, "disturbance": {
        "step": exp.steps // 2, "F_factor": F_FACTOR, "zF_after": ZF_AFTER},
        "controllers": {n: c.name for n, c in ctrls.items()},
        "ise": {n: v.tolist() for n, v in ise.items()},
        "ise_ratio_summed": float(ise["pinn"].sum() / ise["true"].sum()),
        "ise_ratio_per_seed": (ise["pinn"] / ise["true"]).tolist(),
        "summary": {n: {k: r[k] for k in r if k != "ise"} for n, r in runs.items()}}
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "column.json"), out)
    print(f"PINN/true ISE summed over {args.seeds} seeds: {out['ise_ratio_summed']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
