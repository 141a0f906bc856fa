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
    bound_samples,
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
    OneStep,
    Rollouts,
    box_set,
    draw,
    extrapolation_inputs,
    in_blocks,
    rollout_inputs,
    rollout_set,
)
from pinn_jax.evaluate._settings import EvalSettings
from pinn_jax.model import PINNModel
from pinn_jax.training import near_set, true_step_fn


def evaluate(model: PINNModel, settings: EvalSettings) -> dict[str, Any]:
    """All four accuracy sets for ``model`` with the sizes and seed of ``settings``; returns a
    JSON-able dict (errors per state: median, p95, max, mean) plus raw arrays under "_arrays"."""
    system = model.system
    scale = error_scale(system)
    names = system.state_names
    sets, roll = draw(model, jax.random.PRNGKey(int(settings.seed)), settings)
    out: dict[str, Any] = {"error_units": error_units(system)}
    for name, st in sets.items():
        out[name] = stats(np.abs(st.pinn - st.true) / scale, names)
    x0, out["rollout_set"] = roll.x0, roll.info
    out["rollout"] = stats(np.max(np.abs(roll.pinn - roll.true) / scale, axis=1), names)
    out["bound"] = bound_report(model, *bound_samples(model, sets, roll))
    arrays: dict[str, np.ndarray] = {"rollout_us": roll.us, "rollout_true": roll.true,
                                     "rollout_pinn": roll.pinn}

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


__all__ = ["CALIBRATION_FOLD", "EvalSettings", "OneStep", "Rollouts", "bound_report",
           "bound_samples", "box_set", "calibrate", "draw", "error_scale", "error_units",
           "evaluate", "extrapolation_inputs", "format_bound_table", "format_table", "in_blocks",
           "near_set", "public", "rollout_bounds", "rollout_inputs", "rollout_set", "set_bounds",
           "stats", "true_step_fn"]
