"""The guard's cost (``guard``): the error bound of a full P-step horizon against the median
PINN-MPC step, and the nominal closed loop guarded and unguarded side by side."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, mpc
from pinn_jax.cli import setup

from ._case import Case
from ._timing import latency

GUARD_KEYS = ("ise", "solve_time_ms", "guard_steps", "guard_bound_max", "fallbacks",
              "max_bound_violation", "max_move_violation")


def guard_section(case: Case) -> dict[str, Any]:
    """On noise seed 0 and the case's full schedule: the PINN-MPC unguarded and guarded (the
    shipped ``mpc.guard``), their median steps and ISEs; the latency of the guard's horizon
    bound on the first step's plan, and its share of the unguarded median step."""
    exp = case.exp
    m = setup.load_model(exp)
    plain = closed_loop.pinn_controller(m)
    guarded = setup.guarded(exp, plain, m)
    runs = {name: exp.run(ctrl, seed=0, progress=False)["summary"]
            for name, ctrl in (("unguarded", plain), ("guarded", guarded))}
    out: dict[str, Any] = {name: {k: s[k] for k in GUARD_KEYS} for name, s in runs.items()}
    out["guard"] = dict(exp.guard._asdict())
    s = exp.settings
    x0, up = jnp.asarray(exp.x0), jnp.asarray(exp.u_prev)
    ref = jnp.zeros(exp.system.nx).at[jnp.asarray(exp.tracked)].set(
        jnp.asarray(exp.setpoint[0]))
    sol = mpc.make_step(m.step, s)(x0, up, ref, jnp.zeros(exp.system.nx), jnp.tile(up, (s.M, 1)))
    bound_ms = latency(guarded.guard.bound, x0, sol.plan, sol.x_pred)
    median = {k: out[k]["solve_time_ms"]["median"] for k in ("unguarded", "guarded")}
    out.update(bound_ms=bound_ms, bound_share_of_step=bound_ms / median["unguarded"],
               guarded_over_unguarded_step=median["guarded"] / median["unguarded"],
               ise_bitwise=bool(np.float64(out["guarded"]["ise"]) == np.float64(
                   out["unguarded"]["ise"])))
    return out
