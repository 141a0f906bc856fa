"""The differentiable closed loop: the mean closed-loop cost of N scenarios as a function of
the MPC's tunables (``make_closed_loop_cost``), for ``pinn_jax.tune``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pinn_jax import closed_loop, mpc, reference
from pinn_jax._types import Array
from pinn_jax.scenarios._loop import FALLBACK_BLOCK
from pinn_jax.systems.base import System


def make_closed_loop_cost(system: System, predictor, settings: mpc.MPCSettings,
                          tracked: tuple[int, ...], plant: reference.Integrator,
                          domain_fn=None, move_weight: float = 0.0,
                          capacity: int | None = None, guard: Any = None) -> Callable:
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
    the slowest.

    With a ``guard`` (``closed_loop.make_guard``), each step decides as the other loops do
    (``closed_loop.guard_decision``); where it fires, the move is the fallback's, solved from
    the PINN's plan, and the next innovation uses the fallback's prediction.  In the
    derivative the decisions and the fallback's moves are fixed: the error-controlled
    integrator is reverse-mode only, and the implicit derivative needs forward mode."""
    s = settings
    solve = mpc.make_batch_solution(predictor, s, domain_fn, capacity)
    tr = jnp.asarray(tracked)
    du_max = jnp.asarray(system.du_max)
    plant = plant._replace(throw=False)
    plant_step = jax.vmap(reference.sample_step(system, plant))
    predict = jax.vmap(predictor)
    g = None if guard is None else _guard_parts(guard, s, predictor, capacity)

    @jax.jit
    def cost(params, x0, u_prev, setpoint, noise, plant_params=None):
        w = {k: v for k, v in params.items() if k in mpc.TUNABLES}
        pp = {} if plant_params is None else plant_params
        gain = params.get("offset_filter", s.offset_filter)
        n = x0.shape[0]

        def body(c, inp):
            x, u_last, plan, dist, last_meas, last_u, k, calm, guarded = c
            noise_k, sp_k = inp  # (N, nx), (N, n_tr)
            xm = x + noise_k
            if s.offset_free:
                pred = predict(last_meas, last_u).astype(xm.dtype)
                if g is not None:
                    pred = _fallback_where(g.predict, guarded, (last_meas, last_u), pred)
                dist = closed_loop.filter_offset(dist, xm - pred, gain, k > 0)
            x_ref = jnp.zeros_like(xm).at[:, tr].set(sp_k)
            U = solve(xm, u_last, x_ref, dist, plan, w)
            if g is not None:
                U, calm, guarded = _guarded_plan(g, guard.settings.hysteresis,
                                                 (xm, u_last, x_ref, dist), U, w, calm)
            u = U[:, 0]
            x_next = plant_step(x, u, pp)
            c_k = (jnp.sum((x_next[:, tr] - sp_k) ** 2, axis=1)
                   + move_weight * closed_loop.move_cost(u, u_last, du_max))
            return (x_next, u, closed_loop.warm_start(U), dist, xm, u, k + 1, calm,
                    guarded), c_k

        calm0 = 0 if guard is None else guard.settings.hysteresis + 1
        init = (x0, u_prev, jnp.broadcast_to(u_prev[:, None], (n, s.M, system.nu)),
                jnp.zeros((n, system.nx)), x0, u_prev, jnp.asarray(0), jnp.full(n, calm0),
                jnp.zeros(n, bool))
        _, costs = jax.lax.scan(body, init, (jnp.swapaxes(noise, 0, 1),
                                             jnp.swapaxes(setpoint, 0, 1)))
        return jnp.mean(jnp.sum(costs, axis=0))

    return cost


class _Guard(NamedTuple):
    ratio: Callable  # (x (N, nx), U (N, M, nu)) -> the plans' bound over tolerance (N,)
    solve: Callable  # the fallback's batched solution map
    predict: Callable  # the fallback's one-step predictor, vmapped


def _guard_parts(guard: Any, s: mpc.MPCSettings, predictor: Callable,
                 capacity: int | None) -> _Guard:
    def ratio(x, U):
        xs = mpc.predict_horizon(predictor, x, mpc.horizon_inputs(U, s.P))
        r = guard.check(x, U, xs)[0]
        return jnp.where(jnp.all(jnp.isfinite(U)), r, jnp.inf)

    fb = guard.fallback.predictor
    return _Guard(jax.vmap(ratio), mpc.make_batch_solution(fb, s, None, capacity),
                  jax.vmap(fb))


def _guarded_plan(g: _Guard, hysteresis: int, problem: tuple, U: Array, w: Any, calm: Array
                  ) -> tuple[Array, Array, Array]:
    """The guard on the PINN plans U (N, M, nu) of the problems (x, u_last, x_ref, dist): the
    decision (``closed_loop.guard_decision``), and where it fires the fallback's plan from U;
    the plans, the new calm count and which scenarios ran on the fallback."""
    const = jax.lax.stop_gradient
    use, calm = closed_loop.guard_decision(g.ratio(const(problem[0]), const(U)), calm,
                                           hysteresis)
    U = _fallback_where(lambda *a: g.solve(*a, const(w)), use, (*problem, U), U)
    return U, calm, use


def _fallback_where(fn: Callable, use: Array, args: tuple, out: Array) -> Array:
    """``out`` with the rows where ``use`` replaced by ``fn``'s (the fallback's), computed for
    those rows only and held fixed in the derivative."""
    const = jax.lax.stop_gradient
    alt = mpc.masked_blocks(fn, use, tuple(const(a) for a in args), const(out), FALLBACK_BLOCK)
    return jnp.where(use.reshape(use.shape + (1,) * (out.ndim - 1)), const(alt), out)
