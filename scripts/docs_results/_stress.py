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


def _spread(r: dict[str, float]) -> str:
    """A ratio's median, p95 and max."""
    return f"{_fmt(r['median'])}, {_fmt(r['p95'])}, {_fmt(r['max'])}"


def _limits(z: dict[str, Any]) -> str:
    """The state limits a batched run ran under (``--limits``), or "none"; a state without a
    limit as "-"."""
    lim = z.get("limits")
    if not lim:
        return "none"
    return "; ".join(f"{side} [{', '.join('-' if v is None else str(v) for v in lim[key])}]"
                     for side, key in (("min", "x_min"), ("max", "x_max")) if lim.get(key))


def _runs(record: dict[str, Any], key: str, variant: str) -> list[tuple[str, dict[str, Any]]]:
    """(case, section record) of section ``key`` in every case, and after each its run under
    ``--limits`` or ``--multistart`` (``variant``: "limits" or "multistart")."""
    return [(case, r[k]) for case, r in record["cases"].items()
            for k in (key, f"{key}_{variant}") if r.get(k)]


def _batch_table(record: dict[str, Any], key: str, title: str, share_digits: int
                 ) -> list[str]:
    """The table of the batched guarded runs under ``key`` of each case (``randomized``,
    ``scale``), and under ``key_limits`` (the same with the case's state limits), the share
    of steps on the fallback to ``share_digits`` decimals (percent)."""
    rows = _runs(record, key, "limits")
    if not rows:
        return []
    lines = ["", title, "",
             "| case | state limits | scenarios | closed-loop steps | steps on the fallback | "
             "largest bound / tolerance | predictor failures | bound / move violation | "
             "steps/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for case, z in rows:
        lines.append(f"| {case} | {_limits(z)} | {z['n']} | {z['steps_total']} | "
                     f"{z['guard_steps']} ({100 * z['guard_share']:.{share_digits}f} %) | "
                     f"{_fmt(z['guard_bound_max'])} | {z['predictor_failures']} | "
                     f"{z['max_bound_violation']:.2g} / {z['max_move_violation']:.2g} | "
                     f"{z['steps_per_s']:.0f} |")
    return lines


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
        lines.append(f"| {case} | {_spread(u)} | {_spread(g)} | "
                     f"{100 * r['guard_share']:.1f} % | {fails} | {viol:.2g} | "
                     f"{_fmt(ms['unguarded'])} / {_fmt(ms['guarded'])} / {_fmt(ms['true'])} |")
    lines += _batch_table(record, "randomized", "Randomized batched closed loops with the "
                          "guard on:", 2)
    lines += _disturbance_lines(record) + _tolerance_lines(record) + _batch_table(
        record, "scale", "Nominal operation at scale (randomized batched closed loops with the "
        "guard on, the accurate plant):", 3)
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
    rows = [(case, kind, v, z.get("multistart", "on_bounds"))
            for case, z in _runs(record, "disturbances", "multistart")
            for kind, v in z["kinds"].items()]
    if not rows:
        return []
    lines = ["", "Disturbances (batched, from the case's start; a plant parameter stepped at "
             "mid-run, or setpoints at the low then the high edge of the reachable steady "
             "states), the model nominal; the MPC's other starts (`mpc.multistart`) as the case "
             "sets them (on_bounds), or solved every step on all three controllers (always):",
             "",
             "| case | disturbance | other starts | unguarded / true ISE (median, p95, max) | "
             "guarded / true ISE (median, p95, max) | steps on the fallback | predictor "
             "failures | largest bound or move violation |", "|---|---|---|---|---|---|---|---|"]
    for case, kind, v, ms in rows:
        u, g = v["unguarded_over_true"], v["guarded_over_true"]
        lines.append(f"| {case} | {kind} | {ms} | {_spread(u)} | {_spread(g)} | "
                     f"{100 * v['guard_share']:.1f} % | "
                     f"{v['predictor_failures']} | {v['max_violation']:.2g} |")
    return lines


def _tolerance_lines(record: dict[str, Any]) -> list[str]:
    rows = [(case, z, z.get("multistart", "on_bounds"))
            for case, z in _runs(record, "tolerance", "multistart")]
    if not rows:
        return []
    lines = ["", "Setting the tolerance: the randomized set under the true-model MPC and under "
             "the PINN-MPC guarded at each tolerance (a fraction of each state's range), with "
             "the MPC's other starts as the case sets them (on_bounds) or every step on both "
             "(always):", "",
             "| case | other starts | tolerance | guarded / true ISE (median, p95, max) | steps "
             "on the fallback | largest bound or move violation |", "|---|---|---|---|---|---|"]
    for case, z, ms in rows:
        u = z["unguarded_over_true"]
        lines.append(f"| {case} | {ms} | none (unguarded) | {_spread(u)} | 0 | |")
        for tol, v in z["tolerances"].items():
            g = v["guarded_over_true"]
            lines.append(f"| {case} | {ms} | {tol} | {_spread(g)} | "
                         f"{100 * v['guard_share']:.2f} % | {v['max_violation']:.2g} |")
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
