"""The feasible input map: decisions d in [-1, 1]^(M x nu) to inputs that meet the bounds and
the move limits (and back), the plan held over the horizon, and the violation of an input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array
from pinn_jax.mpc._settings import MPCSettings
from pinn_jax.systems.base import System


def _feasible_interval(u: Array, u_lo: Array, u_hi: Array, du_max: Array) -> tuple[Array, Array]:
    """[lo, hi] reachable from the previous input u: within the bounds and one max move."""
    return jnp.maximum(u_lo, u - du_max), jnp.minimum(u_hi, u + du_max)


def decision_to_inputs(d: Array, u_prev: Array, u_lo: Array, u_hi: Array, du_max: Array
                       ) -> Array:
    """Feasible inputs U (M, nu) from decisions d (M, nu) in [-1, 1] and the applied u_prev."""
    u_lo, u_hi, du_max = (jnp.asarray(a, d.dtype) for a in (u_lo, u_hi, du_max))

    def body(u, di):
        lo, hi = _feasible_interval(u, u_lo, u_hi, du_max)
        un = lo + (hi - lo) * (jnp.clip(di, -1.0, 1.0) + 1.0) * 0.5
        return un, un

    _, us = jax.lax.scan(body, jnp.asarray(u_prev, d.dtype), d)
    return us


def plan_inputs(d: Array, u_prev: Array, s: MPCSettings) -> Array:
    """``decision_to_inputs`` with the input bounds and move limits of ``s``: U (M, nu)."""
    return decision_to_inputs(d, u_prev, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                              jnp.asarray(s.du_max))


def _tie_mask(a: Array, b: Array) -> Array:
    """d max(a, b) / d a as JAX differentiates it: 1 where a > b, 0 where a < b, 1/2 at a tie."""
    return jnp.where(a > b, 1.0, jnp.where(a < b, 0.0, 0.5))


def inputs_and_jacobian(d: Array, u_prev: Array, u_lo: Array, u_hi: Array, du_max: Array
                        ) -> tuple[Array, Array]:
    """``decision_to_inputs`` and its Jacobian dU/dd (M, nu, M nu) in one scan: the derivative
    is carried along the move chain.  Values and derivatives are those of ``jax.jacfwd`` (the
    ties of the max / min included); one loop instead of ``jax.linearize``'s primal loop and
    vmapped tangent loop."""
    u_lo, u_hi, du_max = (jnp.asarray(a, d.dtype) for a in (u_lo, u_hi, du_max))
    M, nu = d.shape
    n = M * nu
    eye = jnp.eye(n, dtype=d.dtype).reshape(M, nu, n)

    def body(carry, inp):
        u, du = carry
        dj, ej = inp
        lo, hi = _feasible_interval(u, u_lo, u_hi, du_max)
        dlo = _tie_mask(u - du_max, u_lo)[:, None] * du
        dhi = _tie_mask(u_hi, u + du_max)[:, None] * du
        c0 = jnp.maximum(dj, -1.0)
        c = jnp.minimum(c0, 1.0)
        dc = (_tie_mask(dj, -1.0) * _tie_mask(1.0, c0))[:, None] * ej
        u = lo + (hi - lo) * (c + 1.0) * 0.5
        du = dlo + ((dhi - dlo) * (c + 1.0)[:, None] + (hi - lo)[:, None] * dc) * 0.5
        return (u, du), (u, du)

    init = (jnp.asarray(u_prev, d.dtype), jnp.zeros((nu, n), d.dtype))
    return jax.lax.scan(body, init, (d, eye))[1]


def inputs_to_decision(U: Array, u_prev: Array, u_lo: Array, u_hi: Array, du_max: Array
                       ) -> Array:
    """The decisions d (M, nu) in [-1, 1] whose map is U (projected onto the feasible set)."""
    u_lo, u_hi, du_max = (jnp.asarray(a, U.dtype) for a in (u_lo, u_hi, du_max))

    def body(u, ui):
        lo, hi = _feasible_interval(u, u_lo, u_hi, du_max)
        width = hi - lo
        di = jnp.where(width > 0, 2.0 * (ui - lo) / jnp.where(width > 0, width, 1.0) - 1.0, 0.0)
        di = jnp.clip(di, -1.0, 1.0)
        un = lo + width * (di + 1.0) * 0.5
        return un, di

    _, ds = jax.lax.scan(body, jnp.asarray(u_prev, U.dtype), U)
    return ds


def plan_decisions(U: Array, u_prev: Array, s: MPCSettings) -> Array:
    """``inputs_to_decision`` with the input bounds and move limits of ``s``: d (M, nu)."""
    return inputs_to_decision(U, u_prev, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                              jnp.asarray(s.du_max))


def horizon_inputs(U: Array, P: int) -> Array:
    """(P, nu): the M planned inputs, the last held to the end of the prediction horizon."""
    M = U.shape[0]
    return jnp.concatenate([U, jnp.repeat(U[-1:], P - M, axis=0)], axis=0)


def shift_plan(U: Array) -> Array:
    """The plan (or the predicted states) shifted by one step, the last row repeated: the next
    warm start."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


def input_violations(u: Array, u_prev: Array, u_lo: Array, u_hi: Array, du_max: Array
                     ) -> tuple[Array, Array]:
    """(bound violation, move violation) of applying ``u`` (..., nu) after ``u_prev``
    (..., nu), each the largest over the last axis (...); 0 when feasible.  Array methods only,
    so it runs in NumPy on NumPy arrays (no dispatch) and in JAX inside ``jit``."""
    b = ((u_lo - u).clip(min=0.0) + (u - u_hi).clip(min=0.0)).max(axis=-1)  # u_lo < u_hi
    m = (abs(u - u_prev) - du_max).clip(min=0.0).max(axis=-1)
    return b, m


def feasibility(u: np.ndarray, u_prev: np.ndarray, system: System) -> tuple[float, float]:
    """(bound violation, move violation) of applying u after u_prev; 0 when feasible."""
    b, m = input_violations(np.asarray(u, np.float64), np.asarray(u_prev, np.float64),
                            system.u_lo, system.u_hi, system.du_max)
    return float(np.max(b)), float(np.max(m))
