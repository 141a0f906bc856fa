"""The ``System`` type: an ODE or a semi-explicit index-1 DAE with its operating box.

A system with ``n_diff`` differential states ``x`` and ``n_alg`` algebraic states ``z``
(stacked as ``X = concat(x, z)``, differential first) and inputs ``u`` obeys

    dx/dt = f(x, z, u, p)        (n_diff,)
        0 = g(x, z, u, p)        (n_alg,)  (scaled to O(1); absent for an ODE)

with ``p`` a dict of parameters.  ``f`` and ``g`` are pure JAX functions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from pinn_jax._types import Array

RHS = Callable[[Array, Array, Array, Mapping[str, Array]], Array]


def _frozen(a: Any, name: str, n: int | None = None) -> np.ndarray:
    arr = np.array(a, dtype=np.float64).reshape(-1)
    if n is not None and arr.shape != (n,):
        raise ValueError(f"System field {name!r} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"System field {name!r} must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def _physical(phys_lo: np.ndarray | None, phys_hi: np.ndarray | None, lo: np.ndarray,
              hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The physical range: (phys_lo, phys_hi) when given, else [lo, hi] widened by a quarter of
    its span on each side."""
    if phys_lo is not None:
        return phys_lo, phys_hi
    span = hi - lo
    return lo - 0.25 * span, hi + 0.25 * span


@dataclasses.dataclass(frozen=True, eq=False)
class System:
    """A process model with its training/MPC box (hashable by identity, so usable as a
    static argument of ``jax.jit``).

    Attributes:
        name: short name (used in file names and figure titles).
        state_names, state_units: per state of ``X = concat(x, z)``, shape (nx,).
        input_names, input_units: per input, shape (nu,).
        n_diff: number of differential states (they come first in ``X``).
        f: ``f(x, z, u, p) -> dx/dt``, shape (n_diff,), in state units per ``time_unit``.
        g: ``g(x, z, u, p) -> residual``, shape (nx - n_diff,), dimensionless; ``None`` for an ODE.
        params: model parameters (tables S1/S2).
        x_lo, x_hi: state box (nx,), table S3.
        u_lo, u_hi, du_max: input bounds and max move per sampling step (nu,), table S3.
        dt: sampling time; t_max: the PINN's time range within one step (>= dt).
        x_nominal, u_nominal: nominal operating point (nx,), (nu,).
        noise_std: std of the Gaussian measurement noise on every state (nx,).
        z_bracket: (lo, hi) bracket containing the algebraic root for any (x, u) in the box
            (DAE only; one entry per algebraic state).
        z_guess: optional ``z_guess(x, None, u, p) -> z0`` (n_alg,), a cheap starting point for the
            Newton solve of ``g = 0`` (DAE only).
        time_unit: "min" or "s".
        description: one line on the plant.
        error_scale: per-state divisor of the accuracy figures (nx,); ``None``: the box range
            ``x_hi - x_lo``.
        u_phys_lo, u_phys_hi: the physical range of the inputs (nu,), which the extrapolation
            tests stay within (``None``: a quarter of the input range beyond each bound).
        x_phys_lo, x_phys_hi: the physical range of the states (nx,), which measured data must
            stay within (``None``: a quarter of the box range beyond each side of the box).
        plot_hints: optional figure settings; for a DAE ``dae_starts`` (differential-state
            starts, each (n_diff,)), ``dae_inputs`` (inputs, each (nu,)) and ``dae_step`` (the
            input step of the step-response figure, (nu,)).
        source: how ``pinn_jax.systems.get`` finds the system again (a registered name or
            ``module:function``); set by ``get``, empty for a System built by hand.
    """

    name: str
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    n_diff: int
    f: RHS
    g: RHS | None
    params: Mapping[str, float]
    x_lo: np.ndarray
    x_hi: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    du_max: np.ndarray
    dt: float
    t_max: float
    x_nominal: np.ndarray
    u_nominal: np.ndarray
    noise_std: np.ndarray
    z_bracket: tuple[tuple[float, float], ...] = ()
    z_guess: RHS | None = None
    time_unit: str = "s"
    description: str = ""
    error_scale: np.ndarray | None = None
    u_phys_lo: np.ndarray | None = None
    u_phys_hi: np.ndarray | None = None
    x_phys_lo: np.ndarray | None = None
    x_phys_hi: np.ndarray | None = None
    plot_hints: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        nx, nu = len(self.state_names), len(self.input_names)
        if len(self.state_units) != nx or len(self.input_units) != nu:
            raise ValueError(f"System {self.name!r}: names and units must have the same length")
        if not 1 <= self.n_diff <= nx:
            raise ValueError(f"System {self.name!r}: n_diff={self.n_diff} not in [1, {nx}]")
        if (self.g is None) != (self.n_diff == nx):
            raise ValueError(
                f"System {self.name!r}: g must be given exactly when there are algebraic states"
            )
        if len(self.z_bracket) != nx - self.n_diff:
            raise ValueError(f"System {self.name!r}: z_bracket needs one (lo, hi) per algebraic state")
        for fld, n in (
            ("x_lo", nx), ("x_hi", nx), ("x_nominal", nx), ("noise_std", nx),
            ("u_lo", nu), ("u_hi", nu), ("du_max", nu), ("u_nominal", nu),
        ):
            object.__setattr__(self, fld, _frozen(getattr(self, fld), fld, n))
        for lo, hi in (("x_lo", "x_hi"), ("u_lo", "u_hi")):
            a, b = getattr(self, lo), getattr(self, hi)
            if np.any(a >= b):
                raise ValueError(f"System {self.name!r}: {lo}={a.tolist()} must be < {hi}={b.tolist()}")
        if np.any(self.du_max <= 0):
            raise ValueError(f"System {self.name!r}: du_max={self.du_max.tolist()} must be > 0")
        if np.any(self.noise_std < 0):
            raise ValueError(f"System {self.name!r}: noise_std={self.noise_std.tolist()} must be >= 0")
        if not (self.dt > 0 and self.t_max >= self.dt):
            raise ValueError(f"System {self.name!r}: need 0 < dt={self.dt} <= t_max={self.t_max}")
        for fld, n in (("error_scale", nx), ("u_phys_lo", nu), ("u_phys_hi", nu),
                       ("x_phys_lo", nx), ("x_phys_hi", nx)):
            if getattr(self, fld) is not None:
                object.__setattr__(self, fld, _frozen(getattr(self, fld), fld, n))
        if self.error_scale is not None and np.any(self.error_scale <= 0):
            raise ValueError(f"System {self.name!r}: error_scale={self.error_scale.tolist()} must "
                             "be > 0")
        self._check_physical("u_phys", "input range", "bounds", self.u_lo, self.u_hi)
        self._check_physical("x_phys", "state range", "box", self.x_lo, self.x_hi)
        if self.time_unit not in ("s", "min", "h"):
            raise ValueError(f"System {self.name!r}: time_unit={self.time_unit!r} must be s, min or h")
        object.__setattr__(self, "params", dict(self.params))
        object.__setattr__(self, "plot_hints", dict(self.plot_hints))

    def _check_physical(self, key: str, what: str, inner: str, a: np.ndarray, b: np.ndarray
                        ) -> None:
        """``<key>_lo`` and ``<key>_hi`` given together, containing [a, b] (the ``inner``
        range: the input bounds or the state box) when given."""
        lo, hi = getattr(self, f"{key}_lo"), getattr(self, f"{key}_hi")
        if (lo is None) != (hi is None):
            raise ValueError(f"System {self.name!r}: give both {key}_lo and {key}_hi, or neither")
        if lo is not None and (np.any(lo > a) or np.any(hi < b)):
            raise ValueError(f"System {self.name!r}: the physical {what} [{lo.tolist()}, "
                             f"{hi.tolist()}] must contain the {inner} [{a.tolist()}, "
                             f"{b.tolist()}]")

    @property
    def nx(self) -> int:
        """Number of states (differential plus algebraic)."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of manipulated inputs."""
        return len(self.input_names)

    @property
    def n_alg(self) -> int:
        """Number of algebraic states."""
        return self.nx - self.n_diff

    @property
    def is_dae(self) -> bool:
        return self.n_alg > 0

    @property
    def accuracy_scale(self) -> np.ndarray:
        """Per-state divisor of accuracy figures (nx,): ``error_scale`` or the box range."""
        return self.x_hi - self.x_lo if self.error_scale is None else self.error_scale

    @property
    def physical_input_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (nu,) the inputs can physically take (``u_phys_*`` or a quarter range out)."""
        return _physical(self.u_phys_lo, self.u_phys_hi, self.u_lo, self.u_hi)

    @property
    def physical_state_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (nx,) the states can physically take (``x_phys_*`` or a quarter range out)."""
        return _physical(self.x_phys_lo, self.x_phys_hi, self.x_lo, self.x_hi)

    @property
    def seconds_per_time_unit(self) -> float:
        return {"s": 1.0, "min": 60.0, "h": 3600.0}[self.time_unit]

    def split(self, X: Array) -> tuple[Array, Array]:
        """Split ``X`` (..., nx) into differential (..., n_diff) and algebraic (..., n_alg) parts."""
        return X[..., : self.n_diff], X[..., self.n_diff :]

    def __repr__(self) -> str:
        kind = "DAE" if self.is_dae else "ODE"
        return (
            f"System({self.name!r}, {kind}, states={self.state_names}, inputs={self.input_names}, "
            f"dt={self.dt} {self.time_unit})"
        )
