"""The control policy of every closed loop: the offset-free filter, the acceptance of a solve,
the fallback move and the next warm start.

The sequential loop (``closed_loop.run``, NumPy, one step at a time), the batched loop
(``scenarios.make_batch_loop``, JAX, ``(N, ...)`` leading axes inside ``lax.scan``) and the
differentiable loop (``scenarios.make_closed_loop_cost``) call these same functions.  Each
works on NumPy arrays with NumPy (no dispatch, the sequential loop's numbers) and on JAX
arrays, traced or not, with ``jax.numpy``: the module follows the arguments (``namespace``).
Any leading axes broadcast; ``accepted``, ``valid`` and ``first`` flags have the leading
axes alone.
"""

from __future__ import annotations

import types
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import mpc
from pinn_jax._types import Array
from pinn_jax.systems.base import System

FEASIBILITY_TOL = 1e-9
"""A move is feasible when it violates no input bound and no move limit by more than this
(input units)."""


class InputLimits(NamedTuple):
    """The input bounds and move limits (nu,) each, in input units."""

    u_lo: Array
    u_hi: Array
    du_max: Array


class Move(NamedTuple):
    """What a step applies and carries on: the input ``u`` (..., nu), the next warm-start plan
    ``plan`` (..., M, nu) and the next linearisation nodes ``x_warm`` (..., P, nx; NaN: none)."""

    u: Array
    plan: Array
    x_warm: Array


def input_limits(system: System, xp: types.ModuleType = np) -> InputLimits:
    """``system``'s input bounds and move limits as float64 arrays of module ``xp``."""
    return InputLimits(*(xp.asarray(a, xp.float64)
                         for a in (system.u_lo, system.u_hi, system.du_max)))


def namespace(*arrays: Any) -> types.ModuleType:
    """``jax.numpy`` when any argument is a JAX array (traced or not), else ``numpy``."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def feasible(u: Array, u_prev: Array, limits: InputLimits) -> Array:
    """Whether applying ``u`` (..., nu) after ``u_prev`` (..., nu) keeps every bound and move
    limit to ``FEASIBILITY_TOL``; (...) booleans."""
    b, m = mpc.input_violations(u, u_prev, *limits)
    return (b <= FEASIBILITY_TOL) & (m <= FEASIBILITY_TOL)


def filter_offset(dist: Array, innovation: Array, gain: Any, valid: Any) -> Array:
    """The output-disturbance estimate after one measurement: ``d + g (e - d)`` with the
    innovation e = measured - predicted (..., nx) and the filter gain g, where ``valid``
    (a previous measurement exists and this one is finite) and e is finite; else ``d``
    unchanged.  ``dist`` (..., nx)."""
    xp = namespace(dist, innovation, gain, valid)
    ok = xp.asarray(valid) & xp.all(xp.isfinite(innovation), axis=-1)
    return xp.where(ok[..., None], dist + gain * (innovation - dist), dist)


def accept(sol: Any, u_last: Array, limits: InputLimits, measured_ok: Any, first: Any) -> Array:
    """Whether a step applies its solve ``sol`` (``mpc.StepOutput``, leading axes (...)):
    the measurement was finite (``measured_ok``), the move is finite and feasible after
    ``u_last``, the objective and the predicted states are finite, and a solve stopped by its
    iteration cap (not converged) is no worse than the previous plan shifted by one step
    (``sol.warm_value``), except at the ``first`` step, which has no previous plan."""
    xp = namespace(sol.u, sol.value, u_last, measured_ok)
    ok = (xp.asarray(measured_ok) & xp.all(xp.isfinite(sol.u), axis=-1)
          & feasible(sol.u, u_last, limits) & xp.isfinite(sol.value)
          & xp.all(xp.isfinite(sol.x_pred), axis=(-2, -1)))
    capped_worse = (~xp.asarray(sol.converged, bool) & ~xp.asarray(first)
                    & (sol.value > sol.warm_value))
    return ok & ~capped_worse


def warm_start(plan: Array) -> Array:
    """The plan (..., M, nu) or the predicted states (..., P, nx) shifted by one step, the
    last row repeated: the next step's warm start (``mpc.shift_plan`` on leading axes)."""
    xp = namespace(plan)
    return xp.concatenate([plan[..., 1:, :], plan[..., -1:, :]], axis=-2)


def fallback_input(plan: Array, u_last: Array, first: Any, limits: InputLimits) -> Array:
    """The move of a step that rejects its solve: the previous plan's next move (its warm
    start's first row), or ``u_last`` at the ``first`` step and wherever that move is not
    feasible after ``u_last``.  ``plan`` (..., M, nu), ``u_last`` (..., nu)."""
    xp = namespace(plan, u_last, first)
    u = xp.where(xp.asarray(first)[..., None], u_last, warm_start(plan)[..., 0, :])
    return xp.where(feasible(u, u_last, limits)[..., None], u, u_last)


def next_move(accepted: Any, sol: Any, plan: Array, u_last: Array, first: Any,
              limits: InputLimits) -> Move:
    """The input a step applies and the warm start it carries on: the solve's move, plan and
    predicted states, each shifted by one step, where ``accepted``; else the fallback input
    (``fallback_input``) held over the plan, and no linearisation nodes (NaN)."""
    xp = namespace(accepted, sol.u, plan, u_last)
    acc = xp.asarray(accepted)
    u = xp.where(acc[..., None], sol.u, fallback_input(plan, u_last, first, limits))
    held = xp.broadcast_to(u[..., None, :], plan.shape)
    return Move(u, xp.where(acc[..., None, None], warm_start(sol.plan), held),
                xp.where(acc[..., None, None], warm_start(sol.x_pred), xp.nan))


def step_record(accepted: Any, measured_ok: Any, sol: Any) -> dict[str, Array]:
    """The records of one step: the solve's objective (NaN when rejected), iterations (0),
    whether it converged, fell back, failed with a finite measurement, whether its predictor
    failed (non-finite predicted states from a finite measurement), its trained-domain
    excess and its plan's state-limit excess (0 when rejected)."""
    xp = namespace(accepted, measured_ok, sol.value)
    acc, meas = xp.asarray(accepted), xp.asarray(measured_ok)
    return {"objective": xp.where(acc, sol.value, xp.nan),
            "iterations": xp.where(acc, sol.iters, 0),
            "converged": acc & xp.asarray(sol.converged, bool),
            "fallback": ~acc, "solver_failed": ~acc & meas,
            "predictor_failed": meas & ~xp.all(xp.isfinite(sol.x_pred), axis=(-2, -1)),
            "domain_excess": xp.where(acc, sol.domain_excess, 0.0),
            "plan_state_excess": xp.broadcast_to(xp.where(acc, sol.state_excess, 0.0),
                                                 acc.shape)}


def no_solve(settings: mpc.MPCSettings, nx: int) -> mpc.StepOutput:
    """A stand-in solve for a step that does not solve (a non-finite measurement): NaN move,
    plan and predictions, which ``accept`` rejects."""
    nu = len(settings.u_lo)
    return mpc.StepOutput(np.full(nu, np.nan), np.full((settings.M, nu), np.nan),
                          np.full((settings.P, nx), np.nan), np.float64(np.nan), np.int64(0),
                          np.False_, np.float64(0.0), np.float64(np.nan), np.float64(0.0))
