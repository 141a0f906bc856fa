"""The guard's cost (``guard``): the error bound of a full P-step horizon against the median
PINN-MPC step, and the nominal closed loop guarded and unguarded side by side."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, mpc
from pinn_jax.cli import setup

from ._case import Case
from ._timing import latency

ROUNDS = 5
"""Closed-loop runs per controller, interleaved; the step figure is their median."""
GUARD_KEYS = ("ise", "solve_time_ms", "guard_steps", "guard_bound_max", "fallbacks",
              "max_bound_violation", "max_move_violation")


def guard_section(case: Case) -> dict[str, Any]:
    """On noise seed 0 and the case's full schedule: the PINN-MPC unguarded and guarded (the
    shipped ``mpc.guard``), their ISEs and median steps (the median over ``ROUNDS``
    interleaved runs of each run's median step); on the first step, the latency of
    the guard's horizon bound as a call of its own, and its marginal cost fused in the MPC
    step (the step with its bound, as the loop runs it, less the step alone; a warm step
    from the first solve's plan), each also as a share of the unguarded median closed-loop
    step; the latencies are medians over ``ROUNDS`` interleaved rounds."""
    exp = case.exp
    m = setup.load_model(exp)
    plain = closed_loop.pinn_controller(m)
    guarded = setup.guarded(exp, plain, m)
    ctrls = (("unguarded", plain), ("guarded", guarded))
    rounds = [{name: exp.run(ctrl, seed=0, progress=False)["summary"] for name, ctrl in ctrls}
              for _ in range(ROUNDS)]  # interleaved, so that a drift of the machine hits both
    out: dict[str, Any] = {name: {k: v[k] for k in GUARD_KEYS} for name, v in rounds[0].items()}
    for name, _ in ctrls:
        out[name]["solve_time_ms_median_per_round"] = [
            r[name]["solve_time_ms"]["median"] for r in rounds]
    out["guard"] = dict(exp.guard._asdict())
    s = exp.settings
    x0, up = jnp.asarray(exp.x0), jnp.asarray(exp.u_prev)
    ref = jnp.zeros(exp.system.nx).at[jnp.asarray(exp.tracked)].set(
        jnp.asarray(exp.setpoint[0]))
    step = mpc.make_step(m.step, s)
    sol = step(x0, up, ref, jnp.zeros(exp.system.nx), jnp.tile(up, (s.M, 1)))
    args = (x0, up, ref, jnp.zeros(exp.system.nx), sol.plan, sol.x_pred)  # warm, as in the loop
    # the solve is an output as in the loop, so that no part of the step is dead code here
    fused = jax.jit(lambda *a: (lambda o: (o, guarded.guard.check(a[0], o.plan, o.x_pred)[0]))(
        step(*a)))
    lat = {"bound": [], "step": [], "fused": []}
    for _ in range(ROUNDS):
        lat["bound"].append(latency(guarded.guard.bound, x0, sol.plan, sol.x_pred, n=400))
        lat["step"].append(latency(step, *args, n=400))
        lat["fused"].append(latency(fused, *args, n=400))
    bound_ms, step_ms, fused_ms = (float(np.median(lat[k])) for k in ("bound", "step", "fused"))
    median = {k: float(np.median(out[k]["solve_time_ms_median_per_round"]))
              for k in ("unguarded", "guarded")}
    out.update(step_median_ms=median, bound_ms=bound_ms,
               bound_share_of_step=bound_ms / median["unguarded"],
               step_ms=step_ms, step_with_bound_ms=fused_ms, bound_in_step_ms=fused_ms - step_ms,
               bound_in_step_share=(fused_ms - step_ms) / median["unguarded"],
               guarded_over_unguarded_step=median["guarded"] / median["unguarded"],
               ise_bitwise=bool(np.float64(out["guarded"]["ise"]) == np.float64(
                   out["unguarded"]["ise"])))
    return out
