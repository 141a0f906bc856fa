"""The main job (``make demo``): closed-loop MPC with the shipped PINNs and with the true model,
for both cases, on the shipped defaults.

For each case it runs MPC on the PINN (plain and offset-free) and on the nonlinear model, on the
same noisy plant and noise seed, writes every run's ``summary.json`` / ``closed_loop.npz``, the
figures (closed loops overlaid, time per MPC step) and a comparison table
(``results/demo/summary.md``, ``results/demo/demo.json``), and prints the table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from pinn_jax import closed_loop as CL
from pinn_jax import config, mpc, plots, systems
from pinn_jax.model import ModelFileError, load_pinn, write_json


def run_case(case: str, seed: int, out: str, models_dir: str, steps: int | None,
             progress: bool) -> list[dict]:
    sys_ = systems.get(case)
    cfg = config.compose("mpc", [f"case={case}", f"seed={seed}"])
    config.validate_closed_loop(cfg)
    settings = mpc.settings_from_config(sys_, cfg.mpc)
    n = int(steps or cfg.closed_loop.steps)
    sp = CL.setpoint_schedule(list(cfg.closed_loop.setpoint_steps),
                              list(cfg.closed_loop.setpoint_values), n)
    x0, u_prev = CL.initial_state(sys_, cfg.closed_loop.x0, cfg.closed_loop.u_prev)
    model = load_pinn(os.path.join(models_dir, case), system=case)
    runs = [
        ("pinn", CL.pinn_controller(model), settings),
        ("pinn-offset-free", CL.pinn_controller(model), settings._replace(offset_free=True)),
        ("true", CL.true_controller(sys_, str(cfg.mpc.true_integrator)), settings),
    ]
    results = []
    for label, ctrl, st in runs:
        res = CL.run(sys_, ctrl, st, steps=n, setpoint=sp, tracked=int(cfg.closed_loop.tracked),
                     seed=seed, x0=x0, u_prev=u_prev, progress=progress)
        res["label"] = label
        CL.save(res, os.path.join(out, f"{case}-{label}"))
        results.append(res)
    plots.closed_loop_figure([results[0], results[2]],
                             os.path.join(out, f"fig_closed_loop_{case}.png"),
                             labels=["PINN", f"nonlinear model ({results[2]['summary']['predictor']})"])
    plots.solve_time_figure([results[0], results[2]], os.path.join(out, f"fig_solve_time_{case}.png"),
                            labels=["PINN-MPC", "true-model MPC"])
    return results


def table(all_results: dict[str, list[dict]]) -> str:
    head = ("| case | MPC on | ISE | IAE | sum abs dU | bound viol. | move viol. | failures | "
            "median ms | p95 ms | speed-up vs true |")
    lines = [head, "|" + "---|" * 11]
    for case, results in all_results.items():
        true_med = results[-1]["summary"]["solve_time_ms"]["median"]
        for r in results:
            s = r["summary"]
            med = s["solve_time_ms"]["median"]
            du = ", ".join(f"{v:.3g}" for v in s["du_abs_sum"])
            lines.append(
                f"| {case} | {r['label']} | {s['ise']:.4g} | {s['iae']:.4g} | {du} | "
                f"{s['max_bound_violation']:.1e} | {s['max_move_violation']:.1e} | "
                f"{s['solver_failures']} | {med:.3g} | {s['solve_time_ms']['p95']:.3g} | "
                f"{true_med / med:.1f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["cstr", "electrochem"],
                    choices=list(systems.names()))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/demo")
    ap.add_argument("--models", default="models")
    ap.add_argument("--steps", type=int, default=None, help="override the closed-loop length")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    all_results = {}
    try:
        for case in args.cases:
            all_results[case] = run_case(case, args.seed, args.out, args.models, args.steps,
                                         not args.no_progress)
    except ModelFileError as err:
        print(f"error: {err}\n(the shipped models live in models/; `make train` rebuilds them)",
              file=sys.stderr)
        return 2
    md = table(all_results)
    summary = {case: [dict(r["summary"], label=r["label"]) for r in res]
               for case, res in all_results.items()}
    for case, res in all_results.items():
        ise_p, ise_t = res[0]["summary"]["ise"], res[-1]["summary"]["ise"]
        ise_o = res[1]["summary"]["ise"]
        summary[case + "_comparison"] = {
            "ise_ratio_pinn_vs_true": ise_p / ise_t,
            "ise_ratio_offset_free_vs_true": ise_o / ise_t,
            "speedup_median": res[-1]["summary"]["solve_time_ms"]["median"]
            / res[0]["summary"]["solve_time_ms"]["median"],
            "final_tracking_error": float(np.abs(res[0]["records"]["x_plant"][-1, 0]
                                                 - res[0]["records"]["setpoint"][-1])),
        }
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(os.path.join(args.out, "demo.json"), summary)
    with open(os.path.join(args.out, "summary.md"), "w") as fh:
        fh.write(md + "\n")
    print(md)
    for case in all_results:
        c = summary[case + "_comparison"]
        print(f"{case}: PINN-MPC ISE / true-model ISE = {c['ise_ratio_pinn_vs_true']:.3f} "
              f"(offset-free {c['ise_ratio_offset_free_vs_true']:.3f}), median speed-up "
              f"{c['speedup_median']:.1f}x")
    print(f"figures and records in {args.out}/ ({summary['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
