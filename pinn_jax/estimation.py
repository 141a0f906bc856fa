"""State estimation on any one-step predictor ``(X, u) -> X_next``: an extended Kalman filter
(EKF) and a moving-horizon estimator (MHE), both pure and jitted, with exact Jacobians from JAX.

The estimated vector is ``a = concat(x, d)``: the differential states ``x`` (n_diff,) and,
with ``EstimatorSettings.disturbance``, one output disturbance ``d`` per measured state (a
random walk), so that the measurement model is

    x_{k+1} = F(x_k, u_k) + w_k,   d_{k+1} = d_k + w^d_k,   y_k = X(x_k, u_{k-1})[measured] + d_k + v_k

with ``X(x, u)`` the full state: ``x`` and, for a DAE, the algebraic states re-made consistent
(``g(x, z, u) = 0``, solved exactly) at the input applied before the measurement; only the
differential states are filtered.  The MPC then starts from ``X(x_hat)`` and carries
``d_hat`` as the offset of the measured states over its horizon (``Estimate.dist``): the
standard offset-free construction, whose condition is that the augmented pair is observable
(``observability``; for a stable plant it needs no more disturbances than measurements and
``I - A`` invertible on them).

Process noise ``w`` has std ``q`` (state units, per sampling step), the disturbances' random
walk ``q_dist``, the measurement noise ``r``.  Estimates stay in the state box (``x_lo`` /
``x_hi`` of the system; a disturbance within plus or minus its state's range).  A measurement
that is not finite is skipped (the estimator predicts only) and flagged (``Estimate.skipped``).

The estimator is used in two phases per sample (the textbook filter's correct / predict):

    est = make_estimator(predictor, system, settings)
    state = est.init(x0_guess, u_prev)
    for k in ...:
        state, out = est.correct(state, y_k)       # out.x: the estimate at time k
        u_k = controller(out.x, out.dist)
        state = est.predict(state, u_k)

The MHE solves, over the last ``window`` samples, the nonlinear least squares

    ||a_0 - a_bar||^2_{P_bar^-1} + sum ||a_{i+1} - F(a_i, u_i)||^2_{Q^-1} + sum ||y_i - h(a_i)||^2_{R^-1}

over the window's states (multiple shooting: the states are the decisions, so the box is a
simple bound), by the MPC's projected Gauss-Newton (``pinn_jax.mpc``), warm-started from the
previous window.  Its arrival cost is the EKF's: ``a_bar`` and ``P_bar`` are the prior of the
window's first sample (the estimate one step before it, propagated, with the EKF covariance
recursion run along the MHE's estimates).  With ``window=1`` and a linear measurement
(measured differential states) one MHE update is the EKF update.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import mpc, reference
from pinn_jax._types import Array
from pinn_jax.systems.base import System

Predictor = Callable[[Array, Array], Array]
KINDS = ("ekf", "mhe")


class EstimatorSettings(NamedTuple):
    """Estimator settings.

    Attributes:
        kind: ``"ekf"`` or ``"mhe"``.
        measured: indices of the measured states (into ``X``).
        disturbance: augment one output disturbance per measured state (offset-free).
        q: process-noise std per sampling step of each differential state (n_diff,), state units.
        q_dist: random-walk std per step of each disturbance (n_measured,).
        r: measurement-noise std of each measured state (n_measured,).
        p0: initial std of each differential state (n_diff,).
        p0_dist: initial std of each disturbance (n_measured,).
        window: MHE window length in samples (>= 1).
        maxiter: MHE Gauss-Newton iteration cap per update.
        tol: MHE tolerance on the projected gradient and on the step (states scaled to
            [-1, 1]); a float32 predictor's rounding makes the objective noisy below
            about 1e-6.
    """

    kind: str
    measured: tuple[int, ...]
    disturbance: bool
    q: tuple[float, ...]
    q_dist: tuple[float, ...]
    r: tuple[float, ...]
    p0: tuple[float, ...]
    p0_dist: tuple[float, ...]
    window: int = 10
    maxiter: int = 20
    tol: float = 1e-5


def default_settings(system: System, kind: str = "ekf", measured: tuple[int, ...] | None = None,
                     disturbance: bool = True, **kw: Any) -> EstimatorSettings:
    """Settings with the documented defaults: ``r`` the system's ``noise_std`` of the measured
    states, ``q`` 1e-3 of each differential state's range, ``q_dist`` 1e-2 of the measured
    states' noise std, ``p0`` ten noise std, ``p0_dist`` one noise std."""
    meas = tuple(range(system.nx)) if measured is None else tuple(int(i) for i in measured)
    nd = system.n_diff
    noise = np.asarray(system.noise_std, np.float64)
    floor = 1e-6 * (system.x_hi - system.x_lo)  # a noise-free system still gets positive defaults
    n_m = np.maximum(noise, floor)[list(meas)]
    vals = dict(
        q=tuple((1e-3 * (system.x_hi - system.x_lo)[:nd]).tolist()),
        q_dist=tuple((1e-2 * n_m).tolist()),
        r=tuple(n_m.tolist()),
        p0=tuple((10.0 * np.maximum(noise, floor)[:nd]).tolist()),
        p0_dist=tuple(n_m.tolist()),
    )
    vals.update({k: tuple(float(x) for x in v) if isinstance(v, (list, tuple, np.ndarray)) else v
                 for k, v in kw.items()})
    return EstimatorSettings(kind=kind, measured=meas, disturbance=bool(disturbance), **vals)


def check_measured(measured: Any, system: System) -> tuple[int, ...]:
    """``measured`` as a tuple of distinct state indices of ``system``; anything else raises a
    ``ValueError`` naming ``closed_loop.measured`` and the value."""
    m = [int(i) for i in measured]
    if not m or any(not 0 <= i < system.nx for i in m) or len(set(m)) != len(m):
        raise ValueError(f"config closed_loop.measured={m!r}: needs distinct state indices in "
                         f"0..{system.nx - 1} ("
                         f"{', '.join(f'{i}: {n}' for i, n in enumerate(system.state_names))})")
    return tuple(m)


def validate(es: EstimatorSettings, system: System) -> None:
    """Reject meaningless settings with a ``ValueError`` naming the config key and the value."""

    def fail(key: str, value: Any, why: str) -> None:
        raise ValueError(f"config {key}={value!r}: {why}")

    if es.kind not in KINDS:
        fail("estimator.kind", es.kind, f"must be one of none, {', '.join(KINDS)}")
    m = list(check_measured(es.measured, system))
    for key, n in (("q", system.n_diff), ("q_dist", len(m)), ("r", len(m)), ("p0", system.n_diff),
                   ("p0_dist", len(m))):
        v = getattr(es, key)
        if len(v) != n:
            fail(f"estimator.{key}", list(v), f"needs {n} entries")
        if not all(np.isfinite(x) and x > 0 for x in v):
            fail(f"estimator.{key}", list(v), "every entry must be finite and > 0 (a std)")
    if int(es.window) < 1:
        fail("estimator.window", es.window, "must be >= 1")
    if int(es.maxiter) < 1:
        fail("estimator.maxiter", es.maxiter, "must be >= 1")
    if not es.tol > 0:
        fail("estimator.tol", es.tol, "must be > 0")


class EstimatorState(NamedTuple):
    """The estimator's carry.  ``a`` (na,) and ``P`` (na, na): after ``correct`` the posterior at
    the current sample, after ``predict`` the prior of the next; ``u_in`` (nu,) the input
    applied into the current sample.  The MHE's window buffers (N = window; EKF: N = 1):
    ``ys`` (N, ny), ``valid`` (N, ny), ``us`` (N, nu) the input into each sample,
    ``prior_a`` (N, na) / ``prior_P`` (N, na, na) each sample's prior, ``Z`` (N, na) the warm
    start, ``count`` the samples in the window."""

    a: Array
    P: Array
    u_in: Array
    ys: Array
    valid: Array
    us: Array
    prior_a: Array
    prior_P: Array
    Z: Array
    count: Array


class Estimate(NamedTuple):
    """One estimator update: ``x`` (nx,) the full state estimate (algebraic states consistent),
    ``dist`` (nx,) the output-disturbance estimate on the measured states (0 elsewhere), ``std``
    (nx,) the EKF std of each differential state (0 for algebraic ones), ``skipped`` True when
    some measurement was not finite, ``iters`` / ``converged`` the MHE solve (EKF: 0 / True)."""

    x: Array
    dist: Array
    std: Array
    skipped: Array
    iters: Array
    converged: Array


class Estimator(NamedTuple):
    """Jitted estimator functions (see the module docstring) and their settings."""

    init: Callable[[Array, Array], EstimatorState]
    correct: Callable[[EstimatorState, Array], tuple[EstimatorState, Estimate]]
    predict: Callable[[EstimatorState, Array], EstimatorState]
    settings: EstimatorSettings
    system: System


class _Model(NamedTuple):
    """The augmented model's pieces as closures over the system and the predictor."""

    na: int
    F: Callable[[Array, Array], Array]
    full: Callable[[Array, Array], Array]
    h: Callable[[Array, Array], Array]
    dist: Callable[[Array], Array]
    lo: Array
    hi: Array
    Q: Array
    R_std: Array


def _model(predictor: Predictor, system: System, es: EstimatorSettings) -> _Model:
    nd, nx = system.n_diff, system.nx
    meas = np.asarray(es.measured)
    n_dist = len(meas) if es.disturbance else 0
    z_pad = jnp.asarray(system.x_nominal[nd:], jnp.float64)

    def full(a: Array, u_in: Array) -> Array:
        X = jnp.concatenate([a[:nd], z_pad])
        return reference.consistent(system, X, u_in) if system.is_dae else X

    def F(a: Array, u: Array) -> Array:
        X = jnp.concatenate([a[:nd], z_pad])
        x_next = jnp.asarray(predictor(X, u), jnp.float64)[:nd]
        return jnp.concatenate([x_next, a[nd:]])

    def h(a: Array, u_in: Array) -> Array:
        y = full(a, u_in)[meas]
        return y + a[nd:] if n_dist else y

    def dist(a: Array) -> Array:
        return jnp.zeros(nx, jnp.float64).at[meas].set(a[nd:]) if n_dist else jnp.zeros(nx)

    span = system.x_hi - system.x_lo
    lo = np.concatenate([system.x_lo[:nd], -span[meas][:n_dist]])
    hi = np.concatenate([system.x_hi[:nd], span[meas][:n_dist]])
    q = np.concatenate([np.asarray(es.q), np.asarray(es.q_dist)[:n_dist]])
    return _Model(nd + n_dist, F, full, h, dist, jnp.asarray(lo), jnp.asarray(hi),
                  jnp.asarray(np.diag(q**2)), jnp.asarray(np.asarray(es.r, np.float64)))


def _prior0(system: System, es: EstimatorSettings, m: _Model, x0: Array) -> tuple[Array, Array]:
    n_dist = m.na - system.n_diff
    a0 = jnp.concatenate([jnp.asarray(x0, jnp.float64)[: system.n_diff], jnp.zeros(n_dist)])
    p0 = np.concatenate([np.asarray(es.p0), np.asarray(es.p0_dist)[:n_dist]])
    return a0, jnp.asarray(np.diag(p0**2))


def _jac(fn: Callable[[Array, Array], Array], a: Array, u: Array) -> Array:
    """d fn / d a by reverse mode (works through every reference integrator, including the
    adaptive one, whose adjoint has no forward mode)."""
    return jax.jacrev(fn)(a, u)


def _ekf_update(m: _Model, a: Array, P: Array, y: Array, u_in: Array
                ) -> tuple[Array, Array, Array]:
    """Kalman measurement update of the prior (a, P) with y (ny,) (non-finite entries skipped),
    Joseph form; returns the posterior (clipped to the box), its covariance and the mask."""
    mask = jnp.isfinite(y)
    H = jnp.where(mask[:, None], _jac(m.h, a, u_in), 0.0)
    nu_ = jnp.where(mask, jnp.where(mask, y, 0.0) - m.h(a, u_in), 0.0)
    R = jnp.diag(m.R_std**2)
    S = H @ P @ H.T + R
    K = jnp.linalg.solve(S, H @ P).T  # P H^T S^-1 (S, P symmetric)
    a_post = jnp.clip(a + K @ nu_, m.lo, m.hi)
    IKH = jnp.eye(m.na) - K @ H
    P_post = IKH @ P @ IKH.T + K @ R @ K.T
    return a_post, 0.5 * (P_post + P_post.T), mask


def _propagate(m: _Model, a: Array, P: Array, u: Array) -> tuple[Array, Array]:
    """Prior of the next sample: (F(a, u) clipped to the box, A P A^T + Q); a non-finite
    prediction holds the estimate."""
    a_next = m.F(a, u)
    ok = jnp.all(jnp.isfinite(a_next))
    A = _jac(m.F, a, u)
    A = jnp.where(ok, A, jnp.eye(m.na))
    a_next = jnp.clip(jnp.where(ok, a_next, a), m.lo, m.hi)
    P_next = A @ P @ A.T + m.Q
    return a_next, 0.5 * (P_next + P_next.T)


def _out(system: System, m: _Model, a: Array, P: Array, u_in: Array, skipped: Array, iters: Array,
         conv: Array) -> Estimate:
    std = jnp.zeros(system.nx).at[: system.n_diff].set(jnp.sqrt(jnp.diag(P)[: system.n_diff]))
    return Estimate(m.full(a, u_in), m.dist(a), std, skipped, jnp.asarray(iters),
                    jnp.asarray(conv))


def _mhe_solve(m: _Model, es: EstimatorSettings, st: EstimatorState, i0: Array
               ) -> tuple[Array, Any]:
    """The window's states (N, na) minimising the MHE cost; ``i0`` is the first active slot."""
    N, na = st.Z.shape
    c, hs = 0.5 * (m.hi + m.lo), 0.5 * (m.hi - m.lo)
    slots = jnp.arange(N)
    first, pinned = slots == i0, slots < i0
    act_proc = slots[:-1] >= i0
    C = jnp.linalg.cholesky(st.prior_P[i0])
    L0 = jax.scipy.linalg.solve_triangular(C, jnp.eye(na), lower=True)  # L0^T L0 = P_bar^-1
    Lq = 1.0 / jnp.sqrt(jnp.diag(m.Q))
    w_meas = jnp.where(st.valid & (slots >= i0)[:, None], 1.0 / m.R_std, 0.0)  # (N, ny)
    ys = jnp.where(st.valid, st.ys, 0.0)
    abar = st.prior_a[i0]
    zw = (st.Z - c) / hs

    def unscale(zv: Array) -> Array:
        return c + hs * zv.reshape(N, na)

    def residual(zv: Array) -> tuple[Array, Array]:
        Z = unscale(zv)
        Fz = jax.vmap(m.F)(Z[:-1], st.us[1:])
        arr = jnp.where(first[:, None], (Z - abar) @ L0.T, 0.0)
        pin = jnp.where(pinned[:, None], zv.reshape(N, na) - zw, 0.0)
        proc = jnp.where(act_proc[:, None], (Z[1:] - Fz) * Lq, 0.0)
        meas = w_meas * (ys - jax.vmap(m.h)(Z, st.us))
        r = jnp.concatenate([(arr + pin).reshape(-1), proc.reshape(-1), meas.reshape(-1)])
        return r, Z

    eye_n = jnp.eye(N)

    def jacobian(zv: Array, Z: Array) -> Array:
        A = jax.vmap(lambda a, u: _jac(m.F, a, u))(Z[:-1], st.us[1:])  # (N-1, na, na)
        H = jax.vmap(lambda a, u: _jac(m.h, a, u))(Z, st.us)  # (N, ny, na)
        D = jnp.diag(hs)
        blk = jnp.where(first[:, None, None], L0 @ D, 0.0) + jnp.where(
            pinned[:, None, None], jnp.eye(na), 0.0)
        J_arr = jnp.einsum("ij,iab->iajb", eye_n, blk).reshape(N * na, N * na)
        sub = -Lq[None, :, None] * A @ D * act_proc[:, None, None]  # d proc_i / d z_i
        sup = jnp.broadcast_to(Lq[:, None] * D, (N - 1, na, na)) * act_proc[:, None, None]
        J_proc = (jnp.einsum("ij,iab->iajb", eye_n[:-1], sub)
                  + jnp.einsum("ij,iab->iajb", eye_n[1:], sup)).reshape((N - 1) * na, N * na)
        Hm = -w_meas[:, :, None] * H @ D
        J_meas = jnp.einsum("ij,iab->iajb", eye_n, Hm).reshape(-1, N * na)
        return jnp.concatenate([J_arr, J_proc, J_meas], axis=0)

    zv0 = jnp.clip(zw.reshape(-1), -1.0, 1.0)
    zv, info = mpc.solve_gn(residual, jacobian, zv0,
                            mpc.GNSettings(es.tol, int(es.maxiter), step_tol=es.tol))
    return unscale(zv), info


def make_estimator(predictor: Predictor, system: System, es: EstimatorSettings) -> Estimator:
    """The EKF or MHE of ``es`` on ``predictor`` (``(X (nx,), u (nu,)) -> X_next (nx,)``, e.g.
    the PINN's ``model.step`` or the reference integration); validates ``es`` first."""
    validate(es, system)
    m = _model(predictor, system, es)
    N = int(es.window) if es.kind == "mhe" else 1
    ny = len(es.measured)

    def init(x0: Array, u_prev: Array) -> EstimatorState:
        a0, P0 = _prior0(system, es, m, x0)
        u_prev = jnp.asarray(u_prev, jnp.float64)
        return EstimatorState(a0, P0, u_prev, jnp.zeros((N, ny)), jnp.zeros((N, ny), bool),
                              jnp.tile(u_prev, (N, 1)), jnp.tile(a0, (N, 1)),
                              jnp.tile(P0, (N, 1, 1)), jnp.tile(a0, (N, 1)), jnp.asarray(0))

    def correct(st: EstimatorState, y: Array) -> tuple[EstimatorState, Estimate]:
        y = jnp.asarray(y, jnp.float64).reshape(ny)
        a_post, P_post, mask = _ekf_update(m, st.a, st.P, y, st.u_in)
        skipped = ~jnp.all(mask)
        if es.kind == "ekf":
            st = st._replace(a=a_post, P=P_post)
            return st, _out(system, m, a_post, P_post, st.u_in, skipped, 0, True)
        count = jnp.minimum(st.count + 1, N)
        st = st._replace(ys=st.ys.at[-1].set(jnp.where(mask, y, 0.0)),
                         valid=st.valid.at[-1].set(mask), count=count)
        Z, info = _mhe_solve(m, es, st, N - count)
        ok = jnp.all(jnp.isfinite(Z))
        Z = jnp.where(ok, Z, st.Z.at[-1].set(a_post))
        a = Z[-1]
        st = st._replace(a=a, P=P_post, Z=Z)
        return st, _out(system, m, a, P_post, st.u_in, skipped, info.iters, info.converged & ok)

    def predict(st: EstimatorState, u: Array) -> EstimatorState:
        u = jnp.asarray(u, jnp.float64)
        a_next, P_next = _propagate(m, st.a, st.P, u)

        def push(buf: Array, new: Array) -> Array:
            return jnp.concatenate([buf[1:], new[None]], axis=0)

        return EstimatorState(a_next, P_next, u, push(st.ys, jnp.zeros(ny)),
                              push(st.valid, jnp.zeros(ny, bool)), push(st.us, u),
                              push(st.prior_a, a_next), push(st.prior_P, P_next),
                              push(st.Z, a_next), st.count)

    return Estimator(jax.jit(init), jax.jit(correct), jax.jit(predict), es, system)


def observability(predictor: Predictor, system: System, es: EstimatorSettings, x: Array,
                  u: Array) -> dict[str, Any]:
    """The local observability of the augmented model at (x (nx,), u (nu,)): the singular values
    of the observability matrix [H; H A; ...; H A^(na-1)] (up to ``KALMAN_MAX`` augmented
    states; above, the Hautus test of detectability of the slow modes, ``_hautus``), states
    scaled by their box range and measurements by their noise std.  Returns ``observable``
    (smallest / largest singular value above 1e-8), ``sigma_min_rel``, the augmented
    dimension ``na`` and the ``test`` used."""
    m = _model(predictor, system, es)
    a = jnp.concatenate([jnp.asarray(x, jnp.float64)[: system.n_diff], jnp.zeros(m.na - system.n_diff)])
    u = jnp.asarray(u, jnp.float64)
    A = np.asarray(_jac(m.F, a, u))
    H = np.asarray(_jac(m.h, a, u))
    D = np.diag(np.asarray(m.hi - m.lo) / 2.0)
    As, Hs = np.linalg.solve(D, A @ D), (H @ D) / np.asarray(m.R_std)[:, None]
    if m.na > KALMAN_MAX:
        rel = _hautus(As, Hs)
        return {"observable": rel > 1e-8, "sigma_min_rel": rel, "na": m.na,
                "disturbances": m.na - system.n_diff, "test": "hautus"}
    rows, Hk = [], Hs
    for _ in range(m.na):
        rows.append(Hk)
        Hk = Hk @ As
    sv = np.linalg.svd(np.concatenate(rows, axis=0), compute_uv=False)
    rel = float(sv[-1] / sv[0]) if sv[0] > 0 and len(sv) >= m.na else 0.0
    return {"observable": bool(len(sv) >= m.na and rel > 1e-8), "sigma_min_rel": rel,
            "na": m.na, "disturbances": m.na - system.n_diff, "test": "kalman"}


KALMAN_MAX = 12
"""The largest augmented model whose observability is the rank of [H; H A; ...; H A^(na-1)];
above it the powers of A lose the slow modes to rounding, and ``_hautus`` tests
detectability instead."""

SLOW = 1e-3
"""Modes with |lambda| >= 1 - SLOW per sample (time constants beyond 1000 samples, the
disturbances' integrators, unstable modes) must be seen by the measurements (``_hautus``)."""


def _hautus(A: np.ndarray, H: np.ndarray) -> float:
    """The smallest relative singular value of [lambda I - A; H] over the eigenvalues lambda
    of A with |lambda| >= 1 - SLOW and over lambda = 1 (the Hautus test of detectability:
    the modes that do not decay within the estimator's horizon are observable); 1 when there
    are none."""
    lam = np.linalg.eigvals(A)
    slow = np.concatenate([lam[np.abs(lam) >= 1.0 - SLOW], [1.0]])
    eye, Hc = np.eye(A.shape[0]), H.astype(complex)
    worst = 1.0
    for v in slow:
        sv = np.linalg.svd(np.concatenate([v * eye - A, Hc], axis=0), compute_uv=False)
        worst = min(worst, float(sv[-1] / max(sv[0], np.finfo(float).tiny)))
    return worst


def check_observable(predictor: Predictor, system: System, es: EstimatorSettings, x: Array,
                     u: Array, *, checked: bool = False) -> dict[str, Any]:
    """``observability`` at (x, u), raising ``ValueError`` naming ``closed_loop.measured`` when
    the augmented model is not observable there.  ``checked=True``: ``es`` has just passed
    ``validate`` (or ``make_estimator``) and is not checked again."""
    if not checked:
        validate(es, system)
    obs = observability(predictor, system, es, x, u)
    if not obs["observable"]:
        names = [system.state_names[i] for i in es.measured]
        extra = (f" with {obs['disturbances']} output disturbance(s) (mpc.offset_free=true)"
                 if obs["disturbances"] else "")
        raise ValueError(f"config closed_loop.measured={list(es.measured)}: the states "
                         f"{list(system.state_names)}{extra} are not observable from {names} at the "
                         f"start point (smallest relative singular value of the "
                         + ("observability matrix" if obs["test"] == "kalman" else
                            "Hautus matrix of a mode slower than 1000 samples")
                         + f" {obs['sigma_min_rel']:.2e}); measure more states"
                         + (" or set mpc.offset_free=false" if obs["disturbances"] else ""))
    return obs


__all__ = ["Estimate", "Estimator", "EstimatorSettings", "EstimatorState", "KINDS",
           "KALMAN_MAX", "SLOW", "check_measured", "check_observable", "default_settings",
           "make_estimator",
           "observability", "validate"]
