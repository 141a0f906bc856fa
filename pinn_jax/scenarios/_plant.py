"""The plant of a batched study and its check against the accurate integrator.

The accurate plant (adaptive Dopri8, rtol 1e-10: the sequential loop's) dominates a batch:
under ``vmap`` every step runs as many adaptive steps as its hardest scenario.  The
``checked`` plant is explicit RK4 with a fixed number of equal steps per sampling step;
``check_plant`` then integrates a sample of the visited (state, input, parameters) triples
with the accurate integrator and reports the largest per-step relative deviation of the
recorded plant step from it, which a study requires below a tolerance (``CHECK_TOL``, 1e-6).
"""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, reference
from pinn_jax.systems.base import System

PLANTS = ("accurate", "checked", "fast", "rk4")
"""Plant integrators of a batched study: ``accurate`` (the sequential loop's), ``checked``
(explicit RK4 with ``substeps`` steps, checked against the accurate one), ``fast`` (Kvaerno5,
5 fixed steps) and ``rk4`` (explicit RK4 with the model's ``mpc.rk4_substeps``)."""

CHECK_TOL = 1e-6
"""The largest per-step relative deviation from the accurate integrator a checked plant may
have on the visited states."""

CHECKED_SUBSTEPS = 64
"""RK4 steps per sampling step of the ``checked`` plant by default: the CSTR's visited states
need 64 for 1e-6 (32 give 1.3e-6, 64 about 1e-7); the electrode and the four-tank need 16."""


class PlantCheckWarning(UserWarning):
    """A batched run's plant deviated from the accurate integrator by more than the
    tolerance on the states it visited."""


def plant_integrator(name: str, *, rk4_substeps: int = 0,
                     substeps: int = CHECKED_SUBSTEPS) -> reference.Integrator | None:
    """The plant integrator named ``name`` (one of ``PLANTS``); None for ``accurate`` (what
    ``run_batch`` takes for the accurate plant).  ``rk4_substeps``: the steps of ``rk4``;
    ``substeps``: those of ``checked``."""
    if name not in PLANTS:
        raise ValueError(f"scenarios.plant={name!r}: must be one of {list(PLANTS)}")
    if name == "accurate":
        return None
    if name == "checked":
        if int(substeps) < 1:
            raise ValueError(f"scenarios.plant_substeps={substeps!r}: must be >= 1")
        return reference.Integrator(solver="rk4", fixed_steps=int(substeps), throw=False)
    return closed_loop.true_integrator(name, rk4_substeps)


def describe(plant: reference.Integrator | None) -> str:
    """A short name of a plant integrator: ``accurate``, ``rk4x64``, ``kvaerno5x5``, ..."""
    if plant is None or plant == reference.ACCURATE or plant == reference.ACCURATE._replace(
            throw=False):
        return "accurate"
    if plant.fixed_steps > 0:
        return f"{plant.solver}x{plant.fixed_steps}"
    return f"{plant.solver}[rtol {plant.rtol:g}]"


@functools.lru_cache(maxsize=8)
def _accurate_steps(system: System) -> Callable:
    """The accurate step of many (x, u, parameter overrides) at once, jitted."""
    return jax.jit(jax.vmap(reference.sample_step(system,
                                                  reference.ACCURATE._replace(throw=False))))


def _pick(change: np.ndarray, states: int) -> np.ndarray:
    """Indices into the flattened visited steps: half of ``states`` with the largest
    ``change``, the other half spread evenly over the rest (all when there are fewer)."""
    n = change.size
    if n <= states:
        return np.arange(n)
    top = np.argsort(-change, kind="stable")[: states // 2]
    rest = np.setdiff1d(np.arange(n), top)
    spread = rest[np.linspace(0, rest.size - 1, states - top.size).round().astype(int)]
    return np.union1d(top, spread)


def _per_step(v: np.ndarray, steps: int) -> np.ndarray:
    """A parameter override (N,) or (N, steps) as one value per visited step (N * steps,),
    scenario-major."""
    v = np.asarray(v, np.float64)
    return (v if v.ndim == 2 else np.repeat(v[:, None], steps, axis=1)).reshape(-1)


def check_plant(system: System, plant: reference.Integrator | None,
                records: Mapping[str, np.ndarray], params: Mapping[str, np.ndarray], *,
                states: int = 64, tol: float = CHECK_TOL) -> dict[str, Any]:
    """Check a batched run's plant steps against the accurate integrator.

    ``records``: ``x_plant`` (N, steps + 1, nx) and ``u`` (N, steps, nu) of ``run_batch``;
    ``params``: the scenarios' plant-parameter overrides {name: (N,) or (N, steps)}.  Of the visited steps
    (x_plant[i, k], u[i, k]) -> x_plant[i, k + 1] with finite values, ``states`` are checked:
    half those with the largest state change (relative to each state's range, where an
    integrator works hardest), half spread evenly over the others.  The deviation of a step
    is max over the states of |x - x_acc| / max(|x_acc|, 1e-6 (x_hi - x_lo)), x_acc the
    accurate step from the same state, input and parameters.  Returns the report that
    ``scenarios.json`` holds as ``plant_check``; ``ok`` is False when the largest deviation
    exceeds ``tol`` or a plant step failed (non-finite from finite values)."""
    t0 = time.perf_counter()
    xs = np.asarray(records["x_plant"], np.float64)
    x, x_next = xs[:, :-1].reshape(-1, system.nx), xs[:, 1:].reshape(-1, system.nx)
    u = np.asarray(records["u"], np.float64).reshape(-1, system.nu)
    n_scen, steps = xs.shape[0], xs.shape[1] - 1
    scen = np.repeat(np.arange(n_scen), steps)
    finite_in = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(u), axis=1)
    failed = finite_in & ~np.all(np.isfinite(x_next), axis=1)
    visited = np.flatnonzero(finite_in & ~failed)
    span = np.asarray(system.x_hi - system.x_lo, np.float64)
    change = np.max(np.abs(x_next[visited] - x[visited]) / span, axis=1)
    sel = visited[_pick(change, int(states))]
    p_sel = {k: jnp.asarray(_per_step(v, steps)[sel]) for k, v in params.items()}
    x_acc = np.asarray(_accurate_steps(system)(jnp.asarray(x[sel]), jnp.asarray(u[sel]), p_sel))
    rel = np.abs(x_next[sel] - x_acc) / np.maximum(np.abs(x_acc), 1e-6 * span)
    rel = np.where(np.isfinite(rel), rel, np.inf)  # an accurate step that failed counts
    worst = int(np.argmax(rel.max(axis=1))) if sel.size else 0
    max_rel = float(rel.max()) if sel.size else 0.0
    return {"plant": describe(plant), "reference": "accurate (adaptive Dopri8, rtol 1e-10, "
            "atol 1e-12)", "tol": float(tol), "states_visited": int(visited.size),
            "states_checked": int(sel.size), "plant_failures": int(np.sum(failed)),
            "max_rel_error": max_rel,
            "max_rel_error_per_state": (rel.max(axis=0).tolist() if sel.size
                                        else [0.0] * system.nx),
            "worst": ({"scenario": int(scen[sel[worst]]), "step": int(sel[worst] % steps)}
                      if sel.size else None),
            "ok": bool(max_rel <= tol and not np.any(failed)),
            "check_s": time.perf_counter() - t0,
            "selection": f"the {int(states) // 2} steps with the largest state change and "
                         "the rest spread evenly over the visited steps",
            "error_measure": "max over states of |x - x_accurate| / max(|x_accurate|, "
                             "1e-6 (x_hi - x_lo)), per step"}


def warn_if_failed(report: Mapping[str, Any] | None) -> None:
    """A ``PlantCheckWarning`` naming the deviation when the plant check failed."""
    if report is None or report["ok"]:
        return
    warnings.warn(f"plant check FAILED: the {report['plant']} plant deviates from the accurate "
                  f"integrator by {report['max_rel_error']:.3g} relative per step (tolerance "
                  f"{report['tol']:g}; {report['plant_failures']} failed steps) on "
                  f"{report['states_checked']} of {report['states_visited']} visited states; "
                  "use more steps (scenarios.plant_substeps) or scenarios.plant=accurate",
                  PlantCheckWarning, stacklevel=3)
