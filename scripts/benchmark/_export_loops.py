"""Closed loops on the PINN outside JAX (``export_closed_loops``): pinn_jax's PINN-MPC, IPOPT
on the exported PINN, do-mpc on the exported PINN (the CSTR example) and IPOPT on the true
model, side by side on the same plant, noise seeds and setpoint schedule."""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import numpy as np

from pinn_jax import closed_loop
from pinn_jax.cli import setup

from ._case import Case

SEEDS = (0, 1, 2, 3, 4)
DO_MPC_CASES = ("cstr",)  # the cases with a do-mpc example (examples/do_mpc/<case>_pinn.py)
EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "examples", "do_mpc")
LABELS = {"pinn_jax": "pinn_jax PINN-MPC", "casadi-ipopt-pinn": "IPOPT on the PINN",
          "do-mpc-pinn": "do-mpc on the PINN", "casadi-ipopt": "IPOPT on the true model"}
"""The controllers of the section, by their keys in its block."""
# (run, reference run) of the ratios reported per seed
RATIOS = (("casadi-ipopt-pinn", "casadi-ipopt"), ("do-mpc-pinn", "pinn_jax"),
          ("pinn_jax", "casadi-ipopt"))


def _do_mpc(case: str, model: Any) -> tuple[closed_loop.Controller | None, str | None]:
    """do-mpc's controller on ``model`` from ``examples/do_mpc/<case>_pinn.py``, or the reason
    it cannot run (one line)."""
    if case not in DO_MPC_CASES:
        return None, f"no do-mpc example for {case}"
    try:
        import do_mpc  # noqa: F401
    except ImportError as err:
        return None, f"do-mpc is not installed ({err}); `make install` installs the interop extra"
    sys.path.insert(0, EXAMPLES)
    try:
        mod = importlib.import_module(f"{case}_pinn")
    finally:
        sys.path.remove(EXAMPLES)
    return mod.do_mpc_controller(model), None


def _row(summary: dict) -> dict:
    return {"ise": float(summary["ise"]), "solve_time_ms": summary["solve_time_ms"],
            "not_converged": int(summary["not_converged"]),
            "fallbacks": int(summary["fallbacks"]),
            "max_bound_violation": float(summary["max_bound_violation"]),
            "max_move_violation": float(summary["max_move_violation"])}


def export_closed_loops(case: Case) -> dict | None:
    """ISE and time per step of each controller over noise seeds ``SEEDS`` (the full
    schedule unless ``--mpc-steps``), and per seed the ratios of ``RATIOS``: ISE ratio and
    speed-up of the median step (the reference's median over the run's).  None when the
    CasADi peer cannot run on the case."""
    exp = case.exp
    why = setup.peer_unavailable(exp)
    if why is not None:
        return None
    model = setup.load_model(exp, case.model.path)  # the shipped dtype, as the demo runs it
    ctrls = [("pinn_jax", setup.controller(exp, "pinn", model)),
             ("casadi-ipopt-pinn", closed_loop.casadi_pinn_controller(case.model)),
             ("casadi-ipopt", setup.casadi_controller(exp))]
    dmpc, why_not = _do_mpc(case.name, case.model)
    if dmpc is not None:
        ctrls.insert(2, ("do-mpc-pinn", dmpc))
    steps = exp.steps if case.args.mpc_steps is None else min(case.args.mpc_steps, exp.steps)
    out: dict[str, Any] = {"seeds": list(SEEDS), "steps": steps}
    if why_not is not None:
        out["do-mpc-pinn"] = f"skipped: {why_not}"
    for label, ctrl in ctrls:
        out[label] = {str(seed): _row(exp.run(ctrl, exp.settings, seed=seed, steps=steps,
                                              progress=False)["summary"]) for seed in SEEDS}
    for a, b in RATIOS:
        if isinstance(out.get(a), dict) and isinstance(out.get(b), dict):
            out[f"ise_ratio_{a}_vs_{b}"] = [out[a][str(s)]["ise"] / out[b][str(s)]["ise"]
                                           for s in SEEDS]
            out[f"speedup_median_{a}_vs_{b}"] = [
                out[b][str(s)]["solve_time_ms"]["median"] / out[a][str(s)]["solve_time_ms"]["median"]
                for s in SEEDS]
    for key in [k for k in out if k.startswith(("ise_ratio", "speedup"))]:
        out[f"{key}_range"] = [float(np.min(out[key])), float(np.max(out[key]))]
    return out
