"""The MPC's solution map U*(x, u_prev, x_ref, dist, weights), differentiable by the implicit
function theorem at the returned decisions (``make_solution``, ``make_batch_solution``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.mpc._batch import batch_decisions
from pinn_jax.mpc._input_map import plan_inputs
from pinn_jax.mpc._objective import Problem, plan_horizon, plan_residual
from pinn_jax.mpc._parts import StepParts
from pinn_jax.mpc._settings import DomainFn, MPCSettings, Predictor
from pinn_jax.mpc._step import solve_step

TUNABLES = ("alpha", "beta")
Weights = dict[str, Array]
Theta = tuple[Problem, Weights]


def _weights(s: MPCSettings, params: Mapping[str, Any]) -> Weights:
    """The tracking and move weights as float64 arrays (missing ones from ``s``), checked."""
    nx, nu = len(s.alpha), len(s.u_lo)
    bad = set(params) - set(TUNABLES)
    if bad:
        raise ValueError(f"make_solution: unknown tunables {sorted(bad)}; known: "
                         f"{list(TUNABLES)}")
    w = {"alpha": jnp.asarray(params.get("alpha", s.alpha), jnp.float64),
         "beta": jnp.asarray(params.get("beta", s.beta), jnp.float64)}
    if w["alpha"].shape != (nx,) or w["beta"].shape != (nu,):
        raise ValueError(f"make_solution: alpha must have shape ({nx},) and beta ({nu},), "
                         f"got {w['alpha'].shape} and {w['beta'].shape}")
    return w


def _theta(s: MPCSettings, x: Array, u_prev: Array, x_ref: Array, dist: Array,
           params: Mapping[str, Any] | None) -> Theta:
    """The map's arguments as float64 arrays and the checked weights."""
    problem = Problem(jnp.asarray(x, jnp.float64), jnp.asarray(u_prev, jnp.float64),
                      jnp.asarray(x_ref, jnp.float64), jnp.asarray(dist, jnp.float64))
    return problem, _weights(s, {} if params is None else params)


def _weighted(s: MPCSettings, w: Weights) -> MPCSettings:
    """``s`` with the weights ``w`` (arrays, possibly traced)."""
    return s._replace(alpha=w["alpha"], beta=w["beta"])


def _objective(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None, d: Array,
               theta: Theta) -> Array:
    """J in the weights themselves (the least-squares form's square roots have no derivative
    at a zero weight): tracking and moves, plus the other residual rows."""
    problem, w = theta
    nx, nu = len(s.alpha), len(s.u_lo)
    s_rest = s._replace(alpha=(0.0,) * nx, beta=(0.0,) * nu)
    U, _, xs = plan_horizon(d.reshape((s.M, nu)), problem.x, problem.u_prev, predictor, s)
    err = problem.x_ref[None, :] - (xs + problem.dist[None, :])
    du = jnp.diff(jnp.concatenate([problem.u_prev[None, :], U], axis=0), axis=0)
    rest = plan_residual(s_rest, domain_fn, problem)(U, xs)
    return (jnp.sum(w["alpha"][None, :] * err**2) + jnp.sum(w["beta"][None, :] * du**2)
            + jnp.sum(rest**2))


def _implicit_derivative(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None,
                         d: Array, theta: Theta, dtheta: Theta) -> Array:
    """dd (M, nu) of one problem's minimiser d (M, nu) along dtheta: zero on the held
    decisions, -H_ff^-1 d2J/dd_f dtheta . dtheta on the free ones (see ``make_solution``)."""
    shape = (s.M, len(s.u_lo))
    d = d.reshape(-1)
    grad = jax.grad(lambda d_, th: _objective(predictor, s, domain_fn, d_, th), argnums=0)
    g = grad(d, theta)
    held = ((d <= -1.0) & (g >= 0.0)) | ((d >= 1.0) & (g <= 0.0))
    free = ~held
    H = jax.jacfwd(grad, argnums=0)(d, theta)
    _, rhs = jax.jvp(lambda th: grad(d, th), (theta,), (dtheta,))
    Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
    dd = -jnp.linalg.solve(Hf, jnp.where(free, rhs, 0.0))
    return dd.reshape(shape)


def make_solution(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None = None
                  ) -> Callable[..., Array]:
    """The MPC's solution map, differentiable: ``solve(x, u_prev, x_ref, dist, U_warm, params)
    -> U*`` (M, nu), with ``params = {"alpha": (nx,), "beta": (nu,)}`` the tracking and move
    weights as arrays (each optional: missing ones come from ``s``).

    The forward pass is the MPC step of ``make_step`` (``s.mode``, ``s.solver``,
    ``s.multistart``) with these weights.  Its derivatives with respect to ``x``, ``u_prev``,
    ``x_ref``, ``dist`` and ``params`` come from the implicit function theorem at the
    returned decisions d* (``jax.custom_jvp``, so ``jax.jvp``/``jacfwd``, ``jax.grad``/``vjp``
    and ``vmap`` all apply), not from differentiating the solver's iterations:

    - a decision held at its bound (d = -1 with dJ/dd >= 0, or d = +1 with dJ/dd <= 0) has zero
      derivative; on the free ones the stationarity condition dJ/dd_f (d*, theta) = 0 gives
      dd_f = -H_ff^-1 d2J/dd_f dtheta . dtheta with the exact Hessian H of J in d;
    - U* = decision_to_inputs(d*, u_prev) is differentiated through directly (its feasible
      interval moves with u_prev).

    The map is differentiable wherever the active set (the held decisions) and the multi-start
    choice do not change under a small perturbation; where they change, it is only
    directionally differentiable, and the derivative given is that of the current active set
    and start.  Derivatives are those of the exact minimiser: the forward solve stops at
    ``s.tol``, so for derivatives that match finite differences closely use a tight ``tol``
    (and ``s.mode="converged"``: an rti step is not a minimiser).  ``U_warm`` only selects the
    local minimum and gets a zero derivative.
    """

    @jax.custom_jvp
    def argmin(theta, U_warm):
        problem, w = theta
        parts = StepParts(predictor, _weighted(s, w), domain_fn)
        d, _ = solve_step(parts, problem, U_warm, None)
        return d

    @argmin.defjvp
    def argmin_jvp(primals, tangents):
        theta, U_warm = primals
        d = argmin(theta, U_warm)
        return d, _implicit_derivative(predictor, s, domain_fn, d, theta, tangents[0])

    def solve(x, u_prev, x_ref, dist, U_warm, params=None):
        theta = _theta(s, x, u_prev, x_ref, dist, params)
        d = argmin(theta, jax.lax.stop_gradient(jnp.asarray(U_warm, jnp.float64)))
        return plan_inputs(d, theta[0].u_prev, s)

    return jax.jit(solve)


def make_batch_solution(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None = None,
                        capacity: int | None = None) -> Callable[..., Array]:
    """``make_solution`` for N problems at once: ``solve(x, u_prev, x_ref, dist, U_warm,
    params) -> U*`` (N, M, nu), a leading axis N on every argument but ``params`` (shared).

    The forward pass is ``make_batch_step``'s (the iterations compacted, the other starts
    solved only for the problems that trigger them), so it costs what the batched closed loop
    costs rather than a ``vmap`` of ``make_solution``, whose per-problem branches run for every
    problem; the derivatives are ``make_solution``'s, problem by problem."""
    nx = len(s.alpha)

    @jax.custom_jvp
    def argmin(theta, U_warm):
        problems, w = theta
        parts = StepParts(predictor, _weighted(s, w), domain_fn, batched=True)
        X_warm = jnp.full((problems.x.shape[0], s.P, nx), jnp.nan, problems.x.dtype)
        d, _ = batch_decisions(parts, problems, U_warm, X_warm, capacity)
        return d

    @argmin.defjvp
    def argmin_jvp(primals, tangents):
        theta, U_warm = primals
        d = argmin(theta, U_warm)
        dd = jax.vmap(lambda d_, th, dth: _implicit_derivative(predictor, s, domain_fn, d_, th,
                                                               dth),
                      in_axes=(0, (0, None), (0, None)))(d, theta, tangents[0])
        return d, dd

    def solve(x, u_prev, x_ref, dist, U_warm, params=None):
        theta = _theta(s, x, u_prev, x_ref, dist, params)
        d = argmin(theta, jax.lax.stop_gradient(jnp.asarray(U_warm, jnp.float64)))
        return jax.vmap(lambda d, u: plan_inputs(d, u, s))(d, theta[0].u_prev)

    return jax.jit(solve)
