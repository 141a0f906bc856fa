"""The batched closed loop: N scenarios as ``vmap`` over the scenarios and ``lax.scan`` over
the steps (``make_batch_loop``), run in chunks with its summary (``run_batch``)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from pinn_jax import closed_loop, mpc, reference
from pinn_jax._types import Array
from pinn_jax.closed_loop import Controller
from pinn_jax.scenarios import _plant
from pinn_jax.scenarios._sets import ScenarioSet
from pinn_jax.systems.base import System

DEPRECATED = {
    "bound_violation_max": "max_bound_violation",
    "move_violation_max": "max_move_violation",
    "compile_s": "compile_time_s",
    "fallbacks_total": "fallbacks",
    "not_converged_total": "not_converged",
    "bound_violation_per_scenario": "max_bound_violation_per_scenario",
    "move_violation_per_scenario": "max_move_violation_per_scenario",
    "state_violation_per_scenario": "state_violation_max_per_scenario",
}
"""Old ``scenarios.json`` names (kept for one release, deprecated) and the names that replace
them, those of ``summary.json``; ``iterations_median`` is ``iterations["median"]``."""


FALLBACK_BLOCK = 1
"""The scenarios solved together on the guard's fallback: one at a time.  Its adaptive
integrator under ``vmap`` would step every scenario of a block to the block's slowest, and
the fallback is rare, so a loop over the firing scenarios costs least."""


class _Carry(NamedTuple):
    x: Array  # plant state (N, nx)
    u_last: Array
    plan: Array  # (N, M, nu)
    x_warm: Array  # (N, P, nx), NaN: none
    dist: Array
    last_meas: Array
    last_u: Array
    have_last: Array
    k: Array
    calm: Array  # guard: samples in a row under the tolerance (N,)
    guarded: Array  # guard: the last move came from the fallback (N,)


def make_batch_loop(system: System, controller: Controller, settings: mpc.MPCSettings,
                    tracked: tuple[int, ...], plant: reference.Integrator | None = None,
                    capacity: int | None = None):
    """A jitted ``loop(x0 (N, nx), u_prev (N, nu), setpoint (N, steps, n_tr), noise (N, steps,
    nx), params {name: (N,) or (N, steps)}) -> records`` running N closed loops (a parameter
    (N, steps) changes the plant from step to step: a disturbance); records are arrays with
    leading axes (N, steps).  Each step is the sequential loop's, per scenario: the policy of
    ``closed_loop`` (``filter_offset``, ``accept``, ``next_move``, ``step_record``, and with a
    ``controller.guard`` the guard's decision and fallback solves)."""
    if controller.make_step is not None:
        raise ValueError(f"controller {controller.name!r} has its own (non-JAX) step and cannot "
                         "run batched; use model=pinn or model=true")
    s = settings
    nx = system.nx
    tr = jnp.asarray(tracked)
    step = mpc.make_batch_step(controller.predictor, s, controller.domain_fn, capacity)
    pred1 = jax.vmap(controller.predictor)
    limits = closed_loop.input_limits(system, jnp)
    # a failed plant integration gives NaN (that scenario falls back), not an error for all
    plant = (reference.ACCURATE if plant is None else plant)._replace(throw=False)

    plant_step = reference.sample_step(system, plant)

    guard = controller.guard
    fb = None if guard is None else _GuardParts(
        guard, mpc.make_batch_step(guard.fallback.predictor, s, None, capacity),
        jax.vmap(guard.fallback.predictor))

    def body(c: _Carry, inp):
        noise_k, sp_k, params = inp  # params: {name: (N,)}
        xm = c.x + noise_k
        meas_ok = jnp.all(jnp.isfinite(xm), axis=-1)
        dist = c.dist
        if s.offset_free:
            innov = xm - _innovation_prediction(pred1, fb, c)
            dist = closed_loop.filter_offset(c.dist, innov, s.offset_filter, c.have_last & meas_ok)
        x_ref = jnp.zeros_like(xm).at[:, tr].set(sp_k)
        x_in = jnp.where(meas_ok[:, None], xm, c.x)  # a finite stand-in; the result is discarded
        sol = step(x_in, c.u_last, x_ref, dist, c.plan, c.x_warm)
        first = jnp.broadcast_to(c.k == 0, meas_ok.shape)
        calm, active, ratio = c.calm, jnp.zeros_like(meas_ok), jnp.zeros(meas_ok.shape)
        if fb is not None:
            sol, calm, active, ratio = _guarded_batch(fb, sol, (x_in, c.u_last, x_ref, dist),
                                                      c, limits, meas_ok, first)
        ok = closed_loop.accept(sol, c.u_last, limits, meas_ok, first)
        move = closed_loop.next_move(ok, sol, c.plan, c.u_last, first, limits)
        x_next = jax.vmap(plant_step)(c.x, move.u, params)
        new = _Carry(x_next, move.u, move.plan, move.x_warm, dist,
                     jnp.where(meas_ok[:, None], xm, c.last_meas),
                     jnp.where(meas_ok[:, None], move.u, c.last_u), c.have_last | meas_ok,
                     c.k + 1, calm, jnp.where(meas_ok, active, c.guarded))
        rec = {"x_next": x_next, "x_measured": xm, "u": move.u,
               **closed_loop.step_record(ok, meas_ok, sol), "disturbance": dist,
               "guard_bound": ratio, "guard_active": active}
        return new, rec

    @jax.jit
    def loop(x0, u_prev, setpoint, noise, params):
        n = x0.shape[0]
        carry = _Carry(x0, u_prev, jnp.broadcast_to(u_prev[:, None, :], (n, s.M, system.nu)),
                       jnp.full((n, s.P, nx), jnp.nan), jnp.zeros((n, nx)), x0, u_prev,
                       jnp.zeros(n, bool), jnp.asarray(0),
                       jnp.full(n, 0 if guard is None else guard.settings.hysteresis + 1),
                       jnp.zeros(n, bool))
        steps = noise.shape[1]
        params_seq = jax.tree_util.tree_map(  # (N,): constant; (N, steps): one per step
            lambda a: jnp.moveaxis(a, 1, 0) if a.ndim == 2 else jnp.broadcast_to(
                a, (steps,) + a.shape), params)
        _, recs = jax.lax.scan(body, carry, (jnp.moveaxis(noise, 1, 0),
                                             jnp.moveaxis(setpoint, 1, 0), params_seq))
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), recs)

    return loop


class _GuardParts(NamedTuple):
    guard: Any
    step: Any  # the fallback's batched MPC step
    predict: Any  # the fallback's one-step predictor, vmapped


def _innovation_prediction(pred1, fb: _GuardParts | None, c: _Carry) -> Array:
    """The one-step predictions (N, nx) from the last measurements: the fallback's where the
    last move came from it (computed only for those scenarios, in blocks)."""
    p = pred1(c.last_meas, c.last_u)
    if fb is None:
        return p
    return mpc.masked_blocks(fb.predict, c.guarded, (c.last_meas, c.last_u), p, FALLBACK_BLOCK)


def _guarded_batch(fb: _GuardParts, sol: Any, args: tuple, c: _Carry, limits: Any,
                   meas_ok: Array, first: Array) -> tuple[Any, Array, Array, Array]:
    """The guard of the sequential loop for N scenarios: each PINN plan's bound over the
    tolerance, the decision, and where it fires the fallback solved from the carried warm
    start and from the PINN's plan, the lower objective kept (the fallback solves run only in
    the scenarios that fire, ``FALLBACK_BLOCK`` at a time: ``mpc.masked_blocks``)."""
    g = fb.guard
    ok_p = closed_loop.accept(sol, c.u_last, limits, meas_ok, first)
    ratio = jax.vmap(lambda x, p, xs: g.check(x, p, xs)[0])(args[0], sol.plan, sol.x_pred)
    ratio = jnp.where(ok_p, ratio, jnp.inf)
    use, calm = closed_loop.guard_decision(ratio, c.calm, g.settings.hysteresis)
    use = use & meas_ok
    calm = jnp.where(meas_ok, calm, c.calm)
    nodes = jnp.full_like(c.x_warm, jnp.nan)

    def solve_fallback(x, u_last, x_ref, dist, plan, pinn_plan, ok, nodes):
        # the two starts in a loop of two: one fallback solve in the program, not two
        starts = jnp.stack([plan, jnp.where(ok[:, None, None], pinn_plan, plan)])
        both = jax.lax.map(lambda p: fb.step(x, u_last, x_ref, dist, p, nodes), starts)
        first, second = (jax.tree_util.tree_map(lambda v, i=i: v[i], both) for i in (0, 1))
        return closed_loop.lower_objective(first, second)

    sol = mpc.masked_blocks(solve_fallback, use, (*args, c.plan, sol.plan, ok_p, nodes), sol,
                            FALLBACK_BLOCK)
    return sol, calm, use, jnp.where(meas_ok, ratio, 0.0)


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    if a.shape[0] == n:
        return a
    return np.concatenate([a, np.repeat(a[-1:], n - a.shape[0], axis=0)], axis=0)


def _run_chunks(loop, scenarios: ScenarioSet, chunk: int, desc: str, progress: bool
                ) -> tuple[dict[str, np.ndarray], float, float]:
    """Compile ``loop`` for one chunk and run every chunk; the records (padding dropped), the
    compile time and the wall time of the runs (s)."""
    n = scenarios.n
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
    bar = tqdm(range(0, n, chunk), desc=desc, disable=not progress, dynamic_ncols=True)
    for i0 in bar:
        args, m = chunk_args(i0)
        rec = jax.block_until_ready(compiled(*args))
        parts.append({k: np.asarray(v)[:m] for k, v in rec.items()})
        bar.set_postfix_str(f"{i0 + m}/{n} scenarios", refresh=False)
    bar.close()
    wall_s = time.perf_counter() - t1
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, compile_s, wall_s


def run_batch(system: System, controller: Controller, settings: mpc.MPCSettings,
              scenarios: ScenarioSet, *, tracked: int | tuple[int, ...], chunk: int | None = None,
              plant: reference.Integrator | None = None, capacity: int | None = None,
              progress: bool = True, plant_check: int = 0,
              plant_tol: float = _plant.CHECK_TOL) -> dict[str, Any]:
    """Run the N closed loops of ``scenarios`` in chunks of ``chunk`` (default: all at once);
    returns ``records`` (arrays with leading axes (N, steps); ``x_plant`` (N, steps + 1, nx))
    and ``summary`` (see ``summarise``; ``wall_s`` and ``steps_per_s`` time the loop alone).

    ``plant``: the plant's integrator (None: the accurate one, the sequential loop's).  With
    ``plant_check`` > 0 and another plant, that many visited steps are checked against the
    accurate integrator (``check_plant``); the report is ``summary["plant_check"]`` (None
    when not checked) and a ``PlantCheckWarning`` says when it failed (deviation above
    ``plant_tol``)."""
    tracked = (int(tracked),) if np.ndim(tracked) == 0 else tuple(int(i) for i in tracked)
    n = scenarios.n
    chunk = n if chunk is None else int(chunk)
    if not 1 <= chunk <= n:
        raise ValueError(f"scenarios.chunk={chunk}: must be in [1, n={n}]")
    unknown = set(scenarios.params) - set(system.params)
    if unknown:
        raise ValueError(f"scenario parameters {sorted(unknown)} are not parameters of "
                         f"{system.name!r} ({sorted(system.params)})")
    for k, v in scenarios.params.items():
        if np.shape(v) not in ((n,), (n, scenarios.steps)):
            raise ValueError(f"scenario parameter {k!r} has shape {np.shape(v)}: needs (n,) = "
                             f"({n},) or (n, steps) = ({n}, {scenarios.steps})")
    loop = make_batch_loop(system, controller, settings, tracked, plant, capacity)
    records, compile_s, wall_s = _run_chunks(loop, scenarios, chunk,
                                             f"scenarios {system.name} [{controller.name}]",
                                             progress)
    records["x_plant"] = np.concatenate([scenarios.x0[:, None], records.pop("x_next")], axis=1)
    records["setpoint"] = scenarios.setpoint
    records["u_prev"] = scenarios.u_prev
    check = None
    if plant is not None and int(plant_check) > 0:
        check = _plant.check_plant(system, plant, records, scenarios.params,
                                   states=int(plant_check), tol=plant_tol)
        _plant.warn_if_failed(check)
    summary = summarise(system, settings, records, tracked, predictor=controller.name,
                        compile_time_s=compile_s)
    summary.update({"n": n, "steps_total": n * scenarios.steps, "chunk": chunk,
                    "wall_s": wall_s, "steps_per_s": n * scenarios.steps / wall_s,
                    "seeds": scenarios.seeds.tolist(), "params": sorted(scenarios.params),
                    "plant_integrator": _plant.describe(plant), "plant_check": check,
                    "guard": (None if controller.guard is None
                              else dict(controller.guard.settings._asdict()))})
    return {"summary": with_deprecated_names(summary), "records": records}


def summarise(system: System, settings: mpc.MPCSettings, records: Mapping[str, np.ndarray],
              tracked: tuple[int, ...], *, predictor: str = "",
              compile_time_s: float = float("nan")) -> dict[str, Any]:
    """The summary of batched records (``closed_loop.summarise``: the figures and names of
    ``summary.json``).  Per-run figures (``closed_loop.PER_RUN``: ``ise``, ``iae``,
    ``move_cost``, ...) are lists with one entry per scenario; the others
    (``closed_loop.AGGREGATED``: ``max_bound_violation``, ``fallbacks``, ``not_converged``,
    ...) are taken over all scenarios (largest value, total count), each scenario's in
    ``<name>_per_scenario``.  ``records``: those of ``run_batch``."""
    return closed_loop.summarise(system, settings, records, tracked, predictor=predictor,
                                 compile_time_s=compile_time_s)


def with_deprecated_names(summary: Mapping[str, Any]) -> dict[str, Any]:
    """``summary`` with the old ``scenarios.json`` names of ``DEPRECATED`` added beside the
    new ones (and ``iterations_median``).  Deprecated: read the new names; the old ones go in
    the next release.  Note that ``fallbacks`` and ``not_converged`` are now totals (as in
    ``summary.json``); the per-scenario counts are ``fallbacks_per_scenario`` and
    ``not_converged_per_scenario``."""
    out = dict(summary)
    out.update({old: summary[new] for old, new in DEPRECATED.items() if new in summary})
    out["iterations_median"] = summary["iterations"]["median"]
    return out
