"""Many closed loops in one jitted program: ``run_batch`` (``python -m pinn_jax.scenarios``
runs it from a config: ``pinn_jax.cli.scenarios``).

A batch of N scenarios (``ScenarioSet``: start states, previous inputs, setpoint schedules,
measurement noise and, optionally, plant parameters per scenario) runs as ``vmap`` over the
scenarios and ``lax.scan`` over the steps, the MPC step (``mpc.make_batch_step``: the other
starts of the multi-start only for the scenarios whose warm solution triggers them) and the
plant step both inside.  Scenario i follows exactly the closed loop of
``closed_loop.run`` with the same noise: the same offset-free filter, the same fallback rules
(a non-finite measurement or solve, an infeasible move, a solve stopped by its iteration cap
with a worse objective than the shifted plan), decided per scenario with ``where``.
Scenarios run in chunks of ``chunk`` (memory is bounded by the chunk; the last chunk is padded
and the padding dropped).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from pinn_jax import mpc, reference
from pinn_jax._types import Array
from pinn_jax.closed_loop import Controller
from pinn_jax.systems.base import System


class ScenarioSet(NamedTuple):
    """N closed-loop scenarios.

    Attributes:
        x0: (N, nx) plant start states.
        u_prev: (N, nu) inputs applied before the first step.
        setpoint: (N, steps, n_tracked) setpoints of the tracked states at each step.
        noise: (N, steps, nx) measurement noise added to the plant state at each step.
        params: plant-parameter overrides, each (N,) (the model stays nominal); may be empty.
        seeds: (N,) the noise seed of each scenario (for the records).
    """

    x0: np.ndarray
    u_prev: np.ndarray
    setpoint: np.ndarray
    noise: np.ndarray
    params: Mapping[str, np.ndarray]
    seeds: np.ndarray

    @property
    def n(self) -> int:
        return int(self.x0.shape[0])

    @property
    def steps(self) -> int:
        return int(self.setpoint.shape[1])


def noise_of_seed(sys: System, seed: int, steps: int) -> np.ndarray:
    """The measurement noise (steps, nx) of ``closed_loop.run`` with ``seed``."""
    return np.random.default_rng(int(seed)).normal(0.0, sys.noise_std, size=(steps, sys.nx))


def from_seeds(sys: System, x0: np.ndarray, u_prev: np.ndarray, setpoint: np.ndarray,
               seeds: list[int] | np.ndarray) -> ScenarioSet:
    """One scenario per seed: the same start, inputs and setpoints (steps, n_tracked), the noise
    of ``closed_loop.run(seed=...)``."""
    seeds = np.asarray(seeds, np.int64)
    steps = setpoint.shape[0]
    n = seeds.size
    return ScenarioSet(np.tile(np.asarray(x0, np.float64), (n, 1)),
                       np.tile(np.asarray(u_prev, np.float64), (n, 1)),
                       np.tile(np.asarray(setpoint, np.float64)[None], (n, 1, 1)),
                       np.stack([noise_of_seed(sys, s, steps) for s in seeds]), {}, seeds)


def steady_state_map(sys: System, samples: int, seed: int = 0, settle_steps: int = 200
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Steady states of the plant: ``samples`` constant inputs drawn uniformly in the bounds,
    each held for ``settle_steps`` sampling steps from ``x_nominal`` (accurate integrator);
    returns the inputs (m, nu) and states (m, nx) of the runs that end finite, inside the state
    box and settled (the last step moves no state by more than 1e-6 of its range)."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(sys.u_lo, sys.u_hi, (int(samples), sys.nu))
    t = settle_steps * sys.dt
    acc = reference.ACCURATE._replace(throw=False)
    x0 = jnp.asarray(sys.x_nominal)

    @jax.jit
    def settle(u):
        x = reference._step(sys, x0, u, jnp.asarray(t - sys.dt), reference._params(sys, None),
                            acc)
        return x, reference._step(sys, x, u, jnp.asarray(sys.dt), reference._params(sys, None),
                                  acc)

    X1, X2 = (np.asarray(a) for a in jax.vmap(settle)(jnp.asarray(U)))
    span = sys.x_hi - sys.x_lo
    keep = (np.all(np.isfinite(X2), axis=1) & np.all((X2 >= sys.x_lo) & (X2 <= sys.x_hi), axis=1)
            & np.all(np.abs(X2 - X1) <= 1e-6 * span, axis=1))
    if np.sum(keep) < 2:
        raise ValueError(f"steady-state map of {sys.name!r}: only {int(np.sum(keep))} of "
                         f"{samples} input samples settle inside the state box")
    return U[keep], X2[keep]


def randomized(sys: System, *, n: int, steps: int, tracked: tuple[int, ...], segments: int,
               seed: int, steady: tuple[np.ndarray, np.ndarray],
               param_spread: Mapping[str, float] | None = None) -> ScenarioSet:
    """N random scenarios from the steady-state map ``steady`` (inputs, states): each starts at
    a steady state with its input, tracks ``segments`` setpoints of equal length drawn from the
    map's states (so each is reachable within the input bounds), sees fresh noise, and, with
    ``param_spread`` {name: s}, a plant whose parameter is nominal * (1 + s * uniform(-1, 1))."""
    U, X = steady
    rng = np.random.default_rng(int(seed))
    start = rng.integers(len(U), size=n)
    sp_idx = rng.integers(len(U), size=(n, segments))
    bounds = np.linspace(0, steps, segments + 1).round().astype(int)
    setpoint = np.empty((n, steps, len(tracked)))
    for j in range(segments):
        setpoint[:, bounds[j]:bounds[j + 1]] = X[sp_idx[:, j]][:, None, list(tracked)]
    noise = rng.normal(0.0, sys.noise_std, size=(n, steps, sys.nx))
    params = {}
    for k, v in (param_spread or {}).items():
        if k not in sys.params:
            raise ValueError(f"scenarios.param_spread: {k!r} is not a parameter of {sys.name!r}")
        params[k] = float(sys.params[k]) * (1.0 + float(v) * rng.uniform(-1.0, 1.0, n))
    return ScenarioSet(X[start].copy(), U[start].copy(), setpoint, noise, params,
                       np.full(n, int(seed), np.int64))


class _Carry(NamedTuple):
    x: Array  # plant state (nx,)
    u_last: Array
    plan: Array  # (M, nu)
    x_warm: Array  # (P, nx), NaN: none
    dist: Array
    last_meas: Array
    last_u: Array
    have_last: Array
    k: Array


def make_batch_loop(sys: System, controller: Controller, settings: mpc.MPCSettings,
                    tracked: tuple[int, ...], plant: reference.Integrator | None = None,
                    capacity: int | None = None):
    """A jitted ``loop(x0 (N, nx), u_prev (N, nu), setpoint (N, steps, n_tr), noise (N, steps,
    nx), params {name: (N,)}) -> records`` running N closed loops; records are arrays with
    leading axes (N, steps)."""
    if controller.make_step is not None:
        raise ValueError(f"controller {controller.name!r} has its own (non-JAX) step and cannot "
                         "run batched; use model=pinn or model=true")
    s = settings
    nx = sys.nx
    tr = jnp.asarray(tracked)
    step = mpc.make_batch_step(controller.predictor, s, controller.domain_fn, capacity)
    pred1 = jax.vmap(controller.predictor)
    lo, hi, du = (jnp.asarray(sys.u_lo), jnp.asarray(sys.u_hi), jnp.asarray(sys.du_max))

    def feasible(u, u_prev):  # (N,): the sequential loop's test, 1e-9 on both violations
        b, m = mpc.input_violations(u, u_prev, lo, hi, du)
        return (b <= 1e-9) & (m <= 1e-9)
    bounded = mpc.has_state_bounds(s, nx)
    # a failed plant integration gives NaN (that scenario falls back), not an error for all
    plant = (reference.ACCURATE if plant is None else plant)._replace(throw=False)

    def plant_step(x, u, p):
        return reference._step(sys, x, u, jnp.asarray(sys.dt), {**reference._params(sys, None),
                                                                **p}, plant)

    def body(carry: _Carry, inp):
        noise_k, sp_k, params = inp  # params: {name: (N,)}
        c = carry
        xm = c.x + noise_k
        meas_ok = jnp.all(jnp.isfinite(xm), axis=-1)
        if s.offset_free:
            innov = xm - pred1(c.last_meas, c.last_u)
            upd = c.have_last & meas_ok & jnp.all(jnp.isfinite(innov), axis=-1)
            dist = jnp.where(upd[:, None], c.dist + s.offset_filter * (innov - c.dist), c.dist)
        else:
            dist = c.dist
        x_ref = jnp.zeros_like(xm).at[:, tr].set(sp_k)
        x_in = jnp.where(meas_ok[:, None], xm, c.x)  # a finite stand-in; the result is discarded
        out = step(x_in, c.u_last, x_ref, dist, c.plan, c.x_warm)
        feas = feasible(out.u, c.u_last)
        ok = (meas_ok & jnp.all(jnp.isfinite(out.u), axis=-1) & feas & jnp.isfinite(out.value)
              & jnp.all(jnp.isfinite(out.x_pred), axis=(-2, -1)))
        capped_worse = ~out.converged & (c.k > 0) & (out.value > out.warm_value)
        ok = ok & ~capped_worse
        shifted0 = jax.vmap(mpc.shift_plan)(c.plan)[:, 0]
        u_fb = jnp.where(c.k > 0, shifted0, c.u_last)
        fb_ok = feasible(u_fb, c.u_last)
        u_fb = jnp.where(fb_ok[:, None], u_fb, c.u_last)
        u_apply = jnp.where(ok[:, None], out.u, u_fb)
        plan = jnp.where(ok[:, None, None], jax.vmap(mpc.shift_plan)(out.plan),
                         jnp.broadcast_to(u_apply[:, None, :], c.plan.shape))
        x_warm = jnp.where(ok[:, None, None], jax.vmap(mpc.shift_plan)(out.x_pred), jnp.nan)
        x_next = jax.vmap(plant_step)(c.x, u_apply, params)
        new = _Carry(x_next, u_apply, plan, x_warm, dist,
                     jnp.where(meas_ok[:, None], xm, c.last_meas),
                     jnp.where(meas_ok[:, None], u_apply, c.last_u), c.have_last | meas_ok,
                     c.k + 1)
        rec = {"x_next": x_next, "x_measured": xm, "u": u_apply,
               "objective": jnp.where(ok, out.value, jnp.nan),
               "iterations": jnp.where(ok, out.iters, 0), "converged": ok & out.converged,
               "fallback": ~ok, "solver_failed": ~ok & meas_ok,
               "domain_excess": jnp.where(ok, out.domain_excess, 0.0),
               "plan_state_excess": jnp.where(ok, out.state_excess, 0.0) if bounded
               else jnp.zeros_like(out.value),
               "disturbance": dist}
        return new, rec

    @jax.jit
    def loop(x0, u_prev, setpoint, noise, params):
        n = x0.shape[0]
        carry = _Carry(x0, u_prev, jnp.broadcast_to(u_prev[:, None, :], (n, s.M, sys.nu)),
                       jnp.full((n, s.P, nx), jnp.nan), jnp.zeros((n, nx)), x0, u_prev,
                       jnp.zeros(n, bool), jnp.asarray(0))
        steps = noise.shape[1]
        params_seq = jax.tree_util.tree_map(
            lambda a: jnp.broadcast_to(a, (steps,) + a.shape), params)
        _, recs = jax.lax.scan(body, carry, (jnp.moveaxis(noise, 1, 0),
                                             jnp.moveaxis(setpoint, 1, 0), params_seq))
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), recs)

    return loop


def move_cost(u: Array, u_prev: Array, du_max: Array) -> Array:
    """The move cost sum((du / du_max)^2) over the last axis of ``u`` (..., nu) after ``u_prev``
    (..., nu).  Array methods only: NumPy on NumPy arrays, JAX inside ``jit``."""
    return (((u - u_prev) / du_max) ** 2).sum(axis=-1)


def make_closed_loop_cost(sys: System, predictor, settings: mpc.MPCSettings,
                          tracked: tuple[int, ...], plant: reference.Integrator,
                          domain_fn=None, move_weight: float = 0.0,
                          capacity: int | None = None):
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
    through) and carries the plan as the next warm start.  So ``jax.grad(cost)`` gives the
    exact sensitivity of the mean cost to the tunables along the realised trajectories.  The
    sequential loop's fallbacks (a non-finite measurement or solve) are not applied: a
    non-finite step makes the cost non-finite.  The multi-start choice and the active sets are
    fixed choices in the derivative (see ``make_solution``).  Use the ``gn`` solver (and
    ``multistart="on_bounds"``): batched, the jaxopt solvers run every problem for as long as
    the slowest."""
    s = settings
    solve = mpc.make_batch_solution(predictor, s, domain_fn, capacity)
    tr = jnp.asarray(tracked)
    du_max = jnp.asarray(sys.du_max)
    plant = plant._replace(throw=False)
    pnom = reference._params(sys, None)
    plant_step = jax.vmap(lambda x, u, p: reference._step(sys, x, u, jnp.asarray(sys.dt),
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
                dist = jnp.where(k > 0, dist + gain * (innov - dist), dist)
            x_ref = jnp.zeros_like(xm).at[:, tr].set(sp_k)
            U = solve(xm, u_last, x_ref, dist, plan, w)
            u = U[:, 0]
            x_next = plant_step(x, u, pp)
            c_k = (jnp.sum((x_next[:, tr] - sp_k) ** 2, axis=1)
                   + move_weight * move_cost(u, u_last, du_max))
            return (x_next, u, jax.vmap(mpc.shift_plan)(U), dist, xm, u, k + 1), c_k

        init = (x0, u_prev, jnp.broadcast_to(u_prev[:, None], (n, s.M, sys.nu)),
                jnp.zeros((n, sys.nx)), x0, u_prev, jnp.asarray(0))
        _, costs = jax.lax.scan(body, init, (jnp.swapaxes(noise, 0, 1),
                                             jnp.swapaxes(setpoint, 0, 1)))
        return jnp.mean(jnp.sum(costs, axis=0))

    return cost


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    if a.shape[0] == n:
        return a
    return np.concatenate([a, np.repeat(a[-1:], n - a.shape[0], axis=0)], axis=0)


def run_batch(sys: System, controller: Controller, settings: mpc.MPCSettings,
              scenarios: ScenarioSet, *, tracked: int | tuple[int, ...], chunk: int | None = None,
              plant: reference.Integrator | None = None, capacity: int | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the N closed loops of ``scenarios`` in chunks of ``chunk`` (default: all at once);
    returns ``records`` (arrays with leading axes (N, steps); ``x_plant`` (N, steps + 1, nx))
    and ``summary`` (per-scenario lists and totals, see ``summarise``)."""
    tracked = (int(tracked),) if np.ndim(tracked) == 0 else tuple(int(i) for i in tracked)
    n = scenarios.n
    chunk = n if chunk is None else int(chunk)
    if not 1 <= chunk <= n:
        raise ValueError(f"scenarios.chunk={chunk}: must be in [1, n={n}]")
    unknown = set(scenarios.params) - set(sys.params)
    if unknown:
        raise ValueError(f"scenario parameters {sorted(unknown)} are not parameters of "
                         f"{sys.name!r} ({sorted(sys.params)})")
    loop = make_batch_loop(sys, controller, settings, tracked, plant, capacity)
    arrays = (scenarios.x0, scenarios.u_prev, scenarios.setpoint, scenarios.noise)
    params = {k: np.asarray(v, np.float64) for k, v in scenarios.params.items()}

    def chunk_args(i0):
        i1 = min(i0 + chunk, n)
        return (*(jnp.asarray(_pad(a[i0:i1], chunk)) for a in arrays),
                {k: jnp.asarray(_pad(v[i0:i1], chunk)) for k, v in params.items()}), i1 - i0

    t0 = time.perf_counter()
    args0, _ = chunk_args(0)
    compiled = loop.lower(*args0).compile()
    compile_s = time.perf_counter() - t0
    parts: list[dict[str, np.ndarray]] = []
    t1 = time.perf_counter()
    bar = tqdm(range(0, n, chunk), desc=f"scenarios {sys.name} [{controller.name}]",
               disable=not progress, dynamic_ncols=True)
    for i0 in bar:
        args, m = chunk_args(i0)
        rec = jax.block_until_ready(compiled(*args))
        parts.append({k: np.asarray(v)[:m] for k, v in rec.items()})
        bar.set_postfix_str(f"{i0 + m}/{n} scenarios", refresh=False)
    bar.close()
    wall_s = time.perf_counter() - t1
    records = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    records["x_plant"] = np.concatenate([scenarios.x0[:, None], records.pop("x_next")], axis=1)
    records["setpoint"] = scenarios.setpoint
    records["u_prev"] = scenarios.u_prev
    summary = summarise(sys, settings, records, tracked)
    summary.update({"case": sys.name, "predictor": controller.name,
                    "model": controller.name.split("[")[0], "n": n,
                    "steps": scenarios.steps, "steps_total": n * scenarios.steps,
                    "chunk": chunk, "compile_s": compile_s, "wall_s": wall_s,
                    "steps_per_s": n * scenarios.steps / wall_s,
                    "seeds": scenarios.seeds.tolist(),
                    "params": sorted(scenarios.params)})
    return {"summary": summary, "records": records}


def summarise(sys: System, settings: mpc.MPCSettings, records: Mapping[str, np.ndarray],
              tracked: tuple[int, ...]) -> dict[str, Any]:
    """Per-scenario figures of batched records, with the definitions of ``closed_loop.run``:
    ``ise`` / ``ise_per_output`` (tracked states against their setpoints), ``move_cost``
    (``move_cost`` of the applied moves, summed over the steps), the largest bound
    and move violations, the plant's state-limit excess, fallbacks and non-converged steps."""
    tr = list(tracked)
    err = records["x_plant"][:, 1:, tr] - records["setpoint"]  # (N, steps, n_tr)
    u = records["u"]
    u_full = np.concatenate([records["u_prev"][:, None], u], axis=1)
    b, m = (v.max(axis=1) for v in mpc.input_violations(u, u_full[:, :-1], sys.u_lo, sys.u_hi,
                                                           sys.du_max))
    moves = move_cost(u, u_full[:, :-1], np.asarray(sys.du_max)).sum(axis=1)
    xs = records["x_plant"][:, 1:]
    x_exc = np.asarray(mpc.state_excess(jnp.asarray(xs.reshape(-1, sys.nx)), settings)).reshape(
        xs.shape).max(axis=2) if mpc.has_state_bounds(settings, sys.nx) else np.zeros(xs.shape[:2])
    fb = records["fallback"]
    return {
        "tracked": tr,
        "tracked_names": [sys.state_names[i] for i in tr],
        "ise": np.sum(err**2, axis=(1, 2)).tolist(),
        "ise_per_output": np.sum(err**2, axis=1).tolist(),
        "move_cost": moves.tolist(),
        "bound_violation_max": float(np.max(b)),
        "move_violation_max": float(np.max(m)),
        "bound_violation_per_scenario": b.tolist(),
        "move_violation_per_scenario": m.tolist(),
        "state_violation_max": float(np.max(x_exc)),
        "state_violation_per_scenario": x_exc.max(axis=1).tolist(),
        "fallbacks": np.sum(fb, axis=1).tolist(),
        "fallbacks_total": int(np.sum(fb)),
        "not_converged": np.sum(~records["converged"] & ~fb, axis=1).tolist(),
        "not_converged_total": int(np.sum(~records["converged"] & ~fb)),
        "iterations_median": float(np.median(records["iterations"])),
    }


__all__ = ["ScenarioSet", "from_seeds", "make_batch_loop", "make_closed_loop_cost", "move_cost",
           "noise_of_seed", "randomized", "run_batch", "steady_state_map", "summarise"]
