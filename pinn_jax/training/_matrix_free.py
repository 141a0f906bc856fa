"""Matrix-free Gauss-Newton steps for networks and pools too large for an explicit Jacobian.

The damped system of a Gauss-Newton (Levenberg-Marquardt) step,

    (J^T J + mu I) delta = J^T r,      mu = lam ||J||_F^2 / n,

is solved by conjugate gradients on Jacobian-vector products and their transposes
(``jax.linearize`` and ``jax.linear_transpose`` of the stacked residual), so J (rows x
parameters) is never formed: the memory is that of one linearisation of the pool, not rows x
parameters x 8 bytes, and each CG iteration costs about one forward and one reverse pass
over the pool (the Hessian-free method of Martens 2010, with the LM damping).  ||J||_F^2 is
estimated by Hutchinson probes (E ||J v||^2 = ||J||_F^2 for Rademacher v).  The truncated CG
starts at 0 and stops after ``steps`` iterations or at a relative residual ``tol``; every
partial CG iterate is a descent direction of the damped model, and the line search and
damping rule are those of the explicit stage.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array
from pinn_jax.residuals import Batch, point_extras


class GNStep(NamedTuple):
    """One Gauss-Newton iteration's outcome: the step to add, the loss before and after it
    (inf: no finite trial), the step size taken and whether any trial was not finite."""

    delta: Array
    loss: Array
    loss_new: Array
    eta: Array
    nonfinite: Array


PROBES = 8
"""Hutchinson probes of ||J||_F^2 (the damping's scale), drawn once from a fixed key."""


def pool_residual(point_res: Callable, extra: Callable[[Array], Array] | None
                  ) -> Callable[[Array, Batch, Array | None], Array]:
    """``resid(theta, b, w) -> (rows,)``: the point residuals ``point_res(theta, x, u, t) ->
    (k,)`` of the pool ``b`` stacked and scaled to the rows of the mean of squares (``w``
    None) or of the ``w``-weighted mean (w (B,)), then the ``extra(theta)`` rows (already
    scaled), if any."""
    def resid(theta, b, w):
        r = scale_rows(point_rows(point_res, theta, b), b, w)
        return r if extra is None else jnp.concatenate([r, extra(theta)])

    return resid


def point_rows(point_res: Callable, theta: Array, b: Batch, fn: Callable | None = None
               ) -> Array:
    """``point_res(theta, x, u, t[, extra])`` (or ``fn(point_res)`` of it, e.g. its
    ``jax.jacrev``) over the points of ``b``, (B, k, ...); the pool's precomputed per-point
    fields (``residuals.point_extras``) passed as the fifth argument when it has them."""
    f = point_res if fn is None else fn(point_res)
    extra = point_extras(b)
    if extra is None:
        return jax.vmap(f, in_axes=(None, 0, 0, 0))(theta, b.x, b.u, b.t)
    return jax.vmap(f, in_axes=(None, 0, 0, 0, 0))(theta, b.x, b.u, b.t, extra)


def scale_rows(rows: Array, b: Batch, w: Array | None) -> Array:
    """Point rows (B, k, ...) scaled to the rows of the mean (``w`` None) or the ``w``-weighted
    mean of the squares, flattened to (B k, ...)."""
    if w is None:
        return rows.reshape((-1,) + rows.shape[2:]) / jnp.sqrt(b.t.shape[0])
    f = jnp.sqrt(w / jnp.sum(w)).astype(rows.dtype)
    return (rows * f.reshape((-1,) + (1,) * (rows.ndim - 1))).reshape((-1,) + rows.shape[2:])


def line_search(resid: Callable, n_search: int) -> Callable:
    """``search(theta, b, delta, r, w) -> GNStep``: the best of the step sizes 1, 1/2, ...,
    2^(1 - n_search) along -delta by the loss on the pool; non-finite trials never chosen."""
    etas = 2.0 ** -np.arange(n_search)

    def search(theta, b, delta, r, w):
        eta = jnp.asarray(etas, theta.dtype)
        trials = jax.vmap(lambda e: jnp.sum(resid(theta - e * delta, b, w) ** 2))(eta)
        bad = ~jnp.isfinite(trials) | ~jnp.all(jnp.isfinite(delta))
        trials = jnp.where(bad, jnp.inf, trials)
        k = jnp.argmin(trials)
        return GNStep(-eta[k] * delta, jnp.sum(r**2), trials[k], eta[k], jnp.any(bad))

    return search


def frobenius_sq(jvp: Callable[[Array], Array], n: int, dtype: Any) -> Array:
    """Hutchinson's estimate of ||J||_F^2 from ``PROBES`` Rademacher probes (n,)."""
    v = jax.random.rademacher(jax.random.PRNGKey(0), (PROBES, n), dtype)
    return jnp.mean(jax.vmap(lambda p: jnp.sum(jvp(p) ** 2))(v))


def damped_cg(op: Callable[[Array], Array], b: Array, steps: int, tol: float) -> Array:
    """x with op(x) = b by at most ``steps`` conjugate-gradient iterations from x = 0,
    stopped once ||b - op(x)|| <= tol ||b||; op symmetric positive definite."""
    tiny = jnp.finfo(b.dtype).tiny
    stop = (tol**2) * (b @ b)

    def cond(c):
        return (c[0] < steps) & (c[4] > stop)

    def body(c):
        i, x, res, p, rr = c
        ap = op(p)
        alpha = rr / (p @ ap + tiny)
        x, res = x + alpha * p, res - alpha * ap
        rr_new = res @ res
        return i + 1, x, res, res + rr_new / (rr + tiny) * p, rr_new

    return jax.lax.while_loop(cond, body, (0, jnp.zeros_like(b), b, b, b @ b))[1]


def matrix_free_iteration(point_res: Callable, n_search: int,
                          extra: Callable[[Array], Array] | None = None, steps: int = 50,
                          tol: float = 1e-4) -> Callable[..., Any]:
    """The jitted iteration ``(theta, batch, lam, w=None) -> GNStep`` of
    ``gauss_newton_iteration`` with the damped step by matrix-free conjugate gradients
    (``steps`` iterations at most, relative residual ``tol``)."""
    resid = pool_residual(point_res, extra)
    search = line_search(resid, n_search)

    @jax.jit
    def iteration(theta, b, lam, w=None):
        r, jvp = jax.linearize(lambda th: resid(th, b, w), theta)
        vjp = jax.linear_transpose(jvp, theta)
        n = theta.shape[0]
        mu = lam * frobenius_sq(jvp, n, theta.dtype) / n + jnp.finfo(theta.dtype).tiny

        def op(v):
            return vjp(jvp(v))[0] + mu * v

        delta = damped_cg(op, vjp(r)[0], steps, tol)
        return search(theta, b, delta, r, w)

    return iteration


def jacobian_mb(point_res: Callable, theta: Array, points: int, nx: int, nu: int,
                extra_rows: int = 0) -> float:
    """The size in MiB of the explicit Jacobian of a pool of ``points`` points of states (nx,)
    and inputs (nu,): its rows (``points`` times the rows of one point, plus ``extra_rows``)
    times the parameters."""
    z = jnp.zeros
    k = jax.eval_shape(point_res, theta, z(nx, theta.dtype), z(nu, theta.dtype),
                       z((), theta.dtype)).shape[0]
    return (points * k + extra_rows) * theta.shape[0] * theta.dtype.itemsize / 2**20


__all__ = ["PROBES", "GNStep", "damped_cg", "frobenius_sq", "jacobian_mb", "line_search",
           "matrix_free_iteration", "point_rows", "pool_residual", "scale_rows"]
