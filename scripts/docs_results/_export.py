"""The results page "Outside JAX" (``docs/results/export.md``): the exports' agreement with JAX
and their latency, the closed loops of IPOPT and do-mpc on the exported PINN, and the rti MPC
step in generated C, from the benchmark's ``export``, ``export_closed_loops`` and
``export_rti`` sections."""

from __future__ import annotations

from ._format import load, num, page, span, table, times

BENCH = "results/benchmark.json"
NAMES = {"pinn_jax": "pinn_jax PINN-MPC", "casadi-ipopt-pinn": "IPOPT on the PINN",
         "do-mpc-pinn": "do-mpc on the PINN", "casadi-ipopt": "IPOPT on the true model"}


def _agreement_rows(case: str, e: dict) -> list[list[str]]:
    a, lat = e["agreement"], e["latency"]
    o = e.get("agreement_onnx", {})
    onnx = (f"{num(o['onnx_float32']['max_abs_over_range'], 2)} / "
            f"{num(o['onnx_float64']['max_abs_over_range'], 2)}") if o else "-"
    own = num(o["onnx_float32_vs_jax_float32"]["max_abs_over_range"], 2) \
        if "onnx_float32_vs_jax_float32" in o else "-"
    c = a.get("c_step", {}).get("max_abs_over_range")
    return [[case, num(a["casadi_step"]["max_abs_over_range"], 2), num(c, 2), onnx, own,
             num(lat["jax_jit_step_ms"] * 1e3), num(lat.get("c_harness_ms", float("nan")) * 1e3),
             num(lat["casadi_function_ms"] * 1e3),
             num(lat.get("onnxruntime_predict_ms", float("nan")) * 1e3)]]


def _loop_rows(case: str, e: dict) -> list[list[str]]:
    rows = []
    for label, name in NAMES.items():
        runs = e.get(label)
        if isinstance(runs, str):
            rows.append([case, name, runs, "", ""])
        elif runs:
            rs = list(runs.values())
            rows.append([case, name, span([r["ise"] for r in rs]),
                         span([r["solve_time_ms"]["median"] for r in rs]),
                         str(sum(r["fallbacks"] for r in rs))])
    return rows


def _ratio_rows(case: str, e: dict) -> list[list[str]]:
    rows = []
    for key in [k for k in e if k.startswith("ise_ratio") and k.endswith("_range")]:
        a, b = key[len("ise_ratio_"):-len("_range")].split("_vs_")
        ise = e[f"ise_ratio_{a}_vs_{b}"]
        sp = e[f"speedup_median_{a}_vs_{b}"]
        rows.append([case, f"{NAMES[a]} / {NAMES[b]}", ", ".join(f"{v:.3f}" for v in ise),
                     ", ".join(f"{num(v, 2)}x" for v in sp)])
    return rows


def _outliers(loops: dict) -> str:
    """The runs whose ISE is over 10x the best of their seed (a local optimum), in words."""
    found = []
    for case, e in loops.items():
        for label, name in NAMES.items():
            if not isinstance(e.get(label), dict):
                continue
            bad = [s for s in e["seeds"] if e[label][str(s)]["ise"] > 10.0 * min(
                e[o][str(s)]["ise"] for o in NAMES if isinstance(e.get(o), dict))]
            if bad:
                found.append(f"{name} on the {case} (seeds {', '.join(map(str, bad))})")
    if not found:
        return "No run ends with an ISE over 10x the best of its seed."
    return ("Runs with an ISE over 10x the best of their seed, a local optimum of the input "
            "corners: " + "; ".join(found) + ".")


def _rti_rows(case: str, e: dict) -> list[list[str]]:
    if "skipped" in e:
        return [[case, e["skipped"], "", "", "", "", "", ""]]
    net = e.get("network", {})
    return [[case, f"{net.get('depth', '?')}x{net.get('width', '?')}, P = {e['P']}",
             str(e["problems"]), num(e["max_abs_move_difference"], 2),
             f"{e['iterations_equal']:.0%}", num(e["c_ms"]["median"]),
             num(e["jax_ms"]["median"]), times(e["speedup_median_c_vs_jax"])]]


def render() -> str:
    cases = load(BENCH)["cases"]
    ex = {c: r for c, r in cases.items() if "export" in r}
    loops = {c: r["export_closed_loops"] for c, r in cases.items() if "export_closed_loops" in r}
    rti = {c: r["export_rti"] for c, r in cases.items() if "export_rti" in r}
    seeds = next(iter(loops.values()))["seeds"] if loops else []
    return page(
        "Outside JAX",
        f"The benchmark's `export`, `export_closed_loops` and `export_rti` sections (`{BENCH}`, "
        "one core). Errors are the largest over 10 000 box points, as a fraction of each "
        "state's range; latencies are one call of one step, in microseconds.",
        table(["case", "CasADi step", "C step", "ONNX float32 / float64", "ONNX float32 vs "
               "JAX float32", "JAX jit (us)", "C from a C loop (us)", "CasADi Function (us)",
               "onnxruntime (us)"],
              [row for c, e in ex.items() for row in _agreement_rows(c, e["export"])]),
        f"## Closed loops on the exported PINN\n\nSame plant, noise seeds {seeds}, setpoint "
        "schedule and offset filter for every controller; IPOPT on the true model collocates "
        "the physics (`model=casadi`). Ranges over the seeds; median ms per step.\n\n"
        + table(["case", "controller", "ISE", "median ms", "fallbacks"],
                [row for c, e in loops.items() for row in _loop_rows(c, e)]),
        "Per seed, ISE ratio and speed-up of the median step (the second controller's median "
        "over the first's):\n\n"
        + table(["case", "ratio", "ISE ratio per seed", "speed-up per seed"],
                [row for c, e in loops.items() for row in _ratio_rows(c, e)]),
        _outliers(loops) + " IPOPT on the PINN is slower than on the physics on every plant: "
        "the exact Hessian of the network costs more than the small collocation NLP of a 2- to "
        "4-state model.",
        "## The rti MPC step in generated C\n\n`export_rti`: a closed loop of `mpc.mode=rti` on "
        "the PINN in float64 (noise seed 0) is recorded, and its problems are replayed by the "
        "C harness (`export.replay_c`, `cc -O2`, the fastest of 20 calls) and by the jitted "
        "JAX step (the median of 20 calls). Moves: the largest difference of the applied "
        "input.\n\n"
        + table(["case", "network, horizon", "problems", "moves differ by", "iterations equal",
                 "C ms (median)", "JAX ms (median)", "JAX / C"],
                [row for c, e in rti.items() for row in _rti_rows(c, e)]),
        "The C step costs what its arithmetic costs: CasADi's generated dense products are "
        "scalar loops, XLA's are vectorised, and one rti iteration evaluates the network and "
        "its Jacobian at all P nodes, nx + nu + 1 passes through it each (on the CSTR, P = 20: "
        "100 passes through its two blended 3x24 networks).",
    )
