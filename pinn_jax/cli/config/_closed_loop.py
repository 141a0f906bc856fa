"""The ``mpc``, ``closed_loop`` and ``estimator`` sections as typed values, each checked where
it is built: the MPC settings, the tracked and measured states, the setpoint table and the
estimator settings."""

from __future__ import annotations

from typing import Any

import numpy as np
from omegaconf import OmegaConf

from pinn_jax import estimation, mpc
from pinn_jax.cli.config._checks import fail, plain
from pinn_jax.systems.base import System


def _limits(m: Any, key: str, nx: int, fill: float) -> tuple[float, ...]:
    raw = plain(m[key])
    if raw is None:
        return ()
    if not isinstance(raw, list) or len(raw) != nx:
        fail(f"mpc.{key}", raw, f"needs one entry per state ({nx}), null for no limit")
    return tuple(fill if v is None else float(v) for v in raw)


def mpc_settings(system: System, m: Any) -> mpc.MPCSettings:
    """``MPCSettings`` from the ``mpc`` config section, validated against the system."""
    x_min = _limits(m, "x_min", system.nx, -np.inf)
    x_max = _limits(m, "x_max", system.nx, np.inf)
    bounded = bool(x_min or x_max)
    s = mpc.MPCSettings(
        P=int(m.P), M=int(m.M), alpha=tuple(float(a) for a in m.alpha),
        beta=tuple(float(b) for b in m.beta), u_lo=tuple(system.u_lo.tolist()),
        u_hi=tuple(system.u_hi.tolist()), du_max=tuple(system.du_max.tolist()),
        solver=str(m.solver), maxiter=int(m.maxiter), tol=float(m.tol), starts=int(m.starts),
        polish=int(m.polish), offset_free=bool(m.offset_free), trust_region=float(m.trust_region),
        multistart=str(m.multistart), offset_filter=float(m.offset_filter),
        x_min=x_min, x_max=x_max,
        x_scale=tuple((system.x_hi - system.x_lo).tolist()) if bounded else (),
        state_penalty=float(m.state_penalty), state_penalty_width=float(m.state_penalty_width),
        mode=str(m.mode), rti_iterations=int(m.rti_iterations),
        rti_damping=float(m.rti_damping), rti_tol=float(m.rti_tol), jacobian=str(m.jacobian))
    mpc.validate(s, system)
    return s


def check_mpc_extras(m: Any) -> None:
    """The ``mpc`` keys that ``MPCSettings`` does not hold: the PINN dtype, the true-model
    integrator and its RK4 steps, the CasADi peer's collocation."""
    if m.pinn_dtype not in ("float32", "float64"):
        fail("mpc.pinn_dtype", m.pinn_dtype, "must be float32 or float64")
    if m.true_integrator not in ("accurate", "fast", "stiff", "rk4"):
        fail("mpc.true_integrator", m.true_integrator,
             "must be 'accurate', 'fast', 'stiff' or 'rk4'")
    if int(m.rk4_substeps) < 1:
        fail("mpc.rk4_substeps", m.rk4_substeps, "must be >= 1")
    if int(m.peer_elements) < 1 or int(m.peer_degree) < 1:
        fail("mpc.peer_elements/peer_degree", [m.peer_elements, m.peer_degree], "must be >= 1")


def tracked(cfg: Any, system: System) -> tuple[int, ...]:
    """``closed_loop.tracked`` as a tuple of distinct state indices (an int is one state)."""
    raw = cfg.closed_loop.tracked
    items = [raw] if isinstance(raw, int) else list(raw) if OmegaConf.is_list(raw) or isinstance(
        raw, (list, tuple)) else None
    if not items or not all(isinstance(i, int) and not isinstance(i, bool) for i in items):
        fail("closed_loop.tracked", plain(raw), "must be a state index or a list of them")
    if any(not 0 <= i < system.nx for i in items) or len(set(items)) != len(items):
        fail("closed_loop.tracked", items, f"needs distinct state indices in 0..{system.nx - 1} "
             f"({', '.join(f'{i}: {n}' for i, n in enumerate(system.state_names))})")
    return tuple(items)


def setpoint_table(cfg: Any, system: System, tracked_states: tuple[int, ...] | None = None
                   ) -> np.ndarray:
    """``closed_loop.setpoint_values`` as (n_tracked, n_segments) floats, validated against
    ``setpoint_steps``, ``tracked`` (``tracked_states`` when already built) and the state
    bounds."""
    cl = cfg.closed_loop
    tr = tracked(cfg, system) if tracked_states is None else tracked_states
    raw = plain(cl.setpoint_values)
    steps = plain(cl.setpoint_steps)
    nested = bool(raw) and all(isinstance(v, (list, tuple)) for v in raw)
    if not raw or (not nested and any(isinstance(v, (list, tuple)) for v in raw)):
        fail("closed_loop.setpoint_values", raw, "must be a list of numbers (one tracked state) "
             "or one such list per tracked state")
    rows = raw if nested else [raw]
    if len(rows) != len(tr):
        fail("closed_loop.setpoint_values", raw, f"needs one list per tracked state: "
             f"closed_loop.tracked={list(tr)} has {len(tr)}, setpoint_values {len(rows)}")
    for row in rows:
        if len(row) != len(steps):
            fail("closed_loop.setpoint_values", raw, f"each list needs one value per segment of "
                 f"closed_loop.setpoint_steps={steps}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            fail("closed_loop.setpoint_values", raw, "values must be numbers")
    if not steps or steps[0] != 0 or steps != sorted(set(steps)):
        fail("closed_loop.setpoint_steps", steps, "must start at 0 and increase")
    table = np.asarray(rows, np.float64)
    for i, row in zip(tr, table, strict=True):
        lo, hi = system.x_lo[i], system.x_hi[i]
        for v in row:
            if not lo <= v <= hi:
                fail("closed_loop.setpoint_values", raw, f"{v} lies outside the bounds "
                     f"[{lo}, {hi}] of {system.state_names[i]}")
    return table


def measured(cfg: Any, system: System) -> tuple[int, ...]:
    """``closed_loop.measured`` as a tuple of distinct state indices (None: every state)."""
    raw = plain(cfg.closed_loop.measured)
    if raw is None:
        return tuple(range(system.nx))
    items = [raw] if isinstance(raw, int) and not isinstance(raw, bool) else raw
    if (not isinstance(items, list) or not items
            or not all(isinstance(i, int) and not isinstance(i, bool) for i in items)):
        fail("closed_loop.measured", raw, "must be a state index or a list of them (null: all)")
    return estimation.check_measured(items, system)


def estimator_settings(cfg: Any, system: System, measured_states: tuple[int, ...] | None = None
                       ) -> estimation.EstimatorSettings | None:
    """``EstimatorSettings`` of the ``estimator`` section (None for ``kind=none``), validated
    (``measured_states``: ``closed_loop.measured`` when already built); a partial
    ``closed_loop.measured`` with ``kind=none`` is an error."""
    e = cfg.estimator
    meas = measured(cfg, system) if measured_states is None else measured_states
    kind = str(e.kind)
    if kind not in ("none", *estimation.KINDS):
        fail("estimator.kind", kind, f"must be one of none, {', '.join(estimation.KINDS)}")
    if kind == "none":
        if len(meas) < system.nx:
            fail("estimator.kind", kind, f"closed_loop.measured={list(meas)} leaves states "
                 f"{[system.state_names[i] for i in range(system.nx) if i not in meas]} "
                 "unmeasured: set estimator.kind=ekf or mhe")
        return None
    given = {k: [float(v) for v in plain(e[k])] for k in ("q", "q_dist", "r", "p0", "p0_dist")
             if e[k] is not None}
    for k, v in given.items():
        if not all(np.isfinite(x) and x > 0 for x in v):
            fail(f"estimator.{k}", v, "every entry must be finite and > 0 (a std)")
    es = estimation.default_settings(system, kind, meas, bool(cfg.mpc.offset_free),
                                     window=int(e.window), maxiter=int(e.maxiter),
                                     tol=float(e.tol), **given)
    estimation.validate(es, system)
    return es


def guard_settings(system: System, m: Any, P: int) -> Any:
    """``closed_loop.GuardSettings`` of the ``mpc.guard`` section, validated by
    ``closed_loop.validate_guard`` (the key and the bad value named)."""
    from pinn_jax import closed_loop

    g = m.guard
    raw = plain(g.tolerance)
    gs = closed_loop.GuardSettings(bool(g.enabled), tuple(raw) if isinstance(raw, list) else (raw,),
                                   plain(g.steps), str(g.fallback), plain(g.hysteresis))
    closed_loop.validate_guard(gs, system, P)
    return gs._replace(tolerance=tuple(float(t) for t in gs.tolerance))
