"""do-mpc on an exported pinn_jax PINN: the CSTR tracking CA (paper eq. 7) in do-mpc, with the
PINN's sampling step, exported to CasADi by ``pinn_jax.export``, as do-mpc's discrete model.

The paper's problem in do-mpc: the horizon P, the input bounds, the tracking and move weights
(``lterm``/``mterm`` and ``rterm``), and the max-move limits as nonlinear constraints on the
input minus the previous one (kept as a model state).  do-mpc has no control horizon of its
own; a time-varying flag ``hold`` (1 from the M-th move on) closes the move limits there, so
the input is held after M moves as in pinn_jax.  The output-disturbance estimate of the
offset-free loop enters as a time-varying parameter too.

    PYTHONPATH=examples/do_mpc python -m cstr_pinn [--steps N] [--seed S]

runs the closed loop of ``python -m pinn_jax.mpc case=cstr`` (same plant, noise, setpoint
schedule and offset filter) with do-mpc and with pinn_jax's own PINN-MPC, and prints the ISE
and the time per step of each.  ``do_mpc_controller(model, settings)`` is the controller.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

import pinn_jax as pj
from pinn_jax import closed_loop, export, mpc
from pinn_jax.cli import config


def _model(model: pj.PINNModel) -> Any:
    """do-mpc's discrete model: states x (the PINN's) and u_prev, input u, parameters ref, dist."""
    import do_mpc

    s = model.system
    step = export.casadi_functions(model)["step"]
    m = do_mpc.model.Model("discrete", "MX")  # MX: the network stays one call per step
    x = m.set_variable("_x", "x", shape=(s.nx, 1))
    m.set_variable("_x", "u_prev", shape=(s.nu, 1))
    u = m.set_variable("_u", "u", shape=(s.nu, 1))
    m.set_variable("_tvp", "ref", shape=(s.nx, 1))
    m.set_variable("_tvp", "dist", shape=(s.nx, 1))
    m.set_variable("_tvp", "hold")  # 1: the input is held (beyond the control horizon)
    m.set_rhs("x", step(x, u))
    m.set_rhs("u_prev", u)
    m.setup()
    return m


def _mpc(m: Any, model: pj.PINNModel, settings: mpc.MPCSettings, target: dict) -> Any:
    """do-mpc's MPC on the model ``m`` with the horizon, weights, bounds and moves of
    ``settings``; ``target`` holds the setpoint and the disturbance estimate of the step."""
    import casadi as ca
    import do_mpc

    s = model.system
    ctrl = do_mpc.controller.MPC(m)
    ctrl.settings.n_horizon = int(settings.P)
    ctrl.settings.n_robust = 0
    ctrl.settings.t_step = float(s.dt)
    ctrl.settings.state_discretization = "discrete"
    ctrl.settings.store_full_solution = True
    ctrl.settings.supress_ipopt_output()
    x, ref, dist = m.x["x"], m.tvp["ref"], m.tvp["dist"]
    alpha = ca.DM(np.asarray(settings.alpha, float))
    err = ref - (x + dist)
    cost = ca.sum1(alpha * err**2)
    ctrl.set_objective(lterm=cost, mterm=cost)
    ctrl.set_rterm(u=np.asarray(settings.beta, float))
    ctrl.bounds["lower", "_u", "u"] = np.asarray(settings.u_lo, float)
    ctrl.bounds["upper", "_u", "u"] = np.asarray(settings.u_hi, float)
    du = m.u["u"] - m.x["u_prev"]
    reach = ca.DM(np.asarray(settings.du_max, float)) * (1.0 - m.tvp["hold"])
    ctrl.set_nl_cons("move_up", du - reach, ub=0.0)
    ctrl.set_nl_cons("move_down", -du - reach, ub=0.0)
    tvp = ctrl.get_tvp_template()

    def tvp_fun(t_now):
        for k in range(int(settings.P) + 1):
            tvp["_tvp", k, "ref"] = target["ref"]
            tvp["_tvp", k, "dist"] = target["dist"]
            tvp["_tvp", k, "hold"] = float(k >= int(settings.M))
        return tvp

    ctrl.set_tvp_fun(tvp_fun)
    ctrl.setup()
    return ctrl


class _DoMPCStep:
    """do-mpc's MPC behind the step interface of ``pinn_jax.mpc.make_step``; ``reset()`` drops
    its warm start (the closed loop calls it after its warm-up solve)."""

    def __init__(self, model: pj.PINNModel, settings: mpc.MPCSettings) -> None:
        self.settings = settings
        self.target = {"ref": np.zeros(model.system.nx), "dist": np.zeros(model.system.nx)}
        self.ctrl = _mpc(_model(model), model, settings, self.target)
        self.started = False

    def reset(self) -> None:
        self.started = False

    def __call__(self, x, u_prev, x_ref, dist, U_warm, X_warm=None) -> mpc.StepOutput:
        s, ctrl = self.settings, self.ctrl
        self.target["ref"], self.target["dist"] = np.asarray(x_ref, float), np.asarray(dist, float)
        u_prev = np.asarray(u_prev, float)
        x_aug = np.concatenate([np.asarray(x, float), u_prev])
        ctrl.x0, ctrl.u0 = x_aug, u_prev  # the move penalty starts from the applied input
        if not self.started:
            ctrl.set_initial_guess()
            self.started = True
        u = np.asarray(ctrl.make_step(x_aug)).ravel()
        lo = np.maximum(s.u_lo, u_prev - np.asarray(s.du_max))
        u = np.clip(u, lo, np.minimum(s.u_hi, u_prev + np.asarray(s.du_max)))
        stats = ctrl.solver_stats
        xs = np.stack([np.asarray(ctrl.opt_x_num["_x", k, 0, 0, "x"]).ravel()
                       for k in range(1, int(s.P) + 1)])
        plan = np.stack([np.asarray(ctrl.opt_x_num["_u", k, 0, "u"]).ravel()
                         for k in range(int(s.M))])
        # the objective value is not compared (warm_value -inf: an unsuccessful solve falls back
        # to the previous plan, as for the CasADi peer)
        return mpc.StepOutput(u, plan, xs, np.asarray(0.0),
                              np.asarray(int(stats.get("iter_count", -1))),
                              np.asarray(bool(stats["success"])), np.asarray(0.0),
                              np.asarray(-np.inf), np.asarray(0.0))


def do_mpc_controller(model: pj.PINNModel) -> closed_loop.Controller:
    """The closed-loop controller of do-mpc on ``model``: ``make_step(settings)`` builds the
    do-mpc MPC and returns the step interface of ``pinn_jax.mpc.make_step``."""

    def make_step(settings: mpc.MPCSettings) -> _DoMPCStep:
        return _DoMPCStep(model, settings)

    return closed_loop.Controller(model.step, model.domain_excess, "do-mpc[pinn]", make_step)


def compare(steps: int | None = None, seed: int = 0) -> dict[str, Any]:
    """ISE and time per step of do-mpc and pinn_jax on the PINN, same closed loop."""
    exp = config.experiment(config.compose("mpc", ["case=cstr", f"seed={seed}"]))
    model = pj.load_pinn("models/cstr", system=exp.system)
    out = {}
    for name, ctrl in (("do-mpc", do_mpc_controller(model)),
                       ("pinn_jax", closed_loop.pinn_controller(model))):
        t = time.perf_counter()
        summ = exp.run(ctrl, steps=steps, progress=False)["summary"]
        out[name] = {"ise": float(summ["ise"]), "solve_time_ms": summ["solve_time_ms"],
                     "not_converged": summ["not_converged"], "fallbacks": summ["fallbacks"],
                     "wall_s": time.perf_counter() - t}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(compare(a.steps, a.seed), indent=1))
