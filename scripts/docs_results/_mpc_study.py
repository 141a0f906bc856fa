"""The state-limits and real-time-iteration page, from ``results/mpc_study/study.json``."""

from __future__ import annotations

from ._format import RESULTS, listing, load, machine, num, page, ratio, span, table

STUDY = f"{RESULTS}/mpc_study/study.json"
RUNS = (("pinn-reported", "PINN, limit reported only"), ("true-reported", "true model, reported"),
        ("casadi-reported", "CasADi + IPOPT, reported"), ("pinn-enforced", "PINN, enforced"),
        ("true-enforced", "true model, enforced"), ("casadi-enforced", "CasADi + IPOPT, enforced"))
STATE_NAMES = {"cstr": ("CA", "T"), "fourtank": ("h1", "h2", "h3", "h4"),
               "electrochem": ("y1", "y2")}


def _limit(case: str, lim: dict) -> str:
    names = STATE_NAMES.get(case, ())
    parts = [f"{names[i] if i < len(names) else i} >= {num(v)}"
             for i, v in enumerate(lim.get("x_min") or []) if v is not None]
    parts += [f"{names[i] if i < len(names) else i} <= {num(v)}"
              for i, v in enumerate(lim.get("x_max") or []) if v is not None]
    return ", ".join(parts)


def _limit_rows(case: str, limits: dict) -> list[list[str]]:
    rows = []
    for key, label in RUNS:
        runs = limits.get(key)
        if runs:
            first = next(iter(runs.values()))
            rows.append([case, label, _limit(case, first["state_limits"]),
                         listing(r["ise"] for r in runs.values()),
                         num(max(r["state_violation_max"] for r in runs.values()), 2),
                         num(max(max(r["max_bound_violation"], r["max_move_violation"])
                                 for r in runs.values()), 2)])
    return rows


def _mode_rows(case: str, modes: dict) -> list[list[str]]:
    return [[case, listing(r["ise"] for r in modes["rti"].values()),
             listing(r["ise"] for r in modes["converged"].values()),
             listing(modes["ise_ratio_rti_vs_converged"], lambda v: ratio(v, 2)),
             ratio(modes["ise_ratio_rti_vs_converged_mean_over_seeds"], 3),
             span(modes["median_ms_rti"]), span(modes["median_ms_converged"])]]


def _cstr_notes(c: dict) -> str:
    lim = c["limits"]
    free = lim["pinn-reported"]["0"]
    x_max = free["state_limits"]["x_max"][1]
    enforced = max(r["state_violation_max"] for r in lim["pinn-enforced"].values())
    t300 = next(iter(c.get("unsatisfiable_T300", {}).values()), None)
    text = (f"CSTR: the limit is active. Without it the reactor reaches "
            f"{num(x_max + free['state_violation_max'], 4)} K on the step to CA = 0.22 (seed 0); "
            f"enforced, the PINN-MPC's plant stays within {num(enforced, 2)} K of it (the penalty "
            "acts on the offset-corrected prediction, the plant is the true model). CA = 0.22 is "
            "still reached at the limit by moving both inputs (lower feed, more cooling), more "
            "slowly, hence the larger ISE. PINN-MPC / true-model MPC with the limit: "
            f"{listing(lim['ise_ratio_pinn_vs_true_enforced'], lambda v: ratio(v, 2))}; PINN-MPC "
            f"/ peer: {listing(lim['ise_ratio_pinn_vs_casadi_enforced'], lambda v: ratio(v, 2))} "
            "(the peer, a local NLP solver, falls into the (12, 0.5) input corner on the "
            "0.30 -> 0.22 step).")
    if t300:
        text += (f" With T <= {num(t300['state_limits']['x_max'][1])} K (unreachable) the run "
                 f"completes with {'finite' if t300['inputs_finite'] else 'NON-FINITE'}, feasible "
                 f"inputs and reports the excess ({num(t300['state_violation_max'], 3)} K).")
    return text


def render() -> str:
    study = load(STUDY)
    cases = [c for c in ("cstr", "electrochem", "fourtank") if c in study]
    limit_rows = [r for c in cases for r in _limit_rows(c, study[c].get("limits", {}))]
    mode_rows = [r for c in cases for r in _mode_rows(c, study[c]["modes"])]
    return page(
        "State limits and real-time iteration",
        f"`make study` (`scripts/mpc_study.py`, `{STUDY}`, `results/mpc_study/study.md`): seeds "
        f"{listing(study['seeds'], str)}, the shipped schedules. Excess: the plant's largest "
        "excess over the limit, in state units.",
        "## State limits\n\n" + table(["case", "MPC on", "limit", "ISE per seed",
                                       "largest plant excess", "largest bound / move violation"],
                                      limit_rows),
        _cstr_notes(study["cstr"]) if "cstr" in study and study["cstr"].get("limits") else "",
        "## Real-time iteration against the converged solve\n\n"
        + table(["case", "ISE per seed, rti", "ISE per seed, converged", "rti / converged",
                 "summed over the seeds", "median ms, rti", "median ms, converged"], mode_rows),
        "A per-seed spread on the CSTR comes from the branch effect of the 0.30 -> 0.22 step "
        "([closed loops](closed_loop.md)), not from the iteration. The four-tank's 2-3 cm "
        "setpoint steps under tight move limits take more iterations than RTI spends on them.",
        machine(study, f"`{STUDY}`"),
    )
