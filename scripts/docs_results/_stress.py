"""The stress page (the guarded PINN-MPC away from operation and the bound's coverage), from
``results/stress/stress.json``, in the tables of ``scripts/stress_study.py``."""

from __future__ import annotations

from ._format import RESULTS, exists, load, machine, page

RECORD = f"{RESULTS}/stress/stress.json"


def render() -> str:
    title = "Error bounds and the guarded MPC"
    if not exists(RECORD):
        return page(title, f"No record yet: `make stress` writes `{RECORD}`.")
    from stress_study import report

    record = load(RECORD)
    body = report(record).split("\n", 2)[2]  # without the report's own title
    return page(title,
                "The PINN-MPC with and without its guard (`mpc.guard`) from starts across each "
                "state box, against the MPC on the true model, and the calibrated error bound's "
                "coverage; the numerics are in [Numerics](../numerics.md), \"Error bounds and "
                "the guarded MPC\".", body, machine(record, "The stress study"))
