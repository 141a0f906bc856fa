"""The main job (``make demo``): closed-loop MPC with the shipped PINNs and with the true model,
for every shipped case (CSTR, electrode, and the four-tank user plant of ``examples/fourtank``),
on the shipped defaults.

For each case it runs MPC on the PINN and on the nonlinear model, each with the shipped settings
and with offset-free correction switched the other way (``-plain`` / ``-offset-free`` rows), and,
when it can run, the CasADi + IPOPT peer NMPC, on the same noisy plant and seed (else a
one-line reason why not); it writes every run's ``summary.json`` / ``closed_loop.npz``, the
figures (closed loops overlaid, time per MPC step) and a comparison table
(``results/demo/summary.md``, ``results/demo/demo.json``), and prints the table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from pinn_jax import closed_loop, mpc, plots
from pinn_jax.cli import setup
from pinn_jax.io import write_json, write_text
from pinn_jax.model import ModelFileError

CASES = ("cstr", "electrochem", "fourtank")


def run_case(case: str, seed: int, out: str, models_dir: str, steps: int | None,
             progress: bool, config_dir: str | None = None) -> list[dict]:
    limited = setup.has_limits(case, config_dir)
    # with a limits file, every row reports the plant's excess over the limits; the shipped
    # rows leave them unenforced (state_penalty 0), the "-limited" rows enforce them
    watch = [f"limits={case}", "mpc.state_penalty=0"] if limited else []
    exp = setup.experiment(setup.compose_case(case, [f"seed={seed}", *watch], config_dir=config_dir),
                       steps)
    model = setup.load_model(exp, os.path.join(models_dir, case))
    runs = setup.comparison_runs(exp, model)
    why = setup.peer_unavailable(exp)
    if why is not None:
        print(f"note: {case}: the CasADi + IPOPT peer row is skipped: {why}")
    results = []
    for label, ctrl, st in runs:
        res = exp.run(ctrl, st, progress=progress)
        res["label"] = label
        closed_loop.save(res, os.path.join(out, f"{case}-{label}"))
        results.append(res)
    if limited:
        exp_l = setup.experiment(setup.compose_case(case, [f"seed={seed}", f"limits={case}"],
                                            config_dir=config_dir), steps)
        ctrls = {label: ctrl for label, ctrl, _ in runs}
        for label in ("pinn", "true", "casadi-ipopt"):
            if label in ctrls:
                res = exp_l.run(ctrls[label], exp_l.settings, progress=progress)
                res["label"] = f"{label}-limited"
                closed_loop.save(res, os.path.join(out, f"{case}-{label}-limited"))
                results.append(res)
    pinn, true = by_label(results, "pinn"), by_label(results, "true")
    plots.closed_loop_figure(exp.system, [pinn, true],
                             os.path.join(out, f"fig_closed_loop_{case}.png"),
                             labels=["PINN", f"nonlinear model ({true['summary']['predictor']})"])
    if limited:
        shown = [r for r in (by_label(results, "pinn"), by_label(results, "pinn-limited"),
                             by_label(results, "true-limited"),
                             by_label(results, "casadi-ipopt-limited")) if r is not None]
        names = {"pinn": "PINN, limits not enforced", "pinn-limited": "PINN, limits enforced",
                 "true-limited": "nonlinear model, limits enforced",
                 "casadi-ipopt-limited": "CasADi + IPOPT, limits enforced"}
        plots.closed_loop_figure(exp.system, shown,
                                 os.path.join(out, f"fig_closed_loop_{case}_limits.png"),
                                 labels=[names[r["label"]] for r in shown])
    timed, names = [pinn, true], ["PINN-MPC", "true-model MPC"]
    for label, name in (("casadi-ipopt", "CasADi + IPOPT (collocation)"),
                        ("casadi-ipopt-pinn", "CasADi + IPOPT on the PINN")):
        peer = by_label(results, label)
        if peer is not None:
            timed.append(peer)
            names.append(name)
    plots.solve_time_figure(exp.system, timed, os.path.join(out, f"fig_solve_time_{case}.png"),
                            labels=names)
    return results


def _state_viol(s: dict) -> str:
    """The plant's largest excess over the state limits (and the steps with one), or '-'."""
    if not s.get("state_limits"):
        return "-"
    return f"{s['state_violation_max']:.3g} ({s['state_violation_steps']})"


def by_label(results: list[dict], label: str) -> dict | None:
    return next((r for r in results if r["label"] == label), None)


def table(all_results: dict[str, list[dict]]) -> str:
    head = ("| case | MPC on | ISE | IAE | sum abs dU | bound viol. | move viol. | state viol. | "
            "failures | median ms | p95 ms | PINN-MPC speed-up |")
    lines = [head, "|" + "---|" * 12]
    for case, results in all_results.items():
        pinn_med = by_label(results, "pinn")["summary"]["solve_time_ms"]["median"]
        for r in results:
            s = r["summary"]
            med = s["solve_time_ms"]["median"]
            du = ", ".join(f"{v:.3g}" for v in s["du_abs_sum"])
            lines.append(
                f"| {case} | {r['label']} | {s['ise']:.4g} | {s['iae']:.4g} | {du} | "
                f"{s['max_bound_violation']:.1e} | {s['max_move_violation']:.1e} | "
                f"{_state_viol(s)} | {s['solver_failures']} | {med:.3g} | {s['solve_time_ms']['p95']:.3g} | "
                f"{med / pinn_med:.1f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES),
                    help="case names: case/<name>.yaml in pinn_jax/conf or --config-dir")
    ap.add_argument("--config-dir", default="examples/fourtank",
                    help="a directory with more case/<name>.yaml files (the plant modules they "
                    "name must be on PYTHONPATH)")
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
                                         not args.no_progress, args.config_dir)
    except ModelFileError as err:
        print(f"error: {err}\n(the shipped models live in models/; `make train` rebuilds them)",
              file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    md = table(all_results)
    summary = {case: [dict(r["summary"], label=r["label"]) for r in res]
               for case, res in all_results.items()}
    for case, res in all_results.items():
        pinn, true = by_label(res, "pinn")["summary"], by_label(res, "true")["summary"]
        alt = closed_loop.other_offset_mode(mpc.MPCSettings(**pinn["mpc"]))[0]
        med = pinn["solve_time_ms"]["median"]
        summary[case + "_comparison"] = {
            "offset_free": bool(pinn["mpc"]["offset_free"]),
            "ise_ratio_pinn_vs_true": pinn["ise"] / true["ise"],
            "other_mode": alt,
            "ise_ratio_other_mode_pinn_vs_true": by_label(res, f"pinn-{alt}")["summary"]["ise"]
            / by_label(res, f"true-{alt}")["summary"]["ise"],
            "speedup_median": true["solve_time_ms"]["median"] / med,
            "final_tracking_error": np.abs(
                res[0]["records"]["x_plant"][-1, res[0]["summary"]["tracked"]]
                - res[0]["records"]["setpoint"][-1]).tolist(),
        }
        lim = {r["label"]: r["summary"] for r in res if r["label"].endswith("-limited")}
        if lim:
            limits = {r["label"]: {k: r["summary"][k] for k in (
                "ise", "state_violation_max", "state_violation_steps", "max_bound_violation",
                "max_move_violation")} for r in res if r["summary"].get("state_limits")}
            limits["state_limits"] = lim["pinn-limited"]["state_limits"]
            limits["ise_ratio_pinn_vs_true"] = (lim["pinn-limited"]["ise"]
                                                / lim["true-limited"]["ise"])
            if "casadi-ipopt-limited" in lim:
                limits["ise_ratio_pinn_vs_casadi"] = (lim["pinn-limited"]["ise"]
                                                      / lim["casadi-ipopt-limited"]["ise"])
            summary[case + "_comparison"]["limits"] = limits
        peer = by_label(res, "casadi-ipopt")
        if peer is not None:
            summary[case + "_comparison"].update(
                ise_ratio_pinn_vs_casadi=pinn["ise"] / peer["summary"]["ise"],
                speedup_median_vs_casadi=peer["summary"]["solve_time_ms"]["median"] / med)
        on_pinn = by_label(res, "casadi-ipopt-pinn")
        if peer is not None and on_pinn is not None:
            summary[case + "_comparison"].update(
                ise_ratio_ipopt_pinn_vs_ipopt_true=on_pinn["summary"]["ise"] / peer["summary"]["ise"],
                speedup_median_ipopt_pinn_vs_ipopt_true=(
                    peer["summary"]["solve_time_ms"]["median"]
                    / on_pinn["summary"]["solve_time_ms"]["median"]))
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(os.path.join(args.out, "demo.json"), summary)
    write_text(os.path.join(args.out, "summary.md"), md + "\n")
    print(md)
    for case in all_results:
        c = summary[case + "_comparison"]
        peer = (f"; vs CasADi + IPOPT: ISE ratio {c['ise_ratio_pinn_vs_casadi']:.3f}, "
                f"{c['speedup_median_vs_casadi']:.1f}x faster" if "ise_ratio_pinn_vs_casadi" in c
                else "")
        print(f"{case}: PINN-MPC ISE / true-model ISE = {c['ise_ratio_pinn_vs_true']:.3f} "
              f"({c['other_mode']}: {c['ise_ratio_other_mode_pinn_vs_true']:.3f}), median "
              f"speed-up {c['speedup_median']:.1f}x{peer}")
    print(f"figures and records in {args.out}/ ({summary['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    from pinn_jax.runtime import configure_or_exit

    configure_or_exit()  # the entry points' settings: one XLA thread, synchronous dispatch
    raise SystemExit(main())
