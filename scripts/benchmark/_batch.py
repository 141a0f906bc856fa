"""Batched closed loops: the throughput of N scenarios in one jitted program against the same
loops run one at a time (``batch``, ``batch_rti``), and the cost of one gradient of the mean
closed-loop cost (``closed_loop_gradient``)."""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, mpc, scenarios
from pinn_jax.cli import setup

from ._case import Case, rk4_substeps

BATCH_SIZES = (1, 16, 256, 1024)
BATCH_STEPS = 20
SEQUENTIAL_RUNS = 3


def _sequential_steps_per_s(exp: setup.Experiment, ctrl: closed_loop.Controller, steps: int,
                            runs: int, settings: mpc.MPCSettings | None = None,
                            plant=None) -> float:
    """Closed-loop steps per second of ``closed_loop.run`` one loop at a time: the median over
    ``runs`` seeds of the wall time per step, each run compiled before the clock starts."""
    per_step = []
    for seed in range(runs):
        exp.run(ctrl, settings, seed=seed, steps=steps, progress=False, plant=plant)
        t0 = time.perf_counter()
        exp.run(ctrl, settings, seed=seed, steps=steps, progress=False, plant=plant)
        per_step.append((time.perf_counter() - t0) / steps)
    return 1.0 / float(np.median(per_step))


def _plants(exp: setup.Experiment) -> dict[str, Any]:
    """The batch plants: the accurate integrator (None) and RK4 at 4x ``mpc.rk4_substeps``."""
    return {"accurate": None,
            "rk4": closed_loop.true_integrator("rk4", 4 * rk4_substeps(exp))}


def _summary_total(summary: dict, new: str, old: str) -> Any:
    """A ``scenarios.json`` summary value under its new name, or its old one."""
    return summary[new] if new in summary else summary[old]


def batch(case: Case, sizes: tuple[int, ...] = BATCH_SIZES, steps: int = BATCH_STEPS,
          sequential_runs: int = SEQUENTIAL_RUNS) -> dict:
    """Closed-loop throughput (closed-loop steps per second) of N scenarios in one jitted
    program (``scenarios.run_batch``, the case's schedule cut to ``steps``, the accurate plant
    and the fast RK4 plant) against N sequential runs of ``closed_loop.run`` (the median
    per-step wall time of ``sequential_runs`` runs, compile excluded), PINN (shipped dtype)
    and true model (fast Kvaerno5)."""
    exp = case.exp
    out: dict[str, Any] = {"steps": steps, "sizes": list(sizes),
                           "rk4_plant_substeps": 4 * rk4_substeps(exp)}
    sp = exp.setpoint[:steps]
    for kind in ("pinn", "true"):
        ctrl = setup.controller(exp, kind)
        row: dict[str, Any] = {"sequential_steps_per_s": _sequential_steps_per_s(
            exp, ctrl, steps, sequential_runs)}
        for pname, plant in _plants(exp).items():
            for n in sizes:
                if kind == "true" and n > 256:
                    continue
                scen = scenarios.from_seeds(exp.system, exp.x0, exp.u_prev, sp, np.arange(n))
                r = scenarios.run_batch(exp.system, ctrl, exp.settings, scen,
                                        tracked=exp.tracked, plant=plant,
                                        progress=False)["summary"]
                row[f"{pname}_plant_N{n}"] = {
                    "steps_per_s": r["steps_per_s"], "compile_s": r["compile_s"],
                    "speedup_vs_sequential": r["steps_per_s"] / row["sequential_steps_per_s"],
                    "fallbacks": _summary_total(r, "fallbacks", "fallbacks_total")}
                print(f"  batch {kind} {pname} N={n}: {r['steps_per_s']:.0f} steps/s "
                      f"({row[f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x)", flush=True)
        out[kind] = row
    return out


def batch_rti(case: Case, sizes: tuple[int, ...] = BATCH_SIZES, steps: int = BATCH_STEPS,
              sequential_runs: int = SEQUENTIAL_RUNS) -> dict:
    """``batch`` for the PINN-MPC in ``mpc.mode=rti`` (at most ``mpc.rti_iterations``
    Gauss-Newton steps per sample). A batch runs as many iterations as its slowest scenario,
    which the converged mode makes up to ``mpc.maxiter``; rti bounds it.  Each plant's
    speed-up is against sequential runs with the same plant integrator."""
    exp = case.exp
    sp = exp.setpoint[:steps]
    rti = exp.settings._replace(mode="rti")
    ctrl = setup.controller(exp, "pinn")
    row = {"sequential_steps_per_s": _sequential_steps_per_s(exp, ctrl, steps, sequential_runs,
                                                             rti)}
    for pname, plant in _plants(exp).items():
        # the sequential baseline with the same plant integrator
        base = _sequential_steps_per_s(exp, ctrl, steps, sequential_runs, rti, plant)
        row[f"sequential_{pname}_plant_steps_per_s"] = base
        for n in sizes:
            scen = scenarios.from_seeds(exp.system, exp.x0, exp.u_prev, sp, np.arange(n))
            r = scenarios.run_batch(exp.system, ctrl, rti, scen, tracked=exp.tracked,
                                    plant=plant, progress=False)
            sm = r["summary"]
            row[f"{pname}_plant_N{n}"] = {
                "steps_per_s": sm["steps_per_s"], "compile_s": sm["compile_s"],
                "speedup_vs_sequential": sm["steps_per_s"] / base,
                "speedup_vs_sequential_accurate_plant": sm["steps_per_s"]
                / row["sequential_steps_per_s"],
                "fallbacks": _summary_total(sm, "fallbacks", "fallbacks_total"),
                "max_iterations_per_step_median": float(np.median(
                    r["records"]["iterations"].max(axis=0)))}
            print(f"  batch pinn-rti {pname} N={n}: {sm['steps_per_s']:.0f} steps/s "
                  f"({row[f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x)", flush=True)
    row.update({"steps": steps, "sizes": list(sizes)})
    return row


def closed_loop_gradient(case: Case, n: int = 64, steps: int | None = None,
                         repeats: int = 3) -> dict | None:
    """One gradient of the mean closed-loop cost (``scenarios.make_closed_loop_cost``: N
    scenarios of the case's full schedule, the PINN in float64, the RK4 plant of
    ``mpc.rk4_substeps``) with respect to beta and the offset-filter gain: wall time against
    one forward pass of the same loop and against ``scenarios.run_batch`` on the same
    scenarios and plant (the deployed loop, ``mpc.pinn_dtype``); medians of ``repeats``.
    Not run on the electrode (None), which ``make tune`` does not tune."""
    if case.name == "electrochem":
        return None
    exp = case.exp
    steps = exp.steps if steps is None else int(steps)
    plant = closed_loop.true_integrator("rk4", rk4_substeps(exp))
    ctrl64 = closed_loop.pinn_controller(setup.load_model(exp, dtype=jnp.float64))
    s = exp.settings
    cost = scenarios.make_closed_loop_cost(exp.system, ctrl64.predictor, s, exp.tracked, plant,
                                           ctrl64.domain_fn)
    scen = scenarios.from_seeds(exp.system, exp.x0, exp.u_prev, exp.setpoint[:steps],
                                np.arange(n))
    args = tuple(jnp.asarray(a) for a in (scen.x0, scen.u_prev, scen.setpoint, scen.noise))
    params = {"beta": jnp.asarray(s.beta), "offset_filter": jnp.asarray(s.offset_filter)}
    out: dict[str, Any] = {"n": n, "steps": steps, "rk4_plant_substeps": rk4_substeps(exp),
                           "tunables": sorted(params)}
    for name, fn in (("forward", jax.jit(cost)), ("gradient", jax.jit(jax.grad(cost)))):
        t0 = time.perf_counter()
        comp = fn.lower(params, *args).compile()
        out[f"{name}_compile_s"] = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t1 = time.perf_counter()
            jax.block_until_ready(comp(params, *args))
            walls.append(time.perf_counter() - t1)
        out[f"{name}_s"] = float(np.median(walls))
    summary = scenarios.run_batch(exp.system, setup.controller(exp, "pinn"), s, scen,
                                  tracked=exp.tracked, plant=plant, progress=False)["summary"]
    out["run_batch_s"] = summary["wall_s"]
    out["gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
    out["gradient_over_run_batch"] = out["gradient_s"] / out["run_batch_s"]
    print(f"  closed-loop gradient N={n} x {steps}: {out['gradient_s']:.2f} s, "
          f"{out['gradient_over_forward']:.2f}x the forward ({out['forward_s']:.2f} s), "
          f"{out['gradient_over_run_batch']:.2f}x run_batch ({out['run_batch_s']:.2f} s)",
          flush=True)
    return out
