"""N independent MPC steps at once (``make_batch_step``): each problem gets ``make_step``'s
computation, batched without paying for the slowest problem N times."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.mpc._multistart import need_others, other_starts, pick_with_warm, solve_all_starts
from pinn_jax.mpc._objective import Problem
from pinn_jax.mpc._parts import StepParts, rollout_nodes, solve_batch, warm_decisions
from pinn_jax.mpc._settings import DomainFn, MPCSettings, Predictor
from pinn_jax.mpc._solvers import SolveInfo
from pinn_jax.mpc._step import StepOutput, finish


def warm_decision_batch(parts: StepParts, problems: Problem, U_warm: Array, X_warm: Array
                        ) -> tuple[Array, Array | None]:
    """``warm_decision`` for N problems (leading axis N): the rollouts only in a step where
    some problem has no finite nodes, decided for the batch (a per-problem ``lax.cond``
    under ``vmap`` would run the rollout for all, with the predictor's weights copied per
    problem)."""
    x = problems.x
    d_warm = jax.vmap(lambda u, U: warm_decisions(parts, u, U))(problems.u_prev, U_warm)
    if parts.settings.mode != "rti":
        return d_warm, None
    X_warm = jnp.asarray(X_warm, x.dtype)
    finite = jnp.all(jnp.isfinite(X_warm), axis=(1, 2))
    shifted = jnp.concatenate([x[:, None], X_warm[:, :-1]], axis=1)

    def fill():
        rolled = jax.vmap(lambda p, d: rollout_nodes(parts, p, d))(problems, d_warm)
        return jnp.where(finite[:, None, None], shifted, rolled)

    return d_warm, jax.lax.cond(jnp.all(finite), lambda: shifted, fill)


def _solve_others_batch(parts: StepParts, problems: Problem, U_warm: Array, d_w: Array,
                        info_w: SolveInfo) -> tuple[Array, SolveInfo]:
    """The other starts of m problems (leading axis m), their solves batched together, and
    the best of them and the warm one per problem."""
    d0s = jax.vmap(lambda p, U: other_starts(parts, p, U))(problems, U_warm)  # (m, S, M, nu)
    m, n_s = d0s.shape[:2]
    rep = lambda a: jnp.repeat(a, n_s, axis=0)  # noqa: E731
    ds, infs = solve_batch(parts, d0s.reshape((m * n_s,) + d0s.shape[2:]),
                           jax.tree_util.tree_map(rep, problems), None,
                           max(1, (m * n_s) // 8))
    unflat = lambda a: a.reshape((m, n_s) + a.shape[1:])  # noqa: E731
    return jax.vmap(pick_with_warm)(d_w, info_w, unflat(ds),
                                    jax.tree_util.tree_map(unflat, infs))


def masked_blocks(fn: Callable[..., Any], mask: Array, args: Any, out: Any, k: int) -> Any:
    """``fn`` over the rows where ``mask`` (N,) of ``args`` (pytree, leading axis N), gathered
    into blocks of ``k`` rows and run in ceil(n_masked / k) rounds (a ``fori_loop``), each
    block's results written into ``out`` (pytree, leading axis N) at its rows; the other rows
    of ``out`` are kept.  ``fn`` maps a block (leading axis k) to a pytree shaped as ``out``'s
    rows; results are cast to ``out``'s dtypes."""
    n = mask.shape[0]
    n_need = jnp.sum(mask)
    order = jnp.argsort(~mask, stable=True)  # the masked rows first
    n_pad = -(-n // k) * k
    order = jnp.concatenate([order, jnp.full(n_pad - n, n, order.dtype)])

    def block(b, acc):
        pos = b * k + jnp.arange(k)
        idx = jax.lax.dynamic_slice(order, (b * k,), (k,))
        idx = jnp.where(pos < n_need, idx, n)  # n: out of range, dropped on write
        res = fn(*jax.tree_util.tree_map(lambda a: jnp.take(a, idx, axis=0, mode="clip"), args))
        return jax.tree_util.tree_map(
            lambda a, v: a.at[idx].set(v.astype(a.dtype), mode="drop"), acc, res)

    return jax.lax.fori_loop(0, (n_need + k - 1) // k, block, out)


def _solve_triggered(parts: StepParts, problems: Problem, U_warm: Array, d_w: Array,
                     info_w: SolveInfo, k: int) -> tuple[Array, SolveInfo]:
    """The other starts only for the problems whose warm solution triggers them
    (``need_others``), gathered into blocks of k, in ceil(n_triggered / k) rounds."""
    need = jax.vmap(lambda d, i, u: need_others(parts, d, i, u))(d_w, info_w, problems.u_prev)
    return masked_blocks(lambda p, u, d, i: _solve_others_batch(parts, p, u, d, i), need,
                         (problems, U_warm, d_w, info_w), (d_w, info_w), k)


def batch_decisions(parts: StepParts, problems: Problem, U_warm: Array, X_warm: Array | None,
                    capacity: int | None) -> tuple[Array, SolveInfo]:
    """The decisions (N, M, nu) and SolveInfo of N MPC steps (``make_batch_step``)."""
    n = problems.x.shape[0]
    k = max(1, n // 8) if capacity is None else max(1, min(int(capacity), n))
    if not parts.warm_first:
        return jax.vmap(lambda p, U: solve_all_starts(parts, p, U))(problems, U_warm)
    d_warm, nodes = warm_decision_batch(parts, problems, U_warm, X_warm)
    d_w, info_w = solve_batch(parts, d_warm, problems, nodes, k)
    if parts.settings.polish == 1:
        return d_w, info_w
    if not parts.on_bounds:
        return _solve_others_batch(parts, problems, U_warm, d_w, info_w)
    return _solve_triggered(parts, problems, U_warm, d_w, info_w, k)


def make_batch_step(predictor: Predictor, s: MPCSettings, domain_fn: DomainFn | None = None,
                    capacity: int | None = None) -> Callable[..., StepOutput]:
    """The MPC step of ``make_step`` for a batch of N independent problems, jitted:
    ``step(x, u_prev, x_ref, dist, U_warm, X_warm) -> StepOutput`` with a leading axis N on
    every argument and output (``X_warm`` (N, P, nx), NaN rows: no nodes).

    Each problem gets exactly the computation of ``make_step`` (the warm solve, and with
    ``multistart="on_bounds"`` the other starts only where the warm solution triggers them),
    batched without paying for the slowest problem N times:

    - Under a plain ``vmap`` the trigger's ``lax.cond`` would run the other starts for every
      problem; here the problems that need them are gathered into blocks of ``capacity``
      (default N // 8, at least 1) and only those blocks are solved, in a loop of
      ceil(n_triggered / capacity) rounds.
    - The linearisation's chain is the batched form (see ``linearise``).
    - The iterations of the Gauss-Newton and real-time-iteration solves are compacted the
      same way: once fewer than half the problems are unfinished, only the unfinished are
      computed, in blocks of ``capacity``.  The cost of a solve follows the total of the
      problems' iterations rather than N times the largest."""
    parts = StepParts(predictor, s, domain_fn, batched=True)

    @jax.jit
    def step(x, u_prev, x_ref, dist, U_warm, X_warm):
        problems = Problem(x, u_prev, x_ref, dist)
        d_b, info_b = batch_decisions(parts, problems, U_warm, X_warm, capacity)
        return jax.vmap(lambda p, d, i: finish(parts, p, d, i))(problems, d_b, info_b)

    return step
