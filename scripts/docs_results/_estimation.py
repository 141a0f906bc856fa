"""The state-estimation page, from ``results/estimation/<case>.json`` and the ``estimation``
rows of ``results/benchmark.json``."""

from __future__ import annotations

import statistics

from ._format import CASES, RESULTS, exists, listing, load, machine, num, page, ratio, span, table, times

RUN_LABELS = {"full": "every state measured, no estimator", "ekf": "EKF", "mhe": "MHE"}


def _rel(case: str) -> str:
    return f"{RESULTS}/estimation/{case}.json"


def _rmse(rec: dict, runs: dict) -> str:
    per_state = zip(*[r["estimation_rmse_over_noise"] for r in runs.values()], strict=True)
    return ", ".join(f"{n} {statistics.mean(v):.2f}"
                     for n, v in zip(rec["state_names"], per_state, strict=True))


def _rows(rec: dict) -> list[list[str]]:
    case, rows = rec["case"], []
    partial = ", ".join(rec["measured_names"])
    for label, runs in rec["runs"].items():
        model, kind = label.split("-", 1)
        measured = "all" if kind == "full" else partial
        ratio_key = f"ise_ratio_pinn_vs_true_{kind}"
        ratios = (listing(rec[ratio_key], lambda v: ratio(v, 3))
                  if model == "pinn" and ratio_key in rec else "")
        reached = sum(r["setpoints_reached"] for r in runs.values())
        settled = sum(r["settled_at_segment_ends"] for r in runs.values())
        ms = [r["estimator_ms"] for r in runs.values()]
        rows.append([f"{case} ({measured})", f"{model}, {RUN_LABELS[kind]}",
                     listing(r["ise"] for r in runs.values()), ratios, _rmse(rec, runs),
                     f"{reached}/{len(runs)} / {settled}/{len(runs)}",
                     num(statistics.median(ms), 3) if any(ms) else "-"])
    return rows


def _faults(recs: list[dict]) -> str:
    runs = [r for rec in recs for rs in rec["runs"].values() for r in rs.values()]
    return (f"Over the {len(runs)} runs: largest bound violation "
            f"{num(max(r['max_bound_violation'] for r in runs))}, largest move violation "
            f"{num(max(r['max_move_violation'] for r in runs))}, "
            f"{sum(r['fallbacks'] for r in runs)} fallbacks.")


def _update_rows(bench: dict) -> list[list[str]]:
    rows = []
    for case, r in bench["cases"].items():
        e = r.get("estimation")
        if e:
            cells = []
            for kind in ("ekf", "mhe"):
                k = e[kind]
                cells.append(f"{num(k['pinn']['latency_ms'], 3)} / "
                             f"{num(k['true_fast']['latency_ms'], 3)} "
                             f"({times(k['speedup_pinn_vs_true_fast'])}) / "
                             f"{num(k['true_rk4']['latency_ms'], 3)} "
                             f"({times(k['speedup_pinn_vs_true_rk4'])})")
            rows.append([f"{case}, {', '.join(e['measured_names'])}", *cells])
    return rows


def _notes(recs: dict) -> str:
    out = []
    if "cstr" in recs:
        c = recs["cstr"]
        ekf = c["runs"]["pinn-ekf"]
        ca = [r["estimation_rmse_over_noise"][0] for r in ekf.values()]
        out.append(f"- Measuring {', '.join(c['measured_names'])} alone, the EKF on the PINN "
                   f"estimates CA to {num(statistics.mean(ca), 2)} times its noise std (seeds "
                   f"{span(ca, lambda v: num(v, 3))}), and the PINN-based estimator and MPC stay "
                   f"within {num(100 * (max(c['ise_ratio_pinn_vs_true_ekf']) - 1), 2)} % of the "
                   "true-model pair on every seed; the PINN's one-step CA error shows up in the "
                   "estimate.")
        out.append("- Filtering helps where measurements are noisy: with every CSTR state "
                   "measured raw, the MPC chases the CA noise (alpha 1e4) and no segment ends "
                   "settled; with the estimate it settles. PINN ISE with the EKF over the full "
                   "measurement, per seed: "
                   f"{listing(c['ise_ratio_ekf_vs_full_pinn'], lambda v: ratio(v, 2))}.")
    out.append("- MHE and EKF give about the same closed loops here (the dynamics are mildly "
               "nonlinear over a window, and the estimates never reach the box); the MHE costs "
               "more per update (below).")
    return "\n".join(out)


def render() -> str:
    recs = {c: load(_rel(c)) for c in CASES if exists(_rel(c))}
    bench = load(f"{RESULTS}/benchmark.json")
    return page(
        "Unmeasured states: EKF and MHE on the PINN",
        "`make estimation` (`scripts/estimation_study.py`, `results/estimation/`): on seeds "
        "0-4 and the shipped schedules, the closed loop with every state measured (the "
        "reference point) and with only some measured, an EKF or an MHE (window 10) on the "
        "PINN, and the same estimator and MPC on the true model (fast Kvaerno5), on the same "
        "noisy plant; default filter settings throughout. RMSE: the estimate against the "
        "plant's true state, in noise std, mean over the seeds. Reached: every tracked state "
        "within 3 noise std of its setpoint before its segment ends; settled: within 3 noise "
        "std at each segment's last step.",
        table(["case (measured)", "run", "ISE, seeds 0-4", "PINN / true ISE", "RMSE / noise std",
               "reached / settled", "estimator ms (median)"],
              [row for rec in recs.values() for row in _rows(rec)]),
        _faults(list(recs.values())),
        _notes(recs),
        "## One update\n\n`estimation` rows of `results/benchmark.json` ([speed](speed.md) for "
        "its machine): one update, correct + predict, latency medians side by side on one "
        "pinned core, ms; PINN / true model on the fast Kvaerno5 (speed-up) / true model on RK4 "
        "(speed-up). `python scripts/benchmark --only estimation` refreshes them.\n\n"
        + table(["case, measured", "EKF update", "MHE update (window 10)"], _update_rows(bench)),
        "RK4 is only fast where it is stable (not in the CSTR's ignition region), and the "
        "electrode, whose algebraic state needs a Newton solve per RK4 stage, keeps a margin.",
        "\n\n".join(machine(rec, f"`{_rel(c)}`") for c, rec in recs.items()),
    )
