"""The differentiable closed loop: the mean closed-loop cost of N scenarios as a function of
the MPC's tunables (``make_closed_loop_cost``), for ``pinn_jax.tune``."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from pinn_jax import closed_loop, mpc, reference
from pinn_jax.systems.base import System


def make_closed_loop_cost(system: System, predictor, settings: mpc.MPCSettings,
                          tracked: tuple[int, ...], plant: reference.Integrator,
                          domain_fn=None, move_weight: float = 0.0,
                          capacity: int | None = None) -> Callable:
    """A differentiable closed loop: ``cost(params, x0 (N, nx), u_prev (N, nu), setpoint (N,
    steps, n_tr), noise (N, steps, nx), plant_params {name: (N,)} = None) -> mean over
    scenarios`` of the closed-loop cost (``plant_params``: the plant's parameter overrides of
    ``ScenarioSet.params``; the model stays nominal), the
    ISE of the tracked states against their setpoints plus ``move_weight`` * sum((du /
    du_max)^2) over the applied moves.

    Each step solves the N MPC problems with ``mpc.make_batch_solution`` (the batched solve of
    ``run_batch``, ``capacity`` as there; derivatives by the implicit function theorem at each
    solution) under ``params`` ({"alpha", "beta"} as in ``make_solution``, and
    ``"offset_filter"``, the output-disturbance filter gain, when ``settings.offset_free``),
    applies the first move to the plant (``plant``: a fixed-step integrator, differentiated
    through) and carries the plan as the next warm start.  The offset filter and the warm
    start are the closed-loop policy's (``closed_loop.filter_offset``,
    ``closed_loop.warm_start``).  So ``jax.grad(cost)`` gives the exact sensitivity of the
    mean cost to the tunables along the realised trajectories.  The policy's fallbacks (a
    non-finite measurement or solve, an infeasible or capped-and-worse solve) are not applied:
    the solution map gives feasible moves by construction, and a non-finite step makes the
    cost non-finite.  The multi-start choice and the active sets are fixed choices in the
    derivative (see ``make_solution``).  Use the ``gn`` solver (and
    ``multistart="on_bounds"``): batched, the jaxopt solvers run every problem for as long as
    the slowest."""
    s = settings
    solve = mpc.make_batch_solution(predictor, s, domain_fn, capacity)
    tr = jnp.asarray(tracked)
    du_max = jnp.asarray(system.du_max)
    plant = plant._replace(throw=False)
    pnom = reference.params(system, None)
    plant_step = jax.vmap(lambda x, u, p: reference.step(system, x, u, jnp.asarray(system.dt),
                                                         {**pnom, **p}, plant))
    predict = jax.vmap(predictor)

    @jax.jit
    def cost(params, x0, u_prev, setpoint, noise, plant_params=None):
        w = {k: v for k, v in params.items() if k in mpc.TUNABLES}
        pp = {} if plant_params is None else plant_params
        gain = params.get("offset_filter", s.offset_filter)
        n = x0.shape[0]

        def body(c, inp):
            x, u_last, plan, dist, last_meas, last_u, k = c
            noise_k, sp_k = inp  # (N, nx), (N, n_tr)
            xm = x + noise_k
            if s.offset_free:
                innov = xm - predict(last_meas, last_u).astype(xm.dtype)
                dist = closed_loop.filter_offset(dist, innov, gain, k > 0)
            x_ref = jnp.zeros_like(xm).at[:, tr].set(sp_k)
            U = solve(xm, u_last, x_ref, dist, plan, w)
            u = U[:, 0]
            x_next = plant_step(x, u, pp)
            c_k = (jnp.sum((x_next[:, tr] - sp_k) ** 2, axis=1)
                   + move_weight * closed_loop.move_cost(u, u_last, du_max))
            return (x_next, u, closed_loop.warm_start(U), dist, xm, u, k + 1), c_k

        init = (x0, u_prev, jnp.broadcast_to(u_prev[:, None], (n, s.M, system.nu)),
                jnp.zeros((n, system.nx)), x0, u_prev, jnp.asarray(0))
        _, costs = jax.lax.scan(body, init, (jnp.swapaxes(noise, 0, 1),
                                             jnp.swapaxes(setpoint, 0, 1)))
        return jnp.mean(jnp.sum(costs, axis=0))

    return cost
