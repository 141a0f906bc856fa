"""The stress page (the guarded PINN-MPC away from operation and the bound's coverage), from
``results/stress/stress.json``; ``report`` is also the study's own ``stress.md``."""

from __future__ import annotations

from typing import Any

from ._format import RESULTS, exists, load, machine, page

RECORD = f"{RESULTS}/stress/stress.json"
CONTROLLERS = ("unguarded", "guarded", "true")
"""The controllers of each start (``scripts/stress_study.py``)."""


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def report(record: dict[str, Any]) -> str:
    """``stress.md``: one table of the starts, one of the randomized runs, one of coverage."""
    lines = ["# Stress study: the guarded PINN-MPC away from operation", "",
             f"{record['config']['starts']} starts per case over the inner 90 % of the box, "
             f"{record['config']['steps']} steps, seed {record['config']['seed']}; the true "
             "model on adaptive Dopri8 (rtol 1e-10).", "",
             "| case | unguarded / true ISE (median, p95, max) | guarded / true ISE (median, "
             "p95, max) | steps on the fallback | predictor failures (guarded) | largest bound "
             "or move violation | median step ms (unguarded / guarded / true) |",
             "|---|---|---|---|---|---|---|"]
    for case, r in record["cases"].items():
        if "ise_ratio" not in r:
            continue
        u, g = r["ise_ratio"]["unguarded"], r["ise_ratio"]["guarded"]
        viol = max(max(row[n]["max_bound_violation"], row[n]["max_move_violation"])
                   for row in r["starts"] for n in CONTROLLERS)
        fails = sum(row["guarded"]["predictor_failures"] for row in r["starts"])
        ms = r["solve_ms_median"]
        lines.append(f"| {case} | {_fmt(u['median'])}, {_fmt(u['p95'])}, {_fmt(u['max'])} | "
                     f"{_fmt(g['median'])}, {_fmt(g['p95'])}, {_fmt(g['max'])} | "
                     f"{100 * r['guard_share']:.1f} % | {fails} | {viol:.2g} | "
                     f"{_fmt(ms['unguarded'])} / {_fmt(ms['guarded'])} / {_fmt(ms['true'])} |")
    lines += ["", "Randomized batched closed loops with the guard on:", "",
              "| case | scenarios | closed-loop steps | steps on the fallback | largest bound / "
              "tolerance | predictor failures | bound / move violation | steps/s |",
              "|---|---|---|---|---|---|---|---|"]
    for case, r in record["cases"].items():
        z = r.get("randomized")
        if z:
            lines.append(f"| {case} | {z['n']} | {z['steps_total']} | {z['guard_steps']} "
                         f"({100 * z['guard_share']:.2f} %) | {_fmt(z['guard_bound_max'])} | "
                         f"{z['predictor_failures']} | {z['max_bound_violation']:.2g} / "
                         f"{z['max_move_violation']:.2g} | {z['steps_per_s']:.0f} |")
    lines += _disturbance_lines(record) + _tolerance_lines(record) + _scale_lines(record)
    lines += ["", "Bound coverage on the evaluation sets (raw / calibrated) and the calibrated "
              "tightness (median bound over true error):", "",
              "| case | set | state | coverage raw | coverage calibrated | tightness median |",
              "|---|---|---|---|---|---|"]
    for case, r in record["cases"].items():
        cov = r.get("coverage")
        if not cov:
            continue
        for st in ("box", "near", "rollout"):
            for name, v in cov[st]["raw"].items():
                if name == "joint_coverage":
                    continue
                c = cov[st]["calibrated"][name]
                lines.append(f"| {case} | {st} | {name} | {v['coverage']:.4f} | "
                             f"{c['coverage']:.4f} | {_fmt(c['tightness_median'])} |")
    return "\n".join(lines) + "\n"


def _disturbance_lines(record: dict[str, Any]) -> list[str]:
    rows = [(case, kind, v) for case, r in record["cases"].items()
            for kind, v in r.get("disturbances", {}).get("kinds", {}).items()]
    if not rows:
        return []
    lines = ["", "Disturbances (batched, from the case's start; a plant parameter stepped at "
             "mid-run, or setpoints at the low then the high edge of the reachable steady "
             "states), the model nominal:", "",
             "| case | disturbance | unguarded / true ISE (median, p95, max) | guarded / true "
             "ISE (median, p95, max) | steps on the fallback | predictor failures | largest "
             "bound or move violation |", "|---|---|---|---|---|---|---|"]
    for case, kind, v in rows:
        u, g = v["unguarded_over_true"], v["guarded_over_true"]
        lines.append(f"| {case} | {kind} | {_fmt(u['median'])}, {_fmt(u['p95'])}, "
                     f"{_fmt(u['max'])} | {_fmt(g['median'])}, {_fmt(g['p95'])}, "
                     f"{_fmt(g['max'])} | {100 * v['guard_share']:.1f} % | "
                     f"{v['predictor_failures']} | {v['max_violation']:.2g} |")
    return lines


def _tolerance_lines(record: dict[str, Any]) -> list[str]:
    rows = [(case, r["tolerance"]) for case, r in record["cases"].items() if r.get("tolerance")]
    if not rows:
        return []
    lines = ["", "Setting the tolerance: the randomized set under the true-model MPC and under "
             "the PINN-MPC guarded at each tolerance (a fraction of each state's range):", "",
             "| case | tolerance | guarded / true ISE (median, p95, max) | steps on the "
             "fallback | largest bound or move violation |", "|---|---|---|---|---|"]
    for case, z in rows:
        u = z["unguarded_over_true"]
        lines.append(f"| {case} | none (unguarded) | {_fmt(u['median'])}, {_fmt(u['p95'])}, "
                     f"{_fmt(u['max'])} | 0 | |")
        for tol, v in z["tolerances"].items():
            g = v["guarded_over_true"]
            lines.append(f"| {case} | {tol} | {_fmt(g['median'])}, {_fmt(g['p95'])}, "
                         f"{_fmt(g['max'])} | {100 * v['guard_share']:.2f} % | "
                         f"{v['max_violation']:.2g} |")
    return lines


def _scale_lines(record: dict[str, Any]) -> list[str]:
    rows = [(case, r["scale"]) for case, r in record["cases"].items() if r.get("scale")]
    if not rows:
        return []
    lines = ["", "Nominal operation at scale (randomized batched closed loops with the guard "
             "on, the accurate plant):", "",
             "| case | scenarios | closed-loop steps | steps on the fallback | largest bound / "
             "tolerance | predictor failures | bound / move violation | steps/s |",
             "|---|---|---|---|---|---|---|---|"]
    for case, z in rows:
        lines.append(f"| {case} | {z['n']} | {z['steps_total']} | {z['guard_steps']} "
                     f"({100 * z['guard_share']:.3f} %) | {_fmt(z['guard_bound_max'])} | "
                     f"{z['predictor_failures']} | {z['max_bound_violation']:.2g} / "
                     f"{z['max_move_violation']:.2g} | {z['steps_per_s']:.0f} |")
    return lines


def render() -> str:
    title = "Error bounds and the guarded MPC"
    if not exists(RECORD):
        return page(title, f"No record yet: `make stress` writes `{RECORD}`.")
    record = load(RECORD)
    body = report(record).split("\n", 2)[2]  # without the report's own title
    return page(title,
                "The PINN-MPC with and without its guard (`mpc.guard`) from starts across each "
                "state box, against the MPC on the true model, and the calibrated error bound's "
                "coverage; the numerics are in [Numerics](../numerics.md), \"Error bounds and "
                "the guarded MPC\".", body, machine(record, "The stress study"))
