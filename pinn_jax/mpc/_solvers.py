"""The solvers of the box-constrained least squares J = ||r(d)||^2, d in [-1, 1]^n: projected
Gauss-Newton / Levenberg-Marquardt (``solve_gn``), the real-time iteration, jaxopt's L-BFGS-B
and projected gradient, and the compacted loop that runs N iterative solves together."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jaxopt

from pinn_jax._types import Array
from pinn_jax.mpc._linearise import Linearisation, residual_jacobian
from pinn_jax.mpc._objective import step_starts
from pinn_jax.mpc._settings import MPCSettings


class SolveInfo(NamedTuple):
    """One solve's record: J at the result (``value``) and at the start (``start``), the
    iterations, whether it converged, and the predicted states (P, nx) at the result."""

    value: Array
    iters: Array
    converged: Array
    start: Array
    x_pred: Array


class GNSettings(NamedTuple):
    """Settings of ``solve_gn``: ``tol`` bounds the projected gradient of J and the step of an
    accepted, barely damped iteration (decisions in [-1, 1]); ``maxiter`` caps the steps
    tried; a trial step that moves no decision by more than ``step_tol`` ends the solve."""

    tol: float
    maxiter: int = 100
    step_tol: float = 1e-9


def gn_settings(s: MPCSettings) -> GNSettings:
    """The Gauss-Newton settings of an MPC: its ``tol`` and ``maxiter``, ``step_tol`` 1e-9."""
    return GNSettings(s.tol, s.maxiter)


class Iteration(NamedTuple):
    """An iterative solve as pieces, so that a batch of problems can run it with only the
    unfinished ones computed (``compacted_while``): ``state = init(d0, nodes)``, then
    ``state = body(state)`` while ``cond(state)``, then ``out(state) -> (d, SolveInfo)``."""

    init: Callable
    cond: Callable
    body: Callable
    out: Callable


def solve_jaxopt(fun: Callable[[Array], Array], d0: Array, s: MPCSettings
                 ) -> tuple[Array, tuple[Array, Array, Array, Array]]:
    """Minimise ``fun`` over the box from d0 with jaxopt (``s.solver``: ``"lbfgsb"`` or
    ``"pgd"``): the decisions and (J, iterations, converged, J at d0)."""
    if s.solver == "lbfgsb":
        solver = jaxopt.LBFGSB(fun=fun, maxiter=s.maxiter, tol=s.tol, jit=True)
        lo, hi = -jnp.ones_like(d0), jnp.ones_like(d0)
        res = solver.run(d0, bounds=(lo, hi))
    else:
        solver = jaxopt.ProjectedGradient(fun=fun, projection=jaxopt.projection.projection_box,
                                          maxiter=s.maxiter, tol=s.tol, jit=True)
        res = solver.run(d0, hyperparams_proj=(-1.0, 1.0))
    d = jnp.clip(res.params, -1.0, 1.0)
    return d, (fun(d), res.state.iter_num, res.state.error <= s.tol, fun(d0))


def gn_step(d: Array, r: Array, jac: Array, lam: Array,
            solve: Callable[[Array, Array], Array] = jnp.linalg.solve) -> Array:
    """The projected, damped Gauss-Newton (Levenberg-Marquardt) step (n,) on J = ||r||^2 at
    d (n,) in [-1, 1], r (m,), dr/dd (m, n), damping lam: variables at a bound with the
    gradient pushing outwards are held.  ``solve(A, b)`` solves the damped system (symmetric
    positive definite)."""
    n = d.size
    g = jac.T @ r
    H = jac.T @ jac
    at_lo, at_hi = (d <= -1.0) & (g > 0), (d >= 1.0) & (g < 0)
    free = ~(at_lo | at_hi)
    Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
    return solve(Hf + lam * (jnp.diag(jnp.diag(H)) + 1e-9 * jnp.eye(n)), -jnp.where(free, g, 0.0))


def _converged(d: Array, r: Array, jac: Array, tol: float) -> Array:
    """True when the projected gradient of J = ||r||^2 at d is at most ``tol``."""
    g = jac.T @ r
    pg = jnp.clip(d - 2.0 * g, -1.0, 1.0) - d
    return jnp.max(jnp.abs(pg)) <= tol


def gn_iteration(evaluate: Callable, jacobian: Callable, shape: tuple[int, ...],
                 settings: GNSettings, batched: bool = False) -> Iteration:
    """Projected Gauss-Newton / Levenberg-Marquardt on J = ||r(d)||^2 with d in [-1, 1].

    ``evaluate(d) -> (r, xs)`` rolls the predictor out once; ``jacobian(d, xs) -> dr/dd``
    linearises around that rollout (``linearise``: one batched evaluation of the predictor's
    Jacobians at its P states, no second rollout).  A step is accepted only when J decreases
    (else the damping grows); variables at a bound with the gradient pushing outwards are held.
    It stops when the projected gradient of J is below ``settings.tol``, when an accepted,
    barely damped step moves no decision by more than ``settings.tol`` (then without a new
    Jacobian), or when a trial step moves no decision by more than ``settings.step_tol``
    (accepted or not: below it the objective's rounding decides acceptance).  ``iters`` counts
    the steps tried; a start that already meets the tolerance costs one Jacobian and zero
    iterations.

    ``batched``: built to run under ``vmap``, where the skipped Jacobian of the last step is
    computed and discarded (a ``lax.cond`` on a batched predicate would run both branches with
    the predictor's weights copied per problem, a far slower batched product)."""
    tol, step_tol = settings.tol, settings.step_tol

    def init(d0, nodes=None):
        d0 = d0.reshape(shape)
        r0, xs0 = evaluate(d0)
        jac0 = jacobian(d0, xs0)
        J0 = jnp.sum(r0**2)
        d0f = d0.reshape(-1)
        return (d0f, r0, jac0, xs0, J0, jnp.asarray(1e-3, d0.dtype), jnp.asarray(0),
                _converged(d0f, r0, jac0, tol) | ~jnp.isfinite(J0), J0)

    def cond(state):
        it, done = state[6], state[7]
        return (it < settings.maxiter) & ~done

    def body(state):
        d, r, jac, xs, J, lam, it, _, J0 = state
        d_new = jnp.clip(d + gn_step(d, r, jac, lam), -1.0, 1.0)
        r_new, xs_new = evaluate(d_new.reshape(shape))
        J_new = jnp.sum(r_new**2)
        better = J_new < J  # False for a non-finite J_new
        moved = jnp.max(jnp.abs(d_new - d))
        small = better & (moved <= tol) & (lam <= 1e-2)  # an undamped step
        stalled = better & (J - J_new <= 1e-12 * (1.0 + J))
        lam_out = jnp.where(better, jnp.maximum(lam * 0.3, 1e-7), lam * 10.0)
        # a new Jacobian only when the accepted point is not final
        go_on = better & ~small & ~stalled
        if batched:
            jac_out = jnp.where(go_on, jacobian(d_new.reshape(shape), xs_new), jac)
        else:
            jac_out = jax.lax.cond(go_on, lambda: jacobian(d_new.reshape(shape), xs_new),
                                   lambda: jac)
        d_out = jnp.where(better, d_new, d)
        r_out = jnp.where(better, r_new, r)
        xs_out = jnp.where(better, xs_new, xs)
        J_out = jnp.where(better, J_new, J)
        done = (small | stalled | (moved <= step_tol) | (lam_out > 1e6)
                | (go_on & _converged(d_out, r_out, jac_out, tol)))
        return d_out, r_out, jac_out, xs_out, J_out, lam_out, it + 1, done, J0

    def out(state):
        d, _, _, xs, J, _, it, done, J0 = state
        return d.reshape(shape), SolveInfo(J, it, done & jnp.isfinite(J), J0, xs)

    return Iteration(init, cond, body, out)


def solve_gn(evaluate: Callable[[Array], tuple[Array, Any]],
             jacobian: Callable[[Array, Any], Array], d0: Array, settings: GNSettings
             ) -> tuple[Array, SolveInfo]:
    """Projected Gauss-Newton on J = ||r(d)||^2, d in [-1, 1] (``gn_iteration``), run to its
    end from d0 (any shape): ``evaluate(d) -> (r (m,), aux)``, ``jacobian(d, aux) -> dr/dd
    (m, d.size)``.  Returns the decisions (d0's shape) and a ``SolveInfo`` whose ``x_pred`` is
    ``aux`` at the result."""
    it = gn_iteration(evaluate, jacobian, d0.shape, settings)
    return it.out(jax.lax.while_loop(it.cond, it.body, it.init(d0)))


def rti_iteration(lin_fn: Callable[[Array, Array], Linearisation],
                  res_plan: Callable[[Array, Array], Array], inputs_fn: Callable[[Array], Array],
                  rollout_nodes: Callable[[Array], Array], shape: tuple[int, ...],
                  s: MPCSettings) -> Iteration:
    """Real-time iteration: damped Gauss-Newton steps (damping ``s.rti_damping``) on the
    horizon linearised around ``nodes`` (P, nx; None: ``rollout_nodes(d0)``); each further
    iteration linearises around the predicted states of the last (the multiple-shooting nodes
    move, the predictor is not rolled out).  The first step is always taken (in ``init``);
    further ones, up to ``s.rti_iterations`` in all, only while the last step moved some
    decision by more than ``s.rti_tol`` (a setpoint change gets a few, a sample at rest one).
    A non-finite step (a singular system) is not taken.  The predicted states and J of the
    result are those of the last linearisation: exact in the inputs, linear in the states."""

    def iterate(d, nodes):
        lin = lin_fn(d.reshape(shape), nodes)
        r, jac = residual_jacobian(res_plan, lin)
        lam = jnp.asarray(s.rti_damping, d.dtype)
        step = gn_step(d, r, jac, lam)
        d_new = jnp.clip(d + jnp.where(jnp.isfinite(step), step, 0.0), -1.0, 1.0)
        xs = lin.xs + lin.dxs @ (d_new - d)
        return d_new, xs, jnp.sum(r**2), jnp.max(jnp.abs(d_new - d))

    def init(d0, nodes=None):
        if nodes is None:
            nodes = rollout_nodes(d0)
        d, xs, J0, moved = iterate(d0.reshape(-1), nodes)
        return d, xs, moved, jnp.asarray(1), J0, nodes[0]

    def cond(c):
        _, _, moved, it, _, _ = c
        return (it < s.rti_iterations) & (moved > s.rti_tol)

    def body(c):
        d, xs, _, it, J0, x0 = c
        d, xs, _, moved = iterate(d, step_starts(x0, xs))
        return d, xs, moved, it + 1, J0, x0

    def out(c):
        d, xs, _, it, J0, _ = c
        d = d.reshape(shape)
        J = jnp.sum(res_plan(inputs_fn(d), xs) ** 2)
        return d, SolveInfo(J, it, jnp.isfinite(J) & jnp.all(jnp.isfinite(xs)), J0, xs)

    return Iteration(init, cond, body, out)


def compacted_while(problem: Callable[[Any], Iteration], ctx: Any, state: Any,
                    capacity: int) -> Any:
    """Run N iterative solves in lockstep with only the unfinished ones computed.

    ``problem(ctx_i)`` gives problem i's pieces; ``ctx`` and ``state`` carry a leading axis
    N.  Each round advances every unfinished problem by one ``body``: when more than half are
    unfinished, all N at once (the finished keep their state); otherwise the unfinished are
    gathered into ceil(n_open / capacity) blocks of ``capacity`` and only those are computed.
    So a batch whose slowest problem needs many more iterations than the typical one costs
    about the total of their iterations, not N times the largest."""
    leaves = jax.tree_util.tree_leaves(state)
    n = leaves[0].shape[0]
    k = max(1, min(int(capacity), n))
    cond_all = jax.vmap(lambda c, st: problem(c).cond(st))
    body_all = jax.vmap(lambda c, st: problem(c).body(st))
    n_pad = -(-n // k) * k

    def dense(st, open_):
        new = body_all(ctx, st)
        return jax.tree_util.tree_map(
            lambda a, b: jnp.where(open_.reshape((n,) + (1,) * (a.ndim - 1)), a, b), new, st)

    def compact(st, open_):
        n_open = jnp.sum(open_)
        order = jnp.argsort(~open_, stable=True)  # the unfinished first
        order = jnp.concatenate([order, jnp.full(n_pad - n, n, order.dtype)])

        def block(b, st):
            pos = b * k + jnp.arange(k)
            idx = jax.lax.dynamic_slice(order, (b * k,), (k,))
            idx = jnp.where(pos < n_open, idx, n)  # n: out of range, dropped on write
            take = lambda a: jnp.take(a, idx, axis=0, mode="clip")  # noqa: E731
            new = body_all(jax.tree_util.tree_map(take, ctx), jax.tree_util.tree_map(take, st))
            return jax.tree_util.tree_map(lambda a, v: a.at[idx].set(v, mode="drop"), st, new)

        return jax.lax.fori_loop(0, (n_open + k - 1) // k, block, st)

    def cond(carry):
        return jnp.any(carry[1])

    def body(carry):
        st, open_ = carry
        if k >= n:
            st = dense(st, open_)
        else:
            st = jax.lax.cond(2 * jnp.sum(open_) > n, dense, compact, st, open_)
        return st, cond_all(ctx, st)

    st, _ = jax.lax.while_loop(cond, body, (state, cond_all(ctx, state)))
    return st
