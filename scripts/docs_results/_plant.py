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


def _split(s: dict) -> str:
    """The service overhead's parts (medians, ms) and the polled reads of a summary."""
    parts = " / ".join(f"{s[k + '_ms']['median']:.2f}" for k in ("read", "write", "historian"))
    return f"{parts} | {s['polled_reads']}"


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
            "| service overhead ms (median / p95 / max) | read / write / historian ms (medians) | "
            "polled reads | process CPU ms per cycle |", "|---|---|---|---|",
            f"| {_ms(s['service_overhead_ms'])} | {_split(s)} | "
            f"{s['process_cpu_ms_per_cycle']:.2f} |", "",
            "Alarms raised: " + "; ".join(f"`{a}`" for a in r["alarms"]) + ". The longest "
            "time between two committed cycles, the dropped connection included: "
            f"{r['largest_gap_cycles']:.2f} cycles.", "",
            "The trajectory figure: `results/plant_demo/fig_plant.png`; the historian's export "
            "(`python -m pinn_jax.history export`): `results/plant_demo/run.csv`."]


def _load_row(name: str, r: dict) -> str:
    per = r["per_loop"]
    med = lambda key: float(np.median([p[key]["median"] for p in per]))  # noqa: E731
    split = " / ".join(f"{med(k + '_ms'):.2f}" for k in ("read", "write", "historian"))
    return (f"| {name} | {r['cycles_per_loop']} | {r['start_lag_p99_ms_max_over_loops']:.2f} | "
            f"{r['overruns']} | {r['late_cycles']} | {r['historian_rows_missing']} | "
            f"{', '.join(r['historian_integrity'])} | {med('solve_ms'):.2f} | "
            f"{med('overhead_ms'):.2f} | {med('service_overhead_ms'):.2f} | {split} | "
            f"{r['polled_reads']} | {r['process_cpu_ms_per_cycle']:.2f} |")


def _load() -> list[str]:
    if not exists(LOAD):
        return [f"No load record yet: `make opcua-load` writes `{LOAD}`."]
    r = load(LOAD)
    rows = [_load_row("subscription", r)]
    if "read_each_cycle" in r:
        rows.append(_load_row("a read each cycle", r["read_each_cycle"]))
    return ["## Load (`make opcua-load`)", "",
            f"{r['loops']} {r['case']} loops in one service process against one plant server "
            f"serving {r['loops']} plants, one cycle per {r['cycle_s']} s "
            f"({r['wall_s'] / 60:.1f} min of wall time with the start-up), then the same load "
            "with a read request every cycle in place of the subscription; both processes on "
            "one core. The times are medians over the loops of each loop's median.", "",
            "| measurements | cycles per loop | cycle-start lag p99, worst loop (ms) | overruns | "
            "late cycles | historian rows missing | integrity_check | solve ms | overhead ms | "
            "service overhead ms | read / write / historian ms | polled reads | process CPU "
            "ms per cycle |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|", *rows]


def render() -> str:
    return page("On the plant network",
                "The controller as an OPC UA service (`python -m pinn_jax.serve`) against the "
                "simulated plant server (`python -m pinn_jax.plant_server`); how to run it is "
                "in [On the plant](../plant.md). The overhead is a cycle's time less its MPC "
                "solve; the service overhead is a cycle's time less its whole policy sample "
                "(the solve, the offset-free estimate, the guard and the move rules): the reads "
                "and writes over OPC UA, the checks, the historian and the hand-offs.",
                "\n".join(_demo()), "\n".join(_load()))
