"""The PINN accuracy page, from the shipped models' ``metrics.json``."""

from __future__ import annotations

from ._format import CASES, MODELS, exists, load, machine, num, page, pct, table

SETS = (("near", "near operation, one step"), ("box", "whole box, one step"),
        ("rollout", "90-step self-loop rollouts (max over steps)"))


def _cell(stats: dict, relative: bool) -> str:
    f = pct if relative else num
    return f"{f(stats['median'])} / {f(stats['p95'])}"


def _rows(case: str, acc: dict) -> list[list[str]]:
    relative = str(acc.get("error_units", "")).startswith("relative")
    rows = []
    for key, label in SETS:
        if key in acc:
            cells = [f"{name} {_cell(s, relative)}" for name, s in acc[key].items()]
            rows.append([case, label, "; ".join(cells)])
    ext = acc.get("extrapolation") or {}
    for side in ("inside", "outside"):
        if ext.get(side):
            cells = [f"{name} {_cell(s, relative)}" for name, s in ext[side].items()]
            rows.append([case, f"one step, inputs {side} the trained bounds", "; ".join(cells)])
    return rows


def _training(case: str, m: dict) -> list[str]:
    minutes = lambda k, d=m: f"{d.get(k, 0) / 60.0:.1f}"  # noqa: E731
    local = m.get("local") or {}
    return [case, str(m.get("n_params", "-")), minutes("train_time_s"), minutes("adam_time_s"),
            minutes("lbfgs_time_s"), minutes("gauss_newton_time_s"),
            f"{(local.get('adam_time_s', 0) + local.get('gauss_newton_time_s', 0)) / 60.0:.1f}"
            if local else "-", num(m.get("adam_steps_per_s"), 3)]


def render() -> str:
    rows, units, train, provenance = [], [], [], []
    for case in CASES:
        rel = f"{MODELS}/{case}/metrics.json"
        if not exists(rel):
            continue
        m = load(rel)
        rows += _rows(case, m["accuracy"])
        units.append(f"{case}: {m['accuracy'].get('error_units', 'see metrics.json')}")
        train.append(_training(case, m))
        provenance.append(machine(m, f"`{rel}`"))
    return page(
        "PINN accuracy",
        f"`python -m pinn_jax.evaluate {MODELS}/<case>` (also in `{MODELS}/<case>/metrics.json`): the "
        "one-step error of the shipped models against the accurate reference near operation "
        "and over the whole table-S3 box, the worst step of self-loop rollouts, and one step "
        "with inputs inside and outside the trained input bounds (the paper's Fig. 3 case). "
        "Median / p95 over the evaluation set, per state. Error units: " + "; ".join(units) + ".",
        table(["case", "set", "median / p95 per state"], rows),
        "The four-tank rollouts run under a walk of input levels (`eval.rollout_inputs=walk`, each "
        "level change up to one max move): uniform levels over [0, 6] V drive the levels far out "
        "of the 20 cm box, and no such rollout stays inside it. Every evaluation keeps only "
        "rollouts whose true trajectory stays in the box (the CSTR's and the electrode's: all "
        "of them). The worst CSTR rollouts are set by the steps where an input level jumps far.",
        "## Training\n\n" + table(["case", "parameters", "run (min)", "Adam (min)",
                                  "L-BFGS (min)", "Gauss-Newton (min)", "local network (min)",
                                  "Adam steps/s"], train),
        "The training times are those of the `make train` run that wrote each model (the stage "
        "columns are those of the global network; the local network's run, where there is one, "
        "is its Adam and Gauss-Newton stages).",
        "\n\n".join(provenance),
    )
