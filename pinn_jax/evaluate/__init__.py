"""Accuracy of a PINN against the reference integration, on four sets:

(a) ``box``: one step (t = dt) from random states and inputs over the whole table-S3 box;
(b) ``near``: one step from states visited in operation (random piecewise-constant inputs from
    the nominal point, each input moved every few steps by up to its max move), the next input
    any admissible move from the last one;
(c) ``rollout``: recursive 90-step self-loop predictions from the nominal point under random
    input levels inside the bounds (``eval.rollout_inputs``: uniform levels, or a walk of
    levels), only rollouts whose true trajectory stays in the box, error = max over the steps;
(d) ``extrapolation``: the paper's Fig. 3 case, inputs held beyond the trained bounds.

On (a)-(c) the report also gives the error bounds' coverage and tightness (``"bound"``:
``pinn_jax.certify``), raw and times the factor that ``model.json`` records; ``calibrate``
computes that factor from held-out samples of the same three kinds.

Errors: |pred - true| per state divided by the system's ``error_scale`` (CSTR: |nominal value|;
electrode: 1, absolute) or, where a system sets none, by its box range ``x_hi - x_lo``.
CLI: ``python -m pinn_jax.evaluate models/cstr [--out DIR]`` (``pinn_jax.cli.evaluate``).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from pinn_jax import reference
from pinn_jax.evaluate._bounds import (
    CALIBRATION_FOLD,
    bound_report,
    calibrate,
    rollout_bounds,
    set_bounds,
)
from pinn_jax.evaluate._report import (
    error_scale,
    error_units,
    format_bound_table,
    format_table,
    public,
    stats,
)
from pinn_jax.evaluate._sets import (
    box_set,
    extrapolation_inputs,
    rollout_inputs,
    rollout_set,
)
from pinn_jax.evaluate._settings import EvalSettings
from pinn_jax.model import PINNModel
from pinn_jax.training import near_set, true_step_fn


def in_blocks(fn: Any, *arrays: np.ndarray, size: int = 256) -> np.ndarray:
    """``fn`` over the leading axis of ``arrays`` in blocks of ``size`` rows, concatenated; a
    short last block is padded with copies of its last row (and those rows dropped), so that
    ``fn`` is compiled for one shape only."""
    n = arrays[0].shape[0]
    outs = []
    for i in range(0, n, size):
        rows = min(size, n - i)
        block = [a[i:i + rows] for a in arrays]
        if rows < size and n > size:
            block = [np.concatenate([b, np.repeat(b[-1:], size - rows, axis=0)]) for b in block]
        outs.append(np.asarray(fn(*block))[:rows])
    return np.concatenate(outs, axis=0)


def evaluate(model: PINNModel, settings: EvalSettings) -> dict[str, Any]:
    """All four accuracy sets for ``model`` with the sizes and seed of ``settings``; returns a
    JSON-able dict (errors per state: median, p95, max, mean) plus raw arrays under "_arrays"."""
    system = model.system
    scale = error_scale(system)
    names = system.state_names
    key = jax.random.PRNGKey(int(settings.seed))
    k_box, k_near, k_roll = jax.random.split(key, 3)
    true_step = true_step_fn(system)
    pinn_step = jax.jit(lambda x, u: model.step(x, u))
    out: dict[str, Any] = {"error_units": error_units(system)}
    arrays: dict[str, np.ndarray] = {}

    x, u = box_set(system, k_box, int(settings.box_samples))
    err = np.abs(in_blocks(pinn_step, x, u) - in_blocks(true_step, x, u)) / scale
    out["box"] = stats(err, names)
    bound_err, bound_raw = {"box": err * scale}, {"box": set_bounds(model, x, u)}

    x, u = near_set(system, k_near, int(settings.near_trajectories), int(settings.near_steps),
                    int(settings.near_samples), int(settings.near_hold))
    err = np.abs(in_blocks(pinn_step, x, u) - in_blocks(true_step, x, u)) / scale
    out["near"] = stats(err, names)
    bound_err["near"], bound_raw["near"] = err * scale, set_bounds(model, x, u)

    us, true_roll, x0, out["rollout_set"] = rollout_set(system, k_roll, settings)
    pinn_roll = np.asarray(jax.jit(jax.vmap(lambda v: model.rollout(x0, v)))(us))
    err = np.max(np.abs(pinn_roll - true_roll) / scale, axis=1)
    out["rollout"] = stats(err, names)
    bound_err["rollout"] = np.abs(pinn_roll - true_roll).reshape(-1, system.nx)
    bound_raw["rollout"] = rollout_bounds(model, x0, us).reshape(-1, system.nx)
    out["bound"] = bound_report(model, bound_err, bound_raw)
    arrays.update(rollout_us=us, rollout_true=true_roll, rollout_pinn=pinn_roll)

    us, outside = extrapolation_inputs(system, int(settings.extrapolation_steps))
    true_ex = np.asarray(reference.rollout(system, x0, us))
    pinn_ex = np.asarray(model.rollout(x0, us))
    err = np.abs(pinn_ex - true_ex) / scale
    out["extrapolation"] = {
        "inside": stats(err[~outside], names) if np.any(~outside) else None,
        "outside": stats(err[outside], names) if np.any(outside) else None,
        "steps_outside": int(outside.sum()),
    }
    arrays.update(extrap_us=us, extrap_outside=outside, extrap_true=true_ex, extrap_pinn=pinn_ex)
    out["_arrays"] = arrays
    return out


__all__ = ["CALIBRATION_FOLD", "EvalSettings", "bound_report", "box_set", "calibrate",
           "error_scale", "error_units", "evaluate",
           "extrapolation_inputs", "format_bound_table", "format_table", "in_blocks", "near_set", "public",
           "rollout_bounds", "rollout_inputs", "rollout_set", "set_bounds", "stats",
           "true_step_fn"]
