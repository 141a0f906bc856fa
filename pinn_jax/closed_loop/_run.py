"""The sequential closed loop (``run``), one NumPy step at a time, and its file outputs."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from pinn_jax import estimation, mpc, reference
from pinn_jax.closed_loop import _summary
from pinn_jax.closed_loop._controllers import Controller
from pinn_jax.closed_loop._cycle import (
    Loop,
    build_loop,
    compile_loop,
    cycle,
    new_records,
    scheduled_plant_step,
    start,
)
from pinn_jax.systems.base import System


def setpoint_schedule(steps: list[int], values: Any, n: int) -> np.ndarray:
    """(n, n_tracked) setpoints in force at each step, from segment starts ``steps`` and
    ``values`` (n_tracked, n_segments); a flat list of values is one tracked state."""
    table = np.asarray(values, np.float64)
    if table.ndim == 1:
        table = table[None, :]
    steps = list(steps)
    if (table.ndim != 2 or table.shape[1] != len(steps) or not steps or steps[0] != 0
            or steps != sorted(set(steps))):
        raise ValueError(f"config closed_loop.setpoint_steps={steps}: must start at 0, "
                         f"increase, and match every row of setpoint_values={table.tolist()}")
    sp = np.empty((n, table.shape[0]))
    for i, s0 in enumerate(steps):
        s1 = steps[i + 1] if i + 1 < len(steps) else n
        sp[s0:s1] = table[:, i]
    return sp


def initial_state(system: System, cfg_x0: Any, cfg_u_prev: Any
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Start state and previous input: the design conventions (CSTR: exact steady state at the
    nominal input; DAE: y1 = 0.05 with consistent y2 at 298.15 K) unless configured."""
    u_prev = np.asarray(system.u_nominal if cfg_u_prev is None else cfg_u_prev, np.float64)
    x0 = np.asarray(system.x_nominal if cfg_x0 is None else cfg_x0, np.float64)
    if u_prev.shape != (system.nu,) or x0.shape != (system.nx,):
        raise ValueError(f"config closed_loop.x0={cfg_x0} / u_prev={cfg_u_prev}: need shapes "
                         f"({system.nx},) and ({system.nu},)")
    return np.asarray(reference.consistent(system, x0, u_prev)), u_prev


def check_tracking(system: System, settings: mpc.MPCSettings, setpoint: np.ndarray,
                   tracked: tuple[int, ...], steps: int) -> None:
    """``ValueError`` naming the bad value: tracked indices not distinct states, a setpoint
    table not (steps, n_tracked), a setpoint outside its state's bounds, or an MPC weight on
    a state that is not tracked."""
    nx = system.nx
    if not tracked or any(not 0 <= i < nx for i in tracked) or len(set(tracked)) != len(tracked):
        raise ValueError(f"tracked={list(tracked)}: needs distinct state indices in 0..{nx - 1}")
    if setpoint.shape != (steps, len(tracked)):
        raise ValueError(f"setpoint must have shape ({steps}, {len(tracked)}) (steps, tracked "
                         f"states), got {setpoint.shape}")
    for j, i in enumerate(tracked):
        lo, hi = system.x_lo[i], system.x_hi[i]
        col = setpoint[:, j]
        if np.any(~np.isfinite(col)) or np.any(col < lo) or np.any(col > hi):
            bad = col[~((col >= lo) & (col <= hi))][0]
            raise ValueError(f"setpoint {bad} of {system.state_names[i]} lies outside the state "
                             f"bounds [{lo}, {hi}]")
    untracked = [system.state_names[i] for i, a in enumerate(settings.alpha)
                 if a > 0 and i not in tracked]
    if untracked:
        raise ValueError(f"mpc.alpha={list(settings.alpha)}: weights state(s) {untracked} that "
                         f"are not tracked (tracked={list(tracked)}); a weight needs a setpoint")

def run(system: System, controller: Controller, settings: mpc.MPCSettings, *, steps: int,
        setpoint: np.ndarray, tracked: int | tuple[int, ...], seed: int, x0: np.ndarray,
        u_prev: np.ndarray, progress: bool = True,
        measurement_hook: Callable[[int, np.ndarray], np.ndarray] | None = None,
        measured: tuple[int, ...] | None = None,
        estimator: estimation.EstimatorSettings | None = None,
        plant: reference.Integrator | None = None,
        plant_system: System | None = None,
        plant_params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run the closed loop; returns the records (arrays) and the summary (dict).

    ``tracked`` are the indices of the tracked states (an int: one), ``setpoint`` (steps,
    n_tracked) their setpoints ((steps,) for one tracked state); a nonzero ``settings.alpha``
    on a state that is not tracked raises ``ValueError``.

    With ``settings.offset_free`` the output-disturbance estimate d (nx,) follows the
    innovation e = x_measured - predictor(last measurement, last input) through a first-order
    filter, d <- d + g (e - d) with g = ``settings.offset_filter`` (g = 1: d = e), and enters
    J as an offset on every predicted state.  ``measurement_hook(k, x_measured) -> x_measured``
    lets tests inject faults.

    ``measured`` (default: every state) are the indices the controller sees; a partial list
    needs an ``estimator`` (``ValueError`` otherwise), whose ``measured`` it replaces and whose
    ``disturbance`` follows ``settings.offset_free``.  The estimator runs on the controller's
    predictor and starts from ``x0``; it raises ``ValueError`` before any work when the
    augmented model is not observable at (``x0``, ``u_prev``).  ``plant`` is the plant's
    integrator (default: the accurate reference); ``plant_system`` the plant's own equations
    and parameters (default: ``system``), for a plant that does not match the model;
    ``plant_params`` ({name: (steps,)}) the values some of its parameters take at each step
    (a disturbance schedule, in the plant only).
    """
    nx = system.nx
    tracked = (int(tracked),) if np.ndim(tracked) == 0 else tuple(int(i) for i in tracked)
    setpoint = np.asarray(setpoint, np.float64)
    if setpoint.ndim == 1 and len(tracked) == 1:
        setpoint = setpoint[:, None]
    check_tracking(system, settings, setpoint, tracked, steps)
    loop = build_loop(system, controller, settings, x0, u_prev, measured, estimator, plant,
                      plant_system)
    schedule = plant_schedule(plant_system or system, plant_params, steps)
    scheduled = None if schedule is None else scheduled_plant_step(plant_system or system, plant)
    tr = np.asarray(tracked)
    noise = np.random.default_rng(seed).normal(0.0, system.noise_std, size=(steps, nx))
    rec = new_records(system, settings, steps, x0)
    carry = start(loop, settings, x0, u_prev)
    compile_s = compile_loop(loop, carry, x0, nx)
    x_ref = np.zeros(nx)
    x_plant = rec["x_plant"]
    bar = tqdm(range(steps), desc=f"closed loop {system.name} [{controller.name}]",
               disable=not progress, mininterval=1.0, dynamic_ncols=True)
    for k in bar:
        xm = x_plant[k] + noise[k]
        if measurement_hook is not None:
            xm = np.asarray(measurement_hook(k, xm.copy()), np.float64)
        x_ref[tr] = setpoint[k]
        u, carry = cycle(k, k == 0, xm, x_ref, carry, loop, settings, rec)
        x_plant[k + 1] = np.asarray(loop.plant(x_plant[k], u) if scheduled is None else scheduled(
            x_plant[k], u, {n: v[k] for n, v in schedule.items()}))
        bar.set_postfix_str(" ".join(f"{system.state_names[i]}={x_plant[k + 1, i]:.4g}"
                                     f"(sp {setpoint[k, j]:.4g})" for j, i in enumerate(tracked))
                            + f" {1e3 * rec['solve_time_s'][k]:.2f} ms", refresh=False)
    bar.close()
    rec.update(setpoint=setpoint, u_prev=np.asarray(u_prev), t=np.arange(steps + 1) * system.dt,
               state_excess=np.asarray(mpc.state_excess(jnp.asarray(x_plant[1:]), settings)))
    return {"summary": _run_summary(system, controller, settings, rec, tracked, loop, seed,
                                compile_s),
            "records": rec}


def plant_schedule(system: System, plant_params: Mapping[str, Any] | None, steps: int
                   ) -> dict[str, np.ndarray] | None:
    """``plant_params`` checked against the plant ``system`` and ``steps``: {name: (steps,)
    float64}, or None when empty; an unknown name, a wrong length or a non-finite value
    raises ``ValueError`` naming it."""
    if not plant_params:
        return None
    out = {}
    for name, v in plant_params.items():
        if name not in system.params:
            raise ValueError(f"plant_params: {name!r} is not a parameter of {system.name!r} "
                             f"({sorted(system.params)})")
        a = np.asarray(v, np.float64)
        if a.shape != (steps,) or not np.all(np.isfinite(a)):
            raise ValueError(f"plant_params[{name!r}]: needs {steps} finite values (one per "
                             f"step), got shape {a.shape}")
        out[name] = a
    return out


def _run_summary(system: System, controller: Controller, settings: mpc.MPCSettings,
             rec: dict[str, np.ndarray], tracked: tuple[int, ...], loop: Loop, seed: int,
             compile_s: float) -> dict[str, Any]:
    """``summary.json``: the shared figures (``summarise`` on this one scenario), the seed,
    the estimator and the solve times."""
    keys = ("x_plant", "setpoint", "u", "u_prev", "x_measured", "x_estimate", "iterations",
            "converged", "fallback", "solver_failed", "domain_excess", "plan_state_excess",
            "predictor_failed", "guard_bound", "guard_active")
    shared = _summary.single(_summary.summarise(
        system, settings, {k: rec[k][None] for k in keys}, tracked, predictor=controller.name,
        compile_time_s=compile_s))
    fb = rec["fallback"]
    timed = rec["solve_time_s"][~fb] if np.any(~fb) else rec["solve_time_s"]
    meas = list(loop.measured)
    est_info: dict[str, Any] = {"kind": "none", "measured": meas,
                                "measured_names": [system.state_names[i] for i in meas]}
    if loop.estimator is not None:
        est_info.update({"kind": loop.estimator.kind, "settings": loop.estimator._asdict(),
                         "observability": loop.observability,
                         "skipped": int(np.sum(rec["estimator_skipped"])),
                         "time_ms": _ms_stats(rec["estimator_time_s"]),
                         "iterations": {"median": float(np.median(rec["estimator_iterations"])),
                                        "max": int(np.max(rec["estimator_iterations"]))}})
    guard = None if loop.guard is None else dict(loop.guard.settings._asdict())
    return {**shared, "seed": seed, "estimator": est_info, "solve_time_ms": _ms_stats(timed),
            "guard": guard}


def _ms_stats(t: np.ndarray) -> dict[str, float]:
    """Median, 95th percentile and maximum of times ``t`` (s), in ms."""
    return {"median": 1e3 * float(np.median(t)), "p95": 1e3 * float(np.percentile(t, 95)),
            "max": 1e3 * float(np.max(t))}


def other_offset_mode(settings: mpc.MPCSettings) -> tuple[str, mpc.MPCSettings]:
    """``settings`` with offset-free correction switched, and a label for it ("plain" when the
    given settings are offset-free, else "offset-free")."""
    if settings.offset_free:
        return "plain", settings._replace(offset_free=False)
    return "offset-free", settings._replace(offset_free=True)


def save(result: dict[str, Any], out_dir: str, extra: dict[str, Any] | None = None,
         system: System | None = None) -> None:
    """``summary.json`` and ``closed_loop.npz`` into ``out_dir``, each written atomically; with
    ``system`` also ``closed_loop.csv``, the measured records in the format of
    ``pinn_jax.data`` (t, the inputs, the measured states)."""
    from pinn_jax.data import closed_loop_csv
    from pinn_jax.io import write_json, write_npz, write_text

    summary = dict(result["summary"], **(extra or {}))
    write_npz(os.path.join(out_dir, "closed_loop.npz"), result["records"])
    if system is not None:
        write_text(os.path.join(out_dir, "closed_loop.csv"),
                   closed_loop_csv(system, result["records"]))
    write_json(os.path.join(out_dir, "summary.json"), summary)
