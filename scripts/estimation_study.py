"""Closed loops where only some states are measured: EKF and MHE on the PINN against the same
estimator and MPC on the true model, with the full-measurement run as the reference point.

For each case, on the same noisy plant and seeds (shipped settings, default filter settings):

- cstr: T measured, CA tracked (and estimated);
- fourtank: h1 and h2 measured and tracked, h3 and h4 estimated;
- electrochem: y1 measured and tracked (y2 is algebraic and made consistent).

Runs per seed: ``full`` (every state measured, no estimator: today's closed loop), ``ekf`` and
``mhe`` (``closed_loop.measured`` partial), each with the PINN and with the true model as the
estimator's and the MPC's predictor.  Reported: ISE, the estimation RMSE per state (and in
units of the state's noise std), whether each setpoint is reached (the tracked state within
3 noise std of its setpoint before its segment ends; settled: within 3 noise std at the segment's
last step), time per estimator update, bound /
move violations and fallbacks.

``python scripts/estimation_study.py [--cases cstr fourtank electrochem]`` writes
``results/estimation/<case>.json`` per case and ``results/estimation/estimation.md`` (a table
of every case file present; ``--table-only`` rebuilds it), and for the first seed
``fig_estimation_<case>.png`` and ``fig_closed_loop_<case>_estimated.png``; ``make estimation``
runs the cases
on two cores (about 15 min).
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from pinn_jax.cli import setup
from pinn_jax.io import write_json, write_text

MEASURED = {"cstr": [1], "fourtank": [0, 1], "electrochem": [0]}
KEYS = ("ise", "ise_per_output", "estimation_rmse", "fallbacks", "max_bound_violation",
        "max_move_violation", "solve_time_ms")


def reached(exp: setup.Experiment, rec: dict) -> dict:
    """Setpoint reaching, per segment of the schedule, in units of the tracked states' noise
    std: ``reached`` when every tracked state comes within 3 noise std of its setpoint before
    its segment ends (the segment starting at step 0, on the start state, included), and
    ``settled`` when it is within 3 noise std at the segment's last step."""
    bounds = list(exp.setpoint_steps) + [exp.steps]
    tr = list(exp.tracked)
    sd = np.asarray(exp.system.noise_std)[tr]
    closest, at_end = [], []
    for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
        err = np.abs(rec["x_plant"][s0 + 1:s1 + 1, tr] - exp.setpoint[s0:s1]) / sd
        closest.append(float(np.max(np.min(err, axis=0))))
        at_end.append(float(np.max(err[-1])))
    return {"setpoints_reached": max(closest) <= 3.0, "settled_at_segment_ends": max(at_end) <= 3.0,
            "closest_approach_std": closest, "segment_end_error_std": at_end}


def run(exp: setup.Experiment, kind: str, model, seed: int) -> dict:
    r = exp.run(setup.controller(exp, kind, model if kind == "pinn" else None), seed=seed,
                progress=False)
    s = {k: r["summary"][k] for k in KEYS}
    noise = np.asarray(exp.system.noise_std)
    s["estimation_rmse_over_noise"] = (np.asarray(s["estimation_rmse"])
                                       / np.where(noise > 0, noise, np.nan)).tolist()
    est = r["summary"]["estimator"]
    s["estimator_ms"] = est.get("time_ms", {}).get("median", 0.0)
    s["estimator_iterations"] = est.get("iterations", {}).get("median", 0.0)
    s["estimator_skipped"] = est.get("skipped", 0)
    s.update(reached(exp, r["records"]))
    return s


def study_case(case: str, seeds: list[int], models: str, config_dir: str | None) -> dict:
    compose = lambda over: setup.compose_case(case, over, config_dir=config_dir)  # noqa: E731
    exp_full = setup.experiment(compose([]))
    model = setup.load_model(exp_full, os.path.join(models, case))
    meas = MEASURED[case]
    system = exp_full.system
    out: dict = {"case": case, "measured": meas,
                 "measured_names": [system.state_names[i] for i in meas],
                 "noise_std": system.noise_std.tolist(), "state_names": list(system.state_names),
                 "seeds": seeds, "runs": {}}
    configs = {"full": []}
    for kind in ("ekf", "mhe"):
        configs[kind] = [f"closed_loop.measured=[{','.join(map(str, meas))}]",
                         f"estimator.kind={kind}"]
    for label, over in configs.items():
        exp = setup.experiment(compose(over))
        if label != "full":
            out["estimator_settings"] = exp.estimator._asdict()
        for pred in ("pinn", "true"):
            key = f"{pred}-{label}"
            out["runs"][key] = {sd: run(exp, pred, model, sd) for sd in seeds}
            v = out["runs"][key]
            print(case, key, "ISE", [f"{x['ise']:.4g}" for x in v.values()], "RMSE/noise",
                  [[round(e, 2) for e in x["estimation_rmse_over_noise"]] for x in v.values()],
                  "est ms", [round(x["estimator_ms"], 3) for x in v.values()], flush=True)
    runs = out["runs"]
    for label in configs:
        out[f"ise_ratio_pinn_vs_true_{label}"] = [
            runs[f"pinn-{label}"][s]["ise"] / runs[f"true-{label}"][s]["ise"] for s in seeds]
    for label in ("ekf", "mhe"):
        out[f"ise_ratio_{label}_vs_full_pinn"] = [
            runs[f"pinn-{label}"][s]["ise"] / runs["pinn-full"][s]["ise"] for s in seeds]
        out[f"estimator_ms_pinn_{label}"] = float(np.median(
            [runs[f"pinn-{label}"][s]["estimator_ms"] for s in seeds]))
        out[f"estimator_ms_true_{label}"] = float(np.median(
            [runs[f"true-{label}"][s]["estimator_ms"] for s in seeds]))
    out["mhe_speedup_pinn_vs_true"] = out["estimator_ms_true_mhe"] / out["estimator_ms_pinn_mhe"]
    return out


def figures(case: str, seed: int, models: str, config_dir: str | None, out: str) -> list[str]:
    """``fig_estimation_<case>.png`` (PINN-EKF and true-model EKF, estimates against the plant's
    true states with the measurements) and ``fig_closed_loop_<case>_estimated.png`` (PINN with
    the EKF, true model with the EKF, PINN with every state measured) for one seed."""
    from pinn_jax import plots

    compose = lambda over: setup.compose_case(case, over, config_dir=config_dir)  # noqa: E731
    full = setup.experiment(compose([]))
    model = setup.load_model(full, os.path.join(models, case))
    measured = ",".join(map(str, MEASURED[case]))
    part = setup.experiment(compose([f"closed_loop.measured=[{measured}]", "estimator.kind=ekf"]))
    runs = [part.run(setup.controller(part, "pinn", model), seed=seed, progress=False),
            part.run(setup.controller(part, "true"), seed=seed, progress=False)]
    ref = full.run(setup.controller(full, "pinn", model), seed=seed, progress=False)
    names = ", ".join(part.system.state_names[i] for i in MEASURED[case])
    return [plots.estimation_figure(part.system, runs,
                                    os.path.join(out, f"fig_estimation_{case}.png"),
                                    ["PINN", "true model"]),
            plots.closed_loop_figure(part.system, [*runs, ref],
                                     os.path.join(out, f"fig_closed_loop_{case}_estimated.png"),
                                     [f"PINN, EKF on {names}", f"true model, EKF on {names}",
                                      "PINN, all measured"])]


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def table(results: list[dict]) -> str:
    lines = ["| case (measured) | run | ISE, seeds | PINN/true ISE | estimation RMSE / noise std "
             "(per state, mean over seeds) | setpoints reached / settled | estimator ms (median) |",
             "|---|---|---|---|---|---|---|"]
    for res in results:
        seeds = [str(s) for s in res["seeds"]]  # JSON keys
        for key, rows in res["runs"].items():
            pred, label = key.split("-")
            ise = ", ".join(_fmt(rows[s]["ise"]) for s in seeds)
            ratio = (", ".join(f"{x:.3f}" for x in res[f"ise_ratio_pinn_vs_true_{label}"])
                     if pred == "pinn" else "")
            rm = np.mean([rows[s]["estimation_rmse_over_noise"] for s in seeds], axis=0)
            rm_s = ", ".join(f"{n} {v:.2f}" for n, v in zip(res["state_names"], rm, strict=True))
            ok = (f'{sum(rows[s]["setpoints_reached"] for s in seeds)}/{len(seeds)} / '
                  f'{sum(rows[s]["settled_at_segment_ends"] for s in seeds)}/{len(seeds)}')
            ms = np.median([rows[s]["estimator_ms"] for s in seeds])
            lines.append(f"| {res['case']} ({', '.join(res['measured_names'])}) | {key} | {ise} "
                         f"| {ratio} | {rm_s} | {ok} | "
                         f"{ms:.3f} |" if label != "full" else
                         f"| {res['case']} (all) | {key} | {ise} | {ratio} | {rm_s} | "
                         f"{ok} | - |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(MEASURED), choices=list(MEASURED))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="results/estimation")
    ap.add_argument("--fourtank-config-dir", default="examples/fourtank")
    ap.add_argument("--table-only", action="store_true",
                    help="run nothing: rebuild estimation.md from the case files in --out")
    ap.add_argument("--figures-only", action="store_true",
                    help="only the figures of the first seed")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for case in [] if args.table_only else args.cases:
        cdir = args.fourtank_config_dir if case == "fourtank" else None
        if not args.figures_only:
            res = study_case(case, args.seeds, args.models, cdir)
            write_json(os.path.join(args.out, f"{case}.json"), res)
        print("\n".join(figures(case, args.seeds[0], args.models, cdir, args.out)))
    done = [json.load(open(os.path.join(args.out, f"{c}.json"))) for c in MEASURED
            if os.path.isfile(os.path.join(args.out, f"{c}.json"))]
    md = os.path.join(args.out, "estimation.md")
    write_text(md, table(done))
    print(open(md).read())
    return 0


if __name__ == "__main__":
    from pinn_jax.runtime import configure_or_exit

    configure_or_exit()  # the entry points' settings: one XLA thread, synchronous dispatch
    raise SystemExit(main())
