"""The error bounds on the evaluation sets: coverage and tightness (``bound_report``), and the
calibration factor from held-out sets of the same kinds (``calibrate``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import certify
from pinn_jax.evaluate._sets import OneStep, Rollouts, draw, in_blocks
from pinn_jax.evaluate._settings import EvalSettings

CALIBRATION_FOLD = 1
"""The calibration sets are drawn from ``fold_in(PRNGKey(eval seed), CALIBRATION_FOLD)``:
samples of the evaluation's own distributions that neither the training nor the evaluation
sets hold."""


BLOCK_ENTRIES = 256 * 16**2
"""Samples per block of the bounds times n_diff^2: each sample holds (quadrature points,
n_diff, n_diff) Jacobians and their exponentials, so a large plant takes smaller blocks
(256 samples up to 16 states, 9 at 82)."""


def _block(model: Any) -> int:
    return max(1, BLOCK_ENTRIES // model.system.n_diff**2)


def set_bounds(model: Any, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Uncalibrated one-step bounds (n, nx) at the samples x (n, nx), u (n, nu)."""
    dt = model.system.dt
    fn = jax.jit(lambda a, b: model.error_bound(a, b, jnp.full(a.shape[:1], dt),
                                                 calibrated=False))
    return in_blocks(fn, x, u, size=min(256, _block(model)))


def rollout_bounds(model: Any, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
    """Uncalibrated rollout bounds (n, N, nx) from x0 (nx,) under us (n, N, nu), in blocks
    of rollouts whose steps fit ``BLOCK_ENTRIES``."""
    fn = jax.jit(lambda v: model.rollout_bound(x0, v, calibrated=False))
    return in_blocks(fn, us, size=max(1, min(us.shape[0], _block(model) // us.shape[1])))


def bound_samples(model: Any, sets: dict[str, OneStep], roll: Rollouts
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The true errors and the uncalibrated bounds (n, nx each, state units) of the one-step
    ``sets`` and of every step of the rollouts ``roll``, by set name (box, near, rollout)."""
    nx = model.system.nx
    errors = {k: np.abs(v.pinn - v.true) for k, v in sets.items()}
    bounds = {k: set_bounds(model, v.x, v.u) for k, v in sets.items()}
    errors["rollout"] = np.abs(roll.pinn - roll.true).reshape(-1, nx)
    bounds["rollout"] = rollout_bounds(model, roll.x0, roll.us).reshape(-1, nx)
    return errors, bounds


def calibrate(model: Any, settings: EvalSettings, alpha: float = 0.01) -> dict[str, Any]:
    """The conformal calibration of ``model``'s bound: per set kind (box, near operation,
    rollout steps) the split-conformal factor of the scores (error over raw bound, max over
    states) at level ``alpha``, on samples drawn from the evaluation seed's calibration fold;
    the recorded factor is the largest of them.  Returns ``certify.record``'s dict."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"bound calibration alpha={alpha!r}: must be in (0, 1)")
    key = jax.random.fold_in(jax.random.PRNGKey(int(settings.seed)), CALIBRATION_FOLD)
    errors, bounds = bound_samples(model, *draw(model, key, settings))
    per_set = {}
    for name, err in errors.items():
        sc = certify.scores(err, bounds[name])
        per_set[name] = {"n": int(sc.size), "factor": certify.conformal_factor(sc, alpha)}
    factor = max(v["factor"] for v in per_set.values())
    if not np.isfinite(factor):
        raise ValueError(f"bound calibration of {model.system.name!r}: a set is too small for "
                         f"alpha={alpha} or holds an error with a zero bound ({per_set})")
    return certify.record(factor, alpha, per_set, int(settings.seed),
                          model.bound_settings._replace(factor=1.0))


def bound_report(model: Any, errors: dict[str, np.ndarray], bounds: dict[str, np.ndarray]
                 ) -> dict[str, Any]:
    """Coverage and tightness per set and state, of the raw bounds and of the bounds times the
    model's recorded factor (``calibrated``; the raw ones again when none is recorded)."""
    names = model.system.state_names
    factor = model.bound_settings.factor
    rec = model.meta.get("bound") if isinstance(model.meta, dict) else None
    out: dict[str, Any] = {"factor": factor, "calibrated": bool(rec),
                           "points": model.bound_settings.points,
                           "method": model.bound_settings.method}
    for name, err in errors.items():
        b = bounds[name]
        out[name] = {"raw": certify.coverage(err, b, names),
                     "calibrated": certify.coverage(err, factor * b, names)}
    return out
