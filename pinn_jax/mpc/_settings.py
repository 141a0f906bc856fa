"""The MPC's static settings (``MPCSettings``), their check, and the state limits they set."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from pinn_jax._types import Array
from pinn_jax.systems.base import System

Predictor = Callable[[Array, Array], Array]
DomainFn = Callable[[Array, Array], Array]
SOLVERS = ("lbfgsb", "pgd", "gn")
MULTISTART = ("always", "on_bounds")
MODES = ("converged", "rti")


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
    x_min: tuple[float, ...] = ()
    x_max: tuple[float, ...] = ()
    x_scale: tuple[float, ...] = ()
    state_penalty: float = 1e4
    state_penalty_width: float = 1e-3
    mode: str = "converged"
    rti_iterations: int = 4
    rti_damping: float = 0.1
    rti_tol: float = 0.05
    jacobian: str = "auto"


def _fail(key: str, value: Any, why: str) -> None:
    raise ValueError(f"config mpc.{key}={value!r}: {why}")


def _shown(v: tuple[float, ...]) -> list[float | None]:
    """A bound tuple as the config writes it (None for no bound)."""
    return [None if np.isinf(b) else b for b in v]


def validate(s: MPCSettings, system: System) -> None:
    """Reject meaningless settings for ``system`` with a ``ValueError`` naming the ``mpc.``
    key and the bad value."""
    if s.P < 1:
        _fail("P", s.P, "must be >= 1")
    if not 1 <= s.M <= s.P:
        _fail("M", s.M, f"must satisfy 1 <= M <= P (P={s.P})")
    if (len(s.alpha) != system.nx or any(a < 0 for a in s.alpha)
            or not any(a > 0 for a in s.alpha)):
        _fail("alpha", list(s.alpha), f"needs {system.nx} weights >= 0, at least one > 0")
    if len(s.beta) != system.nu or any(b < 0 for b in s.beta):
        _fail("beta", list(s.beta), f"needs {system.nu} weights >= 0")
    if s.solver not in SOLVERS:
        _fail("solver", s.solver, f"must be one of {SOLVERS}")
    if s.maxiter < 1:
        _fail("maxiter", s.maxiter, "must be >= 1")
    if not s.tol > 0:
        _fail("tol", s.tol, "must be > 0")
    if s.starts < 1:
        _fail("starts", s.starts, "must be >= 1")
    if not 1 <= s.polish <= s.starts:
        _fail("polish", s.polish, f"must satisfy 1 <= polish <= starts (starts={s.starts})")
    if s.trust_region < 0:
        _fail("trust_region", s.trust_region, "must be >= 0")
    if s.multistart not in MULTISTART:
        _fail("multistart", s.multistart, f"must be one of {MULTISTART}")
    if not 0.0 < s.offset_filter <= 1.0:
        _fail("offset_filter", s.offset_filter, "must be in (0, 1]")
    _validate_state_limits(s, system)
    if s.mode not in MODES:
        _fail("mode", s.mode, f"must be one of {MODES}")
    if s.rti_iterations < 1:
        _fail("rti_iterations", s.rti_iterations, "must be >= 1")
    if not s.rti_damping >= 0:
        _fail("rti_damping", s.rti_damping, "must be >= 0")
    if not s.rti_tol > 0:
        _fail("rti_tol", s.rti_tol, "must be > 0")
    if s.jacobian not in ("auto", "forward", "reverse"):
        _fail("jacobian", s.jacobian, "must be auto, forward or reverse")
    if s.mode == "rti" and s.solver != "gn":
        _fail("mode", s.mode, f"rti needs solver=gn (got solver={s.solver!r})")


def _validate_state_limits(s: MPCSettings, system: System) -> None:
    """The checks of ``x_min``, ``x_max``, ``x_scale`` and the state penalty."""
    for key in ("x_min", "x_max", "x_scale"):
        v = getattr(s, key)
        if v and len(v) != system.nx:
            _fail(key, _shown(v), f"needs one entry per state ({system.nx}: "
                  f"{', '.join(system.state_names)}), None for no bound")
        if any(np.isnan(b) for b in v):
            _fail(key, _shown(v), "entries must be numbers (or None for no bound)")
    if s.x_scale and any(not (c > 0 and np.isfinite(c)) for c in s.x_scale):
        _fail("x_scale", list(s.x_scale), "must be finite and > 0")
    lo, hi = state_bounds(s, system.nx)[:2]
    both = np.isfinite(lo) & np.isfinite(hi)
    if np.any(both & (lo >= hi)):
        i = int(np.flatnonzero(both & (lo >= hi))[0])
        _fail("x_min", _shown(s.x_min), f"x_min >= x_max for {system.state_names[i]} "
              f"({lo[i]} >= {hi[i]}, x_max={_shown(s.x_max)})")
    if not (s.state_penalty >= 0 and np.isfinite(s.state_penalty)):
        _fail("state_penalty", s.state_penalty, "must be finite and >= 0 (0: limits are "
              "reported, not enforced)")
    if not s.state_penalty_width > 0:
        _fail("state_penalty_width", s.state_penalty_width, "must be > 0")


def state_bounds(s: MPCSettings, nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_min, x_max, scale) as (nx,) arrays: -inf / +inf where a state has no bound; the
    excess over a bound is measured in units of ``scale`` (the state's range)."""
    lo = np.asarray(s.x_min, float) if s.x_min else np.full(nx, -np.inf)
    hi = np.asarray(s.x_max, float) if s.x_max else np.full(nx, np.inf)
    sc = np.asarray(s.x_scale, float) if s.x_scale else np.ones(nx)
    return lo, hi, sc


def has_state_bounds(s: MPCSettings, nx: int) -> bool:
    """True when some state has a lower or an upper limit."""
    lo, hi, _ = state_bounds(s, nx)
    return bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))


def state_excess(xs: Array, s: MPCSettings) -> Array:
    """How far the states xs (..., nx) lie outside [x_min, x_max], in state units, per state
    (0 inside or without a bound)."""
    lo_b, hi_b, _ = state_bounds(s, xs.shape[-1])
    has_lo, has_hi = jnp.asarray(np.isfinite(lo_b)), jnp.asarray(np.isfinite(hi_b))
    lo = jnp.asarray(np.where(np.isfinite(lo_b), lo_b, 0.0), xs.dtype)
    hi = jnp.asarray(np.where(np.isfinite(hi_b), hi_b, 0.0), xs.dtype)
    over = jnp.where(has_hi, xs - hi, 0.0)
    under = jnp.where(has_lo, lo - xs, 0.0)
    return jnp.maximum(jnp.maximum(over, under), 0.0)
