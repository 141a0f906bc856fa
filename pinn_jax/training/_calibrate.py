"""Physical parameters learned from plant data: the checks of ``learn_params``, the standard
errors of the estimates, and the calibrated system.

The standard errors are those of nonlinear least squares on the data term with the calibrated
equations themselves (the reference integrator in place of the network): with the residuals
r = (x_h(x0, u; v) - y_h) / sigma of every measured entry and J = dr / d log|v| at the
estimate, cov(log|v|) = s^2 (J^T J)^-1 with s^2 = sum(r^2) / (m - p) (m rows, p parameters),
so that se(v) = |v| sqrt(diag cov).  s^2 absorbs a noise level other than sigma and the noise
on the measured start states.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax.data import Transitions
from pinn_jax.systems.base import System
from pinn_jax.training._settings import TrainSettings

UNUSED_POINTS = 64
"""Random points of the box at which a learned parameter must move f or g."""

SE_INTEGRATOR = reference.Integrator(solver="rk4", fixed_steps=64)
"""The integrator of the standard errors: explicit RK4 with 64 steps per sampling step (the
plant integrator of ``pinn_jax.scenarios``)."""


def _fail(value: Any, why: str) -> ValueError:
    return ValueError(f"config train.learn_params={value!r}: {why}")


def _moves_equations(system: System, name: str) -> bool:
    """Whether f (or g) depends on the parameter ``name`` at some random point of the box."""
    key = jax.random.PRNGKey(0)
    kx, ku = jax.random.split(key)
    nd = system.n_diff
    lo, hi = np.asarray(system.x_lo), np.asarray(system.x_hi)
    X = jax.random.uniform(kx, (UNUSED_POINTS, system.nx), jnp.float64, lo, hi)
    U = jax.random.uniform(ku, (UNUSED_POINTS, system.nu), jnp.float64,
                           np.asarray(system.u_lo), np.asarray(system.u_hi))
    p = reference.params(system)

    def eqs(v, x, u):
        q = dict(p, **{name: v})
        out = system.f(x[:nd], x[nd:], u, q)
        if system.is_dae:
            out = jnp.concatenate([out, system.g(x[:nd], x[nd:], u, q)])
        return out

    grads = jax.vmap(jax.jacfwd(eqs), in_axes=(None, 0, 0))(p[name], X, U)
    grads = np.asarray(grads)
    return bool(np.any(np.isfinite(grads) & (grads != 0.0)))


def check_learnable(system: System, settings: TrainSettings, has_data: bool) -> None:
    """Reject ``learn_params`` and ``param_bounds`` that cannot be learned: an unknown or
    repeated name, a parameter the equations do not use, no plant data, a bound that is not a
    pair lo < nominal < hi.  Raises ``ValueError`` naming the key and the value."""
    names = list(settings.learn_params)
    if not names:
        if settings.param_bounds:
            raise ValueError(f"config train.param_bounds={dict(settings.param_bounds)!r}: "
                             "bounds need train.learn_params")
        return
    if not has_data:
        raise _fail(names, "learning parameters needs plant data (train.data=[PATH, ...])")
    for name in names:
        if name not in system.params:
            raise _fail(names, f"{name!r} is not a parameter of system {system.name!r} "
                        f"(its parameters: {sorted(system.params)})")
        if names.count(name) > 1:
            raise _fail(names, f"{name!r} appears twice")
        if not _moves_equations(system, name):
            raise _fail(names, f"the equations of system {system.name!r} do not use the "
                        f"parameter {name!r} (f and g do not change with it)")
    for name, b in dict(settings.param_bounds or {}).items():
        if name not in names:
            raise ValueError(f"config train.param_bounds: {name!r} is not in "
                             f"train.learn_params={names}")
        v0 = float(system.params[name])
        if len(b) != 2 or not float(b[0]) < v0 < float(b[1]):
            raise ValueError(f"config train.param_bounds.{name}={list(b)!r}: must be [lo, hi] "
                             f"with lo < {v0} (the nominal value) < hi")


def calibrated(system: System, values: Mapping[str, float]) -> System:
    """``system`` with the parameters ``values`` in place of the nominal ones."""
    unknown = sorted(set(values) - set(system.params))
    if unknown:
        raise ValueError(f"calibrated: {unknown} are not parameters of system {system.name!r}")
    return dataclasses.replace(system, params={**system.params,
                                               **{k: float(v) for k, v in values.items()}})


def _model_rows(system: System, data: Transitions, sigma: np.ndarray, names: tuple[str, ...]):
    """``rows(log_abs_v) -> (m,)``: the data residuals of the equations with the values
    sign * exp(log_abs_v) (reference integrator, accurate)."""
    p0 = reference.params(system)
    sign = np.array([np.sign(float(system.params[n])) or 1.0 for n in names])
    x0 = np.concatenate([data.x0, np.zeros((data.x0.shape[0], system.n_alg))], axis=1)
    y, mask = np.nan_to_num(data.y), data.mask
    inv = 1.0 / np.where(sigma > 0, sigma, 1.0)

    def one(p, x, us):
        def body(xc, u):
            xn = reference.step(system, xc, u, jnp.float64(system.dt), p, SE_INTEGRATOR)
            return xn, xn

        _, xs = jax.lax.scan(body, x, us)
        return xs

    def rows(q):
        p = dict(p0, **{n: s * jnp.exp(v) for n, s, v in zip(names, sign, q, strict=True)})
        xs = jax.vmap(one, in_axes=(None, 0, 0))(p, jnp.asarray(x0), jnp.asarray(data.u))
        r = (xs - y) * inv * mask
        return r[mask]

    return rows


def refine(system: System, values: Mapping[str, float], data: Transitions, sigma: np.ndarray,
           bounds: Mapping[str, Any] | None = None, iters: int = 20) -> dict[str, Any]:
    """Least squares on the data term with the equations, from ``values`` (the joint
    estimates): damped Gauss-Newton in log|v|, at most ``iters`` iterations, each value kept
    within its ``bounds``; the refined values, the iterations and the sum of squares before
    and after."""
    names = tuple(values)
    rows = jax.jit(_model_rows(system, data, sigma, names))
    jac = jax.jit(jax.jacfwd(rows))
    sign = np.array([np.sign(float(values[n])) or 1.0 for n in names])
    lo = np.array([np.log(abs(float(b[0]))) if b is not None and sign[i] * b[0] > 0 else -np.inf
                   for i, b in enumerate((bounds or {}).get(n) for n in names)])
    hi = np.array([np.log(abs(float(b[1]))) if b is not None and sign[i] * b[1] > 0 else np.inf
                   for i, b in enumerate((bounds or {}).get(n) for n in names)])
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    q = np.array([np.log(abs(float(values[n])) or 1.0) for n in names])
    sse0 = sse = float(np.sum(np.asarray(rows(q)) ** 2))
    lam, done = 1e-6, 0
    while done < iters:
        done += 1
        r, J = np.asarray(rows(q)), np.asarray(jac(q))
        H = J.T @ J
        step = np.linalg.solve(H + lam * np.diag(np.diag(H)), J.T @ r)
        trial = np.clip(q - step, lo, hi)
        new = float(np.sum(np.asarray(rows(trial)) ** 2))
        if new < sse:
            q, sse, lam = trial, new, lam / 10
            if np.max(np.abs(step)) < 1e-10:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    refined = {n: float(sign[i] * np.exp(q[i])) for i, n in enumerate(names)}
    return {"params": refined, "iterations": done, "sse_joint": sse0, "sse": sse}


def standard_errors(system: System, values: Mapping[str, float], data: Transitions,
                    sigma: np.ndarray) -> dict[str, Any]:
    """The standard errors of the estimates ``values`` (see the module docstring), with the
    residual variance ``s2``, the correlation matrix and the row count."""
    names = tuple(values)
    sysc = calibrated(system, values)
    rows = _model_rows(sysc, data, sigma, names)
    q = jnp.asarray([np.log(abs(float(values[n])) or 1.0) for n in names])
    r = np.asarray(jax.jit(rows)(q))
    J = np.asarray(jax.jit(jax.jacfwd(rows))(q))
    m, p = J.shape
    s2 = float(np.sum(r**2) / max(m - p, 1))
    cov = s2 * np.linalg.inv(J.T @ J)
    sd = np.sqrt(np.diag(cov))
    se = {n: abs(float(values[n])) * float(sd[i]) for i, n in enumerate(names)}
    corr = (cov / np.outer(sd, sd)).tolist()
    return {"std_errors": se, "s2": s2, "rows": int(m), "correlation": corr}


def calibration_record(system: System, settings: TrainSettings, values: Mapping[str, float],
                       data: Transitions, sources: list[str]) -> dict[str, Any]:
    """What ``model.json`` and ``metrics.json`` record of a calibration: the estimates
    (``params``: refined by ``refine`` when ``settings.refine_params``, ``params_joint``: those
    of the joint training), their standard errors, the nominal values and the data."""
    from pinn_jax.training._objective import noise_scale

    joint = {k: float(v) for k, v in values.items()}
    sigma = noise_scale(system, settings)
    vals, ref = joint, None
    if settings.refine_params:
        ref = refine(system, joint, data, sigma, settings.param_bounds)
        vals = ref.pop("params")
    se = standard_errors(system, vals, data, sigma)
    return {"params": vals, "params_joint": joint,
            "nominal": {k: float(system.params[k]) for k in vals}, **se,
            "refinement": ref, "data": list(sources) or list(data.sources),
            "windows": int(data.x0.shape[0]), "horizon": int(data.u.shape[1]),
            "method": "joint training" + (", refined by least squares on the data term with "
                                          "the equations" if ref else "")
                      + "; standard errors: least squares on the data term with the "
                        "calibrated equations"}
