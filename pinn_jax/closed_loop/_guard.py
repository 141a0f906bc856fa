"""The guard of a PINN-MPC: each sample the error bound of the planned horizon
(``pinn_jax.certify``) is checked against a tolerance, and above it that sample is solved on
an error-controlled true model instead, warm-started from the PINN's plan.

The decision is part of the one control policy (``guard_decision``, NumPy and JAX alike):
a sample fires when the bound of its PINN plan exceeds the tolerance (or is not finite, or
the PINN solve was rejected); it and the next ``hysteresis`` samples run on the fallback, and
the PINN is used again after ``hysteresis`` samples in a row under the tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import certify, mpc
from pinn_jax._types import Array
from pinn_jax.closed_loop._controllers import TRUE_INTEGRATORS, Controller, true_controller_on
from pinn_jax.closed_loop._policy import namespace
from pinn_jax.systems.base import System

FALLBACKS = {
    "accurate": TRUE_INTEGRATORS["accurate"],
    "stiff": TRUE_INTEGRATORS["stiff"],
}
"""The fallback predictors, both error-controlled and valid across the box: ``accurate``
(the reference, adaptive Dopri8 at rtol 1e-10) and ``stiff`` (adaptive Kvaerno5 at rtol
1e-8, implicit, for plants too stiff for an explicit method); failures give NaN states."""


class GuardSettings(NamedTuple):
    """``mpc.guard``: ``enabled``; ``tolerance``, the largest admissible bound per state as a
    fraction of its box range (one value for every state, or one per state); ``steps``, the
    horizon steps checked (0: all P); ``fallback``, a name of ``FALLBACKS``; ``hysteresis``,
    the samples under tolerance after a trigger before the PINN is used again."""

    enabled: bool = True
    tolerance: tuple[float, ...] = (0.01,)
    steps: int = 0
    fallback: str = "accurate"
    hysteresis: int = 3


def _fail(key: str, value: Any, why: str) -> None:
    raise ValueError(f"config mpc.guard.{key}={value!r}: {why}")


def _integer(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def validate(g: GuardSettings, system: System, P: int) -> None:
    """``ValueError`` naming the ``mpc.guard`` key and its bad value."""
    tol = list(np.atleast_1d(np.asarray(g.tolerance, dtype=object)))
    if len(tol) not in (1, system.nx) or not all(
            isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t > 0
            for t in tol):
        _fail("tolerance", g.tolerance, f"needs one number > 0 or one per state ({system.nx}: "
              f"{', '.join(system.state_names)}), fractions of each state's range")
    if not (_integer(g.steps) and 0 <= g.steps <= P):
        _fail("steps", g.steps, f"must be an integer in [0, P={P}] (0: the whole horizon)")
    if g.fallback not in FALLBACKS:
        _fail("fallback", g.fallback, f"must be one of {sorted(FALLBACKS)} (error-controlled)")
    if not (_integer(g.hysteresis) and g.hysteresis >= 0):
        _fail("hysteresis", g.hysteresis, "must be an integer >= 0")


class Guard(NamedTuple):
    """A guard ready to run: its settings, ``check(x, plan, x_pred) -> (ratio, B)`` (ratio:
    the largest bound over tolerance on the checked steps, B (steps, nx) the bound in state
    units; unjitted, for a loop to fuse into its MPC step), ``bound``, the same jitted, and
    the fallback controller."""

    settings: GuardSettings
    bound: Callable[[Array, Array, Array], tuple[Array, Array]]
    fallback: Controller
    check: Callable[[Array, Array, Array], tuple[Array, Array]]


def tolerance(g: GuardSettings, system: System) -> np.ndarray:
    """The tolerance per state (nx,) in state units."""
    return np.broadcast_to(np.asarray(g.tolerance, np.float64), (system.nx,)) * (
        system.x_hi - system.x_lo)


def bound_ratio(model: Any, s: mpc.MPCSettings, g: GuardSettings
                ) -> Callable[[Array, Array, Array], tuple[Array, Array]]:
    """The guard's check of one plan, unjitted: the bound of the first ``steps`` predicted
    states from x (nx,) under the plan (M, nu) (its predictions x_pred (P, nx)) over the
    tolerance, maximised over steps and states, and the bound itself."""
    system = model.system
    n = g.steps or s.P
    tol = jnp.asarray(tolerance(g, system))
    settings = model.bound_settings

    def ratio(x, plan, x_pred):
        us = mpc.horizon_inputs(plan, s.P)[:n]
        B = certify.horizon_bound(model, x, us, settings, xs=x_pred[:n])
        r = jnp.max(B / tol)
        return jnp.where(jnp.isfinite(r), r, jnp.inf), B

    return ratio


def make_guard(model: Any, s: mpc.MPCSettings, g: GuardSettings) -> Guard:
    """The guard of the PINN ``model`` under the MPC settings ``s``: its bound check and the
    true model on ``FALLBACKS[g.fallback]`` as the fallback."""
    validate(g, model.system, s.P)
    fb = true_controller_on(model.system, FALLBACKS[g.fallback], f"true[{g.fallback}]")
    check = bound_ratio(model, s, g)
    return Guard(g, jax.jit(check), fb, check)


def guard_decision(ratio: Array, calm: Array, hysteresis: int) -> tuple[Array, Array]:
    """Whether a sample runs on the fallback, and the new count of samples in a row under
    the tolerance: a ratio above 1 (or not finite) fires and resets the count to 0; the
    fallback runs while the count is at most ``hysteresis``.  Start the count at
    ``hysteresis + 1``.  Any leading axes."""
    xp = namespace(ratio, calm)
    fire = ~(xp.asarray(ratio) <= 1.0)
    calm = xp.where(fire, 0, xp.asarray(calm) + 1)
    return calm <= hysteresis, calm


def lower_objective(a: Any, b: Any) -> Any:
    """Of two solves of the same problem (``mpc.StepOutput``, leading axes (...)), the one with
    the lower objective, per problem: ``b`` where its value is below ``a``'s or ``a``'s is not
    finite while ``b``'s is, else ``a``."""
    xp = namespace(a.value, b.value)
    pick = (b.value < a.value) | (~xp.isfinite(a.value) & xp.isfinite(b.value))
    return type(a)(*(xp.where(xp.reshape(pick, pick.shape + (1,) * (xp.ndim(u) - pick.ndim)), v, u)
                     for u, v in zip(a, b, strict=True)))


__all__ = ["FALLBACKS", "Guard", "GuardSettings", "bound_ratio", "guard_decision",
           "lower_objective", "make_guard", "tolerance", "validate"]
