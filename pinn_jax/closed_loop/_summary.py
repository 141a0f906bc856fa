"""One summary builder for every closed loop: ``summary.json`` of ``closed_loop.run`` and
``scenarios.json`` of ``scenarios.run_batch`` report the same figures under the same names.

``summarise`` takes records with a leading scenario axis (N, steps, ...) and returns

- ``PER_RUN`` figures (ISE, IAE, move totals, estimation error): one entry per scenario;
- ``AGGREGATED`` figures (largest violations, counts of fallbacks, ...): one value over all
  scenarios, with the values of each scenario in ``<name>_per_scenario``;
- the run's description (case, predictor, tracked states, state limits, MPC settings).

``single`` turns a summary of one scenario into the sequential loop's form: each per-run
list becomes its one entry, the per-scenario lists are dropped.  For one scenario the
aggregated values are the scenario's own, so the two forms agree value for value.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from pinn_jax import mpc
from pinn_jax._types import Array
from pinn_jax.systems.base import System

PER_RUN = ("ise", "iae", "ise_per_output", "iae_per_output", "du_abs_sum", "move_cost",
           "estimation_rmse")
"""Figures of one closed loop, listed per scenario in a batched summary."""

AGGREGATED = ("max_bound_violation", "max_move_violation", "state_violation_max",
              "state_violation_steps", "state_violation_per_state",
              "predicted_state_violation_max", "predicted_state_violation_steps", "fallbacks",
              "solver_failures", "not_converged", "steps_outside_domain", "max_domain_excess",
              "iterations", "predictor_failures", "guard_steps", "guard_bound_max")
"""Figures taken over all scenarios of a batch (largest value or total count), each also
listed per scenario as ``<name>_per_scenario``."""

DESCRIPTION = ("case", "system", "model", "predictor", "steps", "tracked", "tracked_names",
               "state_limits", "mpc")
"""The run's description, the same for every scenario."""

SUMMARY_KEYS = frozenset((*PER_RUN, *AGGREGATED, *DESCRIPTION, "compile_time_s"))
"""The keys that ``summary.json`` and ``scenarios.json`` share."""


def move_cost(u: Array, u_prev: Array, du_max: Array) -> Array:
    """The move cost sum((du / du_max)^2) over the last axis of ``u`` (..., nu) after ``u_prev``
    (..., nu).  Array methods only: NumPy on NumPy arrays, JAX inside ``jit``."""
    return (((u - u_prev) / du_max) ** 2).sum(axis=-1)


def _tracking(system: System, x_plant: np.ndarray, setpoint: np.ndarray, u: np.ndarray,
              u_prev: np.ndarray, tracked: list[int]) -> dict[str, Any]:
    """The tracking and move figures of one scenario: x_plant (steps + 1, nx), setpoint
    (steps, n_tracked), u (steps, nu), u_prev (nu,)."""
    err = x_plant[1:, tracked] - setpoint  # (steps, n_tracked)
    u_full = np.concatenate([u_prev[None], u])
    du = np.diff(u_full, axis=0)
    b, m = mpc.feasibility(u, u_full[:-1], system)
    return {"ise": float(np.sum(err**2)), "iae": float(np.sum(np.abs(err))),
            "ise_per_output": np.sum(err**2, axis=0).tolist(),
            "iae_per_output": np.sum(np.abs(err), axis=0).tolist(),
            "du_abs_sum": np.sum(np.abs(du), axis=0).tolist(),
            "move_cost": float(move_cost(u, u_full[:-1], np.asarray(system.du_max)).sum()),
            "max_bound_violation": b, "max_move_violation": m}


def _rmse(x_est: np.ndarray, x_true: np.ndarray) -> list[float]:
    """Per state, the RMS of the finite entries of x_est - x_true (steps, nx); NaN when none."""
    err = x_est - x_true
    return [float(np.sqrt(np.mean(c[np.isfinite(c)] ** 2))) if np.any(np.isfinite(c))
            else float("nan") for c in err.T]


def _scenario(system: System, rec: Mapping[str, np.ndarray], x_excess: np.ndarray,
              tracked: list[int]) -> dict[str, Any]:
    """Every per-run and aggregated figure of one scenario's records (leading axis steps)."""
    out = _tracking(system, rec["x_plant"], rec["setpoint"], rec["u"], rec["u_prev"], tracked)
    viol = np.max(x_excess, axis=1)
    plan_excess, fb = rec["plan_state_excess"], rec["fallback"]
    x_est = rec["x_estimate"] if "x_estimate" in rec else rec["x_measured"]
    iters = rec["iterations"]
    out.update({
        "estimation_rmse": _rmse(x_est, rec["x_plant"][:-1]),
        "state_violation_max": float(np.max(viol)),
        "state_violation_steps": int(np.sum(viol > 0)),
        "state_violation_per_state": np.max(x_excess, axis=0).tolist(),
        "predicted_state_violation_max": float(np.max(plan_excess)),
        "predicted_state_violation_steps": int(np.sum(plan_excess > 0)),
        "fallbacks": int(np.sum(fb)),
        "solver_failures": int(np.sum(rec["solver_failed"])),
        "not_converged": int(np.sum(~rec["converged"] & ~fb)),
        "steps_outside_domain": int(np.sum(rec["domain_excess"] > 1e-9)),
        "max_domain_excess": float(np.max(rec["domain_excess"])),
        "iterations": {"median": float(np.median(iters)), "max": int(np.max(iters))},
        "predictor_failures": int(np.sum(rec.get("predictor_failed", 0))),
        "guard_steps": int(np.sum(rec.get("guard_active", 0))),
        "guard_bound_max": _finite_max(rec.get("guard_bound", np.zeros(1))),
    })
    return out


def _finite_max(a: np.ndarray) -> float:
    """The largest entry of ``a``; 1e300 standing in for inf (JSON has no infinity)."""
    m = float(np.max(np.asarray(a, np.float64)))
    return m if np.isfinite(m) else 1e300


def _aggregate(rows: list[dict[str, Any]], records: Mapping[str, np.ndarray]
               ) -> dict[str, Any]:
    """The ``AGGREGATED`` figures over all scenarios from the per-scenario ``rows``."""
    iters = records["iterations"]
    out: dict[str, Any] = {}
    for k in AGGREGATED:
        vals = [r[k] for r in rows]
        if k == "iterations":
            out[k] = {"median": float(np.median(iters)), "max": int(np.max(iters))}
        elif k == "state_violation_per_state":
            out[k] = np.max(np.asarray(vals), axis=0).tolist()
        elif isinstance(vals[0], int):
            out[k] = int(sum(vals))
        else:
            out[k] = float(np.max(vals))
    return out


def state_limits(settings: mpc.MPCSettings, nx: int) -> dict[str, Any] | None:
    """The state limits of ``settings`` (None for no limit) and whether the MPC enforces
    them; None without limits."""
    if not mpc.has_state_bounds(settings, nx):
        return None
    lo_b, hi_b, _ = mpc.state_bounds(settings, nx)
    return {"x_min": [None if not np.isfinite(v) else float(v) for v in lo_b],
            "x_max": [None if not np.isfinite(v) else float(v) for v in hi_b],
            "enforced": settings.state_penalty > 0}


def summarise(system: System, settings: mpc.MPCSettings, records: Mapping[str, np.ndarray],
              tracked: tuple[int, ...], *, predictor: str, compile_time_s: float
              ) -> dict[str, Any]:
    """The summary of N closed loops from their records, each with leading axes (N, steps):
    ``x_plant`` (N, steps + 1, nx), ``setpoint`` (N, steps, n_tracked), ``u`` (N, steps, nu),
    ``u_prev`` (N, nu), ``x_measured`` (or ``x_estimate``), and the per-step ``iterations``,
    ``converged``, ``fallback``, ``solver_failed``, ``domain_excess`` and
    ``plan_state_excess``.  ``predictor`` names the controller (``Controller.name``);
    ``compile_time_s`` is the compile time of its step or loop (s).  See the module
    docstring for the layout; the definitions are those of ``closed_loop.run``'s
    ``summary.json`` (ISE and IAE summed over steps and tracked states, violations in input
    or state units, steps outside the trained domain by more than 1e-9)."""
    tr = [int(i) for i in tracked]
    xs = np.asarray(records["x_plant"])[:, 1:]
    x_excess = np.asarray(mpc.state_excess(jnp.asarray(xs.reshape(-1, system.nx)), settings)
                          ).reshape(xs.shape)  # (N, steps, nx)
    n = xs.shape[0]
    rows = [_scenario(system, {k: np.asarray(v)[i] for k, v in records.items()}, x_excess[i], tr)
            for i in range(n)]
    out: dict[str, Any] = {
        "case": system.name, "system": system.source or system.name,
        "model": predictor.split("[")[0], "predictor": predictor, "steps": int(xs.shape[1]),
        "tracked": tr, "tracked_names": [system.state_names[i] for i in tr],
        "state_limits": state_limits(settings, system.nx), "mpc": settings._asdict(),
        "compile_time_s": float(compile_time_s)}
    out.update({k: [r[k] for r in rows] for k in PER_RUN})
    out.update(_aggregate(rows, records))
    out.update({f"{k}_per_scenario": [r[k] for r in rows] for k in AGGREGATED})
    return out


def single(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A ``summarise`` summary of one scenario in the sequential loop's form: per-run lists
    become their one entry, the ``_per_scenario`` lists are dropped."""
    n = len(summary["ise"])
    if n != 1:
        raise ValueError(f"single: the summary holds {n} scenarios, not 1")
    return {k: (v[0] if k in PER_RUN else v) for k, v in summary.items()
            if not k.endswith("_per_scenario")}
