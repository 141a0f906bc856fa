"""Reference ("true model") integration with diffrax, in float64.

ODEs are integrated directly.  A semi-explicit index-1 DAE is reduced to an ODE in its
differential states by solving the algebraic equation ``g(x, z, u) = 0`` for ``z`` with a
safeguarded Newton method inside the vector field; derivatives of ``z`` follow from the implicit
function theorem (one Newton step with gradients after a converged, gradient-free solve).

Every function here is pure and can be jitted, vmapped and differentiated.  The checks on
shapes and values run at trace time, on the static shapes (and, when the values are concrete,
on the values) of the arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import lax

from pinn_jax._types import Array
from pinn_jax.systems.base import System


class Integrator(NamedTuple):
    """Integration settings.

    Attributes:
        solver: name of a diffrax solver: the adaptive explicit Runge-Kutta methods "dopri8"
            (8th order, the default) and "tsit5"; the stiff (ESDIRK) solvers "kvaerno5",
            "kvaerno4", "kvaerno3", "implicit_euler"; or "rk4", the classical explicit
            Runge-Kutta method with ``fixed_steps`` equal steps (no error control; unstable
            where the step exceeds the stability bound of the fastest mode, as in the CSTR's
            ignition region).  An explicit method's steps are bounded by the plant's fastest
            mode: for a stiff plant name a stiff solver.
        rtol, atol: tolerances of the adaptive step-size controller; with fixed steps, those of
            the implicit stage solves.
        fixed_steps: when > 0, integrate with this many equal steps and no error control.
        max_steps: cap on adaptive steps per call.
        max_step_fraction: largest adaptive step as a fraction of the interval; a cap keeps the
            step sequence fine enough that gradients of the discrete solution match the true
            sensitivities (without it a start at a steady state is covered in a few huge steps).
        throw: a failed solve raises (``True``) or returns NaN states (``False``: for batches
            whose failures are located and reported afterwards).
    """

    solver: str = "dopri8"
    rtol: float = 1e-10
    atol: float = 1e-12
    fixed_steps: int = 0
    max_steps: int = 20_000
    max_step_fraction: float = 0.1
    throw: bool = True


ACCURATE = Integrator()
"""Adaptive 8th-order explicit Runge-Kutta (Dormand-Prince, Dopri8), rtol 1e-10, atol 1e-12:
the ground truth.  On the three shipped plants it agrees with adaptive Kvaerno5 at the same
tolerances to 4e-10 of the error scale and runs 20-150x faster (on the CSTR Kvaerno5 takes a
median of 1 989 steps per sampling step, half of them rejected; Dopri8 takes 43)."""

_ADAPTIVE_EXPLICIT = {"dopri8": diffrax.Dopri8, "tsit5": diffrax.Tsit5}

_SOLVERS = {
    "kvaerno5": diffrax.Kvaerno5,
    "kvaerno4": diffrax.Kvaerno4,
    "kvaerno3": diffrax.Kvaerno3,
    "implicit_euler": diffrax.ImplicitEuler,
}

ADAPTIVE = (*_ADAPTIVE_EXPLICIT, *_SOLVERS)
"""The solvers with error control (adaptive steps at ``Integrator.rtol``, ``atol``)."""


def _is_concrete(a: Any) -> bool:
    return not isinstance(a, jax.core.Tracer)


def _check_vector(a: Any, n: int, what: str, fn: str) -> Array:
    arr = a if isinstance(a, jax.Array) else jnp.asarray(a)
    if arr.shape != (n,):
        raise ValueError(f"{fn}: {what} must have shape ({n},), got shape {arr.shape}")
    if not jnp.issubdtype(arr.dtype, jnp.number) or jnp.issubdtype(arr.dtype, jnp.complexfloating):
        raise ValueError(f"{fn}: {what} must be real numbers, got dtype {arr.dtype}")
    if _is_concrete(arr):
        vals = np.asarray(arr)
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"{fn}: {what} must be finite, got {vals.tolist()}")
    return jnp.asarray(arr, jnp.float64)


def _check_time(t: Any, fn: str) -> Array:
    arr = t if isinstance(t, jax.Array) else jnp.asarray(t)
    if arr.shape != ():
        raise ValueError(f"{fn}: t must be a scalar, got shape {arr.shape}")
    if _is_concrete(arr):
        val = float(np.asarray(arr))
        if not (np.isfinite(val) and val >= 0.0):
            raise ValueError(f"{fn}: t must be finite and >= 0, got t={val}")
    return jnp.asarray(arr, jnp.float64)


EXPLICIT = ("rk4",)


def _check_integrator(integrator: Integrator, fn: str) -> None:
    valid = [*ADAPTIVE, *EXPLICIT]
    if integrator.solver not in valid:
        raise ValueError(f"{fn}: unknown solver {integrator.solver!r}; valid: {', '.join(valid)}")
    if integrator.solver in _ADAPTIVE_EXPLICIT and integrator.fixed_steps != 0:
        raise ValueError(f"{fn}: solver {integrator.solver!r} is adaptive (fixed_steps must be 0, "
                         f"got {integrator.fixed_steps}); fixed explicit steps: solver 'rk4'")
    if integrator.solver in EXPLICIT and integrator.fixed_steps < 1:
        raise ValueError(f"{fn}: solver {integrator.solver!r} needs fixed_steps >= 1, got "
                         f"{integrator.fixed_steps}")
    if (integrator.fixed_steps < 0 or integrator.max_steps < 1
            or not 0.0 < integrator.max_step_fraction <= 1.0):
        raise ValueError(f"{fn}: bad integrator settings {integrator}")


def params(system: System, overrides: Mapping[str, Any] | None = None) -> dict[str, Array]:
    """The physical parameters of ``system`` as float64 scalars, with ``overrides`` (a mapping
    of some of its parameter names to values) applied; the ``p`` that ``step`` and
    ``solve_algebraic`` take.  Raises ``ValueError`` naming any unknown parameter."""
    p = dict(system.params)
    if overrides is not None:
        unknown = set(overrides) - set(p)
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)} for system {system.name!r}")
        p.update(overrides)
    return {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}


_params = params


# ----------------------------------------------------------------------------- algebraic states


def _newton_z(system: System, x: Array, u: Array, p: dict[str, Array], tol: float = 1e-14,
              max_iter: int = 100) -> Array:
    """Gradient-free safeguarded Newton solve of g(x, z, u) = 0 for z (n_alg,)."""
    lo = jnp.array([b[0] for b in system.z_bracket], jnp.float64)
    hi = jnp.array([b[1] for b in system.z_bracket], jnp.float64)
    g = lambda z: system.g(x, z, u, p)  # noqa: E731
    if system.z_guess is not None:
        z0 = jnp.clip(system.z_guess(x, None, u, p), lo, hi)
    else:
        z0 = 0.5 * (lo + hi)
    z0 = jnp.where(jnp.isfinite(z0), z0, 0.5 * (lo + hi))

    def body(state):
        z, lo_b, hi_b, _, it = state
        r = g(z)
        jac = jax.jacfwd(g)(z)
        if system.n_alg == 1:
            # Maintain a bracket (g is increasing in z for a well-posed index-1 problem at the
            # root; the sign of dg/dz decides which side moves) and bisect when Newton leaves it.
            inc = jac[0, 0] > 0
            pos = r > 0
            hi_b = jnp.where(pos == inc, z, hi_b)
            lo_b = jnp.where(pos == inc, lo_b, z)
            step = r / jac[0, 0]
            z_new = z - step
            outside = (z_new <= lo_b) | (z_new >= hi_b) | ~jnp.isfinite(z_new)
            z_new = jnp.where(outside, 0.5 * (lo_b + hi_b), z_new)
        else:
            step = jnp.linalg.solve(jac, r)
            z_new = jnp.clip(z - step, lo_b, hi_b)
        return z_new, lo_b, hi_b, jnp.max(jnp.abs(z_new - z)), it + 1

    def cond(state):
        _, _, _, delta, it = state
        return (delta > tol) & (it < max_iter)

    init = (z0, lo, hi, jnp.array(jnp.inf, jnp.float64), jnp.array(0))
    z, *_ = lax.while_loop(cond, body, init)
    return z


def solve_algebraic(system: System, x: Array, u: Array, p: dict[str, Array]) -> Array:
    """The algebraic state z (n_alg,) with g(x, z, u, p) = 0, differentiable in (x, u, p).

    The root is found without gradients, then one Newton step carries the exact first
    derivatives dz = -(dg/dz)^-1 (dg/dx dx + dg/du du + dg/dp dp).
    """
    if not system.is_dae:
        return jnp.zeros((0,), jnp.float64)
    sg = lax.stop_gradient
    z_star = sg(_newton_z(system, sg(x), sg(u), jax.tree_util.tree_map(sg, p)))
    r = system.g(x, z_star, u, p)
    jac = sg(jax.jacfwd(lambda z: system.g(sg(x), z, sg(u), jax.tree_util.tree_map(sg, p)))(z_star))
    return z_star - jnp.linalg.solve(jac, r)


def consistent(system: System, x0: Array, u: Array, *, params: Mapping[str, Any] | None = None
               ) -> Array:
    """``x0`` (nx,) with its algebraic states replaced by the solution of g = 0 at input ``u``.

    The analogue of MATLAB's ``decic``; for an ODE it returns ``x0`` unchanged.
    """
    fn = "consistent"
    x0 = _check_vector(x0, system.nx, "x0", fn)
    u = _check_vector(u, system.nu, "u", fn)
    if not system.is_dae:
        return x0
    p = _params(system, params)
    return _consistent_jit(system, x0, u, p)


def _consistent(system: System, x0: Array, u: Array, p: dict[str, Array]) -> Array:
    x, _ = system.split(x0)
    return jnp.concatenate([x, solve_algebraic(system, x, u, p)])


_consistent_jit = jax.jit(_consistent, static_argnums=0)


def vector_field(system: System, x: Array, u: Array, p: dict[str, Array]) -> Array:
    """dx/dt (n_diff,) of the differential states with the algebraic states eliminated."""
    return system.f(x, solve_algebraic(system, x, u, p), u, p)


# ----------------------------------------------------------------------------- integration


def _integrate(system: System, x: Array, u: Array, t: Array, p: dict[str, Array],
               integrator: Integrator) -> Array:
    finite = jnp.asarray(True)
    if not integrator.throw:
        # a non-finite start (after a failed earlier step) is integrated from the nominal point
        # and returned as NaN: the implicit stages' linear solver would raise on it
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u))
        x = jnp.where(finite, x, jnp.asarray(system.x_nominal[: system.n_diff], x.dtype))
        u = jnp.where(finite, u, jnp.asarray(system.u_nominal, u.dtype))
    if integrator.solver == "rk4":
        x_t = _rk4(system, x, u, t, p, integrator.fixed_steps)
        if integrator.throw:
            return x_t
        return jnp.where(finite & jnp.all(jnp.isfinite(x_t)), x_t, jnp.nan)
    if integrator.fixed_steps > 0:
        root = optx.Newton(rtol=integrator.rtol, atol=integrator.atol)
        solver = _SOLVERS[integrator.solver](root_finder=root)
    elif integrator.solver in _ADAPTIVE_EXPLICIT:
        solver = _ADAPTIVE_EXPLICIT[integrator.solver]()
    else:
        solver = _SOLVERS[integrator.solver]()
    # t = 0 would give a zero step: integrate over a dummy unit interval with the vector field
    # scaled by zero instead of branching, so the function stays branch-free under vmap.
    zero = t <= 0.0
    t_eff = jnp.where(zero, 1.0, t)
    if integrator.fixed_steps > 0:
        controller = diffrax.ConstantStepSize()
        dt0 = t_eff / integrator.fixed_steps
        max_steps = integrator.fixed_steps
    else:
        controller = diffrax.PIDController(
            rtol=integrator.rtol, atol=integrator.atol,
            dtmax=t_eff * integrator.max_step_fraction,
        )
        dt0 = None
        max_steps = integrator.max_steps
    scale = jnp.where(zero, 0.0, 1.0)
    term = diffrax.ODETerm(
        lambda s, y, args: scale * vector_field(system, y, args[0], args[1])
    )
    # fixed steps: DirectAdjoint supports forward mode too (the Gauss-Newton MPC uses jvp)
    adjoint = (diffrax.DirectAdjoint() if integrator.fixed_steps > 0
               else diffrax.RecursiveCheckpointAdjoint())
    sol = diffrax.diffeqsolve(
        term, solver, t0=0.0, t1=t_eff, dt0=dt0, y0=x, args=(u, p),
        stepsize_controller=controller, max_steps=max_steps,
        saveat=diffrax.SaveAt(t1=True), adjoint=adjoint, throw=integrator.throw,
    )
    if integrator.throw:
        return sol.ys[-1]
    return jnp.where(finite & (sol.result == diffrax.RESULTS.successful), sol.ys[-1], jnp.nan)


def _rk4(system: System, x: Array, u: Array, t: Array, p: dict[str, Array], n: int) -> Array:
    """Classical RK4 over [0, t] in n equal steps (algebraic states eliminated at every
    stage)."""
    h = t / n

    def f(y):
        return vector_field(system, y, u, p)

    def body(y, _):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), None

    y, _ = lax.scan(body, x, None, length=n)
    return y


def simulate(system: System, x0: Array, u: Array, t: Array, *,
             integrator: Integrator = ACCURATE, params: Mapping[str, Any] | None = None) -> Array:
    """True state (nx,) at time ``t`` (>= 0, in ``system.time_unit``) from ``x0`` under constant ``u``.

    For a DAE, the algebraic part of ``x0`` is ignored (the initial state is made consistent
    with ``u``) and the returned algebraic states are consistent with ``u`` at time ``t``.

    Args:
        system: the system.
        x0: (nx,) initial state.
        u: (nu,) input held over [0, t].
        t: scalar time.
        integrator: solver settings; ``ACCURATE`` by default.
        params: optional overrides of ``system.params`` (differentiable).
    """
    fn = "simulate"
    x0 = _check_vector(x0, system.nx, "x0", fn)
    u = _check_vector(u, system.nu, "u", fn)
    t = _check_time(t, fn)
    _check_integrator(integrator, fn)
    p = _params(system, params)
    return _step_jit(system, x0, u, t, p, integrator)


def step(system: System, x0: Array, u: Array, t: Array, p: dict[str, Array],
         integrator: Integrator = ACCURATE) -> Array:
    """``simulate`` without its checks, for traced code: the state (nx,) at time ``t`` from
    ``x0`` (nx,) under ``u`` (nu,), with the full parameter dict ``p`` (``params(system)``).
    Pure; jit with ``system`` and ``integrator`` static."""
    x, _ = system.split(x0)
    x_t = _integrate(system, x, u, t, p, integrator)
    if not system.is_dae:
        return x_t
    return jnp.concatenate([x_t, solve_algebraic(system, x_t, u, p)])


def sample_step(system: System, integrator: Integrator = ACCURATE
                ) -> Callable[[Array, Array, Mapping[str, Array]], Array]:
    """The plant's sampling step ``(x, u, p) -> x_next``: ``step`` over one ``system.dt``
    with the parameters ``p`` ({name: value}, a subset) over the system's own; pure, for
    jit and vmap (``p`` may change from step to step: a disturbance)."""
    nominal = params(system, None)
    dt = jnp.asarray(system.dt)
    return lambda x, u, p: step(system, x, u, dt, {**nominal, **p}, integrator)


def rollout(system: System, x0: Array, us: Array, *, integrator: Integrator = ACCURATE,
            params: Mapping[str, Any] | None = None) -> Array:
    """States (N, nx) at the end of each of N sampling steps of length ``system.dt``.

    ``us`` (N, nu) holds the input applied over each step (piecewise constant).
    """
    fn = "rollout"
    x0 = _check_vector(x0, system.nx, "x0", fn)
    us = us if isinstance(us, jax.Array) else jnp.asarray(us)
    if us.ndim != 2 or us.shape[1] != system.nu or us.shape[0] < 1:
        raise ValueError(f"{fn}: us must have shape (N, {system.nu}) with N >= 1, got {us.shape}")
    if _is_concrete(us) and not np.all(np.isfinite(np.asarray(us))):
        raise ValueError(f"{fn}: us must be finite")
    us = jnp.asarray(us, jnp.float64)
    _check_integrator(integrator, fn)
    p = _params(system, params)
    return _rollout_jit(system, x0, us, p, integrator)


def _rollout(system: System, x0: Array, us: Array, p: dict[str, Array], integrator: Integrator
             ) -> Array:
    dt = jnp.float64(system.dt)

    def body(x, u):
        x_next = step(system, x, u, dt, p, integrator)
        return x_next, x_next

    _, xs = lax.scan(body, x0, us)
    return xs


_step_jit = jax.jit(step, static_argnums=(0, 5))
_rollout_jit = jax.jit(_rollout, static_argnums=(0, 4))


__all__ = [
    "ACCURATE",
    "ADAPTIVE",
    "Integrator",
    "consistent",
    "params",
    "rollout",
    "sample_step",
    "simulate",
    "solve_algebraic",
    "step",
    "vector_field",
]
