"""``benchmark.md`` (one table, a few rows per section and case) and
``benchmark_scaling.png`` from the results."""

from __future__ import annotations

import io
from typing import Any

from pinn_jax.io import write_bytes

from ._export_loops import LABELS, RATIOS
from ._mpc import MPC_COMPARISONS
from ._numerics import REFERENCES
from ._states import PREDICTORS as STATE_ROWS


def _key(d: dict, k: Any) -> Any:
    """``d[k]``, also after a JSON round trip (keys turned to strings)."""
    return d[k] if k in d else d[str(k)]


def _numerics_rows(case: str, r: dict) -> list[str]:
    lines = []
    p = r["prediction"]["batch_1"]
    for ref in REFERENCES:
        lines.append(f"| {case} | P-step rollout, batch 1 (ms) | "
                     f"{p['pinn_float64_rollout']['median_ms']:.4g} | "
                     f"{p[ref + '_rollout']['median_ms']:.4g} ({ref}) | "
                     f"{p['speedup_rollout_vs_' + ref]:.3g}x |")
    g = r["gradient"]
    for ref in REFERENCES:
        lines.append(f"| {case} | MPC objective + gradient (ms) | "
                     f"{g['pinn_float64']['median_ms']:.4g} | {g[ref]['median_ms']:.4g} "
                     f"({ref}) | {g['speedup_vs_' + ref]:.3g}x |")
    return lines


def _mpc_rows(case: str, r: dict) -> list[str]:
    lines = []
    m = r["mpc"]
    for key, pinn_label, ref in MPC_COMPARISONS:
        pinn_row = m[pinn_label]
        if not isinstance(m.get(ref), dict):
            lines.append(f"| {case} | MPC step median (ms) vs {ref} | "
                         f"{pinn_row['solve_time_ms']['median']:.3g} | {m.get(ref)} | |")
            continue
        lines.append(f"| {case} | MPC step median, {pinn_row['solver']} {pinn_row['mode']} (ms), "
                     f"{pinn_row['steps']} "
                     f"steps | {pinn_row['solve_time_ms']['median']:.3g} | "
                     f"{m[ref]['solve_time_ms']['median']:.3g} ({ref}) | "
                     f"{m['speedup_median_' + key]:.1f}x (ISE ratio "
                     f"{m['ise_ratio_' + key]:.3f}) |")
    b = r["step_breakdown"]
    lines.append(f"| {case} | one step, latency (ms): converged / rti / rollout / node "
                 f"Jacobians / linearise | "
                 f"{b['step_converged_after_setpoint_change']['latency_ms']:.3g} / "
                 f"{b['step_rti_after_setpoint_change']['latency_ms']:.3g} / "
                 f"{b['rollout_P_steps']['latency_ms']:.3g} / "
                 f"{b['node_jacobians_batched']['latency_ms']:.3g} / "
                 f"{b['linearise']['latency_ms']:.3g} | | |")
    pc = r["plain_command"]
    lines.append(f"| {case} | plain `python -m pinn_jax.mpc`, median ms (one thread / XLA "
                 f"threads) | {pc['default_one_thread']['median_ms']:.3g} / "
                 f"{pc['xla_default_threads']['median_ms']:.3g} | | |")
    rk = r["rk4"]
    lines.append(f"| {case} | RK4 x{rk['substeps']}: horizon error / box share off by "
                 f"> 1e-3 | {_key(rk['horizon_max_rel_error_vs_accurate'], rk['substeps']):.2g} / "
                 f"{rk['box_share_error_above_1e-3_of_range']:.3f} | | |")
    return lines


def _estimation_rows(case: str, r: dict) -> list[str]:
    e = r.get("estimation")
    return [f"| {case} | {kind.upper()} update, measuring "
            f"{', '.join(e['measured_names'])} (ms) | "
            f"{e[kind]['pinn']['latency_ms']:.3g} | "
            f"{e[kind]['true_fast']['latency_ms']:.3g} (fast) / "
            f"{e[kind]['true_rk4']['latency_ms']:.3g} (rk4) | "
            f"{e[kind]['speedup_pinn_vs_true_fast']:.1f}x / "
            f"{e[kind]['speedup_pinn_vs_true_rk4']:.1f}x |" for kind in (("ekf", "mhe") if e else ())]


def _batch_rows(case: str, r: dict) -> list[str]:
    lines = []
    bt = dict(r.get("batch") or {})
    if r.get("batch_rti"):
        bt["pinn_rti"] = r["batch_rti"]
    for kind in [k for k in ("pinn", "true", "pinn_rti") if k in bt]:
        for pname in ("accurate", "rk4"):
            cells = " / ".join(
                f"N={n}: {bt[kind][f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x"
                for n in bt["sizes"] if f"{pname}_plant_N{n}" in bt[kind])
            base = bt[kind].get(f"sequential_{pname}_plant_steps_per_s")
            label = (f"sequential, same plant ({base:.0f} steps/s)" if base else
                     f"sequential, accurate plant ({bt[kind]['sequential_steps_per_s']:.0f} "
                     "steps/s)")
            lines.append(f"| {case} | batched closed loops, {kind}, {pname} plant: "
                         f"throughput vs {label} | {cells} | | |")
    cg = r.get("closed_loop_gradient")
    if cg:
        lines.append(f"| {case} | gradient of the mean closed-loop cost, {cg['n']} scenarios "
                     f"x {cg['steps']} steps (s) | {cg['gradient_s']:.3g} | "
                     f"{cg['forward_s']:.3g} (forward) / {cg['run_batch_s']:.3g} (run_batch) "
                     f"| {cg['gradient_over_forward']:.2f}x / "
                     f"{cg['gradient_over_run_batch']:.2f}x |")
    return lines


def _export_rows(case: str, r: dict) -> list[str]:
    e = r.get("export")
    if not e:
        return []
    a, lat = e["agreement"], e["latency"]
    lines = [f"| {case} | export: max error / range on {e['points']} box points, CasADi step / "
             f"C step | {a['casadi_step']['max_abs_over_range']:.2g} / "
             f"{a.get('c_step', {}).get('max_abs_over_range', float('nan')):.2g} | | |"]
    if "agreement_onnx" in e:
        o = e["agreement_onnx"]
        lines.append(f"| {case} | export: ONNX predict error / range, float32 / float64 | "
                     f"{o['onnx_float32']['max_abs_over_range']:.2g} / "
                     f"{o['onnx_float64']['max_abs_over_range']:.2g} | "
                     f"{o['jax_float32_predict']['max_abs_over_range']:.2g} (JAX float32) | |")
        if "onnx_float32_vs_jax_float32" in o:
            lines.append(f"| {case} | export: ONNX float32 against JAX float32, error / range | "
                         f"{o['onnx_float32_vs_jax_float32']['max_abs_over_range']:.2g} | | |")
    if "c_harness_ms" in lat:
        lines.append(f"| {case} | PINN step latency (ms): compiled C from a C loop vs jitted JAX "
                     f"| {lat['c_harness_ms']:.3g} | {lat['jax_jit_step_ms']:.3g} | "
                     f"{lat['c_harness_speedup_vs_jax']:.1f}x |")
    return lines


def _export_loop_rows(case: str, r: dict) -> list[str]:
    e = r.get("export_closed_loops")
    if not e:
        return []
    seeds = f"seeds {e['seeds'][0]}-{e['seeds'][-1]}"
    lines = []
    for a, b in [(a, b) for a, b in RATIOS if f"ise_ratio_{a}_vs_{b}_range" in e]:
        lo, hi = e[f"ise_ratio_{a}_vs_{b}_range"]
        sp = e[f"speedup_median_{a}_vs_{b}_range"]
        lines.append(f"| {case} | closed loops, {seeds}: {LABELS[a]} vs {LABELS[b]}, ISE ratio "
                     f"(speed-up of the median step) | {lo:.4f}-{hi:.4f} | | "
                     f"{sp[0]:.2f}-{sp[1]:.2f}x |")
    return lines


def _export_rti_rows(case: str, r: dict) -> list[str]:
    e = r.get("export_rti")
    if not e or "skipped" in e:
        return []
    return [f"| {case} | rti MPC step (ms, median over {e['problems']} recorded problems): "
            f"generated C vs jitted JAX, float64; moves equal to "
            f"{e['max_abs_move_difference']:.1g} | {e['c_ms']['median']:.3g} | "
            f"{e['jax_ms']['median']:.3g} | {e['speedup_median_c_vs_jax']:.2f}x |"]


def _recipe_rows(case: str, r: dict) -> list[str]:
    rc = r.get("recipes")
    if not rc:
        return []
    d, a = rc["default"], rc["adam"]
    return [f"| {case} | validation error at the end / train time (s): default recipe vs "
            f"Adam only | {d['final_error']:.3g} / {d['train_time_s']:.0f} | "
            f"{a['final_error']:.3g} / {a['train_time_s']:.0f} | "
            f"{rc['final_error_ratio_adam_vs_default']:.1f}x |"]


def _guard_rows(case: str, r: dict) -> list[str]:
    g = r.get("guard")
    if not g:
        return []
    v = g["guarded"]
    med = g.get("step_median_ms") or {k: g[k]["solve_time_ms"]["median"]
                                      for k in ("unguarded", "guarded")}
    rows = [f"| {case} | guard: P-step horizon bound latency (ms) vs the unguarded median "
            f"PINN-MPC step | {g['bound_ms']:.3g} | {med['unguarded']:.3g} | "
            f"{100 * g['bound_share_of_step']:.0f} % of the step |"]
    if "bound_in_step_ms" in g:
        rows.append(f"| {case} | guard: the bound's marginal cost fused in the MPC step (ms: "
                    f"step with bound - step alone) vs the unguarded median PINN-MPC step | "
                    f"{g['step_with_bound_ms']:.3g} - {g['step_ms']:.3g} = "
                    f"{g['bound_in_step_ms']:.3g} | {med['unguarded']:.3g} | "
                    f"{100 * g['bound_in_step_share']:.0f} % of the step |")
    rows.append(f"| {case} | guarded / unguarded median PINN-MPC step (ms), nominal schedule | "
                f"{med['guarded']:.3g} | {med['unguarded']:.3g} | "
                f"{g['guarded_over_unguarded_step']:.2f}x ({v['guard_steps']} guarded steps, "
                f"ISE {'bitwise equal' if g['ise_bitwise'] else 'differs'}) |")
    return rows


def _state_rows(case: str, r: dict) -> list[str]:
    st = r.get("state_scaling")
    if not st:
        return []
    med = {k: (st[k]["solve_time_ms"]["median"] if isinstance(st[k], dict) else None)
           for k in STATE_ROWS}
    rows = []
    for k in STATE_ROWS[1:]:
        ref = f"{med[k]:.4g} ({k})" if med[k] is not None else f"{st[k]} ({k})"
        ratio = (f"{st['speedup_median_vs_' + k]:.3g}x (ISE ratio "
                 f"{st['ise_ratio_vs_' + k]:.4f})" if med[k] is not None else "")
        if k == "rk4" and med[k] is not None and not st["rk4"]["rk4_stable"]:
            ratio += f"; RK4 one-step error {st['rk4']['rk4_max_step_error']:.2g} of the range"
        rows.append(f"| {case} | MPC step median (ms), nx = {st['nx']}, {st['steps']} steps | "
                    f"{med['pinn']:.4g} | {ref} | {ratio} |")
    return rows


def markdown(results: dict) -> str:
    """The benchmark's summary table (``benchmark.md``) from ``benchmark.json``'s content;
    a case with the ``state_scaling`` section alone (``--only``) gets its rows only."""
    lines = ["| case | quantity | PINN | reference | ratio |", "|---|---|---|---|---|"]
    for case, r in results["cases"].items():
        lines += _state_rows(case, r)
        if "prediction" not in r:
            continue
        lines += _numerics_rows(case, r) + _mpc_rows(case, r) + _guard_rows(case, r)
        lines += _estimation_rows(case, r)
        lines += _batch_rows(case, r) + _export_rows(case, r) + _export_loop_rows(case, r)
        lines += _export_rti_rows(case, r) + _recipe_rows(case, r)
        t = r["training"]
        lines.append(f"| {case} | Adam steps/s (float32 / float64) | "
                     f"{t['float32']['adam_steps_per_s']:.0f} / "
                     f"{t['float64']['adam_steps_per_s']:.0f} | | |")
    return "\n".join(lines)


def scaling_plot(results: dict, path: str) -> None:
    """``benchmark_scaling.png``: the ``scaling`` rows of every case against horizon, width and
    batch, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    for case, r in results["cases"].items():
        if "scaling" not in r:
            continue
        sc = r["scaling"]
        for ax, key, xl in zip(axes, ("horizon", "width", "batch"),
                               ("prediction horizon P", "network width", "batch size"),
                               strict=True):
            xs = [float(k) for k in sc[key]]
            ax.loglog(xs, list(sc[key].values()), "o-", label=case)
            ax.set_xlabel(xl)
    axes[0].set_ylabel("ms per call")
    axes[0].set_title("MPC objective + gradient")
    axes[1].set_title("MPC objective + gradient (P=20)")
    axes[2].set_title("20-step PINN rollout")
    axes[0].legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def states_plot(results: dict, path: str) -> None:
    """``benchmark_states.png``: the median MPC step of each ``state_scaling`` row against the
    cases' state counts, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullLocator

    rows = sorted(((r["state_scaling"]["nx"], r["state_scaling"])
                   for r in results["cases"].values() if r.get("state_scaling")),
                  key=lambda row: row[0])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for k in STATE_ROWS:
        pts = [(nx, st[k]["solve_time_ms"]["median"]) for nx, st in rows
               if isinstance(st.get(k), dict)]
        if pts:
            ax.loglog(*zip(*pts, strict=True), "o-", label=k)
    ax.set_xticks([nx for nx, _ in rows], [str(nx) for nx, _ in rows], minor=False)
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel("states nx")
    ax.set_ylabel("median MPC step (ms)")
    ax.set_title("MPC step against the state count")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())
