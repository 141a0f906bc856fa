"""The MPC objective J of eq. (7) over the horizon, in its least-squares form
J = ||r||^2 + const: tracking, moves, the exact penalty of the state limits and the trust
region."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array
from pinn_jax.mpc._input_map import horizon_inputs, plan_inputs
from pinn_jax.mpc._settings import DomainFn, MPCSettings, Predictor, state_bounds, state_excess


class Problem(NamedTuple):
    """One MPC problem (a pytree; a batch of N carries a leading axis N on every field):
    ``x`` (nx,) the measured state, ``u_prev`` (nu,) the applied input, ``x_ref`` (nx,) the
    setpoint and ``dist`` (nx,) the output-disturbance estimate added to every prediction."""

    x: Array
    u_prev: Array
    x_ref: Array
    dist: Array


def predict_horizon(predictor: Predictor, x0: Array, Up: Array) -> Array:
    """States (P, nx) after each step of the horizon inputs Up (P, nu) from x0 (nx,)."""

    def body(x, u):
        xn = predictor(x, u).astype(x.dtype)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, Up)
    return xs


def plan_horizon(d: Array, x0: Array, u_prev: Array, predictor: Predictor, s: MPCSettings
                 ) -> tuple[Array, Array, Array]:
    """The plan for decisions d (M, nu): inputs U (M, nu), horizon inputs Up (P, nu) and the
    predicted states xs (P, nx) from x0."""
    U = plan_inputs(d, u_prev, s)
    Up = horizon_inputs(U, s.P)
    return U, Up, predict_horizon(predictor, x0, Up)


def step_starts(x0: Array, xs: Array) -> Array:
    """(P, nx) state at the start of each horizon step: x0, then the predicted states xs
    (P, nx) but the last."""
    return jnp.concatenate([x0[None], xs[:-1]], axis=0)


def _penalty_rows(s: MPCSettings, nx: int) -> tuple[np.ndarray, float, float]:
    """The bounded state indices and the least-squares form of the state penalty,
    rho (e + e^2 / (2 w)) = (q e + a)^2 - a^2 with q = sqrt(rho / (2 w)), a = sqrt(rho w / 2)
    (e: the excess in units of the state's range, w = ``state_penalty_width``)."""
    if s.state_penalty <= 0:
        return np.zeros(0, int), 0.0, 0.0
    lo, hi, _ = state_bounds(s, nx)
    idx = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))
    rho, w = s.state_penalty, s.state_penalty_width
    return idx, float(np.sqrt(rho / (2.0 * w))), float(np.sqrt(rho * w / 2.0))


def penalty_offset(s: MPCSettings, nx: int) -> float:
    """The constant in J from the least-squares form of the state penalty (subtracted from the
    reported objective values)."""
    idx, _, a = _penalty_rows(s, nx)
    return float(s.P * idx.size * a * a)


def tracking_residual(U: Array, xs: Array, u_prev: Array, x_ref: Array, dist: Array,
                      s: MPCSettings) -> Array:
    """The residual rows of J for the inputs U (M, nu) and predicted states xs (P, nx):
    sqrt(alpha) times the tracking errors (P nx), sqrt(beta) times the moves from u_prev
    (M nu), then the state-penalty rows (P times the bounded states; see ``penalty_offset``
    for the constant)."""
    err = (x_ref[None, :] - (xs + dist[None, :])) * jnp.sqrt(jnp.asarray(s.alpha))[None, :]
    du = jnp.diff(jnp.concatenate([u_prev[None, :], U], axis=0), axis=0)
    mv = du * jnp.sqrt(jnp.asarray(s.beta))[None, :]
    parts = [err.reshape(-1), mv.reshape(-1)]
    idx, q, a = _penalty_rows(s, xs.shape[-1])
    if idx.size:
        scale = jnp.asarray(state_bounds(s, xs.shape[-1])[2][idx], xs.dtype)
        e = state_excess(xs + dist[None, :], s)[:, idx] / scale
        parts.append((q * e + a).reshape(-1))
    return jnp.concatenate(parts)


def plan_residual(s: MPCSettings, domain_fn: DomainFn | None, problem: Problem
                  ) -> Callable[[Array, Array], Array]:
    """The network-free residual ``res_plan(U (M, nu), xs (P, nx)) -> r`` of J for one problem
    (``tracking_residual``, and the trust region when ``s.trust_region > 0``)."""

    def res_plan(U, xs):
        r = tracking_residual(U, xs, problem.u_prev, problem.x_ref, problem.dist, s)
        if domain_fn is not None and s.trust_region > 0:
            r = jnp.concatenate([r, jnp.sqrt(s.trust_region)
                                 * domain_fn(step_starts(problem.x, xs), horizon_inputs(U, s.P))])
        return r

    return res_plan


def residual_vector(d: Array, x0: Array, u_prev: Array, x_ref: Array, dist: Array,
                    predictor: Predictor, s: MPCSettings) -> Array:
    """The least-squares form of J: r with J = ||r||^2 + const (tracking, move terms, then the
    state penalty; ``penalty_offset`` is the constant)."""
    U, _, xs = plan_horizon(d, x0, u_prev, predictor, s)
    return tracking_residual(U, xs, u_prev, x_ref, dist, s)


def objective(d: Array, x0: Array, u_prev: Array, x_ref: Array, dist: Array,
              predictor: Predictor, s: MPCSettings) -> Array:
    """J of eq. (7) (plus the state penalty when ``s.state_penalty > 0``) for decisions d."""
    r = residual_vector(d, x0, u_prev, x_ref, dist, predictor, s)
    return jnp.sum(r**2) - penalty_offset(s, x0.shape[-1])
