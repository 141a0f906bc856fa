"""Multi-start: the start guesses, their screening by J, the trigger of the other starts
(``multistart="on_bounds"``) and the choice of the best solve."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.mpc._input_map import inputs_to_decision, plan_inputs
from pinn_jax.mpc._objective import Problem
from pinn_jax.mpc._parts import StepParts, solve_one, start_value
from pinn_jax.mpc._settings import MPCSettings
from pinn_jax.mpc._solvers import SolveInfo


def start_guesses(U_warm: Array, u_prev: Array, s: MPCSettings) -> Array:
    """(starts, M, nu) initial decisions: the shifted previous plan, hold, a ramp toward the
    centre of the input box, ramps up and down, then ramps with mixed signs (nu >= 2)."""
    lo, hi, du = jnp.asarray(s.u_lo), jnp.asarray(s.u_hi), jnp.asarray(s.du_max)
    nu = len(s.u_lo)
    warm = inputs_to_decision(U_warm, u_prev, lo, hi, du)
    hold = inputs_to_decision(jnp.broadcast_to(u_prev, U_warm.shape), u_prev, lo, hi, du)
    # a ramp at the move limits toward the centre of the input box: a start in the interior
    # basin when the plan sits in a corner
    centre = inputs_to_decision(jnp.broadcast_to(0.5 * (lo + hi), U_warm.shape), u_prev, lo, hi,
                                du)
    ones = jnp.ones_like(warm)
    cands = [warm, hold, centre, ones, -ones]
    if nu >= 2:
        sign = jnp.where(jnp.arange(nu) % 2 == 0, 1.0, -1.0)
        cands += [ones * sign, -ones * sign]
    cands += [0.5 * ones, -0.5 * ones]
    k = min(s.starts, len(cands))
    return jnp.stack(cands[:k])


def at_box_bound(s: MPCSettings, d: Array, u_prev: Array) -> Array:
    """True when any planned input sits on an input bound (not just on a move limit)."""
    U = plan_inputs(d, u_prev, s)
    tol = 1e-6 * (jnp.asarray(s.u_hi) - jnp.asarray(s.u_lo))
    return jnp.any((U <= jnp.asarray(s.u_lo) + tol) | (U >= jnp.asarray(s.u_hi) - tol))


def need_others(parts: StepParts, d_w: Array, info_w: SolveInfo, u_prev: Array) -> Array:
    """The multi-start trigger: the warm solution touches an input bound (where the corner
    optima lie) or its solve failed."""
    return at_box_bound(parts.settings, d_w, u_prev) | ~info_w.converged


def screen_starts(parts: StepParts, d0s: Array, problem: Problem, n_fixed: int) -> Array:
    """The starts to optimise among d0s: the first ``n_fixed`` and the best of the others
    by J, ``polish`` - (starts not in d0s) in all."""
    s = parts.settings
    n_keep = min(s.polish - (s.starts - d0s.shape[0]), d0s.shape[0])
    if n_keep <= n_fixed:
        return d0s[:n_keep]
    J0 = jax.vmap(lambda d0: start_value(parts, d0, problem))(d0s)
    J0 = jnp.where(jnp.isfinite(J0), J0, jnp.inf)
    order = jnp.argsort(J0[n_fixed:]) + n_fixed
    return jnp.concatenate([d0s[:n_fixed], d0s[order[: n_keep - n_fixed]]], axis=0)


def pick(ds: Array, infos: SolveInfo) -> tuple[Array, SolveInfo]:
    """The best of several solves (by J, non-finite last); iterations summed, J at the
    start of the first (the warm start)."""
    vals = jnp.where(jnp.isfinite(infos.value), infos.value, jnp.inf)
    best = jnp.argmin(vals)
    return ds[best], SolveInfo(vals[best], jnp.sum(infos.iters), infos.converged[best],
                               infos.start[0], infos.x_pred[best])


def pick_with_warm(d_w: Array, info_w: SolveInfo, ds_o: Array, inf_o: SolveInfo
                   ) -> tuple[Array, SolveInfo]:
    """The best of the warm solution and the other starts' solutions."""
    return pick(jnp.concatenate([d_w[None], ds_o]), jax.tree_util.tree_map(
        lambda a, b: jnp.concatenate([a[None], b]), info_w, inf_o))


def other_starts(parts: StepParts, problem: Problem, U_warm: Array) -> Array:
    """The other starts to optimise (screened): (n_keep, M, nu)."""
    d0s = start_guesses(U_warm, problem.u_prev, parts.settings)  # d0s[0] is the warm start
    return screen_starts(parts, d0s[1:], problem, parts.n_fixed - 1)


def solve_others(parts: StepParts, problem: Problem, U_warm: Array, d_w: Array,
                 info_w: SolveInfo) -> tuple[Array, SolveInfo]:
    """The other starts (screened, then polished) and the best of them and the warm one."""
    d0s = other_starts(parts, problem, U_warm)
    ds_o, inf_o = jax.vmap(lambda d0: solve_one(parts, d0, problem))(d0s)
    return pick_with_warm(d_w, info_w, ds_o, inf_o)


def solve_all_starts(parts: StepParts, problem: Problem, U_warm: Array
                     ) -> tuple[Array, SolveInfo]:
    """Every start screened by its objective (one rollout each); the first ``n_fixed`` (warm
    start, hold, centre ramp) and the best of the others optimised; the best result."""
    d0s = start_guesses(U_warm, problem.u_prev, parts.settings)
    d0s = screen_starts(parts, d0s, problem, parts.n_fixed)
    return pick(*jax.vmap(lambda d0: solve_one(parts, d0, problem))(d0s))
