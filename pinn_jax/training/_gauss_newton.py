"""The Gauss-Newton stage: damped Gauss-Newton (Levenberg-Marquardt) steps on the weighted
residual least-squares loss, with a line search along each step.

The loss of the Adam stage is a sum of mean squares, L = sum_k w_k mean_i r_ki^2, so it is
||r||^2 for the stacked residual r (sqrt(w_k / B) r_ki): for such a loss the energy natural
gradient is the Gauss-Newton step (Mueller & Zeinhofer 2023).  Each iteration forms the
Jacobian J = dr/dtheta on the pool (one reverse pass per point and residual), solves

    (J^T J + mu I) delta = J^T r,      mu = lam * mean(diag(J^T J)),

in parameter space, or in sample space (J J^T + mu I) when the pool has fewer rows than the
network parameters (the Woodbury form), and takes the best of the step sizes
1, 1/2, ..., 2^(1 - line_search) by the loss on the pool.  The damping lam shrinks after a full
step and grows after a short one or a failure.  A step to a non-finite loss is never taken: the
parameters stay the last finite ones, and the count is recorded.

The pool's points may carry weights (the mean over points becomes a weighted mean): a lower
weight for the points drawn uniform over the box (``box_weight``), and Cauchy weights
1 / (1 + (e / (c median e))^2) of each point's residual norm e when its pool is drawn
(``robust_scale`` c: iteratively reweighted least squares, so that points the network cannot
fit, such as stiff corners of a box, do not drown the rest).  On a CPU the Gram matrix and its
Cholesky solve run on the host's BLAS and LAPACK (``linalg``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

from pinn_jax._types import Array
from pinn_jax.nets import Scaling, apply_pinn
from pinn_jax.residuals import Batch, term_names
from pinn_jax.systems.base import System
from pinn_jax.training._matrix_free import (
    GNStep,
    jacobian_mb,
    line_search,
    matrix_free_iteration,
    point_rows,
    pool_residual,
    scale_rows,
)
from pinn_jax.training._objective import Objective, make_objective, weighted_data_rows
from pinn_jax.training._sampling import (
    prepared,
    random_input_sequences,
    random_level_sequences,
    sample_pool,
)
from pinn_jax.training._settings import GaussNewtonSettings, TrainSettings

LAM_MIN, LAM_MAX = 1e-9, 1e6


def stacked_residual(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
                     weights: dict[str, Array], unravel: Callable[[Array], Any],
                     objective: Objective | None = None
                     ) -> Callable[[Array, Array, Array, Array], Array]:
    """``r(theta, x, u, t[, extra]) -> (n_terms,)``: one collocation point's residuals, each
    scaled by the square root of its loss weight (the flat parameters ``theta``; ``extra`` the
    point's precomputed fields, ``residuals.point_extras``)."""
    names = term_names(system)
    obj = make_objective(net, scaling, system, settings) if objective is None else objective

    def one(theta, x, u, t, extra=None):
        more = (None,) * 3 if extra is None else jax.tree_util.tree_map(lambda e: e[None], extra)
        pt = Batch(x[None], u[None], t[None], *more)
        res = obj.point_residuals(unravel(theta), pt)
        return jnp.stack([jnp.sqrt(weights[k]) * res[k][0] for k in names])

    return one


def gauss_newton_direction(J: Array, r: Array, lam: Array, gram: Any = None,
                           cg_steps: int = 5) -> Array:
    """The damped Gauss-Newton step delta (n,) with (J^T J + mu I) delta = J^T r, mu = lam *
    mean(diag(J^T J)) = lam ||J||_F^2 / n; computed in sample space, J^T (J J^T + mu I)^-1 r
    (the same vector), when J (m, n) has fewer rows than columns.

    ``gram`` a dtype below J's (e.g. float32): the Gram matrix and its Cholesky factor are
    formed in it (the costly part, about 3x faster on a CPU in float32) and serve as the
    preconditioner of ``cg_steps`` conjugate-gradient iterations on the exact system in J's
    dtype (matrix-vector products with J only)."""
    m, n = J.shape
    mu = lam * jnp.sum(J**2) / n + jnp.finfo(J.dtype).tiny
    small = m < n
    if gram is None or jnp.dtype(gram) == J.dtype:
        G = J @ J.T if small else J.T @ J
        chol = jax.scipy.linalg.cho_factor(G + mu * jnp.eye(G.shape[0], dtype=J.dtype))
        return J.T @ jax.scipy.linalg.cho_solve(chol, r) if small \
            else jax.scipy.linalg.cho_solve(chol, J.T @ r)
    return _preconditioned_cg(J, r, mu, jnp.dtype(gram), int(cg_steps), small)


def gram_floor(trace: Any, gram: Any) -> Any:
    """The smallest damping of a Gram matrix formed in the lower precision ``gram``: its
    rounding error, eps(gram) times its trace (a bound on its largest eigenvalue), so that its
    Cholesky factor exists."""
    return jnp.finfo(gram).eps * trace


def _preconditioned_cg(J: Array, r: Array, mu: Array, gram: Any, steps: int, small: bool
                       ) -> Array:
    """The damped step by conjugate gradients in J's dtype, preconditioned by the Cholesky
    factor of the Gram matrix formed in ``gram`` (its damping floored at ``gram_floor``, so
    that the factor exists in the lower precision)."""
    Jl = J.astype(gram)
    G = Jl @ Jl.T if small else Jl.T @ Jl
    k = G.shape[0]
    floor = jnp.maximum(mu.astype(gram), gram_floor(jnp.trace(G), gram))
    chol = jax.scipy.linalg.cho_factor(G + floor * jnp.eye(k, dtype=gram))
    prec = lambda v: jax.scipy.linalg.cho_solve(chol, v.astype(gram)).astype(J.dtype)  # noqa: E731
    op, b = _damped_system(J, r, mu, small)
    x = jax.lax.fori_loop(0, steps, lambda _, c: _cg_step(op, prec, c),
                          _cg_start(op, prec, b))[0]
    return J.T @ x if small else x


def _damped_system(J: Any, r: Any, mu: Any, small: bool) -> tuple[Callable, Any]:
    """The damped system the conjugate gradients solve, as (operator, right-hand side): in
    sample space (J J^T + mu I) y = r when ``small`` (the step is then J^T y), else
    (J^T J + mu I) delta = J^T r; numpy or JAX arrays."""
    if small:
        return (lambda v: J @ (J.T @ v) + mu * v), r
    return (lambda v: J.T @ (J @ v) + mu * v), J.T @ r


def _cg_start(op: Callable, prec: Callable, b: Any) -> tuple:
    """The conjugate-gradient state (x, residual, preconditioned residual, direction, r.z) for
    op(x) = b from x = prec(b); numpy or JAX arrays."""
    x = prec(b)
    res = b - op(x)
    z = prec(res)
    return x, res, z, z, res @ z


def _cg_step(op: Callable, prec: Callable, c: tuple) -> tuple:
    """One preconditioned conjugate-gradient step on the state ``c`` of ``_cg_start``."""
    x, res, z, p, rz = c
    tiny = np.finfo(x.dtype).tiny
    ap = op(p)
    alpha = rz / (p @ ap + tiny)
    x, res = x + alpha * p, res - alpha * ap
    z = prec(res)
    rz_new = res @ z
    return x, res, z, z + rz_new / (rz + tiny) * p, rz_new


def gauss_newton_iteration(point_res: Callable, n_search: int,
                           extra: Callable[[Array], Array] | None = None, gram: Any = None,
                           cg_steps: int = 5, linalg: str = "xla"
                           ) -> Callable[[Array, Batch, Array], GNStep]:
    """The iteration ``(theta, batch, lam) -> GNStep`` for the point residual
    ``point_res(theta, x, u, t) -> (k,)`` and ``n_search`` step sizes; ``extra(theta) -> (m,)``
    (if any) are further residual rows, already scaled (the data term); ``gram``, ``cg_steps``
    as in ``gauss_newton_direction``.  ``linalg="xla"``: one jitted function; ``"host"``: the
    Jacobian and the line search jitted, the Gram matrix and its Cholesky solve by the host's
    LAPACK in between (``host_direction``; on a CPU about 2.5x faster than XLA's matrix
    product).  Trial points whose loss is not finite are never chosen; with none finite,
    ``loss_new`` is inf (the step is not taken) and ``nonfinite`` is set.  The iteration's
    optional fourth argument ``w`` (B,) weighs the points: the loss is then the ``w``-weighted
    mean of the squared point residuals."""
    resid = pool_residual(point_res, extra)
    search = line_search(resid, n_search)

    def linearise(theta, b, w):
        J = point_rows(point_res, theta, b, jax.jacrev)
        J = scale_rows(J, b, w)
        if extra is not None:
            J = jnp.concatenate([J, jax.jacrev(extra)(theta)], axis=0)
        return J, resid(theta, b, w)

    if linalg == "xla":
        @jax.jit
        def iteration(theta, b, lam, w=None):
            J, r = linearise(theta, b, w)
            return search(theta, b, gauss_newton_direction(J, r, lam, gram, cg_steps), r, w)

        return iteration
    if linalg != "host":
        raise ValueError(f"linalg must be 'xla' or 'host', got {linalg!r}")
    lin, srch = jax.jit(linearise), jax.jit(search)

    def host_iteration(theta, b, lam, w=None):
        J, r = lin(theta, b, w)
        delta = host_direction(np.asarray(J), np.asarray(r), float(lam), gram, cg_steps)
        return srch(theta, b, jnp.asarray(delta, theta.dtype), r, w)

    return host_iteration


def resolved_linalg(gs: Any, n_params: int | None = None, jac_mb: float | None = None) -> str:
    """Where the stage's linear algebra runs: ``gs.linalg`` ("host", "xla" or "matrix_free"),
    or for "auto" matrix-free when the network has more than ``gs.max_params`` parameters or
    the pool's explicit Jacobian (``jac_mb`` MiB) exceeds ``gs.max_jacobian_mb``, else the host
    when JAX runs on the CPU and XLA elsewhere."""
    if gs.linalg != "auto":
        return str(gs.linalg)
    if (n_params is not None and n_params > gs.max_params) or (
            jac_mb is not None and jac_mb > gs.max_jacobian_mb):
        return "matrix_free"
    return "host" if jax.default_backend() == "cpu" else "xla"


def host_direction(J: np.ndarray, r: np.ndarray, lam: float, gram: Any = None,
                   cg_steps: int = 5) -> np.ndarray:
    """``gauss_newton_direction(J, r, lam, gram, cg_steps)`` by the host's BLAS and LAPACK
    (numpy, scipy): the same damped step, NaN where J or r is not finite or the damped Gram
    matrix has no Cholesky factor (the line search then rejects it).  With ``gram`` float32 the
    Gram matrix and its factor are float32 (numpy's float32 product is about 3x faster than its
    float64 one) and precondition ``cg_steps`` conjugate-gradient steps in J's dtype."""
    m, n = J.shape
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        return np.full(n, np.nan, J.dtype)
    if gram is not None and np.dtype(gram) != J.dtype:
        return _host_preconditioned(J, r, lam, np.dtype(gram), int(cg_steps))
    small = m < n
    G = J @ J.T if small else J.T @ J
    mu = lam * np.trace(G) / n + np.finfo(J.dtype).tiny
    G[np.diag_indices_from(G)] += mu
    try:
        chol = scipy.linalg.cho_factor(G, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        return np.full(n, np.nan, J.dtype)
    if small:
        return J.T @ scipy.linalg.cho_solve(chol, r, check_finite=False)
    return scipy.linalg.cho_solve(chol, J.T @ r, check_finite=False)


def _host_preconditioned(J: np.ndarray, r: np.ndarray, lam: float, gram: np.dtype, steps: int
                         ) -> np.ndarray:
    """``_preconditioned_cg`` on the host: the damping mu from J in its own dtype, the Gram
    matrix and its factor in ``gram``, the conjugate-gradient steps in J's dtype."""
    m, n = J.shape
    small = m < n
    mu = lam * float(np.vdot(J, J)) / n + np.finfo(J.dtype).tiny
    Jl = J.astype(gram)
    G = Jl @ Jl.T if small else Jl.T @ Jl
    G[np.diag_indices_from(G)] += gram.type(max(mu, float(gram_floor(np.trace(G), gram))))
    try:
        chol = scipy.linalg.cho_factor(G, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        return np.full(n, np.nan, J.dtype)
    prec = lambda v: scipy.linalg.cho_solve(  # noqa: E731
        chol, v.astype(gram), check_finite=False).astype(J.dtype)
    x = _host_cg(*_damped_system(J, r, mu, small), prec, steps)
    return J.T @ x if small else x


def _host_cg(op: Callable, b: np.ndarray, prec: Callable, steps: int) -> np.ndarray:
    """``steps`` preconditioned conjugate-gradient steps on op(x) = b from x = prec(b) on the
    host (the iteration of ``_preconditioned_cg``)."""
    c = _cg_start(op, prec, b)
    for _ in range(steps):
        c = _cg_step(op, prec, c)
    return c[0]


def residual_pool(point_res: Callable, draw: Callable[[Array], Batch], n: int
                  ) -> Callable[[Array, Array], Batch]:
    """``pool(key, theta) -> Batch``: ``n`` points chosen from the candidates ``draw(key)``
    with probability proportional to e / mean(e) + 1, e the point's squared residual at
    ``theta`` (RAR-D with k = 1, c = 1, Wu et al. 2023): collocation moves to where the
    residual is large (the ignition region, input jumps) and keeps covering the rest."""

    @jax.jit
    def pool(key, theta):
        k_draw, k_pick = jax.random.split(key)
        cand = draw(k_draw)
        r = point_rows(point_res, theta, cand)
        e = jnp.sum(r**2, axis=-1)
        e = jnp.where(jnp.isfinite(e), e, 0.0)
        p = e / (jnp.mean(e) + jnp.finfo(e.dtype).tiny) + 1.0
        idx = jax.random.choice(k_pick, e.shape[0], (n,), replace=False, p=p / jnp.sum(p))
        return jax.tree_util.tree_map(lambda a: a[idx], cand)

    return pool


def self_loop_points(net: nn.Module, scaling: Scaling, system: System,
                     unravel: Callable[[Array], Any], n: int, steps: int, hold: int, dtype: Any
                     ) -> Callable[[Array, Array], Batch]:
    """``draw(key, theta) -> Batch``: ``n`` collocation points at the states the network with
    parameters ``theta`` visits in its own self-loop rollouts: ceil(n / steps) rollouts of
    ``steps`` sampling steps from the nominal state, half under random input walks (a move
    every ``hold`` steps), half under random input levels; states clipped to the box, t
    uniform in [0, t_max]."""
    nd = system.n_diff
    lo, hi = jnp.asarray(system.x_lo[:nd], dtype), jnp.asarray(system.x_hi[:nd], dtype)
    n_traj = max(2, -(-n // steps))

    @jax.jit
    def draw(key, theta):
        k_walk, k_lvl, k_pick, k_t = jax.random.split(key, 4)
        us = jnp.concatenate([
            random_input_sequences(system, k_walk, n_traj // 2, steps, hold),
            random_level_sequences(system, k_lvl, n_traj - n_traj // 2, steps, 10 * hold)],
            axis=0).astype(dtype)
        params = unravel(jax.lax.stop_gradient(theta))
        dt = jnp.full((n_traj,), system.dt, dtype)

        def body(x, u):
            x_next = apply_pinn(net, params, scaling, x, u, dt, system)[:, :nd]
            return jnp.clip(x_next, lo, hi), x

        x0 = jnp.broadcast_to(jnp.asarray(system.x_nominal[:nd], dtype), (n_traj, nd))
        _, xs = jax.lax.scan(body, x0, jnp.swapaxes(us, 0, 1))
        xs, us = xs.reshape(-1, nd), jnp.swapaxes(us, 0, 1).reshape(-1, system.nu)
        idx = jax.random.choice(k_pick, xs.shape[0], (n,), replace=False)
        t = jax.random.uniform(k_t, (n,), dtype, 0.0, scaling.t_max)
        return Batch(xs[idx], us[idx], t)

    return draw


def empty_history() -> dict[str, Any]:
    """The history of a Gauss-Newton stage before its first iteration."""
    return {"iter": [], "loss": [], "time_s": [], "damping": [], "eta": [], "nonfinite_steps": 0}


def _pool(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
          point_res: Callable, bank: Any, dtype: Any, net_params: Callable[[Array], Any]
          ) -> Callable[[Array, Array], tuple[Batch, Array | None]]:
    """``pool(key, theta) -> (batch, w)``: the stage's collocation pool (drawn like the Adam
    pool, or by residual; a share at the network's self-loop states) and its point weights:
    None when all are equal, else ``box_weight`` for the points uniform over the box and 1 for
    the rest, times the residual weights of ``robust_scale`` when it is > 0."""
    gs = settings.gauss_newton
    n_self = int(round(float(gs.self_loop_fraction) * int(gs.points)))
    n_draw = int(gs.points) - n_self if int(gs.rar_candidates) == 0 else int(gs.rar_candidates)
    box_w = float(gs.box_weight)

    @jax.jit
    def draw(k):
        if box_w == 1.0:
            return sample_pool(k, system, scaling, n_draw, settings.sampling, bank, dtype), None
        b, near = sample_pool(k, system, scaling, n_draw, settings.sampling, bank, dtype, True)
        return b, jnp.where(near, 1.0, box_w).astype(dtype)

    if int(gs.rar_candidates) > 0:
        chosen = residual_pool(point_res, lambda k: draw(k)[0], int(gs.points) - n_self)
        pool = lambda k, th: (chosen(k, th), None)  # noqa: E731
    else:
        pool = lambda k, th: draw(k)  # noqa: E731
    if n_self > 0:
        pool = _with_self_loop(pool, self_loop_points(
            net, scaling, system, net_params, n_self, int(gs.self_loop_steps),
            int(settings.sampling.operating_hold), dtype))
    pool = _with_weights(pool, system, scaling, settings)
    return pool if float(gs.robust_scale) == 0.0 else \
        _robust(pool, point_res, float(gs.robust_scale))


def _with_weights(pool: Callable, system: System, scaling: Scaling, settings: TrainSettings
                  ) -> Callable[[Array, Array], tuple[Batch, Array | None]]:
    """``pool(key, theta)`` with its points' stiffness weights and priors computed once per
    pool (``prepared``), not in every residual evaluation of the iterations."""
    weigh = jax.jit(lambda b: prepared(system, scaling, b, settings))

    def with_weights(key, theta):
        b, w = pool(key, theta)
        return weigh(b), w

    return with_weights


def _with_self_loop(pool: Callable, self_loop: Callable
                    ) -> Callable[[Array, Array], tuple[Batch, Array | None]]:
    """``pool(key, theta)`` with the points of ``self_loop(key', theta)`` appended (weight 1)."""

    def both(key, theta):
        k_pool, k_self = jax.random.split(key)
        (a, w), b = pool(k_pool, theta), self_loop(k_self, theta)
        joined = jax.tree_util.tree_map(lambda p, q: jnp.concatenate([p, q], axis=0), a, b)
        n_self = b.t.shape[0]
        return joined, None if w is None else jnp.concatenate([w, jnp.ones(n_self, w.dtype)])

    return both


def _robust(pool: Callable, point_res: Callable, c: float
            ) -> Callable[[Array, Array], tuple[Batch, Array]]:
    """``pool(key, theta)`` with its weights times the Cauchy weights 1 / (1 + (e / s)^2) of
    each point's residual norm e at ``theta``, s = c * median(e) (iteratively reweighted least
    squares: points whose residual stays far above the pool's typical one, such as stiff
    corners of the box, weigh less); a non-finite residual gets weight 0."""

    @jax.jit
    def reweigh(theta, b, w):
        r = point_rows(point_res, theta, b)
        e = jnp.sqrt(jnp.sum(r**2, axis=-1))
        ok = jnp.isfinite(e)
        s = c * jnp.median(jnp.where(ok, e, jnp.inf)) + jnp.finfo(e.dtype).tiny
        rw = jnp.where(ok, 1.0 / (1.0 + (jnp.where(ok, e, 0.0) / s) ** 2), 0.0)
        return rw if w is None else w * rw

    def robust(key, theta):
        b, w = pool(key, theta)
        return b, reweigh(theta, b, w)

    return robust


def next_damping(lam: float, accepted: bool, eta: float,
                 short_step: float = GaussNewtonSettings.short_step,
                 short_growth: float = GaussNewtonSettings.short_growth) -> float:
    """The damping after an iteration: divided by 3 after a full accepted step, multiplied by
    ``short_growth`` after a step size of at most ``short_step`` and by 10 after a rejected
    one."""
    if not accepted:
        lam *= 10.0
    elif eta >= 1.0:
        lam /= 3.0
    elif eta <= short_step:
        lam *= short_growth
    return float(min(max(lam, LAM_MIN), LAM_MAX))


def gauss_newton(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
                 params: Any, weights: dict[str, Array], key: Array,
                 bank: tuple[Array, Array] | None, dtype: Any, progress: bool,
                 stop: Callable[[str, int, Any, float], str | None] | None = None,
                 objective: Objective | None = None) -> tuple[Any, dict[str, list]]:
    """``settings.gauss_newton.steps`` Gauss-Newton iterations from ``params`` with the loss
    ``weights`` frozen, on pools of ``gauss_newton.points`` points drawn every
    ``gauss_newton.resample_every`` iterations (``fold_in(key, i)``).  ``stop(stage, step,
    params, loss)`` is asked after every iteration and ends the stage when it returns a reason.
    Returns the parameters and the history ``{"iter", "loss", "time_s", "damping", "eta"}``
    plus ``nonfinite_steps`` (iterations whose trials were not finite: not taken); where
    ``stop`` ended it is the caller's to record.  ``objective``: the loss (default: the physics
    residuals of ``settings``); its data rows join every iteration's residual."""
    gs = settings.gauss_newton
    obj = make_objective(net, scaling, system, settings) if objective is None else objective
    theta, unravel = ravel_pytree(params)
    point_res = stacked_residual(net, scaling, system, settings, weights, unravel, obj)
    rows = weighted_data_rows(obj, weights)
    extra = None if rows is None else (lambda th: rows(unravel(th)))
    pool = _pool(net, scaling, system, settings, point_res, bank, dtype,
                 lambda th: obj.net_params(unravel(th)))
    linalg = resolved_linalg(gs, theta.shape[0], jacobian_mb(
        point_res, theta, int(gs.points), system.nx, system.nu,
        0 if extra is None else jax.eval_shape(extra, theta).shape[0]))
    if linalg == "matrix_free":
        iteration = matrix_free_iteration(point_res, int(gs.line_search), extra,
                                          int(gs.matrix_free_steps), float(gs.matrix_free_tol))
    else:
        iteration = gauss_newton_iteration(
            point_res, int(gs.line_search), extra,
            None if gs.gram == "float64" else jnp.float32, int(gs.cg_steps), linalg)
    hist = empty_history()
    hist["linalg"] = linalg
    lam, total, every = float(gs.damping), int(gs.steps), max(1, int(gs.resample_every))
    bar = tqdm(total=total, desc=f"gauss-newton {system.name}", disable=not progress,
               mininterval=2.0, dynamic_ncols=True)
    t0 = time.perf_counter()
    batch = None
    for i in range(total):
        if i % every == 0:
            batch, w = pool(jax.random.fold_in(key, i), theta)
        out = iteration(theta, batch, jnp.asarray(lam, theta.dtype), w)
        loss, loss_new, eta = float(out.loss), float(out.loss_new), float(out.eta)
        accepted = np.isfinite(loss_new) and loss_new < loss
        if bool(out.nonfinite):
            hist["nonfinite_steps"] += 1
        if accepted:
            theta = theta + out.delta
        lam = next_damping(lam, accepted, eta, float(gs.short_step), float(gs.short_growth))
        now = time.perf_counter() - t0
        for k, v in (("iter", i + 1), ("loss", min(loss, loss_new)), ("time_s", now),
                     ("damping", lam), ("eta", eta if accepted else 0.0)):
            hist[k].append(v)
        reason = None if stop is None else stop("gauss_newton", i + 1, unravel(theta),
                                                hist["loss"][-1])
        bar.update(1)
        bar.set_postfix_str(f"loss {hist['loss'][-1]:.2e} damping {lam:.1e}"
                            + getattr(stop, "postfix", str)())
        if reason is not None:
            break
    bar.close()
    if hist["nonfinite_steps"]:
        logging.getLogger(__name__).warning(
            "gauss-newton %s: %d iteration(s) gave a non-finite trial step; those steps were not "
            "taken and the parameters stayed the last finite ones", system.name,
            hist["nonfinite_steps"])
    return unravel(theta), hist
