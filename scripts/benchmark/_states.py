"""The MPC step against the state count (``state_scaling``): the same closed loop on the PINN,
on RK4, on an error-controlled implicit integrator and as IPOPT on collocation, one case per
run, so that the cases of 2 to 82 states line up in one table and figure."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, evaluate
from pinn_jax.cli import setup

from ._case import Case, pinn_dtype, rk4_substeps

PREDICTORS = ("pinn", "rk4", "stiff", "ipopt")
"""The rows of the section: the PINN (shipped dtype), RK4 with the case's sub-steps, the
adaptive implicit Kvaerno5 (``mpc.true_integrator=stiff``) and CasADi + IPOPT."""
RK4_TOL = 1.0e-3
"""RK4 counts as stable where its one-step error on every visited state is within this
fraction of the state ranges."""
KEYS = ("predictor", "ise", "solve_time_ms", "iterations", "fallbacks", "not_converged",
        "max_bound_violation", "max_move_violation")


def _controllers(case: Case) -> dict[str, Any]:
    """{row: controller or the one-line reason it cannot run}."""
    exp = case.exp
    dtype = jnp.float32 if pinn_dtype(exp) == "float32" else jnp.float64
    pinn = closed_loop.pinn_controller(setup.load_model(exp, case.model.path, dtype=dtype))
    out: dict[str, Any] = {
        "pinn": pinn,
        "rk4": closed_loop.true_controller(exp.system, "rk4", rk4_substeps(exp)),
        "stiff": closed_loop.true_controller(exp.system, "stiff")}
    why = setup.peer_unavailable(exp)
    out["ipopt"] = setup.casadi_controller(exp) if why is None else f"skipped: {why}"
    return out


def _rk4_error(exp: setup.Experiment, x: np.ndarray, u: np.ndarray) -> float:
    """The largest one-step error of the case's RK4 on the visited states and moves, as a
    fraction of each state's range (inf where it is not finite)."""
    rk4 = closed_loop.true_controller(exp.system, "rk4", rk4_substeps(exp)).predictor
    xs, us = jnp.asarray(x), jnp.asarray(u)
    ref = np.asarray(evaluate.true_step_fn(exp.system)(xs, us))
    got = np.asarray(jax.jit(jax.vmap(rk4))(xs, us))
    err = np.abs(got - ref) / (np.asarray(exp.system.x_hi) - np.asarray(exp.system.x_lo))
    return float(np.max(err)) if np.all(np.isfinite(err)) else float("inf")


def state_scaling(case: Case) -> dict[str, Any] | None:
    """The case's closed loop on noise seed 0 for ``--scaling-steps`` steps (a setpoint change
    inside them on the shipped schedules) on each of ``PREDICTORS``; per row its summary
    figures, and the PINN's median step against each other row's.  RK4's row carries its
    largest one-step error on the states the PINN's loop visited (``rk4_max_step_error``,
    fraction of the ranges) and whether that is within ``RK4_TOL`` (``rk4_stable``).  Not
    run on a DAE (RK4 integrates ODEs)."""
    exp = case.exp
    if exp.system.is_dae:
        return None
    n = min(int(case.args.scaling_steps), exp.steps)
    out: dict[str, Any] = {"nx": exp.system.nx, "nu": exp.system.nu, "steps": n, "seed": 0,
                           "P": exp.settings.P, "M": exp.settings.M,
                           "pinn_dtype": pinn_dtype(exp), "rk4_substeps": rk4_substeps(exp)}
    records = None
    for row, ctrl in _controllers(case).items():
        if isinstance(ctrl, str):
            out[row] = ctrl
            continue
        res = exp.run(ctrl, exp.settings, seed=0, steps=n, progress=False)
        out[row] = {k: res["summary"][k] for k in KEYS}
        if row == "pinn":
            records = res["records"]
    err = _rk4_error(exp, records["x_plant"][:-1], records["u"])
    out["rk4"].update(rk4_max_step_error=err, rk4_stable=bool(err <= RK4_TOL))
    med = out["pinn"]["solve_time_ms"]["median"]
    for row in PREDICTORS[1:]:
        if isinstance(out[row], dict):
            out[f"speedup_median_vs_{row}"] = out[row]["solve_time_ms"]["median"] / med
            out[f"ise_ratio_vs_{row}"] = out["pinn"]["ise"] / out[row]["ise"]
    return out
