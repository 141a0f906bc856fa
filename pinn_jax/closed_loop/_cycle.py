"""One sample of the closed-loop policy (``cycle``): the measurement in, the move out, with the
estimator, the offset-free filter, the MPC step, the guard and the fallback rules.  The
sequential loop (``run``) and the plant-network service (``pinn_jax.opcua``) both call it, so
a cycle over the network applies the moves of ``python -m pinn_jax.mpc`` bitwise."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import estimation, mpc, reference
from pinn_jax.closed_loop import _policy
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
def plant_step(system: System, integrator: reference.Integrator | None = None) -> Callable:
    """The plant's sampling step ``(x, u) -> x_next``, jitted, on ``integrator`` (default: the
    accurate reference); one function per (system, integrator), shared by every loop."""
    integ = reference.ACCURATE if integrator is None else integrator
    return jax.jit(lambda x, u: reference.simulate(system, x, u, system.dt, integrator=integ))


@functools.lru_cache(maxsize=16)
def scheduled_plant_step(system: System, integrator: reference.Integrator | None = None
                         ) -> Callable:
    """The plant's sampling step ``(x, u, p) -> x_next`` under the parameters ``p`` ({name:
    value}, the others the system's own), jitted: a disturbance that changes from step to
    step."""
    return jax.jit(reference.sample_step(
        system, reference.ACCURATE if integrator is None else integrator))


@functools.lru_cache(maxsize=16)
def _jitted(fn: Callable) -> Callable:
    return jax.jit(fn)



class Loop(NamedTuple):
    """What a closed loop calls each sample: the MPC step, the one-step predictor (jitted), the plant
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


class LoopState(NamedTuple):
    """The controller's state between samples (the batched loop's carry, one scenario): the
    last input, the warm-start plan and nodes, the disturbance estimate, the last measurement
    and input, the estimator's state, the guard's calm count and whether the last move came
    from the guard's fallback."""

    u_last: np.ndarray
    plan: np.ndarray  # (M, nu)
    x_warm: np.ndarray  # (P, nx), NaN: none
    dist: np.ndarray  # (nx,)
    last_meas: np.ndarray | None
    last_u: np.ndarray | None
    est_state: Any
    calm: int = 0  # guard: samples in a row under the tolerance
    guarded: bool = False  # guard: the last move came from the fallback


def build_loop(system: System, controller: Controller, settings: mpc.MPCSettings, x0: np.ndarray,
           u_prev: np.ndarray, measured: tuple[int, ...] | None,
           estimator: estimation.EstimatorSettings | None,
           plant: reference.Integrator | None, plant_system: System | None = None) -> Loop:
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
    plant_fn = plant_step(system if plant_system is None else plant_system, plant)
    fb_step = None if guard is None else _jax_step(guard.fallback.predictor, settings, None)
    fb_pred = None if guard is None else _jitted(guard.fallback.predictor)
    return Loop(step_fn, _jitted(controller.predictor), plant_fn, est, estimator,
                 observ, meas_idx, _policy.input_limits(system), guard, fb_step, fb_pred)


def new_records(system: System, settings: mpc.MPCSettings, steps: int, x0: np.ndarray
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


def compile_loop(loop: Loop, carry: LoopState, x0: np.ndarray, nx: int) -> float:
    """Compile the step, the one-step predictors (and the estimator) outside the timed loop;
    the compile time (s)."""
    t_c = time.perf_counter()
    args = (x0, carry.u_last, np.zeros(nx), carry.dist, carry.plan, carry.x_warm)
    # a failure here is the loop's to report, at its step
    _solve(loop.step_fn, args if loop.guard is None else (*args, 0, True))
    _solve(loop.predict1, (x0, carry.u_last))
    if loop.guard is not None:
        _solve(loop.fallback_step, args)
        _solve(loop.fallback_predict, (x0, carry.u_last))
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


def _guarded(k: int, out: Any, args: tuple, failed: Any, carry: LoopState, loop: Loop,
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


def _observe(k: int, xm: np.ndarray, carry: LoopState, loop: Loop, settings: mpc.MPCSettings,
             rec: dict[str, np.ndarray]) -> tuple[np.ndarray, bool, LoopState]:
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


def _control(k: int, first: bool, xm: np.ndarray, meas_ok: bool, x_ref: np.ndarray,
             carry: LoopState, loop: Loop, settings: mpc.MPCSettings, rec: dict[str, np.ndarray]
             ) -> tuple[_policy.Move, int]:
    """Solve at step k (when the measurement is finite) and choose the move by the policy;
    the move and the guard's new count of calm samples."""
    failed = _policy.no_solve(settings, xm.shape[0])
    sol, calm = failed, carry.calm
    if meas_ok:
        t0 = time.perf_counter()
        args = (xm, carry.u_last, x_ref, carry.dist, carry.plan, carry.x_warm)
        if loop.guard is None:
            sol = _solve(loop.step_fn, args, failed)
        else:
            out = _solve(loop.step_fn, (*args, carry.calm, first))
            sol, calm = _guarded(k, out, args, failed, carry, loop, rec, first)
        rec["solve_time_s"][k] = time.perf_counter() - t0
    ok = bool(_policy.accept(sol, carry.u_last, loop.limits, meas_ok, first))
    for key, v in _policy.step_record(ok, meas_ok, sol).items():
        rec[key][k] = v
    return _policy.next_move(ok, sol, carry.plan, carry.u_last, first, loop.limits), calm


def start(loop: Loop, settings: mpc.MPCSettings, x0: np.ndarray, u_prev: np.ndarray
          ) -> LoopState:
    """The controller's state before its first sample: ``u_prev`` held over the plan, no
    linearisation nodes, no disturbance, the estimator started from ``x0`` and the guard
    calm."""
    u_last = np.asarray(u_prev, np.float64)
    nx = np.asarray(x0).shape[0]
    return LoopState(u_last, np.tile(u_last, (settings.M, 1)), np.full((settings.P, nx), np.nan),
                     np.zeros(nx), None, None,
                     None if loop.est is None else loop.est.init(x0, u_prev),
                     0 if loop.guard is None else loop.guard.settings.hysteresis + 1)


def cycle(k: int, first: bool, xm: np.ndarray, x_ref: np.ndarray, state: LoopState, loop: Loop,
          settings: mpc.MPCSettings, rec: dict[str, np.ndarray]) -> tuple[np.ndarray, LoopState]:
    """One sample of the policy: from the measurement ``xm`` (nx,; unmeasured states are
    ignored, NaN a missing measurement) and the reference ``x_ref`` (nx,), the move (nu,) and
    the state for the next sample; row ``k`` of the records ``rec`` (``new_records``) is
    filled.  ``first``: the first sample of a run (no previous plan to fall back on)."""
    m_idx = np.asarray(loop.measured)
    rec["x_measured"][k, m_idx] = xm[m_idx]
    xm, meas_ok, state = _observe(k, xm, state, loop, settings, rec)
    rec["disturbance"][k] = state.dist
    move, calm = _control(k, first, xm, meas_ok, x_ref, state, loop, settings, rec)
    rec["u"][k] = move.u
    est_state = (state.est_state if loop.est is None
                 else loop.est.predict(state.est_state, move.u))
    last = (xm, move.u) if meas_ok else (state.last_meas, state.last_u)
    return np.asarray(move.u), LoopState(move.u, move.plan, move.x_warm, state.dist, *last,
                                         est_state, calm, bool(rec["guard_active"][k]))

