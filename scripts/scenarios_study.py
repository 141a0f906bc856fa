"""Reliability of the PINN-MPC over many randomized closed loops, against
MPC on the true model on the same scenarios.

For each case, one fixed seed draws ``--n`` scenarios (``scenarios.randomize=true``: a start
at a steady state with its input, a schedule of 3 reachable setpoints from the steady-state
map, fresh measurement noise) of ``max(schedule length, 100)`` steps each (cstr 130,
electrochem 100, fourtank 160: 13 000 / 10 000 / 16 000 closed-loop steps per run at n = 100).
The same draws run through eight batched closed loops (``pinn_jax.scenarios.run_batch``,
``mpc.mode=converged``, the shipped MPC settings otherwise):

    {pinn, true} x {nominal plant, parameter mismatch} x {mpc.offset_free=true, false}

``nominal``: the plant has the model's parameters; ``mismatch``: one or two physical
parameters of the plant (not of the model) drawn uniform in nominal * [1 - s, 1 + s] per
scenario (``MISMATCH``).  The nominal runs carry the same parameters at spread 0 (exactly the
nominal values), so that both plants compile to one program per (model, offset mode): the
script keeps a compilation cache in a temporary directory for the lifetime of the process (the
electrode's true-model program on the implicit integrator does not come back from it: each of
those four runs compiles, about 2 min).

The plant is the accurate adaptive integrator (``scenarios.plant=accurate``, the sequential
loop's plant) everywhere: the fixed-step Kvaerno5 plant is 3x faster on the CSTR, but on the
four-tank it changed the median ISE by 30 % and caused fallbacks (n = 8, 20 steps).  The
true-model MPC integrates with ``TRUE_INTEGRATOR``: measured on n = 8 scenarios of 20 steps
(``--probe`` repeats the measurement), the default fast Kvaerno5 ran at 19 (cstr) and 8
(fourtank) steps/s, 11 and 32 min per run, so those two cases use explicit RK4 with the case
file's ``mpc.rk4_substeps`` (<= 1e-4 relative error over the horizon; 182 steps/s on both);
the electrode keeps the default (127 steps/s, under 2 min per run).

Reported per case (``results/scenarios_<case>/study.json`` and ``study.md``; each run's
``scenarios.json``, ``scenarios.npz`` and ``fig_scenarios.png`` under
``results/scenarios_<case>/<run>/``; ``fig_ise_pinn_vs_true.png``): closed-loop steps, the
largest input-bound and move violations, fallbacks, non-converged steps, ISE median / p95 /
max per run, the per-scenario ISE ratio PINN / true (median, p95, max) with the share of
scenarios within 10 % of the true-model MPC, the worst scenarios with what they had in common
(mismatch draws, the PINN's excursion outside its training domain), the effect of offset-free
correction on the median ISE, and the wall time and throughput of each run.

    python scripts/scenarios_study.py [--cases cstr electrochem fourtank] [--n 100] [--quick]
    python scripts/scenarios_study.py --table-only     # rebuild study.md from study.json

``make scenarios`` runs cstr and electrochem on one core and fourtank on the other (about
20 min); the three cases one after the other on one pinned core took 27 min (cstr 8.1,
electrochem 11.5, fourtank 6.7).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np
from tqdm.auto import tqdm

CASES = ("cstr", "electrochem", "fourtank")
# plant parameters perturbed in the mismatch runs: {name: relative spread}
MISMATCH = {
    "cstr": {"k0": 0.1, "a": 0.1},  # reaction rate constant, heat-transfer coefficient
    "electrochem": {"i01": 0.1, "i02": 0.1},  # exchange currents: Ni(OH)2 and O2 evolution
    "fourtank": {"a1": 0.05, "a2": 0.05},  # outlet cross-sections of the two lower tanks
}
TRUE_INTEGRATOR = {"cstr": "rk4", "electrochem": "fast", "fourtank": "rk4"}
# the probe behind TRUE_INTEGRATOR (n = 8, 20 steps, accurate plant, one pinned core):
# closed-loop steps/s of the batched run, compile excluded
PROBE = {
    "cstr": {"pinn": 193.0, "true_fast": 19.2, "true_rk4": 182.1},
    "electrochem": {"pinn": 502.0, "true_fast": 126.8, "true_rk4": 417.3},
    "fourtank": {"pinn": 141.6, "true_fast": 8.3, "true_rk4": 182.4},
}
MIN_STEPS = 100
PLANT = "accurate"
RATIO_OK = 1.10
MODELS = ("pinn", "true")
PLANTS = ("nominal", "mismatch")
OFFSETS = (("offsetfree", True), ("plain", False))


def run_names() -> list[tuple[str, str, str, bool]]:
    """(run name, model, plant, offset_free), in an order that lets the two plants of one
    (model, offset mode) share a compiled program."""
    return [(f"{m}-{p}-{o}", m, p, of) for m in MODELS for o, of in OFFSETS for p in PLANTS]


@contextlib.contextmanager
def compile_cache():
    """A persistent compilation cache in a temporary directory while the study runs (the two
    plants of one model and offset mode compile to the same program); the previous settings
    come back afterwards, and the directory is removed."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    prev = {k: getattr(jax.config, k) for k in keys}
    d = tempfile.mkdtemp(prefix="pinn_jax_scenarios_cache-")
    jax.config.update(keys[0], d)
    jax.config.update(keys[1], 0.0)
    cc.reset_cache()  # the cache is set up once per process: take the new directory
    try:
        yield d
    finally:
        for k, v in prev.items():
            jax.config.update(k, v)
        cc.reset_cache()
        shutil.rmtree(d, True)


def compose(case: str, over: list[str], config_dir: str | None):
    from pinn_jax.cli import setup

    return setup.compose_case(case, over, config_name="scenarios", config_dir=config_dir)


def case_steps(case: str, config_dir: str | None, quick: bool) -> int:
    if quick:
        return 12
    return max(MIN_STEPS, int(compose(case, [], config_dir).closed_loop.steps))


QUICK_MPC = ["mpc.P=5", "mpc.M=2", "mpc.starts=1", "mpc.polish=1"]  # --quick: less to compile


def overrides(case: str, model: str, plant: str, offset_free: bool, *, n: int, steps: int,
              seed: int, models: str, figures: bool, steady_samples: int,
              true_integrator: str, quick: bool = False) -> list[str]:
    spread = {k: (v if plant == "mismatch" else 0.0) for k, v in MISMATCH[case].items()}
    return [*(QUICK_MPC if quick else []), f"model={model}",
            f"model_dir={os.path.join(models, case)}", f"seed={seed}", f"scenarios.n={n}",
            f"closed_loop.steps={steps}", "scenarios.randomize=true",
            f"scenarios.steady_samples={steady_samples}", f"scenarios.plant={PLANT}",
            "scenarios.param_spread={" + ", ".join(f"{k}: {v}" for k, v in spread.items()) + "}",
            f"mpc.true_integrator={true_integrator}", f"mpc.offset_free={str(offset_free).lower()}",
            "mpc.mode=converged", f"eval.figures={str(figures).lower()}"]


# study.json keeps its own names for each run: {study name: scenarios.json name}
RUN_FIELDS = {"predictor": "predictor", "n": "n", "steps": "steps", "steps_total": "steps_total",
              "compile_s": "compile_time_s", "wall_s": "wall_s", "steps_per_s": "steps_per_s",
              "bound_violation_max": "max_bound_violation",
              "move_violation_max": "max_move_violation",
              "state_violation_max": "state_violation_max", "fallbacks_total": "fallbacks",
              "not_converged_total": "not_converged", "ise": "ise",
              "fallbacks": "fallbacks_per_scenario", "not_converged": "not_converged_per_scenario"}


def one_run(cfg, steady_cache: dict, out_dir: str) -> dict:
    """One batched run of ``cfg`` (the CLI's prepare, the scenario draw of
    ``pinn_jax.cli.scenarios.scenario_set`` with the steady-state map computed once per case,
    ``run_batch``); writes what ``python -m pinn_jax.scenarios`` writes into ``out_dir``."""
    from pinn_jax import plots, scenarios
    from pinn_jax.cli import scenarios as cli_scenarios
    from pinn_jax.io import write_json, write_npz

    t0 = time.perf_counter()
    exp, ctrl = cli_scenarios.prepare(cfg)
    sc, system = exp.scenarios, exp.system
    key = (system.name, sc.steady_samples, exp.seed)
    if key not in steady_cache:
        steady_cache[key] = scenarios.steady_state_map(system, sc.steady_samples, seed=exp.seed)
    spread = dict(sc.param_spread)
    scen = scenarios.randomized(system, n=sc.n, steps=exp.steps, tracked=exp.tracked,
                                segments=sc.segments, seed=exp.seed, steady=steady_cache[key],
                                param_spread=spread)
    res = scenarios.run_batch(system, ctrl, exp.settings, scen, tracked=exp.tracked, chunk=None,
                              plant=cli_scenarios.plant_integrator(exp), progress=False,
                              plant_check=sc.plant_check, plant_tol=sc.plant_tol)
    summary = dict(res["summary"], randomize=True, param_spread=spread, plant=sc.plant,
                   **exp.provenance)
    write_npz(os.path.join(out_dir, "scenarios.npz"),
              {**res["records"], **{f"param_{k}": v for k, v in scen.params.items()}})
    write_json(os.path.join(out_dir, "scenarios.json"), summary)
    if exp.figures:
        plots.scenarios_figure(system, res, os.path.join(out_dir, "fig_scenarios.png"))
    rec = res["records"]
    tr = list(exp.tracked)
    span = system.u_hi - system.u_lo
    at_bound = np.any((rec["u"] <= system.u_lo + 1e-6 * span)
                      | (rec["u"] >= system.u_hi - 1e-6 * span), axis=-1)
    not_conv = ~rec["converged"] & ~rec["fallback"]
    dist = np.abs(rec["disturbance"][:, :, tr]) / np.asarray(system.noise_std)[tr]
    out = {k: summary[v] for k, v in RUN_FIELDS.items()}
    out.update({
        "iterations_median": summary["iterations"]["median"],
        "offset_free": bool(exp.settings.offset_free), "param_spread": spread,
        "true_integrator": exp.true_integrator if exp.model == "true" else None,
        "rk4_substeps": exp.rk4_substeps,
        "domain_excess_per_scenario": np.max(rec["domain_excess"], axis=1).tolist(),
        # the offset-free filter's estimate on the tracked states, in noise std: the model's
        # one-step error along the closed loop (zero with offset_free=false)
        "disturbance_max_std_per_scenario": np.max(dist, axis=(1, 2)).tolist(),
        "steps_at_input_bound": int(np.sum(at_bound)),
        "not_converged_at_input_bound": int(np.sum(not_conv & at_bound)),
        "params_drawn": {k: np.asarray(v).tolist() for k, v in scen.params.items()},
        "run_wall_s": time.perf_counter() - t0,
        "dir": os.path.basename(out_dir),
    })
    return out


def source_state() -> dict:
    """The commit of the working tree and its modified tracked files (read-only git), so that
    a result can be traced to the code it ran on."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=os.path.dirname(os.path.abspath(__file__)),
                                  capture_output=True, text=True, timeout=20).stdout
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "HEAD").strip() or None,
            "modified": [ln[3:] for ln in git("status", "--porcelain", "--untracked-files=no")
                         .splitlines() if ln.strip()]}


def _q(a, q):
    return float(np.percentile(np.asarray(a, float), q))


def ise_stats(ise) -> dict:
    a = np.asarray(ise, float)
    return {"median": float(np.median(a)), "p95": _q(a, 95), "max": float(np.max(a))}


def compare(pinn: dict, true: dict, scen: dict, worst: int = 3) -> dict:
    """PINN against true-model MPC, scenario by scenario."""
    r = np.asarray(pinn["ise"], float) / np.asarray(true["ise"], float)
    order = np.argsort(-r)[:worst]
    worst_rows = []
    for i in order:
        worst_rows.append({
            "scenario": int(i), "ratio": float(r[i]), "ise_pinn": pinn["ise"][i],
            "ise_true": true["ise"][i],
            "params": {k: v[i] for k, v in pinn["params_drawn"].items()},
            "start": [scen["x0"][i][j] for j in scen["tracked"]], "setpoints": scen["setpoints"][i],
            "pinn_domain_excess": pinn["domain_excess_per_scenario"][i],
            "pinn_disturbance_max_std": pinn["disturbance_max_std_per_scenario"][i],
            "true_disturbance_max_std": true["disturbance_max_std_per_scenario"][i],
            "pinn_fallbacks": pinn["fallbacks"][i], "true_fallbacks": true["fallbacks"][i],
            "pinn_not_converged": pinn["not_converged"][i],
            "true_not_converged": true["not_converged"][i]})
    return {"ise_pinn": ise_stats(pinn["ise"]), "ise_true": ise_stats(true["ise"]),
            "ratio": {"median": float(np.median(r)), "p95": _q(r, 95), "max": float(np.max(r)),
                      "min": float(np.min(r))},
            "share_within_10pct": float(np.mean(r <= RATIO_OK)),
            "ratio_per_scenario": r.tolist(), "worst": worst_rows}


def scenario_table(case: str, steady_cache: dict, cfg) -> dict:
    """Starts and setpoint segments of the drawn scenarios (the same for every run)."""
    from pinn_jax import scenarios
    from pinn_jax.cli import config

    system = config.system(cfg)
    tracked = config.tracked(cfg, system)
    steps, sc = int(cfg.closed_loop.steps), cfg.scenarios
    key = (system.name, int(sc.steady_samples), int(cfg.seed))
    scen = scenarios.randomized(system, n=int(sc.n), steps=steps, tracked=tracked,
                                segments=int(sc.segments), seed=int(cfg.seed),
                                steady=steady_cache[key])
    bounds = np.linspace(0, steps, int(sc.segments) + 1).round().astype(int)[:-1]
    return {"x0": scen.x0.tolist(), "u0": scen.u_prev.tolist(),
            "setpoints": scen.setpoint[:, bounds].tolist(), "segment_starts": bounds.tolist(),
            "tracked": list(tracked), "tracked_names": [system.state_names[i] for i in tracked]}


def study_case(case: str, args, config_dir: str | None) -> dict:
    steps = case_steps(case, config_dir, args.quick)
    n = args.n
    integ = TRUE_INTEGRATOR[case]
    root = os.path.join(args.out, f"scenarios_{case}")
    steady: dict = {}
    runs: dict = {}
    t0 = time.perf_counter()
    todo = run_names()
    bar = tqdm(todo, desc=f"scenarios study {case}", disable=args.no_progress,
               dynamic_ncols=True)
    cfg0 = None
    for name, model, plant, of in bar:
        bar.set_postfix_str(name, refresh=True)
        cfg = compose(case, overrides(case, model, plant, of, n=n, steps=steps, seed=args.seed,
                                      models=args.models, figures=not args.no_figures,
                                      steady_samples=args.steady_samples,
                                      true_integrator=integ, quick=args.quick), config_dir)
        cfg0 = cfg0 or cfg
        runs[name] = one_run(cfg, steady, os.path.join(root, name))
        r = runs[name]
        msg = (f"{case} {name}: {r['steps_total']} steps, {r['wall_s']:.1f} s "
               f"(+{r['compile_s']:.1f} s compile), {r['steps_per_s']:.0f} steps/s, ISE median "
               f"{np.median(r['ise']):.4g}, fallbacks {r['fallbacks_total']}, not converged "
               f"{r['not_converged_total']}, bound/move violation {r['bound_violation_max']:.2g}"
               f"/{r['move_violation_max']:.2g}")
        if args.no_progress:
            print(msg, flush=True)
        else:
            bar.write(msg)
    bar.close()
    scen = scenario_table(case, steady, cfg0)
    out = {"case": case, "n": n, "steps": steps, "seed": args.seed, "quick": bool(args.quick),
           "segments": int(cfg0.scenarios.segments),
           "steady_samples": int(cfg0.scenarios.steady_samples),
           "plant": PLANT, "mpc_mode": "converged", "true_integrator": integ,
           "rk4_substeps": int(cfg0.mpc.rk4_substeps), "mismatch": MISMATCH[case],
           "probe_steps_per_s": PROBE[case],
           "true_integrator_note": (
               f"true-model MPC on {integ}"
               + (f" x{int(cfg0.mpc.rk4_substeps)} (<= 1e-4 relative over the horizon): the "
                  f"default fast Kvaerno5 probed at {PROBE[case]['true_fast']:g} steps/s "
                  f"(n = 8, 20 steps), about "
                  f"{n * steps / PROBE[case]['true_fast'] / 60:.0f} min per run at this size"
                  if integ == "rk4" else
                  f" (the default): probed at {PROBE[case]['true_fast']:g} steps/s, about "
                  f"{n * steps / PROBE[case]['true_fast'] / 60:.1f} min per run at this size")),
           "ratio_ok": RATIO_OK, "source": source_state(), "scenarios": scen, "runs": runs}
    out["comparison"] = {
        f"{p}-{o}": compare(runs[f"pinn-{p}-{o}"], runs[f"true-{p}-{o}"], scen)
        for p in PLANTS for o, _ in OFFSETS}
    out["offset_free_effect"] = {
        f"{m}-{p}": {"ise_median_offsetfree": float(np.median(runs[f"{m}-{p}-offsetfree"]["ise"])),
                     "ise_median_plain": float(np.median(runs[f"{m}-{p}-plain"]["ise"])),
                     "ise_p95_offsetfree": _q(runs[f"{m}-{p}-offsetfree"]["ise"], 95),
                     "ise_p95_plain": _q(runs[f"{m}-{p}-plain"]["ise"], 95)}
        for m in MODELS for p in PLANTS}
    out["totals"] = totals(runs)
    out["wall_s_total"] = time.perf_counter() - t0
    if not args.no_figures:
        out["figure"] = ratio_figure(out, os.path.join(root, "fig_ise_pinn_vs_true.png"))
    return out


def totals(runs: dict) -> dict:
    t = {"steps_total": int(sum(r["steps_total"] for r in runs.values())),
         "bound_violation_max": max(r["bound_violation_max"] for r in runs.values()),
         "move_violation_max": max(r["move_violation_max"] for r in runs.values()),
         "fallbacks_total": int(sum(r["fallbacks_total"] for r in runs.values())),
         "not_converged_total": int(sum(r["not_converged_total"] for r in runs.values()))}
    for m in MODELS:
        sel = [r for k, r in runs.items() if k.startswith(m + "-")]
        t[f"steps_{m}"] = int(sum(r["steps_total"] for r in sel))
        t[f"fallbacks_{m}"] = int(sum(r["fallbacks_total"] for r in sel))
        t[f"not_converged_{m}"] = int(sum(r["not_converged_total"] for r in sel))
        t[f"wall_s_{m}"] = float(sum(r["wall_s"] + r["compile_s"] for r in sel))
    return t


def ratio_figure(res: dict, path: str) -> str:
    """Per-scenario ISE, PINN against true-model MPC, one panel per plant and offset mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(res["comparison"])
    fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        x = np.asarray(res["runs"][f"true-{key}"]["ise"])
        y = np.asarray(res["runs"][f"pinn-{key}"]["ise"])
        ax.loglog(x, y, ".", ms=4)
        lo, hi = min(x.min(), y.min()), max(x.max(), y.max())
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.7)
        ax.plot([lo, hi], [RATIO_OK * lo, RATIO_OK * hi], "k:", lw=0.7)
        c = res["comparison"][key]
        ax.set_title(f"{key}\nratio median {c['ratio']['median']:.3f}, "
                     f"{100 * c['share_within_10pct']:.0f} % <= {RATIO_OK:g}", fontsize=8)
        ax.set_xlabel("ISE, true-model MPC")
    axes[0, 0].set_ylabel("ISE, PINN-MPC")
    fig.suptitle(f"{res['case']}: {res['n']} scenarios x {res['steps']} steps", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _g(v: float) -> str:
    return f"{v:.3g}"


def markdown(res: dict) -> str:
    t = res["totals"]
    mm = ", ".join(f"{k} +-{100 * v:g} %" for k, v in res["mismatch"].items())
    lines = [
        f"# Reliability study: {res['case']}" + (" (quick)" if res.get("quick") else ""), "",
        f"{res['n']} randomized scenarios (seed {res['seed']}, {res['segments']} setpoint "
        f"segments from the steady-state map) x {res['steps']} steps per run; 8 runs on the "
        f"same draws, {t['steps_total']} closed-loop steps in all ({t['steps_pinn']} PINN, "
        f"{t['steps_true']} true model). Plant integrator: {res['plant']}; MPC mode: "
        f"{res['mpc_mode']}; {res['true_integrator_note']}. Mismatch: plant {mm} "
        f"(uniform per scenario; the model stays nominal). Study wall time "
        f"{res['wall_s_total'] / 60:.1f} min.", "",
        f"Largest input-bound violation {t['bound_violation_max']:.3g}, largest move violation "
        f"{t['move_violation_max']:.3g}; fallbacks {t['fallbacks_total']} (PINN "
        f"{t['fallbacks_pinn']}, true {t['fallbacks_true']}); non-converged steps "
        f"{t['not_converged_total']} (PINN {t['not_converged_pinn']}, true "
        f"{t['not_converged_true']}).", "",
        "| run | steps | wall s (+ compile) | steps/s | bound viol. | move viol. | fallbacks "
        "| not conv. (at an input bound) | ISE median | ISE p95 | ISE max |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["runs"].items():
        s = ise_stats(r["ise"])
        lines.append(f"| {name} | {r['steps_total']} | {r['wall_s']:.1f} (+{r['compile_s']:.1f}) "
                     f"| {r['steps_per_s']:.0f} | {r['bound_violation_max']:.2g} | "
                     f"{r['move_violation_max']:.2g} | {r['fallbacks_total']} | "
                     f"{r['not_converged_total']} ({r['not_converged_at_input_bound']}) | "
                     f"{_g(s['median'])} | {_g(s['p95'])} | "
                     f"{_g(s['max'])} |")
    lines += ["", "PINN-MPC against true-model MPC, scenario by scenario (ratio = ISE PINN / ISE "
              "true):", "",
              "| plant, offset mode | ISE PINN median / p95 / max | ISE true median / p95 / max "
              f"| ratio median | ratio p95 | ratio max | share ratio <= {res['ratio_ok']:g} |",
              "|---|---|---|---|---|---|---|"]
    for key, c in res["comparison"].items():
        p, q = c["ise_pinn"], c["ise_true"]
        lines.append(f"| {key} | {_g(p['median'])} / {_g(p['p95'])} / {_g(p['max'])} | "
                     f"{_g(q['median'])} / {_g(q['p95'])} / {_g(q['max'])} | "
                     f"{c['ratio']['median']:.3f} | {c['ratio']['p95']:.3f} | "
                     f"{c['ratio']['max']:.3f} | {100 * c['share_within_10pct']:.0f} % |")
    lines += ["", "Offset-free correction (ISE median, p95 in brackets):", "",
              "| model, plant | offset-free | plain | plain / offset-free (median) |",
              "|---|---|---|---|"]
    for key, e in res["offset_free_effect"].items():
        lines.append(f"| {key} | {_g(e['ise_median_offsetfree'])} ({_g(e['ise_p95_offsetfree'])})"
                     f" | {_g(e['ise_median_plain'])} ({_g(e['ise_p95_plain'])}) | "
                     f"{e['ise_median_plain'] / e['ise_median_offsetfree']:.2f} |")
    lines += ["", "Worst scenarios by ratio (domain excess: the largest excursion of the PINN's "
              "inputs outside its training domain, in fractions of the range; disturbance: the "
              "largest offset-free estimate on a tracked state, in noise std, PINN / true):", "",
              "| plant, offset mode | scenario | ratio | ISE PINN / true | plant parameters | "
              f"start {', '.join(res['scenarios']['tracked_names'])} -> setpoints | "
              "domain excess | disturbance | fallbacks / not conv. (PINN, true) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for key, c in res["comparison"].items():
        for w in c["worst"]:
            par = ", ".join(f"{k} {v:.4g}" for k, v in w["params"].items())
            sp = " -> ".join("(" + ", ".join(f"{v:.4g}" for v in seg) + ")"
                             for seg in [w["start"], *w["setpoints"]])
            lines.append(f"| {key} | {w['scenario']} | {w['ratio']:.3f} | {_g(w['ise_pinn'])} / "
                         f"{_g(w['ise_true'])} | {par} | {sp} | {w['pinn_domain_excess']:.2g} | "
                         f"{w['pinn_disturbance_max_std']:.3g} / {w['true_disturbance_max_std']:.3g} | "
                         f"{w['pinn_fallbacks']}/{w['pinn_not_converged']}, "
                         f"{w['true_fallbacks']}/{w['true_not_converged']} |")
    return "\n".join(lines) + "\n"


def write_md(path: str, text: str) -> None:
    from pinn_jax.io import write_text

    write_text(path, text)


def probe(case: str, args, config_dir: str | None) -> dict:
    """The measurement behind ``TRUE_INTEGRATOR``: n = 8 scenarios of 20 steps, PINN and true
    model (fast and RK4), accurate plant; steps/s and the estimated time of a full run."""
    out = {}
    full = args.n * case_steps(case, config_dir, False)
    for label, model, integ in (("pinn", "pinn", "fast"), ("true_fast", "true", "fast"),
                                ("true_rk4", "true", "rk4")):
        over = overrides(case, model, "nominal", True, n=8, steps=20, seed=args.seed,
                         models=args.models, figures=False, steady_samples=args.steady_samples,
                         true_integrator=integ)
        d = tempfile.mkdtemp(prefix="pinn_jax_probe-")
        try:
            r = one_run(compose(case, over, config_dir), {}, d)
        finally:
            shutil.rmtree(d, True)
        out[label] = {"steps_per_s": r["steps_per_s"], "compile_s": r["compile_s"],
                      "full_run_min": full / r["steps_per_s"] / 60}
        print(case, label, json.dumps(out[label]), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--n", type=int, default=100, help="scenarios per run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steady-samples", type=int, default=256)
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="results",
                    help="each case goes into OUT/scenarios_<case>/")
    ap.add_argument("--fourtank-config-dir", default="examples/fourtank")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: 4 scenarios of 12 steps, a 64-sample steady-state map, "
                    "a short horizon and a single start (P = 5, M = 2)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--table-only", action="store_true",
                    help="run nothing: rebuild each study.md from the study.json in --out")
    ap.add_argument("--probe", action="store_true",
                    help="only time n = 8 scenarios of 20 steps (PINN, true fast, true RK4)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.steady_samples = 4, 64
    cdirs = {c: (args.fourtank_config_dir if c == "fourtank" else None) for c in CASES}
    if not args.table_only:
        fd = os.path.abspath(args.fourtank_config_dir)
        if "fourtank" in args.cases and fd not in map(os.path.abspath, sys.path):
            sys.path.insert(0, fd)  # the user plant's module (as PYTHONPATH=examples/fourtank)
        from pinn_jax.io import write_json

        with compile_cache():
            for case in args.cases:
                if args.probe:
                    write_json(os.path.join(args.out, f"scenarios_{case}", "probe.json"),
                               probe(case, args, cdirs[case]))
                else:
                    write_json(os.path.join(args.out, f"scenarios_{case}", "study.json"),
                               study_case(case, args, cdirs[case]))
        if args.probe:
            return 0
    for case in CASES:
        path = os.path.join(args.out, f"scenarios_{case}", "study.json")
        if not os.path.isfile(path):
            continue
        with open(path) as fh:
            res = json.load(fh)
        md = os.path.join(args.out, f"scenarios_{case}", "study.md")
        write_md(md, markdown(res))
        print(open(md).read())
    return 0


if __name__ == "__main__":
    from pinn_jax.runtime import configure_or_exit

    configure_or_exit()  # the entry points' settings: one XLA thread, synchronous dispatch
    raise SystemExit(main())
