"""MPC for setpoint tracking, paper eq. (7), solved by gradient-based optimisation.

    J = sum_{j=1..P} sum_i alpha_i (x_ref_i - xhat_{k+j,i})^2 + sum_{i=0..M-1} sum_m beta_m dU_{k+i,m}^2

over the next M inputs (held after the M-th move), with hard bounds u_lo <= U <= u_hi and hard
move limits |U_{k+i} - U_{k+i-1}| <= du_max from the applied input U_{k-1}.

Bounds plus move limits are not a box.  The decision variables are d in [-1, 1]^(M x nu) and
the inputs follow from them step by step,

    lo_i = max(u_lo, U_{i-1} - du_max),  hi_i = min(u_hi, U_{i-1} + du_max),
    U_i  = lo_i + (hi_i - lo_i) (d_i + 1) / 2,

so every d in the box gives a feasible sequence and every feasible sequence has such a d: any
iterate of a box-constrained solver is feasible, exactly.

Any predictor ``(x, u) -> x_next`` plugs in (the PINN's ``model.step`` or the reference
integration).  Gradients are exact (``jax.grad`` / ``jax.jacfwd`` through the jitted rollout).
Solvers: jaxopt's L-BFGS-B (``"lbfgsb"``), jaxopt's projected gradient (``"pgd"``), and a
projected Gauss-Newton / Levenberg-Marquardt method on the least-squares form of J (``"gn"``).
Several starts (the shifted previous plan, hold, a ramp toward the centre of the input box,
ramps to the limits) are screened by their objective in parallel with ``vmap``; the first
``min(polish, 3)`` and the best of the others, ``polish`` in all, are then optimised in parallel
and the best result is kept: the CSTR problem has local optima at input corners, where a
warm-started local solver stays once it has arrived.  With ``multistart="on_bounds"`` the warm
start is solved alone first, and the other starts only when its solution touches an input
bound or its solve fails (``"always"``: every step).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxopt
import numpy as np

from pinn_jax._types import Array
from pinn_jax.systems.base import System

Predictor = Callable[[Array, Array], Array]
SOLVERS = ("lbfgsb", "pgd", "gn")


class MPCSettings(NamedTuple):
    """Static settings of one MPC (hashable: floats and tuples only)."""

    P: int
    M: int
    alpha: tuple[float, ...]
    beta: tuple[float, ...]
    u_lo: tuple[float, ...]
    u_hi: tuple[float, ...]
    du_max: tuple[float, ...]
    solver: str = "lbfgsb"
    maxiter: int = 100
    tol: float = 1e-3
    starts: int = 4
    polish: int = 3
    offset_free: bool = False
    trust_region: float = 0.0
    multistart: str = "always"
    offset_filter: float = 1.0


MULTISTART = ("always", "on_bounds")


def validate(s: MPCSettings, sys: System) -> None:
    """Reject meaningless settings for ``sys`` with a ``ValueError`` naming the ``mpc.`` key."""

    def fail(key, value, why):
        raise ValueError(f"config mpc.{key}={value!r}: {why}")

    if s.P < 1:
        fail("P", s.P, "must be >= 1")
    if not 1 <= s.M <= s.P:
        fail("M", s.M, f"must satisfy 1 <= M <= P (P={s.P})")
    if len(s.alpha) != sys.nx or any(a < 0 for a in s.alpha) or not any(a > 0 for a in s.alpha):
        fail("alpha", list(s.alpha), f"needs {sys.nx} weights >= 0, at least one > 0")
    if len(s.beta) != sys.nu or any(b < 0 for b in s.beta):
        fail("beta", list(s.beta), f"needs {sys.nu} weights >= 0")
    if s.solver not in SOLVERS:
        fail("solver", s.solver, f"must be one of {SOLVERS}")
    if s.maxiter < 1:
        fail("maxiter", s.maxiter, "must be >= 1")
    if not s.tol > 0:
        fail("tol", s.tol, "must be > 0")
    if s.starts < 1:
        fail("starts", s.starts, "must be >= 1")
    if not 1 <= s.polish <= s.starts:
        fail("polish", s.polish, f"must satisfy 1 <= polish <= starts (starts={s.starts})")
    if s.trust_region < 0:
        fail("trust_region", s.trust_region, "must be >= 0")
    if s.multistart not in MULTISTART:
        fail("multistart", s.multistart, f"must be one of {MULTISTART}")
    if not 0.0 < s.offset_filter <= 1.0:
        fail("offset_filter", s.offset_filter, "must be in (0, 1]")


# ----------------------------------------------------------------------------- constraint map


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


def horizon_inputs(U: Array, P: int) -> Array:
    """(P, nu): the M planned inputs, the last held to the end of the prediction horizon."""
    M = U.shape[0]
    return jnp.concatenate([U, jnp.repeat(U[-1:], P - M, axis=0)], axis=0)


# ----------------------------------------------------------------------------- objective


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
    U = decision_to_inputs(d, u_prev, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                           jnp.asarray(s.du_max))
    Up = horizon_inputs(U, s.P)
    return U, Up, predict_horizon(predictor, x0, Up)


def _step_starts(x0: Array, xs: Array) -> Array:
    """(P, nx) state at the start of each horizon step."""
    return jnp.concatenate([x0[None], xs[:-1]], axis=0)


def _residual(U: Array, xs: Array, u_prev: Array, x_ref: Array, dist: Array, s: MPCSettings
              ) -> Array:
    err = (x_ref[None, :] - (xs + dist[None, :])) * jnp.sqrt(jnp.asarray(s.alpha))[None, :]
    du = jnp.diff(jnp.concatenate([u_prev[None, :], U], axis=0), axis=0)
    mv = du * jnp.sqrt(jnp.asarray(s.beta))[None, :]
    return jnp.concatenate([err.reshape(-1), mv.reshape(-1)])


def residual_vector(d: Array, x0: Array, u_prev: Array, x_ref: Array, dist: Array,
                    predictor: Predictor, s: MPCSettings) -> Array:
    """The least-squares form of J: r with J = ||r||^2 (tracking, then move terms)."""
    U, _, xs = plan_horizon(d, x0, u_prev, predictor, s)
    return _residual(U, xs, u_prev, x_ref, dist, s)


def objective(d: Array, x0: Array, u_prev: Array, x_ref: Array, dist: Array,
              predictor: Predictor, s: MPCSettings) -> Array:
    """J of eq. (7) for decisions d (M, nu)."""
    r = residual_vector(d, x0, u_prev, x_ref, dist, predictor, s)
    return jnp.sum(r**2)


# ----------------------------------------------------------------------------- solvers


class SolveInfo(NamedTuple):
    value: Array
    iters: Array
    converged: Array
    start: Array  # J at the start


def _solve_lbfgsb(fun, d0, s: MPCSettings):
    solver = jaxopt.LBFGSB(fun=fun, maxiter=s.maxiter, tol=s.tol, jit=True)
    lo, hi = -jnp.ones_like(d0), jnp.ones_like(d0)
    res = solver.run(d0, bounds=(lo, hi))
    d = jnp.clip(res.params, -1.0, 1.0)
    return d, SolveInfo(fun(d), res.state.iter_num, res.state.error <= s.tol, fun(d0))


def _solve_pgd(fun, d0, s: MPCSettings):
    solver = jaxopt.ProjectedGradient(fun=fun, projection=jaxopt.projection.projection_box,
                                      maxiter=s.maxiter, tol=s.tol, jit=True)
    res = solver.run(d0, hyperparams_proj=(-1.0, 1.0))
    d = jnp.clip(res.params, -1.0, 1.0)
    return d, SolveInfo(fun(d), res.state.iter_num, res.state.error <= s.tol, fun(d0))


def _solve_gn(res_fn, d0, s: MPCSettings):
    """Projected Gauss-Newton / Levenberg-Marquardt on J = ||r(d)||^2 with d in [-1, 1]: exact
    Jacobian by forward mode (``jax.jacfwd``, the residual comes with it).  A step is accepted
    only when J decreases (else the damping grows); variables at a bound with the gradient
    pushing outwards are held.  It stops when the projected gradient of J is below ``s.tol``, or
    when an accepted, barely damped step moves no decision by more than ``s.tol`` (then without
    a new Jacobian).
    ``iters`` counts the steps tried; a start that already meets the tolerance costs one
    Jacobian and zero iterations."""
    shape = d0.shape
    n = d0.size
    flat = lambda v: res_fn(v.reshape(shape))  # noqa: E731

    def r_and_jac(v):
        def with_aux(w):
            r = flat(w)
            return r, r

        jac, r = jax.jacfwd(with_aux, has_aux=True)(v)
        return r, jac

    def converged(d, r, jac):
        g = jac.T @ r
        pg = jnp.clip(d - 2.0 * g, -1.0, 1.0) - d  # projected gradient of J = ||r||^2
        return jnp.max(jnp.abs(pg)) <= s.tol

    def cond(state):
        *_, it, done = state
        return (it < s.maxiter) & ~done

    def body(state):
        d, r, jac, J, lam, it, _ = state
        g = jac.T @ r
        H = jac.T @ jac
        # free variables: not at a bound with the gradient pushing outwards
        at_lo, at_hi = (d <= -1.0) & (g > 0), (d >= 1.0) & (g < 0)
        free = ~(at_lo | at_hi)
        Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
        step = jnp.linalg.solve(Hf + lam * (jnp.diag(jnp.diag(H)) + 1e-9 * jnp.eye(n)),
                                -jnp.where(free, g, 0.0))
        d_new = jnp.clip(d + step, -1.0, 1.0)
        r_new = flat(d_new)
        J_new = jnp.sum(r_new**2)
        better = J_new < J  # False for a non-finite J_new
        moved = jnp.max(jnp.abs(d_new - d))
        small = better & (moved <= s.tol) & (lam <= 1e-2)  # an undamped step
        stalled = better & (J - J_new <= 1e-12 * (1.0 + J))
        lam_out = jnp.where(better, jnp.maximum(lam * 0.3, 1e-7), lam * 10.0)
        # a new Jacobian only when the accepted point is not final
        go_on = better & ~small & ~stalled
        jac_out = jax.lax.cond(go_on, lambda: r_and_jac(d_new)[1], lambda: jac)
        d_out = jnp.where(better, d_new, d)
        r_out = jnp.where(better, r_new, r)
        J_out = jnp.where(better, J_new, J)
        done = (small | stalled | (moved <= 1e-9) | (lam_out > 1e6)
                | (go_on & converged(d_out, r_out, jac_out)))
        return d_out, r_out, jac_out, J_out, lam_out, it + 1, done

    d0f = d0.reshape(-1)
    r0, jac0 = r_and_jac(d0f)
    J0 = jnp.sum(r0**2)
    init = (d0f, r0, jac0, J0, jnp.asarray(1e-3, d0.dtype), jnp.asarray(0),
            converged(d0f, r0, jac0) | ~jnp.isfinite(J0))
    d, _, _, J, _, it, done = jax.lax.while_loop(cond, body, init)
    return d.reshape(shape), SolveInfo(J, it, done & jnp.isfinite(J), J0)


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


class StepOutput(NamedTuple):
    """One MPC solve: the input to apply (nu,), the plan (M, nu), the predicted states
    (P, nx), and solver records."""

    u: Array
    plan: Array
    x_pred: Array
    value: Array
    iters: Array
    converged: Array
    domain_excess: Array
    warm_value: Array


def make_step(predictor: Predictor, s: MPCSettings,
              domain_fn: Callable[[Array, Array], Array] | None = None):
    """A jitted MPC step ``step(x, u_prev, x_ref, dist, U_warm) -> StepOutput``.

    ``x`` (nx,) measured state; ``u_prev`` (nu,) applied input; ``x_ref`` (nx,) setpoint;
    ``dist`` (nx,) additive output-disturbance estimate (zeros without offset-free); ``U_warm``
    (M, nu) warm start (the previous plan shifted by one step).  ``domain_fn(xs, us)`` gives how
    far each (state, input) pair lies outside the predictor's trained domain (0 inside); with
    ``s.trust_region > 0`` its square, weighted by that factor, is added to J.
    ``StepOutput.warm_value`` is J at the warm start, the plan the controller falls back to.
    """

    def res_fn(d, x0, u_prev, x_ref, dist):
        U, Up, xs = plan_horizon(d, x0, u_prev, predictor, s)
        r = _residual(U, xs, u_prev, x_ref, dist, s)
        if domain_fn is not None and s.trust_region > 0:
            r = jnp.concatenate([r, jnp.sqrt(s.trust_region)
                                 * domain_fn(_step_starts(x0, xs), Up)])
        return r

    def solve_one(d0, x0, u_prev, x_ref, dist):
        if s.solver == "gn":
            return _solve_gn(lambda d: res_fn(d, x0, u_prev, x_ref, dist), d0, s)
        fun = lambda d: jnp.sum(res_fn(d, x0, u_prev, x_ref, dist) ** 2)  # noqa: E731
        if s.solver == "lbfgsb":
            return _solve_lbfgsb(fun, d0, s)
        return _solve_pgd(fun, d0, s)

    def at_box_bound(d, u_prev):
        """True when any planned input sits on an input bound (not just on a move limit)."""
        U = decision_to_inputs(d, u_prev, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                               jnp.asarray(s.du_max))
        tol = 1e-6 * (jnp.asarray(s.u_hi) - jnp.asarray(s.u_lo))
        return jnp.any((U <= jnp.asarray(s.u_lo) + tol) | (U >= jnp.asarray(s.u_hi) - tol))

    def polish_starts(d0s, x, u_prev, x_ref, dist, n_fixed):
        """Screen the starts d0s by J, optimise the first ``n_fixed`` and the best of the others,
        ``polish`` - (starts not in d0s) in all."""
        n_keep = min(s.polish - (s.starts - d0s.shape[0]), d0s.shape[0])
        if n_keep <= n_fixed:
            d0s = d0s[:n_keep]
        else:
            J0 = jax.vmap(lambda d0: jnp.sum(res_fn(d0, x, u_prev, x_ref, dist) ** 2))(d0s)
            J0 = jnp.where(jnp.isfinite(J0), J0, jnp.inf)
            order = jnp.argsort(J0[n_fixed:]) + n_fixed
            d0s = jnp.concatenate([d0s[:n_fixed], d0s[order[: n_keep - n_fixed]]], axis=0)
        return jax.vmap(lambda d0: solve_one(d0, x, u_prev, x_ref, dist))(d0s)

    @jax.jit
    def step(x, u_prev, x_ref, dist, U_warm):
        d0s = start_guesses(U_warm, u_prev, s)
        n_fixed = min(s.polish, 3, d0s.shape[0])  # warm, hold, centre ramp: always polished
        if s.multistart == "on_bounds" and s.polish > 1:
            # the warm start alone; the others (screened as below) only when its solution
            # touches an input bound, where the corner optima lie, or the solve failed
            d_w, info_w = solve_one(d0s[0], x, u_prev, x_ref, dist)
            need = at_box_bound(d_w, u_prev) | ~info_w.converged

            def others(_):
                return polish_starts(d0s[1:], x, u_prev, x_ref, dist, n_fixed - 1)

            def skip(_):
                n_o = s.polish - 1
                return (jnp.broadcast_to(d_w, (n_o,) + d_w.shape),
                        SolveInfo(jnp.full((n_o,), jnp.inf, info_w.value.dtype),
                                  jnp.zeros((n_o,), info_w.iters.dtype),
                                  jnp.zeros((n_o,), bool),
                                  jnp.full((n_o,), jnp.inf, info_w.value.dtype)))

            ds_o, inf_o = jax.lax.cond(need, others, skip, None)
            ds = jnp.concatenate([d_w[None], ds_o])
            infos = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), info_w,
                                           inf_o)
        else:
            # screen every start by its objective (one rollout each); then optimise the first
            # three (warm start, hold, centre ramp) and the best of the others
            ds, infos = polish_starts(d0s, x, u_prev, x_ref, dist, n_fixed)
        vals = jnp.where(jnp.isfinite(infos.value), infos.value, jnp.inf)
        best = jnp.argmin(vals)
        U, Up, xs = plan_horizon(ds[best], x, u_prev, predictor, s)
        if domain_fn is not None:
            excess = jnp.max(domain_fn(_step_starts(x, xs), Up))
        else:
            excess = jnp.asarray(0.0)
        return StepOutput(U[0], U, xs, vals[best], jnp.sum(infos.iters), infos.converged[best],
                          excess, infos.start[0])

    return step


def shift_plan(U: Array) -> Array:
    """The plan shifted by one step, its last input repeated: the next warm start."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


def feasibility(u: np.ndarray, u_prev: np.ndarray, sys: System) -> tuple[float, float]:
    """(bound violation, move violation) of applying u after u_prev; 0 when feasible."""
    b = float(np.max(np.maximum(np.maximum(sys.u_lo - u, u - sys.u_hi), 0.0)))
    m = float(np.max(np.maximum(np.abs(u - u_prev) - sys.du_max, 0.0)))
    return b, m


__all__ = [
    "MPCSettings",
    "SOLVERS",
    "StepOutput",
    "decision_to_inputs",
    "feasibility",
    "horizon_inputs",
    "inputs_to_decision",
    "make_step",
    "objective",
    "plan_horizon",
    "predict_horizon",
    "residual_vector",
    "validate",
    "shift_plan",
    "start_guesses",
]
