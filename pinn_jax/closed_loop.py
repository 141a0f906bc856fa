"""Closed-loop MPC on a noisy plant, on any controller (``python -m pinn_jax.mpc`` runs it from
a config: ``pinn_jax.cli.mpc``).

The plant is the reference integration (``pj.reference.simulate``, accurate settings).  The
controller sees ``x_measured[k] = x_plant[k] + noise[k]`` with the noise drawn once, up front,
from ``np.random.default_rng(seed).normal(0, sys.noise_std, (N, nx))``.  Writes
``summary.json`` and ``closed_loop.npz`` (``save``).  Several states may be tracked at once:
``setpoint`` holds one column per tracked state, and the ISE / IAE are summed over them
(``ise_per_output`` / ``iae_per_output`` give each).

A step whose measurement is not finite, whose solve returns a non-finite or infeasible move,
whose predictions diverge, or whose solve hit its iteration cap with a worse objective than the
previous plan shifted by one step falls back to that shifted plan (or, at the first step, holds
the last input); it is flagged in the records and counted in ``fallbacks`` (``solver_failures``
counts those of them with a finite measurement).  Steps stopped by the iteration cap are
counted in ``not_converged`` either way.

With state limits in the settings (``MPCSettings.x_min`` / ``x_max``) the summary reports how
far the plant's true state went beyond them (``state_violation_max``, in state units, and
``state_violation_steps``) and the same for the predicted plans of the solves
(``predicted_state_violation_*``, with the disturbance estimate); the limits are enforced by
the MPC's exact penalty when ``state_penalty > 0`` and only reported otherwise.

With ``measured`` (the indices of the measured states) and an ``estimator``
(``pinn_jax.estimation.EstimatorSettings``), the controller sees only the measured states; an
EKF or MHE on the controller's own predictor estimates the full state (and, with
``settings.offset_free``, an output disturbance on each measured state, which the MPC carries
as its offset), and the MPC starts from the estimate.  A non-finite measurement is then skipped
by the estimator (predict only, flagged in ``estimator_skipped``) and the MPC still solves from
the prediction.  The summary reports ``estimation_rmse`` (per state, the RMS of the estimate
minus the plant's true state; without an estimator the estimate is the measurement).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from pinn_jax import estimation, mpc, reference
from pinn_jax._types import Array
from pinn_jax.systems.base import System

# inside the MPC a failed integration gives NaN states (a plan the solver rejects), not an error
TRUE_INTEGRATORS = {
    "accurate": reference.ACCURATE._replace(throw=False),
    "fast": reference.Integrator(solver="kvaerno5", fixed_steps=5, rtol=1e-10, atol=1e-10,
                                 throw=False),
}


class Controller(NamedTuple):
    """A model to control with: its one-step predictor, its trained-domain measure (or None),
    and its name; ``make_step(settings)`` builds its MPC step when it is not
    ``mpc.make_step`` on the predictor (the CasADi peer)."""

    predictor: Callable[[Array, Array], Array]
    domain_fn: Callable[[Array, Array], Array] | None
    name: str
    make_step: Callable[[mpc.MPCSettings], Callable] | None = None


def pinn_controller(model) -> Controller:
    """The PINN as the MPC's predictor (``model.step``: t = dt, recursive)."""
    return Controller(model.step, model.domain_excess, "pinn")


def true_integrator(integrator: str = "fast", rk4_substeps: int = 0) -> reference.Integrator:
    """The true-model MPC's integrator ``"accurate"``, ``"fast"`` (Kvaerno5, 5 fixed steps) or
    ``"rk4"`` (explicit RK4 with ``rk4_substeps`` equal steps per sampling step); failures
    give NaN states, not errors."""
    if integrator == "rk4":
        if int(rk4_substeps) < 1:
            raise ValueError(f"mpc.rk4_substeps={rk4_substeps!r}: must be >= 1")
        return reference.Integrator(solver="rk4", fixed_steps=int(rk4_substeps), throw=False)
    if integrator not in TRUE_INTEGRATORS:
        raise ValueError(f"mpc.true_integrator={integrator!r}: must be one of "
                         f"{sorted([*TRUE_INTEGRATORS, 'rk4'])}")
    return TRUE_INTEGRATORS[integrator]


def true_controller(sys: System, integrator: str = "fast", rk4_substeps: int = 0) -> Controller:
    """The nonlinear model (reference integration with ``true_integrator(integrator,
    rk4_substeps)``) as the MPC's predictor."""
    integ = true_integrator(integrator, rk4_substeps)
    name = f"true[rk4x{int(rk4_substeps)}]" if integrator == "rk4" else f"true[{integrator}]"
    return Controller(_true_predictor(sys, integ), None, name)


@functools.lru_cache(maxsize=16)
def _true_predictor(sys: System, integ: reference.Integrator) -> Callable:
    """One predictor object per (system, integrator), so that runs share compiled steps."""
    return lambda x, u: reference.simulate(sys, x, u, sys.dt, integrator=integ)


def casadi_controller(sys: System, elements: int = 2, degree: int = 3) -> Controller:
    """The peer NMPC: CasADi + IPOPT on the nonlinear model by Radau collocation
    (``pinn_jax.casadi_nmpc``); its one-step predictor (for offset-free estimates) is the fast
    reference integration.  Raises ``ImportError`` without CasADi and ``UnsupportedOperation``
    (a ``ValueError``) when the system's physics cannot be traced to CasADi, before any work."""
    from pinn_jax import casadi_nmpc

    if not casadi_nmpc.available():
        raise ImportError(f"model=casadi needs CasADi with IPOPT: {casadi_nmpc.INSTALL_HINT}")
    casadi_nmpc.model_functions(sys)  # fails here, naming the operation, if it cannot be traced
    return Controller(true_controller(sys, "fast").predictor, None,
                      f"casadi[radau{degree}x{elements}]",
                      lambda s: casadi_nmpc.make_step(sys, s, elements=elements, degree=degree))


@functools.lru_cache(maxsize=16)
def _jax_step(predictor: Callable, settings: mpc.MPCSettings, domain_fn: Callable | None):
    """``mpc.make_step``, built once per (predictor, settings, domain): runs of the same
    controller (seed sweeps, studies) reuse its compiled step."""
    return mpc.make_step(predictor, settings, domain_fn)


@functools.lru_cache(maxsize=16)
def _plant(sys: System, integrator: reference.Integrator | None = None) -> Callable:
    integ = reference.ACCURATE if integrator is None else integrator
    return jax.jit(lambda x, u: reference.simulate(sys, x, u, sys.dt, integrator=integ))


@functools.lru_cache(maxsize=16)
def _jitted(fn: Callable) -> Callable:
    return jax.jit(fn)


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


def initial_state(sys: System, cfg_x0: Any, cfg_u_prev: Any) -> tuple[np.ndarray, np.ndarray]:
    """Start state and previous input: the design conventions (CSTR: exact steady state at the
    nominal input; DAE: y1 = 0.05 with consistent y2 at 298.15 K) unless configured."""
    u_prev = np.asarray(sys.u_nominal if cfg_u_prev is None else cfg_u_prev, np.float64)
    x0 = np.asarray(sys.x_nominal if cfg_x0 is None else cfg_x0, np.float64)
    if u_prev.shape != (sys.nu,) or x0.shape != (sys.nx,):
        raise ValueError(f"config closed_loop.x0={cfg_x0} / u_prev={cfg_u_prev}: need shapes "
                         f"({sys.nx},) and ({sys.nu},)")
    return np.asarray(reference.consistent(sys, x0, u_prev)), u_prev


def _check_tracking(sys: System, settings: mpc.MPCSettings, setpoint: np.ndarray,
                    tracked: tuple[int, ...], steps: int) -> None:
    if not tracked or any(not 0 <= i < sys.nx for i in tracked) or len(set(tracked)) != len(tracked):
        raise ValueError(f"tracked={list(tracked)}: needs distinct state indices in 0..{sys.nx - 1}")
    if setpoint.shape != (steps, len(tracked)):
        raise ValueError(f"setpoint must have shape ({steps}, {len(tracked)}) (steps, tracked "
                         f"states), got {setpoint.shape}")
    for j, i in enumerate(tracked):
        lo, hi = sys.x_lo[i], sys.x_hi[i]
        col = setpoint[:, j]
        if np.any(~np.isfinite(col)) or np.any(col < lo) or np.any(col > hi):
            bad = col[~((col >= lo) & (col <= hi))][0]
            raise ValueError(f"setpoint {bad} of {sys.state_names[i]} lies outside the state "
                             f"bounds [{lo}, {hi}]")
    untracked = [sys.state_names[i] for i, a in enumerate(settings.alpha)
                 if a > 0 and i not in tracked]
    if untracked:
        raise ValueError(f"mpc.alpha={list(settings.alpha)}: weights state(s) {untracked} that "
                         f"are not tracked (tracked={list(tracked)}); a weight needs a setpoint")


def run(sys: System, controller: Controller, settings: mpc.MPCSettings, *, steps: int,
        setpoint: np.ndarray, tracked: int | tuple[int, ...], seed: int, x0: np.ndarray,
        u_prev: np.ndarray, progress: bool = True,
        measurement_hook: Callable[[int, np.ndarray], np.ndarray] | None = None,
        measured: tuple[int, ...] | None = None,
        estimator: estimation.EstimatorSettings | None = None,
        plant: reference.Integrator | None = None) -> dict[str, Any]:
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
    integrator (default: the accurate reference).
    """
    nx, nu = sys.nx, sys.nu
    tracked = (int(tracked),) if np.ndim(tracked) == 0 else tuple(int(i) for i in tracked)
    setpoint = np.asarray(setpoint, np.float64)
    if setpoint.ndim == 1 and len(tracked) == 1:
        setpoint = setpoint[:, None]
    _check_tracking(sys, settings, setpoint, tracked, steps)
    tr = np.asarray(tracked)
    meas_idx = (tuple(range(nx)) if measured is None
                else estimation.check_measured(measured, sys))
    if len(meas_idx) < nx and estimator is None:
        raise ValueError(f"closed_loop.measured={list(meas_idx)} measures only some states: "
                         "an estimator is needed (estimator.kind=ekf or mhe)")
    est = est_state = None
    observ = None
    if estimator is not None:
        estimator = estimator._replace(measured=meas_idx, disturbance=bool(settings.offset_free))
        observ = estimation.check_observable(controller.predictor, sys, estimator, x0, u_prev)
        est = estimation.make_estimator(controller.predictor, sys, estimator)
        est_state = est.init(x0, u_prev)
    m_idx = np.asarray(meas_idx)
    noise = np.random.default_rng(seed).normal(0.0, sys.noise_std, size=(steps, nx))
    if controller.make_step is not None:
        step_fn = controller.make_step(settings)
    else:
        step_fn = _jax_step(controller.predictor, settings, controller.domain_fn)
    plant = _plant(sys, plant)
    predict1 = _jitted(controller.predictor)

    x_plant = np.zeros((steps + 1, nx))
    x_meas = np.full((steps, nx), np.nan)
    x_est = np.zeros((steps, nx))
    est_std = np.zeros((steps, nx))
    est_skipped = np.zeros(steps, bool)
    est_iters = np.zeros(steps, np.int64)
    t_est = np.zeros(steps)
    u_rec = np.zeros((steps, nu))
    t_solve = np.zeros(steps)
    iters = np.zeros(steps, np.int64)
    values = np.zeros(steps)
    converged = np.zeros(steps, bool)
    fallback = np.zeros(steps, bool)
    solver_failed = np.zeros(steps, bool)
    excess = np.zeros(steps)
    dist_rec = np.zeros((steps, nx))
    x_plant[0] = x0
    u_last = np.asarray(u_prev, np.float64)
    plan = np.tile(u_last, (settings.M, 1))
    no_nodes = np.full((settings.P, nx), np.nan)
    x_warm = no_nodes  # the last prediction: the rti mode's linearisation nodes
    plan_excess = np.zeros(steps)
    x_ref = np.zeros(nx)
    dist = np.zeros(nx)
    last_meas, last_u = None, None

    # compile outside the timed loop
    t_c = time.perf_counter()
    jax.block_until_ready(step_fn(x0, u_last, x_ref, dist, plan, x_warm))
    if est is not None:
        jax.block_until_ready(est.predict(est.correct(est_state, x0[m_idx])[0], u_last))
    compile_s = time.perf_counter() - t_c
    if hasattr(step_fn, "reset"):  # a stateful (warm-starting) peer starts cold in the loop
        step_fn.reset()

    bar = tqdm(range(steps), desc=f"closed loop {sys.name} [{controller.name}]",
               disable=not progress, mininterval=1.0, dynamic_ncols=True)
    for k in bar:
        xm = x_plant[k] + noise[k]
        if measurement_hook is not None:
            xm = np.asarray(measurement_hook(k, xm.copy()), np.float64)
        x_meas[k, m_idx] = xm[m_idx]
        x_ref[tr] = setpoint[k]
        if est is None:
            meas_ok = bool(np.all(np.isfinite(xm)))
            if settings.offset_free and last_meas is not None and meas_ok:
                innov = np.asarray(xm - np.asarray(predict1(last_meas, last_u)))
                if np.all(np.isfinite(innov)):
                    dist = dist + settings.offset_filter * (innov - dist)
            x_est[k] = xm
        else:
            t0 = time.perf_counter()
            est_state, e_out = est.correct(est_state, xm[m_idx])
            xm = np.asarray(jax.block_until_ready(e_out.x))
            t_est[k] = time.perf_counter() - t0
            x_est[k], est_std[k] = xm, np.asarray(e_out.std)
            est_skipped[k], est_iters[k] = bool(e_out.skipped), int(e_out.iters)
            dist = np.asarray(e_out.dist)
            meas_ok = bool(np.all(np.isfinite(xm)))
        dist_rec[k] = dist
        ok = meas_ok
        out = None
        if meas_ok:
            t0 = time.perf_counter()
            out = jax.block_until_ready(step_fn(xm, u_last, x_ref, dist, plan, x_warm))
            t_solve[k] = time.perf_counter() - t0
            u_new = np.asarray(out.u)
            b, m = mpc.feasibility(u_new, u_last, sys)
            ok = (bool(np.all(np.isfinite(u_new))) and b <= 1e-9 and m <= 1e-9
                  and bool(np.isfinite(out.value)) and bool(np.all(np.isfinite(out.x_pred))))
            # a solve stopped by its iteration cap is used only if it beats the shifted plan
            if ok and not bool(out.converged) and k > 0 and float(out.value) > float(out.warm_value):
                ok = False
        if ok:
            u_apply = u_new
            plan = np.asarray(mpc.shift_plan(out.plan))
            x_warm = np.asarray(mpc.shift_plan(out.x_pred))
            plan_excess[k] = float(out.state_excess)
            iters[k], values[k] = int(out.iters), float(out.value)
            converged[k], excess[k] = bool(out.converged), float(out.domain_excess)
        else:
            fallback[k] = True
            solver_failed[k] = meas_ok
            u_apply = np.asarray(mpc.shift_plan(jnp.asarray(plan)))[0] if k > 0 else u_last
            b, m = mpc.feasibility(u_apply, u_last, sys)
            if b > 1e-9 or m > 1e-9:
                u_apply = u_last
            plan = np.tile(u_apply, (settings.M, 1))
            x_warm = no_nodes
            values[k] = np.nan
        u_rec[k] = u_apply
        x_plant[k + 1] = np.asarray(plant(x_plant[k], u_apply))
        if est is not None:
            est_state = est.predict(est_state, u_apply)
        if meas_ok:
            last_meas, last_u = xm, u_apply
        u_last = u_apply
        bar.set_postfix_str(" ".join(f"{sys.state_names[i]}={x_plant[k + 1, i]:.4g}"
                                     f"(sp {setpoint[k, j]:.4g})" for j, i in enumerate(tracked))
                            + f" {1e3 * t_solve[k]:.2f} ms", refresh=False)
    bar.close()

    err = x_plant[1:, tr] - setpoint  # (steps, n_tracked)
    u_full = np.concatenate([u_prev[None], u_rec])
    du = np.diff(u_full, axis=0)
    b_viol, m_viol = mpc.feasibility(u_rec, u_full[:-1], sys)
    timed = t_solve[~fallback] if np.any(~fallback) else t_solve
    x_excess = np.asarray(mpc.state_excess(jnp.asarray(x_plant[1:]), settings))  # (steps, nx)
    viol = np.max(x_excess, axis=1)
    lo_b, hi_b, _ = mpc.state_bounds(settings, nx)
    est_err = x_est - x_plant[:-1]
    est_rmse = [float(np.sqrt(np.mean(c[np.isfinite(c)] ** 2))) if np.any(np.isfinite(c))
                else float("nan") for c in est_err.T]
    if estimator is None:
        est_info: dict[str, Any] = {"kind": "none", "measured": list(meas_idx),
                                    "measured_names": [sys.state_names[i] for i in meas_idx]}
    else:
        est_info = {"kind": estimator.kind, "measured": list(meas_idx),
                    "measured_names": [sys.state_names[i] for i in meas_idx],
                    "settings": estimator._asdict(), "observability": observ,
                    "skipped": int(np.sum(est_skipped)),
                    "time_ms": _ms_stats(t_est),
                    "iterations": {"median": float(np.median(est_iters)),
                                   "max": int(np.max(est_iters))}}
    summary = {
        "case": sys.name,
        "system": sys.source or sys.name,
        "model": controller.name.split("[")[0],
        "predictor": controller.name,
        "steps": steps,
        "seed": seed,
        "tracked": list(tracked),
        "tracked_names": [sys.state_names[i] for i in tracked],
        "ise": float(np.sum(err**2)),
        "iae": float(np.sum(np.abs(err))),
        "ise_per_output": np.sum(err**2, axis=0).tolist(),
        "iae_per_output": np.sum(np.abs(err), axis=0).tolist(),
        "du_abs_sum": np.sum(np.abs(du), axis=0).tolist(),
        "max_bound_violation": b_viol,
        "max_move_violation": m_viol,
        "state_limits": ({"x_min": [None if not np.isfinite(v) else float(v) for v in lo_b],
                          "x_max": [None if not np.isfinite(v) else float(v) for v in hi_b],
                          "enforced": settings.state_penalty > 0}
                         if mpc.has_state_bounds(settings, nx) else None),
        "state_violation_max": float(np.max(viol)),
        "state_violation_steps": int(np.sum(viol > 0)),
        "state_violation_per_state": np.max(x_excess, axis=0).tolist(),
        "predicted_state_violation_max": float(np.max(plan_excess)),
        "predicted_state_violation_steps": int(np.sum(plan_excess > 0)),
        "estimator": est_info,
        "estimation_rmse": est_rmse,
        "solve_time_ms": _ms_stats(timed),
        "compile_time_s": compile_s,
        "solver_failures": int(np.sum(solver_failed)),
        "fallbacks": int(np.sum(fallback)),
        "not_converged": int(np.sum(~converged & ~fallback)),
        "steps_outside_domain": int(np.sum(excess > 1e-9)),
        "max_domain_excess": float(np.max(excess)),
        "iterations": {"median": float(np.median(iters)), "max": int(np.max(iters))},
        "mpc": settings._asdict(),
    }
    records = {
        "t": np.arange(steps + 1) * sys.dt,
        "x_plant": x_plant,
        "x_measured": x_meas,
        "u": u_rec,
        "setpoint": setpoint,
        "solve_time_s": t_solve,
        "iterations": iters,
        "objective": values,
        "converged": converged,
        "fallback": fallback,
        "solver_failed": solver_failed,
        "domain_excess": excess,
        "disturbance": dist_rec,
        "state_excess": x_excess,
        "plan_state_excess": plan_excess,
        "x_estimate": x_est,
        "estimate_std": est_std,
        "estimator_skipped": est_skipped,
        "estimator_iterations": est_iters,
        "estimator_time_s": t_est,
        "u_prev": u_prev,
    }
    return {"summary": summary, "records": records}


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


def save(result: dict[str, Any], out_dir: str, extra: dict[str, Any] | None = None) -> None:
    """``summary.json`` and ``closed_loop.npz`` into ``out_dir``, each written atomically."""
    from pinn_jax.io import write_json, write_npz

    summary = dict(result["summary"], **(extra or {}))
    write_npz(os.path.join(out_dir, "closed_loop.npz"), result["records"])
    write_json(os.path.join(out_dir, "summary.json"), summary)
