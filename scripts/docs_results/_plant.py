"""The plant-network page (the controller as an OPC UA service), from
``results/plant_demo/summary.json`` (``make plant-demo``) and ``results/opcua/load.json``
(``make opcua-load``)."""

from __future__ import annotations

import numpy as np

from ._format import RESULTS, exists, load, page

DEMO = f"{RESULTS}/plant_demo/summary.json"
LOAD = f"{RESULTS}/opcua/load.json"


def _ms(d: dict) -> str:
    return f"{d['median']:.2f} / {d['p95']:.2f} / {d['max']:.2f}"


def _demo() -> list[str]:
    if not exists(DEMO):
        return [f"No demo record yet: `make plant-demo` writes `{DEMO}`."]
    r = load(DEMO)
    s = r["service"]
    faults = ", ".join(f"{k} at cycle {c}" for c, k, *_ in r["faults"])
    return ["## The secured demo (`make plant-demo`)", "",
            f"The {r['case']} plant server and the guarded PINN-MPC service on localhost, "
            f"Basic256Sha256 SignAndEncrypt with a user, one cycle per {r['cycle_s']} s of wall "
            f"time (time factor {r['time_factor']:.4g}); faults injected: {faults}.", "",
            "| cycles | historian rows | rejected cycles | held | reconnects | overruns | "
            "errors | solve ms (median / p95 / max) | cycle ms | overhead ms |",
            "|---|---|---|---|---|---|---|---|---|---|",
            f"| {s['cycles']} | {r['historian_rows']} | {s['rejected']} | {s['held']} | "
            f"{s['reconnects']} | {s['overruns']} | {s.get('errors', 0)} | {_ms(s['solve_ms'])} | "
            f"{_ms(s['cycle_ms'])} | {_ms(s['overhead_ms'])} |", "",
            "Alarms raised: " + "; ".join(f"`{a}`" for a in r["alarms"]) + ". The longest "
            "time between two committed cycles, the dropped connection included: "
            f"{r['largest_gap_cycles']:.2f} cycles.", "",
            "The trajectory figure: `results/plant_demo/fig_plant.png`; the historian's export "
            "(`python -m pinn_jax.history export`): `results/plant_demo/run.csv`."]


def _load() -> list[str]:
    if not exists(LOAD):
        return [f"No load record yet: `make opcua-load` writes `{LOAD}`."]
    r = load(LOAD)
    per = r["per_loop"]
    med = lambda key: float(np.median([p[key]["median"] for p in per]))  # noqa: E731
    return ["## Load (`make opcua-load`)", "",
            f"{r['loops']} {r['case']} loops in one service process against one plant server "
            f"serving {r['loops']} plants, one cycle per {r['cycle_s']} s for "
            f"{r['cycles_per_loop']} cycles each ({r['wall_s'] / 60:.1f} min of wall time with "
            "the start-up); both processes on one core.", "",
            "| cycle-start lag p99, worst loop (ms) | overruns | late cycles | historian rows "
            "missing | integrity_check | solve ms (median over loops) | overhead ms (median "
            "over loops) | service overhead ms (median over loops) |",
            "|---|---|---|---|---|---|---|---|",
            f"| {r['start_lag_p99_ms_max_over_loops']:.2f} | {r['overruns']} | "
            f"{r['late_cycles']} | {r['historian_rows_missing']} | "
            f"{', '.join(r['historian_integrity'])} | {med('solve_ms'):.2f} | "
            f"{med('overhead_ms'):.2f} | "
            f"{med('service_overhead_ms') if 'service_overhead_ms' in per[0] else float('nan'):.2f} |"]


def render() -> str:
    return page("On the plant network",
                "The controller as an OPC UA service (`python -m pinn_jax.serve`) against the "
                "simulated plant server (`python -m pinn_jax.plant_server`); how to run it is "
                "in [On the plant](../plant.md). The overhead is a cycle's time less its MPC "
                "solve; the service overhead is a cycle's time less its whole policy sample "
                "(the solve, the offset-free estimate, the guard and the move rules): the reads "
                "and writes over OPC UA, the checks, the historian and the hand-offs.",
                "\n".join(_demo()), "\n".join(_load()))
