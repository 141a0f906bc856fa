"""Error bounds of a PINN's predictions from its own physics residual, and their calibration.

For a prediction x̂(s), s in [0, t], from the start state x_k under a constant input u, the
residual of the equations along it, r(s) = dx̂/ds - f(x̂(s), u), drives its error
e(s) = x̂(s) - x(s) (x the true solution, e(0) = 0 by the hard initial condition):

    de/ds = f(x̂, u) - f(x, u) + r(s) = J(s) e + r(s) + O(|e|^2),   J = df/dx at x̂(s),

so to first order e(t) = ∫ Φ(t, s) r(s) ds with Φ the transition matrix of J along the
prediction, and per state

    |e_i(t)| <= b_i(t) = ∫ sum_j |Φ_ij(t, s)| |r_j(s)| ds.                     (linearised)

The integral is taken by the midpoint rule at ``points`` points of [0, t], Φ as the product
of the matrix exponentials of J over the half-intervals.  ``method="comparison"`` instead
solves the componentwise comparison system b' = M b + |r| with M the Metzler majorant of J
(M_ii = J_ii, M_ij = |J_ij|), b(0) = 0: a rigorous bound wherever M majorises the Jacobian
along the whole segment between x̂ and x, but, on strongly coupled plants, orders of
magnitude looser.

For a DAE the differential states use the reduced field f(x, z*(x, u), u) (z* the root of
g = 0, as in the reference integration); the algebraic states are bounded by the distance of
the predicted ẑ to the root z*(x̂(t), u) of the algebraic equation at the predicted
differential state, solved by Newton, plus the propagated |dz*/dx| b_x.

Over a rollout x̂_{k+1} = N(x̂_k, u_k) the error obeys e_{k+1} = l_k + Φ_k e_k + O(|e|^2),
with l_k the one-step error from x̂_k (bounded by b_k above) and Φ_k the sensitivity of the
step along the prediction (the transition matrix over the step, from the same scan), so

    |e_n| <= B_n = sum_{k < n} |Φ_{n-1} ... Φ_{k+1}| b_k.

When is it rigorous?  The linearised bound is exact to first order in the error: for a
linear plant with the residual integrated exactly it is a bound.  For a nonlinear plant it
rests on the linearisation about the prediction, on the midpoint quadrature of the residual
and on the predictor's sensitivity standing in for the plant's.  These are local estimates,
so the bound is calibrated: a factor c from a held-out set (split conformal prediction,
drawn from the evaluation seed, never by training) scales every local bound so that at
least 1 - alpha of the held-out samples are covered; ``calibrate`` computes it and the
model directory records it in ``model.json`` (``"bound"``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax._types import Array

METHODS = ("linearised", "comparison")


class BoundSettings(NamedTuple):
    """How a bound is computed: ``points`` midpoint quadrature points per step, ``method``
    (``"linearised"`` or ``"comparison"``), and the calibration ``factor`` that multiplies
    every local bound (1: uncalibrated)."""

    points: int = 8
    method: str = "linearised"
    factor: float = 1.0


DEFAULT = BoundSettings()
"""The default settings (8 points, linearised, uncalibrated)."""


def validate(settings: BoundSettings) -> None:
    """``ValueError`` naming a bad bound setting."""
    if not (isinstance(settings.points, int) and settings.points >= 1):
        raise ValueError(f"bound points={settings.points!r}: must be an integer >= 1")
    if settings.method not in METHODS:
        raise ValueError(f"bound method={settings.method!r}: must be one of {METHODS}")
    if not (math.isfinite(settings.factor) and settings.factor > 0):
        raise ValueError(f"bound factor={settings.factor!r}: must be finite and > 0")


def settings_of(record: Mapping[str, Any]) -> BoundSettings:
    """The ``BoundSettings`` of a ``model.json`` ``"bound"`` record (``record``), checked
    (``ValueError`` naming the bad entry)."""
    if not isinstance(record, Mapping) or not {"points", "method", "factor"} <= set(record):
        raise ValueError(f"bound record {record!r}: needs points, method and factor")
    points, method, factor = record["points"], record["method"], record["factor"]
    if not isinstance(factor, (int, float)) or isinstance(factor, bool):
        raise ValueError(f"bound factor={factor!r}: must be finite and > 0")
    s = BoundSettings(points, method, float(factor))
    validate(s)
    return s


_NEWTON = 2
_TAYLOR = 8
_SQUARINGS = 16


def _solve(A: Array, b: Array) -> Array:
    """A^{-1} b for a small square A (n, n) and b (n,) or (n, m); a division when n = 1."""
    if A.shape[-1] == 1:
        return b / A[0, 0]
    return jnp.linalg.solve(A, b)


def _reduced(system: Any, p: Mapping[str, Array], x: Array, z: Array, u: Array
             ) -> tuple[Array, Array, Array, Array]:
    """At one point: the reduced rate f(x, z*(x, u), u) (n_diff,), its Jacobian in x (n_diff,
    n_diff), z* (n_alg,) and dz*/dx (n_alg, n_diff); z* by ``_NEWTON`` Newton steps on g from
    the guess ``z`` (the PINN's algebraic prediction, already close to the root).  ODE: z is
    empty."""
    if not system.is_dae:
        return (system.f(x, z, u, p), jax.jacfwd(lambda a: system.f(a, z, u, p))(x), z,
                jnp.zeros((0, x.shape[0]), x.dtype))

    def newton(zk, _):
        g = system.g(x, zk, u, p)
        return zk - _solve(jax.jacfwd(lambda c: system.g(x, c, u, p))(zk), g), None

    z_star, _ = jax.lax.scan(newton, z, None, length=_NEWTON, unroll=True)
    fx, fz = jax.jacfwd(lambda a, c: system.f(a, c, u, p), argnums=(0, 1))(x, z_star)
    gx, gz = jax.jacfwd(lambda a, c: system.g(a, c, u, p), argnums=(0, 1))(x, z_star)
    dz = -_solve(gz, gx)
    return system.f(x, z_star, u, p), fx + fz @ dz, z_star, dz


def expm(A: Array) -> Array:
    """exp(A) for a small square A: Taylor of degree ``_TAYLOR`` on A / 2^s, s from the
    1-norm (at most ``_SQUARINGS``), squared back s times; branch-free, so cheap under vmap
    (``jax.scipy.linalg.expm`` evaluates every Pade order there)."""
    n = A.shape[-1]
    if n == 1:
        return jnp.exp(A)
    norm = jnp.max(jnp.sum(jnp.abs(A), axis=-2))
    sq = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300))) + 1, 0, _SQUARINGS)
    B = A / 2.0**sq
    eye = jnp.eye(n, dtype=A.dtype)
    E = eye
    for k in range(_TAYLOR, 0, -1):
        E = eye + (B @ E) / k
    for i in range(_SQUARINGS):
        E = jnp.where(i < sq, E @ E, E)
    return E


def _linearised(J: Array, r: Array, h: Array) -> tuple[Array, Array]:
    """sum_k |Φ(t, s_k)| |r_k| h with Φ the product of exp(J_k h) over the later intervals
    and the half interval after s_k, and Φ(t, 0) (signed); J (n, nd, nd), r (n, nd) at the
    midpoints."""
    nd = J.shape[-1]
    half = jax.vmap(lambda a: expm(a * (0.5 * h)))(J)

    def body(G, er):
        e, rk = er
        Gk = G @ e
        return Gk @ e, jnp.abs(Gk) @ rk

    phi, terms = jax.lax.scan(body, jnp.eye(nd, dtype=J.dtype), (half[::-1], r[::-1]))
    return h * jnp.sum(terms, axis=0), phi


def _comparison(J: Array, r: Array, h: Array) -> tuple[Array, Array]:
    """The comparison system b' = M b + |r|, b(0) = 0, over piecewise-constant M (the
    Metzler majorant of J) and |r|, exact per interval (augmented matrix exponential); and
    its transition matrix over [0, t] (nonnegative)."""
    nd = J.shape[-1]
    M = jnp.where(jnp.eye(nd, dtype=bool), J, jnp.abs(J))

    def body(c, mr):
        b, G = c
        Mk, rk = mr
        A = jnp.zeros((nd + 1, nd + 1), J.dtype).at[:nd, :nd].set(Mk * h).at[:nd, nd].set(rk * h)
        E = expm(A)
        return (E[:nd, :nd] @ b + E[:nd, nd], E[:nd, :nd] @ G), None

    (b, G), _ = jax.lax.scan(body, (jnp.zeros(nd, J.dtype), jnp.eye(nd, dtype=J.dtype)), (M, r))
    return b, G


class _Local(NamedTuple):
    """One step's bound parts: the differential bound (n_diff,), the transition Φ(t, 0)
    (n_diff, n_diff) that carries an earlier error over the step, the algebraic
    states' own part |ẑ - z*(x̂(t))| (n_alg,) and |dz*/dx| (n_alg, n_diff) at x̂(t)."""

    b: Array
    growth: Array
    alg: Array
    dz: Array


def _local(model: Any, x0: Array, u: Array, t: Array, settings: BoundSettings) -> _Local:
    system = model.system
    nd, n = system.n_diff, int(settings.points)
    x0, u, t = (jnp.asarray(a, jnp.float64) for a in (x0, u, t))
    p = reference.params(system)
    h = t / n
    s = (jnp.arange(n, dtype=jnp.float64) + 0.5) * h

    def pred(tt):
        return model.predict(x0, u, tt).astype(jnp.float64)

    if system.is_dae:  # the end point too, for the algebraic states
        s = jnp.concatenate([s, t[None]])
    X, dX = jax.jvp(pred, (s,), (jnp.ones_like(s),))
    rate, J, z_star, dz = jax.vmap(lambda a, c: _reduced(system, p, a, c, u))(
        X[:, :nd], X[:, nd:])
    r = jnp.abs(dX[:, :nd] - rate)[:n]
    b, growth = (_linearised if settings.method == "linearised" else _comparison)(J[:n], r, h)
    b = settings.factor * b
    if not system.is_dae:
        return _Local(b, growth, jnp.zeros(0), jnp.zeros((0, nd)))
    return _Local(b, growth, settings.factor * jnp.abs(X[n, nd:] - z_star[n]), jnp.abs(dz[n]))


def local_bound(model: Any, x0: Array, u: Array, t: Array,
                settings: BoundSettings = DEFAULT) -> Array:
    """The bound (nx,) on |model.predict(x0, u, t) - x(t)| per state, in state units, for one
    start state x0 (nx,), input u (nu,) and time t (scalar), times ``settings.factor``."""
    loc = _local(model, x0, u, t, settings)
    return jnp.concatenate([loc.b, loc.alg + loc.dz @ loc.b])


def step_bound(model: Any, x: Array, u: Array, settings: BoundSettings = DEFAULT
               ) -> Array:
    """``local_bound`` over one sampling step (t = dt)."""
    return local_bound(model, x, u, model.system.dt, settings)


_DENSE_MAX = 48
"""The largest N n_diff for which a horizon's transitions come from one triangular solve
(``_propagate_dense``) rather than a scan over the steps."""


def _propagate_scan(growth: Array, b: Array) -> Array:
    """B_k = sum_{j <= k} |Φ_k ... Φ_{j+1}| b_j (N, nd) for growth Φ (N, nd, nd), b (N, nd)."""
    n, nd = b.shape
    eye = jnp.eye(nd, dtype=b.dtype)

    def body(T, k):
        # T[j] = Φ_{k-1} ... Φ_{j+1} for j < k (identity at j = k - 1); now add step k
        T = jnp.einsum("ab,jbc->jac", growth[k], T)
        T = T.at[k].set(eye)
        live = (jnp.arange(n) <= k)[:, None]
        B = jnp.sum(jnp.where(live, jnp.einsum("jab,jb->ja", jnp.abs(T), b), 0.0), axis=0)
        return T, B

    return jax.lax.scan(body, jnp.zeros((n, nd, nd), b.dtype), jnp.arange(n))[1]


def _propagate_dense(growth: Array, b: Array) -> Array:
    """As ``_propagate_scan``: e_k = Φ_k e_{k-1} + l_k, so e = (I - L)^{-1} l with Φ_k on the
    block subdiagonal of L, and the block (k, j) of (I - L)^{-1} is Φ_k ... Φ_{j+1} (forward
    substitution, one triangular solve)."""
    n, nd = b.shape
    sub = jnp.zeros((n, nd, n, nd), b.dtype).at[jnp.arange(1, n), :, jnp.arange(n - 1)].set(
        growth[1:])
    eye = jnp.eye(n * nd, dtype=b.dtype)
    T = jax.scipy.linalg.solve_triangular(eye - sub.reshape(n * nd, n * nd), eye, lower=True,
                                          unit_diagonal=True)
    return (jnp.abs(T) @ b.reshape(-1)).reshape(n, nd)


def horizon_bound(model: Any, x0: Array, us: Array, settings: BoundSettings = DEFAULT,
                  xs: Array | None = None) -> Array:
    """The bound (N, nx) on the error of the recursive prediction over N steps from x0 (nx,)
    under us (N, nu).  Step k's local bound b_k reaches step n through the transitions of
    the linearisation along the prediction, T(n, k) = Φ_{n-1} ... Φ_{k+1}, so the
    differential bound is B_n = sum_{k < n} |T(n, k)| b_k (the absolute value taken of the
    product, not of each factor, so that an oscillating or decaying mode does not grow); the
    algebraic states take their own part plus |dz*/dx| B_n.  ``xs`` (N, nx): the rollout
    when already computed (the MPC's predicted states)."""
    system = model.system
    nd = system.n_diff
    x0 = jnp.asarray(x0, jnp.float64)
    us = jnp.asarray(us, jnp.float64)
    if xs is None:
        xs = model.rollout(x0, us)
    starts = jnp.concatenate([x0[None], jnp.asarray(xs, jnp.float64)[:-1]], axis=0)
    dt = jnp.asarray(system.dt, jnp.float64)
    loc = jax.vmap(lambda x, u: _local(model, x, u, dt, settings))(starts, us)
    n = us.shape[0]
    Bx = (_propagate_dense if n * nd <= _DENSE_MAX else _propagate_scan)(loc.growth, loc.b)
    Bz = loc.alg + jnp.einsum("kij,kj->ki", loc.dz, Bx)
    return jnp.concatenate([Bx, Bz], axis=-1)


# ----------------------------------------------------------------------------- calibration


def conformal_factor(scores: np.ndarray, alpha: float) -> float:
    """The split-conformal factor of the scores (n,) (true error over raw bound, max over
    states): the ceil((n + 1)(1 - alpha))-th smallest, so that a new exchangeable sample's
    score is at most it with probability >= 1 - alpha; ``inf`` when n is too small."""
    s = np.sort(np.asarray(scores, np.float64).ravel())
    n = s.size
    k = int(math.ceil((n + 1) * (1.0 - alpha)))
    if n == 0 or k > n:
        return float("inf")
    return float(s[k - 1])


def scores(errors: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Per-sample score (n,): the largest over states of |error| / bound (errors and bounds
    (n, nx) in state units; a zero bound with a nonzero error scores inf)."""
    e, b = np.abs(np.asarray(errors)), np.asarray(bounds)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(e == 0.0, 0.0, e / b)
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    return np.max(ratio, axis=-1)


def coverage(errors: np.ndarray, bounds: np.ndarray, names: tuple[str, ...]
             ) -> dict[str, Any]:
    """Coverage (share of samples with |error| <= bound) and tightness (bound / |error|:
    median and p95; samples with a zero error left out) per state, for errors and bounds
    (n, nx) in state units."""
    e = np.abs(np.asarray(errors)).reshape(-1, len(names))
    b = np.asarray(bounds).reshape(-1, len(names))
    out: dict[str, Any] = {}
    for i, name in enumerate(names):
        nz = e[:, i] > 0
        tight = b[nz, i] / e[nz, i]
        out[name] = {"coverage": float(np.mean(e[:, i] <= b[:, i])),
                     "tightness_median": float(np.median(tight)) if tight.size else float("nan"),
                     "tightness_p95": float(np.percentile(tight, 95)) if tight.size
                     else float("nan"),
                     "bound_median": float(np.median(b[:, i])),
                     "error_median": float(np.median(e[:, i]))}
    out["joint_coverage"] = float(np.mean(np.all(e <= b, axis=1)))
    return out


def record(factor: float, alpha: float, per_set: Mapping[str, Mapping[str, Any]], seed: int,
           settings: BoundSettings) -> dict[str, Any]:
    """The ``"bound"`` entry of ``model.json``: the factor (the largest of the per-set
    conformal factors, so that each set gets its coverage), alpha, the seed of the held-out
    draw and the settings it holds for."""
    return {"factor": float(factor), "alpha": float(alpha), "seed": int(seed),
            "points": int(settings.points), "method": settings.method,
            "sets": {k: dict(v) for k, v in per_set.items()}}


__all__ = [
    "DEFAULT",
    "METHODS",
    "BoundSettings",
    "conformal_factor",
    "expm",
    "coverage",
    "horizon_bound",
    "local_bound",
    "record",
    "scores",
    "settings_of",
    "step_bound",
    "validate",
]
