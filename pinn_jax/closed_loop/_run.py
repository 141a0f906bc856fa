"""The sequential closed loop (``run``), one NumPy step at a time, and its file outputs."""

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
from pinn_jax.closed_loop import _policy, _summary
from pinn_jax.closed_loop._controllers import Controller
from pinn_jax.closed_loop._guard import guard_decision, lower_objective
from pinn_jax.systems.base import System


@functools.lru_cache(maxsize=16)
def _jax_step(predictor: Callable, settings: mpc.MPCSettings, domain_fn: Callable | None):
    """``mpc.make_step``, built once per (predictor, settings, domain): runs of the same
    controller (seed sweeps, studies) reuse its compiled step."""
    return mpc.make_step(predictor, settings, domain_fn)


@functools.lru_cache(maxsize=16)
def _guarded_step(predictor: Callable, settings: mpc.MPCSettings, domain_fn: Callable | None,
                  check: Callable, system: System, hysteresis: int) -> Callable:
    """The MPC step with the guard fused in one jitted call: ``(*step args, calm, first) ->
    (StepOutput, ratio, use, calm)``, the plan's bound over the tolerance (inf for a
    rejected solve), whether the sample runs on the fallback and the new calm count
    (``guard_decision``)."""
    step = mpc.make_step(predictor, settings, domain_fn)
    lim = _policy.input_limits(system, jnp)

    def fused(x, u_last, x_ref, dist, plan, x_warm, calm, first):
        sol = step(x, u_last, x_ref, dist, plan, x_warm)
        ok = _policy.accept(sol, u_last, lim, True, first)
        ratio = jnp.where(ok, check(x, sol.plan, sol.x_pred)[0], jnp.inf)
        use, calm = guard_decision(ratio, calm, hysteresis)
        return sol, ratio, use, calm

    return jax.jit(fused)


@functools.lru_cache(maxsize=16)
def _plant(system: System, integrator: reference.Integrator | None = None) -> Callable:
    integ = reference.ACCURATE if integrator is None else integrator
    return jax.jit(lambda x, u: reference.simulate(system, x, u, system.dt, integrator=integ))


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


class _Loop(NamedTuple):
    """What one sequential run calls: the MPC step, the one-step predictor (jitted), the plant
    step, the estimator (or None) with its settings and observability report, the measured
    indices and the input limits."""

    step_fn: Callable
    predict1: Callable
    plant: Callable
    est: Any
    estimator: estimation.EstimatorSettings | None
    observability: Any
    measured: tuple[int, ...]
    limits: _policy.InputLimits
    guard: Any = None
    fallback_step: Callable | None = None
    fallback_predict: Callable | None = None


class _Carry(NamedTuple):
    """The loop's state between steps (the batched loop's carry, one scenario)."""

    u_last: np.ndarray
    plan: np.ndarray  # (M, nu)
    x_warm: np.ndarray  # (P, nx), NaN: none
    dist: np.ndarray  # (nx,)
    last_meas: np.ndarray | None
    last_u: np.ndarray | None
    est_state: Any
    calm: int = 0  # guard: samples in a row under the tolerance
    guarded: bool = False  # guard: the last move came from the fallback


def _build(system: System, controller: Controller, settings: mpc.MPCSettings, x0: np.ndarray,
           u_prev: np.ndarray, measured: tuple[int, ...] | None,
           estimator: estimation.EstimatorSettings | None,
           plant: reference.Integrator | None, plant_system: System | None = None) -> _Loop:
    meas_idx = (tuple(range(system.nx)) if measured is None
                else estimation.check_measured(measured, system))
    if len(meas_idx) < system.nx and estimator is None:
        raise ValueError(f"closed_loop.measured={list(meas_idx)} measures only some states: "
                         "an estimator is needed (estimator.kind=ekf or mhe)")
    est = observ = None
    if estimator is not None:
        estimator = estimator._replace(measured=meas_idx, disturbance=bool(settings.offset_free))
        est = estimation.make_estimator(controller.predictor, system, estimator)
        observ = estimation.check_observable(controller.predictor, system, estimator, x0, u_prev,
                                             checked=True)
    guard = controller.guard
    if controller.make_step is not None:
        if guard is not None:
            raise ValueError(f"controller {controller.name!r} has its own (non-JAX) step; the "
                             "guard runs on a JAX step (model=pinn)")
        step_fn = controller.make_step(settings)
    elif guard is not None:
        step_fn = _guarded_step(controller.predictor, settings, controller.domain_fn,
                                guard.check, system, guard.settings.hysteresis)
    else:
        step_fn = _jax_step(controller.predictor, settings, controller.domain_fn)
    plant_fn = _plant(system if plant_system is None else plant_system, plant)
    fb_step = None if guard is None else _jax_step(guard.fallback.predictor, settings, None)
    fb_pred = None if guard is None else _jitted(guard.fallback.predictor)
    return _Loop(step_fn, _jitted(controller.predictor), plant_fn, est, estimator,
                 observ, meas_idx, _policy.input_limits(system), guard, fb_step, fb_pred)


def _new_records(system: System, settings: mpc.MPCSettings, steps: int, x0: np.ndarray
                 ) -> dict[str, np.ndarray]:
    nx, nu = system.nx, system.nu
    rec = {"x_plant": np.zeros((steps + 1, nx)), "x_measured": np.full((steps, nx), np.nan),
           "u": np.zeros((steps, nu)), "solve_time_s": np.zeros(steps),
           "iterations": np.zeros(steps, np.int64), "objective": np.zeros(steps),
           "converged": np.zeros(steps, bool), "fallback": np.zeros(steps, bool),
           "solver_failed": np.zeros(steps, bool), "domain_excess": np.zeros(steps),
           "disturbance": np.zeros((steps, nx)), "plan_state_excess": np.zeros(steps),
           "x_estimate": np.zeros((steps, nx)), "estimate_std": np.zeros((steps, nx)),
           "estimator_skipped": np.zeros(steps, bool),
           "estimator_iterations": np.zeros(steps, np.int64),
           "estimator_time_s": np.zeros(steps), "predictor_failed": np.zeros(steps, bool),
           "guard_bound": np.zeros(steps), "guard_active": np.zeros(steps, bool)}
    rec["x_plant"][0] = x0
    return rec


def _compile(loop: _Loop, carry: _Carry, x0: np.ndarray, nx: int) -> float:
    """Compile the step (and the estimator) outside the timed loop; the compile time (s)."""
    t_c = time.perf_counter()
    args = (x0, carry.u_last, np.zeros(nx), carry.dist, carry.plan, carry.x_warm)
    # a failure here is the loop's to report, at its step
    _solve(loop.step_fn, args if loop.guard is None else (*args, 0, True))
    if loop.guard is not None:
        _solve(loop.fallback_step, args)
    if loop.est is not None:
        m_idx = np.asarray(loop.measured)
        jax.block_until_ready(loop.est.predict(loop.est.correct(carry.est_state, x0[m_idx])[0],
                                               carry.u_last))
    compile_s = time.perf_counter() - t_c
    if hasattr(loop.step_fn, "reset"):  # a stateful (warm-starting) peer starts cold in the loop
        loop.step_fn.reset()
    return compile_s


def _solve(step_fn: Callable, args: tuple, failed: Any = None) -> Any:
    """The step's solve as host arrays, or ``failed`` when the predictor failed with an error
    (an integrator's linear solver raising on a non-finite stage, say): a counted event, not
    a traceback."""
    try:
        return jax.device_get(jax.block_until_ready(step_fn(*args)))
    except jax.errors.JaxRuntimeError:
        return failed


def _guarded(k: int, out: Any, args: tuple, failed: Any, carry: _Carry, loop: _Loop,
             rec: dict[str, np.ndarray], first: bool) -> tuple[Any, int]:
    """The guard at step k from the fused step's output ``out`` (the PINN solve, its plan's
    bound over the tolerance, the decision and the new calm count; ``None`` when the step
    raised, which fires): on the fallback its solves from the carried warm start and from
    the PINN's plan, the one with the lower objective kept (``lower_objective``); a fallback
    solve that raises stands as ``failed``; returns the solve to use and the new count of
    calm samples."""
    if out is None:
        sol = failed
        use, calm = guard_decision(np.float64(np.inf), np.int64(carry.calm),
                                   loop.guard.settings.hysteresis)
        rec["guard_bound"][k] = np.inf
    else:
        sol, ratio, use, calm = out
        rec["guard_bound"][k] = ratio
    if not use:
        return sol, int(calm)
    rec["guard_active"][k] = True
    ok = bool(_policy.accept(sol, carry.u_last, loop.limits, True, first))
    no_nodes = np.full_like(carry.x_warm, np.nan)
    best = _solve(loop.fallback_step, (*args[:4], carry.plan, no_nodes), failed)
    if ok:
        best = lower_objective(best, _solve(loop.fallback_step, (*args[:4], sol.plan, no_nodes),
                                            failed))
    return best, int(calm)


def _observe(k: int, xm: np.ndarray, carry: _Carry, loop: _Loop, settings: mpc.MPCSettings,
             rec: dict[str, np.ndarray]) -> tuple[np.ndarray, bool, _Carry]:
    """The state the MPC starts from at step k (the measurement, or the estimate), whether it
    is finite, and the carry with the new disturbance estimate (and estimator state)."""
    if loop.est is None:
        meas_ok = bool(np.all(np.isfinite(xm)))
        valid = bool(settings.offset_free) and carry.last_meas is not None and meas_ok
        # the innovation of the model that chose the last move: the fallback's after a
        # guarded step, whose PINN prediction was out of tolerance
        pred1 = loop.fallback_predict if carry.guarded else loop.predict1
        innov = (xm - np.asarray(pred1(carry.last_meas, carry.last_u)) if valid
                 else carry.dist)
        dist = _policy.filter_offset(carry.dist, innov, settings.offset_filter, valid)
        rec["x_estimate"][k] = xm
        return xm, meas_ok, carry._replace(dist=dist)
    m_idx = np.asarray(loop.measured)
    t0 = time.perf_counter()
    est_state, e_out = loop.est.correct(carry.est_state, xm[m_idx])
    xm = np.asarray(jax.block_until_ready(e_out.x))
    rec["estimator_time_s"][k] = time.perf_counter() - t0
    rec["x_estimate"][k], rec["estimate_std"][k] = xm, np.asarray(e_out.std)
    rec["estimator_skipped"][k] = bool(e_out.skipped)
    rec["estimator_iterations"][k] = int(e_out.iters)
    return (xm, bool(np.all(np.isfinite(xm))),
            carry._replace(dist=np.asarray(e_out.dist), est_state=est_state))


def _control(k: int, xm: np.ndarray, meas_ok: bool, x_ref: np.ndarray, carry: _Carry,
             loop: _Loop, settings: mpc.MPCSettings, rec: dict[str, np.ndarray], nx: int
             ) -> tuple[_policy.Move, int]:
    """Solve at step k (when the measurement is finite) and choose the move by the policy;
    the move and the guard's new count of calm samples."""
    failed = _policy.no_solve(settings, nx)
    sol, calm = failed, carry.calm
    if meas_ok:
        t0 = time.perf_counter()
        args = (xm, carry.u_last, x_ref, carry.dist, carry.plan, carry.x_warm)
        if loop.guard is None:
            sol = _solve(loop.step_fn, args, failed)
        else:
            out = _solve(loop.step_fn, (*args, carry.calm, k == 0))
            sol, calm = _guarded(k, out, args, failed, carry, loop, rec, k == 0)
        rec["solve_time_s"][k] = time.perf_counter() - t0
    ok = bool(_policy.accept(sol, carry.u_last, loop.limits, meas_ok, k == 0))
    for key, v in _policy.step_record(ok, meas_ok, sol).items():
        rec[key][k] = v
    return _policy.next_move(ok, sol, carry.plan, carry.u_last, k == 0, loop.limits), calm


def run(system: System, controller: Controller, settings: mpc.MPCSettings, *, steps: int,
        setpoint: np.ndarray, tracked: int | tuple[int, ...], seed: int, x0: np.ndarray,
        u_prev: np.ndarray, progress: bool = True,
        measurement_hook: Callable[[int, np.ndarray], np.ndarray] | None = None,
        measured: tuple[int, ...] | None = None,
        estimator: estimation.EstimatorSettings | None = None,
        plant: reference.Integrator | None = None,
        plant_system: System | None = None) -> dict[str, Any]:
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
    and parameters (default: ``system``), for a plant that does not match the model.
    """
    nx = system.nx
    tracked = (int(tracked),) if np.ndim(tracked) == 0 else tuple(int(i) for i in tracked)
    setpoint = np.asarray(setpoint, np.float64)
    if setpoint.ndim == 1 and len(tracked) == 1:
        setpoint = setpoint[:, None]
    check_tracking(system, settings, setpoint, tracked, steps)
    loop = _build(system, controller, settings, x0, u_prev, measured, estimator, plant,
                  plant_system)
    m_idx, tr = np.asarray(loop.measured), np.asarray(tracked)
    noise = np.random.default_rng(seed).normal(0.0, system.noise_std, size=(steps, nx))
    rec = _new_records(system, settings, steps, x0)
    u_last = np.asarray(u_prev, np.float64)
    carry = _Carry(u_last, np.tile(u_last, (settings.M, 1)), np.full((settings.P, nx), np.nan),
                   np.zeros(nx), None, None,
                   None if loop.est is None else loop.est.init(x0, u_prev),
                   0 if loop.guard is None else loop.guard.settings.hysteresis + 1)
    compile_s = _compile(loop, carry, x0, nx)
    x_ref = np.zeros(nx)
    x_plant = rec["x_plant"]
    bar = tqdm(range(steps), desc=f"closed loop {system.name} [{controller.name}]",
               disable=not progress, mininterval=1.0, dynamic_ncols=True)
    for k in bar:
        xm = x_plant[k] + noise[k]
        if measurement_hook is not None:
            xm = np.asarray(measurement_hook(k, xm.copy()), np.float64)
        rec["x_measured"][k, m_idx] = xm[m_idx]
        x_ref[tr] = setpoint[k]
        xm, meas_ok, carry = _observe(k, xm, carry, loop, settings, rec)
        rec["disturbance"][k] = carry.dist
        move, calm = _control(k, xm, meas_ok, x_ref, carry, loop, settings, rec, nx)
        rec["u"][k] = move.u
        x_plant[k + 1] = np.asarray(loop.plant(x_plant[k], move.u))
        est_state = (carry.est_state if loop.est is None
                     else loop.est.predict(carry.est_state, move.u))
        last = (xm, move.u) if meas_ok else (carry.last_meas, carry.last_u)
        carry = _Carry(move.u, move.plan, move.x_warm, carry.dist, *last, est_state, calm,
                       bool(rec["guard_active"][k]))
        bar.set_postfix_str(" ".join(f"{system.state_names[i]}={x_plant[k + 1, i]:.4g}"
                                     f"(sp {setpoint[k, j]:.4g})" for j, i in enumerate(tracked))
                            + f" {1e3 * rec['solve_time_s'][k]:.2f} ms", refresh=False)
    bar.close()
    rec.update(setpoint=setpoint, u_prev=np.asarray(u_prev), t=np.arange(steps + 1) * system.dt,
               state_excess=np.asarray(mpc.state_excess(jnp.asarray(x_plant[1:]), settings)))
    return {"summary": _run_summary(system, controller, settings, rec, tracked, loop, seed,
                                compile_s),
            "records": rec}


def _run_summary(system: System, controller: Controller, settings: mpc.MPCSettings,
             rec: dict[str, np.ndarray], tracked: tuple[int, ...], loop: _Loop, seed: int,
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
