"""The error bounds on the evaluation sets: coverage and tightness (``bound_report``), and the
calibration factor from held-out sets of the same kinds (``calibrate``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import certify
from pinn_jax.evaluate._sets import box_set, rollout_set
from pinn_jax.evaluate._settings import EvalSettings
from pinn_jax.training import near_set, true_step_fn

CALIBRATION_FOLD = 1
"""The calibration sets are drawn from ``fold_in(PRNGKey(eval seed), CALIBRATION_FOLD)``:
samples of the evaluation's own distributions that neither the training nor the evaluation
sets hold."""


def _blocks(fn: Any, *arrays: np.ndarray, size: int = 256) -> np.ndarray:
    from pinn_jax.evaluate import in_blocks

    return in_blocks(fn, *arrays, size=size)


def set_bounds(model: Any, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Uncalibrated one-step bounds (n, nx) at the samples x (n, nx), u (n, nu)."""
    dt = model.system.dt
    fn = jax.jit(lambda a, b: model.error_bound(a, b, jnp.full(a.shape[:1], dt),
                                                 calibrated=False))
    return _blocks(fn, x, u)


def rollout_bounds(model: Any, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
    """Uncalibrated rollout bounds (n, N, nx) from x0 (nx,) under us (n, N, nu)."""
    return np.asarray(jax.jit(lambda v: model.rollout_bound(x0, v, calibrated=False))(us))


def _draw(model: Any, key: Any, settings: EvalSettings) -> dict[str, tuple]:
    """The three kinds of samples with their true errors (state units) and raw bounds."""
    system = model.system
    k_box, k_near, k_roll = jax.random.split(key, 3)
    true_step = true_step_fn(system)
    pinn_step = jax.jit(lambda a, b: model.step(a, b))
    out = {}
    sets = {"box": box_set(system, k_box, int(settings.box_samples)),
            "near": near_set(system, k_near, int(settings.near_trajectories),
                             int(settings.near_steps), int(settings.near_samples),
                             int(settings.near_hold))}
    for name, (x, u) in sets.items():
        err = np.abs(_blocks(pinn_step, x, u) - _blocks(true_step, x, u))
        out[name] = (err, set_bounds(model, x, u))
    us, true_roll, x0, _ = rollout_set(system, k_roll, settings)
    pinn_roll = np.asarray(jax.jit(jax.vmap(lambda v: model.rollout(x0, v)))(us))
    nx = system.nx
    out["rollout"] = (np.abs(pinn_roll - true_roll).reshape(-1, nx),
                      rollout_bounds(model, x0, us).reshape(-1, nx))
    return out


def calibrate(model: Any, settings: EvalSettings, alpha: float = 0.01) -> dict[str, Any]:
    """The conformal calibration of ``model``'s bound: per set kind (box, near operation,
    rollout steps) the split-conformal factor of the scores (error over raw bound, max over
    states) at level ``alpha``, on samples drawn from the evaluation seed's calibration fold;
    the recorded factor is the largest of them.  Returns ``certify.record``'s dict."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"bound calibration alpha={alpha!r}: must be in (0, 1)")
    key = jax.random.fold_in(jax.random.PRNGKey(int(settings.seed)), CALIBRATION_FOLD)
    per_set = {}
    for name, (err, bnd) in _draw(model, key, settings).items():
        sc = certify.scores(err, bnd)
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
