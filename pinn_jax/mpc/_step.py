"""One MPC step (``make_step``): the warm start's solve, the other starts per
``multistart``, and the step's output."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array
from pinn_jax.mpc._input_map import horizon_inputs, plan_inputs
from pinn_jax.mpc._multistart import need_others, solve_all_starts, solve_others
from pinn_jax.mpc._objective import Problem, step_starts
from pinn_jax.mpc._parts import StepParts, rollout_nodes, solve_one, warm_decisions
from pinn_jax.mpc._settings import DomainFn, MPCSettings, Predictor, has_state_bounds, state_excess
from pinn_jax.mpc._solvers import SolveInfo


class StepOutput(NamedTuple):
    """One MPC solve: the input to apply (nu,), the plan (M, nu), the predicted states
    (P, nx), and solver records; ``state_excess`` is the largest excess of the predicted
    plan (with the disturbance estimate) over the state bounds, in state units (0 without
    bounds)."""

    u: Array
    plan: Array
    x_pred: Array
    value: Array
    iters: Array
    converged: Array
    domain_excess: Array
    warm_value: Array
    state_excess: Array = np.float64(0.0)


def warm_decision(parts: StepParts, problem: Problem, U_warm: Array, X_warm: Array | None
                  ) -> tuple[Array, Array | None]:
    """The warm start's decisions and, in rti mode, its linearisation nodes (None, or any
    non-finite entry: a rollout of the warm start)."""
    x = problem.x
    d_warm = warm_decisions(parts, problem.u_prev, U_warm)
    if parts.settings.mode != "rti":
        return d_warm, None
    if X_warm is None:
        return d_warm, rollout_nodes(parts, problem, d_warm)
    X_warm = jnp.asarray(X_warm, x.dtype)
    return d_warm, jax.lax.cond(jnp.all(jnp.isfinite(X_warm)),
                                lambda: jnp.concatenate([x[None], X_warm[:-1]]),
                                lambda: rollout_nodes(parts, problem, d_warm))


def solve_step(parts: StepParts, problem: Problem, U_warm: Array, X_warm: Array | None
               ) -> tuple[Array, SolveInfo]:
    """The decisions (M, nu) and SolveInfo of one MPC step (the warm start, then the other
    starts per ``multistart``)."""
    if not parts.warm_first:
        return solve_all_starts(parts, problem, U_warm)
    d_warm, nodes = warm_decision(parts, problem, U_warm, X_warm)
    d_w, info_w = solve_one(parts, d_warm, problem, nodes)
    if parts.settings.polish == 1:
        return d_w, info_w
    if parts.on_bounds:
        return jax.lax.cond(
            need_others(parts, d_w, info_w, problem.u_prev),
            lambda _: solve_others(parts, problem, U_warm, d_w, info_w),
            lambda _: (d_w, info_w), None)
    return solve_others(parts, problem, U_warm, d_w, info_w)


def finish(parts: StepParts, problem: Problem, d_b: Array, info_b: SolveInfo) -> StepOutput:
    """The step's output for the chosen decisions d_b (M, nu) and their solve record."""
    s, domain_fn = parts.settings, parts.domain_fn
    U = plan_inputs(d_b, problem.u_prev, s)
    xs = info_b.x_pred
    if domain_fn is not None:
        excess = jnp.max(domain_fn(step_starts(problem.x, xs), horizon_inputs(U, s.P)))
    else:
        excess = jnp.asarray(0.0)
    sx = jnp.max(state_excess(xs + problem.dist[None, :], s)) \
        if has_state_bounds(s, len(s.alpha)) else jnp.asarray(0.0)
    value = jnp.where(jnp.isfinite(info_b.value), info_b.value, jnp.inf)
    offset = parts.offset
    return StepOutput(U[0], U, xs, value - offset, info_b.iters, info_b.converged, excess,
                      info_b.start - offset, sx)


def make_step(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None = None
              ) -> Callable[..., StepOutput]:
    """A jitted MPC step ``step(x, u_prev, x_ref, dist, U_warm, X_warm=None) -> StepOutput``.

    ``x`` (nx,) measured state; ``u_prev`` (nu,) applied input; ``x_ref`` (nx,) setpoint;
    ``dist`` (nx,) additive output-disturbance estimate (zeros without offset-free); ``U_warm``
    (M, nu) warm start (the previous plan shifted by one step); ``X_warm`` (P, nx) the
    previous step's predicted states shifted the same way (``shift_plan(x_pred)``), used by
    ``s.mode="rti"`` as the linearisation nodes (None, or any non-finite entry: the nodes
    come from a rollout of the warm start).  ``domain_fn(xs, us)`` gives how far each
    (state, input) pair lies outside the predictor's trained domain (0 inside); with
    ``s.trust_region > 0`` its square, weighted by that factor, is added to J.  With
    ``s.state_penalty > 0`` the exact penalty of the state bounds is added to J (see
    ``penalty_offset``).  ``StepOutput.warm_value`` is J at the warm start, the plan the
    controller falls back to.

    Modes: ``"converged"`` solves to the tolerance (``s.solver``); ``"rti"`` takes one damped
    Gauss-Newton step from the warm start around the shifted previous prediction (real-time
    iteration), and further ones, up to ``s.rti_iterations``, only while a step moves a
    decision by more than ``s.rti_tol``; every step counts as converged.
    """
    parts = StepParts(predictor, s, domain_fn)

    @jax.jit
    def step(x, u_prev, x_ref, dist, U_warm, X_warm=None):
        problem = Problem(x, u_prev, x_ref, dist)
        d_b, info_b = solve_step(parts, problem, U_warm, X_warm)
        return finish(parts, problem, d_b, info_b)

    return step
