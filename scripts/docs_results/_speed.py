"""The speed page, from ``results/benchmark.json`` (``make bench``)."""

from __future__ import annotations

from ._format import RESULTS, load, machine, num, page, ratio, span, table, times

BENCH = f"{RESULTS}/benchmark.json"
REFS = ("reference_accurate", "reference_fast", "reference_rk4")


def _vs(pinn: float, ref: float | None) -> str:
    return "" if ref is None else f"{num(ref, 2)} ({times(ref / pinn)})"


def _main_rows(case: str, r: dict) -> list[list[str]]:
    p, g, m = r["prediction"]["batch_1"], r["gradient"], r["mpc"]
    roll = p["pinn_float64_rollout"]["median_ms"]
    rows = [[f"{case} (P = {r['P']})", "P-step rollout (ms)", num(roll, 2),
             *[_vs(roll, p[f"{k}_rollout"]["median_ms"]) for k in REFS]]]
    grad = g["pinn_float64"]["median_ms"]
    rows.append([case, "objective + gradient (ms)", num(grad, 2),
                 *[_vs(grad, g[k]["median_ms"]) for k in REFS]])
    for mode, pinn_key in (("converged", "default"), ("rti", "rti")):
        ms = m[f"pinn_{pinn_key}"]["solve_time_ms"]["median"]
        rows.append([case, f"MPC step, {mode}, closed-loop median (ms)", num(ms, 2), "",
                     *[_vs(ms, m[f"true_{k}_{pinn_key}"]["solve_time_ms"]["median"])
                       if f"true_{k}_{pinn_key}" in m else "" for k in ("fast", "rk4")]])
    return rows


def _peer_row(case: str, m: dict) -> list[str]:
    peer = m.get("casadi_ipopt")
    if not isinstance(peer, dict):
        return [case, "-", str(peer), "", ""]
    pinn = m["pinn_default"]["solve_time_ms"]["median"]
    return [case, num(peer["solve_time_ms"]["median"], 2),
            times(peer["solve_time_ms"]["median"] / pinn), ratio(m["ise_ratio_default_vs_casadi"]),
            str(peer["steps"])]


def _wins(cases: dict) -> str:
    conv = [r["mpc"]["speedup_median_default_vs_true"] for r in cases.values()]
    rti = [r["mpc"]["speedup_median_rti_vs_true_fast_rti"] for r in cases.values()]
    grad = [r["gradient"]["speedup_vs_reference_fast"] for r in cases.values()]
    ise = [r["mpc"]["ise_ratio_default_vs_true"] for r in cases.values()]
    rk4_conv = {c: r["mpc"]["speedup_median_default_vs_true_rk4"] for c, r in cases.items()}
    rk4_roll = {c: r["prediction"]["batch_1"]["speedup_rollout_vs_reference_rk4"]
                for c, r in cases.items()}
    rk4_grad = [r["gradient"]["speedup_vs_reference_rk4"] for r in cases.values()]
    box = {c: r["rk4"]["box_share_error_above_1e-3_of_range"] for c, r in cases.items()}
    fmt = ", ".join
    return "\n".join([
        "Where the PINN wins and where it does not:\n",
        f"- Against the fixed-step implicit integrator (safe on stiff dynamics) the PINN-MPC is "
        f"{span(conv, times)} faster per converged MPC step ({span(rti, times)} in rti mode) and "
        f"{span(grad, times)} per objective + gradient, at closed-loop ISE ratios "
        f"{span(ise, lambda v: ratio(v, 2))}.",
        "- Against explicit RK4 near operation the margin is small and not stable between runs: "
        "a 2- or 4-state right-hand side costs about what the shipped 3x24 network does (two of "
        "them blended on the CSTR). RK4 rollout / PINN "
        f"rollout: {fmt(f'{c} {times(v)}' for c, v in rk4_roll.items())}; RK4 MPC step / PINN "
        f"MPC step: {fmt(f'{c} {times(v)}' for c, v in rk4_conv.items())}. The electrode's "
        "algebraic state needs a Newton solve at every RK4 stage. The PINN's gradient is "
        f"{span(rk4_grad, times)} cheaper than RK4's (reverse mode through the sub-steps).",
        "- RK4 is fast only where it is stable and accurate. One sampling step off by more "
        "than 1e-3 of the state range, share of the table-S3 box: "
        f"{fmt(f'{c} {num(100 * v, 2)} %' for c, v in box.items())} (on the CSTR: the hot "
        "states, the ignition region). A model whose fast modes are stiff everywhere in "
        "operation needs an implicit integrator, where the PINN's margin stands.",
    ])


def _variant_rows(case: str, m: dict) -> list[list[str]]:
    rows = []
    for label, run in m.items():
        if isinstance(run, dict) and "solve_time_ms" in run:
            t = run["solve_time_ms"]
            rows.append([case, f"`{label}`", f"{run['solver']} {run['mode']} {run['multistart']}",
                         f"`{run['predictor']}`", str(run["steps"]), num(t["median"], 3),
                         num(t["p95"], 3), num(run["ise"]), num(run["iterations"]["median"], 3),
                         str(run["not_converged"])])
    return rows


def _breakdown_rows(case: str, b: dict) -> list[list[str]]:
    rows = [[case, name.replace("_", " "), num(v["latency_ms"], 2),
             num(v.get("throughput_ms"), 2) if "throughput_ms" in v else ""]
            for name, v in b.items() if isinstance(v, dict) and "latency_ms" in v]
    rows.append([case, "converged iterations after the setpoint change",
                 str(b["converged_iterations_after_setpoint_change"]), ""])
    return rows


def _plain_rows(case: str, pc: dict) -> list[list[str]]:
    keys = ("default_one_thread", "xla_default_threads", "async_dispatch", "rti", "rti_pinned",
            "rti_pinned_async_dispatch")
    return [[case, *[num(pc[k]["median_ms"], 2) if k in pc else "" for k in keys]]]


def _plain_note(cases: dict) -> str:
    pinned = [r["plain_command"]["ratio_rti_pinned_async_dispatch_over_sync"]
              for r in cases.values() if "ratio_rti_pinned_async_dispatch_over_sync"
              in r.get("plain_command", {})]
    lbfgs = {c: (r["mpc"]["pinn_lbfgsb"]["solve_time_ms"]["median"],
                 r["mpc"]["pinn_default"]["solve_time_ms"]["median"])
             for c, r in cases.items() if "pinn_lbfgsb" in r["mpc"]}
    return (f"With JAX's asynchronous dispatch a pinned rti step takes {span(pinned, times)} the "
            "time of the synchronous default; unpinned, the converged rows move by as much "
            "either way between runs. L-BFGS-B is no choice here: its median step takes "
            + ", ".join(f"{c} {times(a / b)}" for c, (a, b) in lbfgs.items())
            + " the Gauss-Newton step's (the `pinn_lbfgsb` rows above).")


def _rk4_rows(case: str, rk: dict) -> list[list[str]]:
    h = rk["horizon_max_rel_error_vs_accurate"]
    return [[case, str(rk["substeps"]), ", ".join(f"{n}: {num(e, 2)}" for n, e in h.items()),
             num(100 * rk["box_share_error_above_1e-3_of_range"], 2) + " %"]]


def _scaling_rows(case: str, sc: dict) -> list[list[str]]:
    return [[case, key, ", ".join(f"{k}: {num(v, 2)}" for k, v in sc[key].items())]
            for key in ("horizon", "width", "batch")]


def _provenance(bench: dict) -> str:
    lines = [machine(bench, f"`{BENCH}`")]
    groups: dict[str, list[str]] = {}
    for case, r in bench["cases"].items():
        for sec, rt in (r.get("updated") or {}).items():
            groups.setdefault(machine(rt, "it").removeprefix("it records: "), []).append(
                f"{case} `{sec}`")
    if groups:
        lines.append("\nSections rerun alone later (`--only`), with the settings each recorded:\n")
    lines += [f"- {', '.join(secs)}: {text}" for text, secs in groups.items()]
    return "\n".join(lines)


STATE_ROWS = (("pinn", "PINN"), ("rk4", "RK4"), ("stiff", "adaptive Kvaerno5"),
              ("ipopt", "IPOPT"))


def _state_table(bench: dict) -> str:
    """The ``state_scaling`` rows of every case that has them, by state count."""
    rows = []
    for case, r in sorted(((c, r["state_scaling"]) for c, r in bench["cases"].items()
                           if r.get("state_scaling")), key=lambda cr: cr[1]["nx"]):
        cells = [case, str(r["nx"])]
        for key, _ in STATE_ROWS:
            v = r[key]
            if not isinstance(v, dict):
                cells.append(str(v))
                continue
            ms = v["solve_time_ms"]["median"]
            cells.append(num(ms, 3) if key == "pinn" else
                         f"{num(ms, 3)} ({times(r['speedup_median_vs_' + key])}, ISE "
                         f"{ratio(r['ise_ratio_vs_' + key])})")
        rows.append(cells)
    if not rows:
        return ""
    return ("## The MPC step against the state count\n\n`state_scaling`: the case's schedule "
            "for its first steps (a setpoint change inside them) on each predictor, one run "
            "per case on one core, median ms per step; in brackets the predictor's median over "
            "the PINN's and the PINN-MPC's ISE over its ISE.\n\n"
            + table(["case", "nx", *[label for _, label in STATE_ROWS]], rows))


def render() -> str:
    bench = load(BENCH)
    cases = {c: r for c, r in bench["cases"].items() if "mpc" in r}
    main = [row for c, r in cases.items() for row in _main_rows(c, r)]
    head = ["case", "quantity", "PINN", "accurate", "fast Kvaerno5", "RK4"]
    return page(
        "Speed",
        "`make bench` (`python scripts/benchmark`, one process pinned to one core; "
        f"`{BENCH}`, `results/benchmark.md`, `results/benchmark_scaling.png`). Every timed call "
        "is jitted, warmed up and waited for; each figure is a median of repeats, and every "
        "ratio compares two measurements of the same run. Three true-model integrators: the "
        "accurate adaptive Dopri8, the fixed-step Kvaerno5 the true-model MPC uses "
        "(`fast`), and explicit RK4 with the sub-steps that meet 1e-4 over the horizon "
        "(`mpc.rk4_substeps`). In brackets: the reference's time over the PINN's.",
        _provenance(bench),
        table(head, main),
        _wins(cases),
        _state_table(bench),
        "## MPC variants\n\nEvery closed loop of the `mpc` section (noise seed 0). The L-BFGS-B "
        "pair runs the first 40 steps only.\n\n"
        + table(["case", "run", "solver, mode, multi-start", "predictor", "steps", "median ms",
                 "p95 ms", "ISE", "iterations (median)", "not converged"],
                [row for c, r in cases.items() for row in _variant_rows(c, r["mpc"])]),
        "## The CasADi + IPOPT peer\n\n"
        + table(["case", "median ms per step", "peer / PINN", "ISE PINN / peer", "steps"],
                [_peer_row(c, r["mpc"]) for c, r in cases.items()]),
        "## Where the time of a step goes\n\n`step_breakdown`: each part jitted alone, the "
        "step after a setpoint change; latency (one call waited for) and throughput (calls "
        "pipelined), ms. In the closed loop the medians are higher than these isolated calls: "
        "the plant integration and the records between calls leave the caches cold.\n\n"
        + table(["case", "part", "latency", "throughput"],
                [row for c, r in cases.items() for row in _breakdown_rows(c, r["step_breakdown"])]),
        "The floor under these figures is XLA's cost per operation, not arithmetic: a profile "
        "of an rti step counts about a hundred small XLA operations per call, and a hand-fused "
        "forward-mode pass (the tangents stacked on the primal rows) was not faster. That "
        "profile's figures are not in the records.",
        "## The plain command\n\n`plain_command`: `python -m pinn_jax.mpc case=NAME` as a user "
        "runs it (no Makefile environment, 60 steps), median ms per step, with the entry "
        "point's defaults (one XLA thread, synchronous dispatch) and each changed alone.\n\n"
        + table(["case", "converged, unpinned", "`PINN_JAX_THREADS=auto`",
                 "`PINN_JAX_DISPATCH=async`", "rti, unpinned", "rti, pinned",
                 "rti, pinned, async"],
                [row for c, r in cases.items() for row in _plain_rows(c, r["plain_command"])]),
        _plain_note(cases),
        "## RK4: accuracy and stability\n\n"
        + table(["case", "shipped sub-steps", "horizon error by sub-step count",
                 "box share off by > 1e-3"],
                [row for c, r in cases.items() for row in _rk4_rows(c, r["rk4"])]),
        "## Scaling and training\n\n`scaling`: value + gradient of the MPC objective against "
        "the horizon P and the network width (untrained networks, P = 20), and a 20-step "
        "rollout against the batch, ms.\n\n"
        + table(["case", "against", "ms"],
                [row for c, r in cases.items() for row in _scaling_rows(c, r["scaling"])])
        + "\n"
        + table(["case", "Adam steps/s, float32", "Adam steps/s, float64", "batch"],
                [[c, num(r["training"]["float32"]["adam_steps_per_s"]),
                  num(r["training"]["float64"]["adam_steps_per_s"]),
                  str(r["training"]["float32"]["batch"])] for c, r in cases.items()]),
    )
