"""Accuracy of a PINN against the reference integration, on four sets:

(a) ``box``: one step (t = dt) from random states and inputs over the whole table-S3 box;
(b) ``near``: one step from states visited in operation (random piecewise-constant inputs from
    the nominal point, each input moved every few steps by up to its max move), the next input
    any admissible move from the last one;
(c) ``rollout``: recursive 90-step self-loop predictions from the nominal point under random
    input levels inside the bounds (``eval.rollout_inputs``: uniform levels, or a walk of
    levels), only rollouts whose true trajectory stays in the box, error = max over the steps;
(d) ``extrapolation``: the paper's Fig. 3 case, inputs held beyond the trained bounds.

Errors: |pred - true| per state divided by the system's ``error_scale`` (CSTR: |nominal value|;
electrode: 1, absolute) or, where a system sets none, by its box range ``x_hi - x_lo``.
CLI: ``python -m pinn_jax.evaluate models/cstr [--out DIR]`` (``pinn_jax.cli.evaluate``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax._types import Array
from pinn_jax.model import PINNModel
from pinn_jax.systems.base import System
from pinn_jax.training import random_input_sequences, random_level_sequences


def error_scale(sys: System) -> np.ndarray:
    """Divisor of the absolute error per state (nx,): the system's ``error_scale`` (CSTR:
    |nominal|; electrode: 1, absolute errors), else its box range ``x_hi - x_lo``."""
    return np.asarray(sys.accuracy_scale)


def error_units(sys: System) -> str:
    """How the accuracy figures of ``sys`` are scaled, in words."""
    if sys.error_scale is None:
        return "relative to the box range x_hi - x_lo"
    return "divided by error_scale " + ", ".join(
        f"{n} {v:.4g} {u}" for n, v, u in zip(sys.state_names, sys.error_scale, sys.state_units,
                                             strict=True))


def _stats(err: np.ndarray, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    return {n: {"median": float(np.median(err[:, i])), "p95": float(np.percentile(err[:, i], 95)),
                "max": float(np.max(err[:, i])), "mean": float(np.mean(err[:, i]))}
            for i, n in enumerate(names)}


def _batched(fn, *arrays, size: int = 256):
    n = arrays[0].shape[0]
    outs = [np.asarray(fn(*(a[i:i + size] for a in arrays))) for i in range(0, n, size)]
    return np.concatenate(outs, axis=0)


def true_step_fn(sys: System):
    """jit(vmap) of the reference one step (t = dt)."""
    return jax.jit(jax.vmap(lambda x, u: reference.simulate(sys, x, u, sys.dt)))


def box_set(sys: System, key: Array, n: int) -> tuple[np.ndarray, np.ndarray]:
    kx, ku = jax.random.split(key)
    x = np.asarray(jax.random.uniform(kx, (n, sys.nx), jnp.float64, sys.x_lo, sys.x_hi))
    u = np.asarray(jax.random.uniform(ku, (n, sys.nu), jnp.float64, sys.u_lo, sys.u_hi))
    if sys.is_dae:
        x = np.asarray(jax.vmap(lambda a, b: reference.consistent(sys, a, b))(x, u))
    return x, u


def near_set(sys: System, key: Array, n_traj: int, steps: int, n: int, hold: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """(n, nx) states visited in operation, inside the box, and (n, nu) next inputs (an
    admissible move away)."""
    k_seq, k_pick, k_move = jax.random.split(key, 3)
    us = random_input_sequences(sys, k_seq, n_traj, steps, hold)
    x0 = reference.consistent(sys, sys.x_nominal, sys.u_nominal)
    xs = jax.jit(jax.vmap(lambda u: reference.rollout(sys, x0, u)))(us)
    xs, us = np.asarray(xs).reshape(-1, sys.nx), np.asarray(us).reshape(-1, sys.nu)
    inside = _in_box(sys, xs)
    if not np.all(inside):  # the PINN is only defined in the box: pick states inside it
        xs, us = xs[inside], us[inside]
        if xs.shape[0] == 0:
            raise ValueError(f"near set of system {sys.name!r}: every visited state left the box")
    idx = np.asarray(jax.random.choice(k_pick, xs.shape[0], (min(n, xs.shape[0]),), replace=False))
    move = np.asarray(jax.random.uniform(k_move, (idx.size, sys.nu), jnp.float64, -1.0, 1.0))
    u_next = np.clip(us[idx] + move * sys.du_max, sys.u_lo, sys.u_hi)
    return xs[idx], u_next


def rollout_inputs(sys: System, key: Array, n: int, steps: int, hold: int, mode: str = "levels",
                   walk_moves: float = 2.0) -> np.ndarray:
    """(n, steps, nu) random input levels, each held ``hold`` steps; the first level is the
    nominal input.  ``mode="levels"``: the others uniform in the bounds; ``"walk"``: each level
    a uniform move of up to ``walk_moves`` max moves from the last, clipped to the bounds (for
    plants whose input box reaches far beyond the state box)."""
    if mode == "levels":
        us = np.array(random_level_sequences(sys, key, n, steps, hold))
    elif mode == "walk":
        us = np.array(random_input_sequences(sys, key, n, steps, hold,
                                             du_scale=float(walk_moves)))
    else:
        raise ValueError(f"config eval.rollout_inputs={mode!r}: must be 'levels' or 'walk'")
    us[:, :hold] = sys.u_nominal
    return us


def _in_box(sys: System, xs: np.ndarray) -> np.ndarray:
    """(...) whether each state (..., nx) lies in the box (to 1e-9 of each range)."""
    tol = 1e-9 * (sys.x_hi - sys.x_lo)
    return np.all((xs >= sys.x_lo - tol) & (xs <= sys.x_hi + tol), axis=-1)


def rollout_set(sys: System, key: Array, cfg: Any, max_draws: int = 50
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """The rollout set: ``cfg.rollouts`` input sequences whose true trajectories stay in the box
    (a rollout that leaves it would test extrapolation; further candidates are drawn in
    batches, ``fold_in(key, j)``, until enough stay inside).  Returns inputs (n, N, nu), true
    trajectories (n, N, nx), the start state (nx,) and a record of the draw."""
    n, steps, hold = int(cfg.rollouts), int(cfg.rollout_steps), int(cfg.rollout_hold)
    mode, moves = str(cfg.rollout_inputs), float(cfg.rollout_walk_moves)
    x0 = np.asarray(reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    roll = jax.jit(jax.vmap(lambda v: reference.rollout(sys, x0, v)))
    kept_u, kept_x, drawn = [], [], 0
    for j in range(max_draws):
        us = rollout_inputs(sys, key if j == 0 else jax.random.fold_in(key, j), n, steps, hold,
                            mode, moves)
        xs = np.asarray(roll(us))
        ok = np.all(_in_box(sys, xs), axis=1)
        drawn += n
        kept_u.extend(us[ok])
        kept_x.extend(xs[ok])
        if len(kept_u) >= n:
            break
    if len(kept_u) < n:
        raise ValueError(f"rollout set of system {sys.name!r}: only {len(kept_u)} of {drawn} "
                         f"candidate rollouts (eval.rollout_inputs={mode!r}) stay in the box; "
                         "use rollout_inputs=walk or a smaller eval.rollout_walk_moves")
    info = {"mode": mode, "candidates": drawn, "left_box": drawn - len(kept_u)}
    if mode == "walk":
        info["walk_moves"] = moves
    return np.asarray(kept_u[:n]), np.asarray(kept_x[:n]), x0, info


def extrapolation_inputs(sys: System, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The Fig. 3-style sequence: inputs inside, then beyond, then back inside the trained
    bounds, never beyond the system's physical input range (``System.physical_input_range``);
    returns (steps, nu) inputs and a (steps,) mask of steps whose input is outside the bounds."""
    lo, hi, nom = sys.u_lo, sys.u_hi, sys.u_nominal
    p_lo, p_hi = sys.physical_input_range
    seg = max(steps // 6, 1)
    rng_u = hi - lo
    levels = [nom, nom + 0.4 * (hi - nom), np.minimum(hi + 0.25 * rng_u, p_hi), nom,
              np.maximum(lo - 0.25 * rng_u, p_lo), nom - 0.4 * (nom - lo)]
    us = np.concatenate([np.tile(lv, (seg, 1)) for lv in levels])
    us = np.concatenate([us, np.tile(nom, (steps - us.shape[0], 1))])[:steps]
    outside = np.any((us < lo) | (us > hi), axis=1)
    return us, outside


def evaluate(model: PINNModel, cfg: Any) -> dict[str, Any]:
    """All four accuracy sets for ``model`` with the ``eval`` config section ``cfg``; returns a
    JSON-able dict (errors per state: median, p95, max, mean) plus raw arrays under "_arrays"."""
    sys = model.system
    scale = error_scale(sys)
    names = sys.state_names
    key = jax.random.PRNGKey(int(cfg.seed))
    k_box, k_near, k_roll = jax.random.split(key, 3)
    true_step = true_step_fn(sys)
    pinn_step = jax.jit(lambda x, u: model.step(x, u))
    out: dict[str, Any] = {"error_units": error_units(sys)}
    arrays: dict[str, np.ndarray] = {}

    x, u = box_set(sys, k_box, int(cfg.box_samples))
    err = np.abs(_batched(pinn_step, x, u) - _batched(true_step, x, u)) / scale
    out["box"] = _stats(err, names)

    x, u = near_set(sys, k_near, int(cfg.near_trajectories), int(cfg.near_steps),
                    int(cfg.near_samples), int(cfg.near_hold))
    err = np.abs(_batched(pinn_step, x, u) - _batched(true_step, x, u)) / scale
    out["near"] = _stats(err, names)

    us, true_roll, x0, out["rollout_set"] = rollout_set(sys, k_roll, cfg)
    pinn_roll = np.asarray(jax.jit(jax.vmap(lambda v: model.rollout(x0, v)))(us))
    err = np.max(np.abs(pinn_roll - true_roll) / scale, axis=1)
    out["rollout"] = _stats(err, names)
    arrays.update(rollout_us=us, rollout_true=true_roll, rollout_pinn=pinn_roll)

    us, outside = extrapolation_inputs(sys, int(cfg.extrapolation_steps))
    true_ex = np.asarray(reference.rollout(sys, x0, us))
    pinn_ex = np.asarray(model.rollout(x0, us))
    err = np.abs(pinn_ex - true_ex) / scale
    out["extrapolation"] = {
        "inside": _stats(err[~outside], names) if np.any(~outside) else None,
        "outside": _stats(err[outside], names) if np.any(outside) else None,
        "steps_outside": int(outside.sum()),
    }
    arrays.update(extrap_us=us, extrap_outside=outside, extrap_true=true_ex, extrap_pinn=pinn_ex)
    out["_arrays"] = arrays
    return out


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The result without its raw arrays (for JSON)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def format_table(res: dict[str, Any], sys: System) -> str:
    """Markdown table of the accuracy figures."""
    lines = ["| set | state | median | p95 | max |", "|---|---|---|---|---|"]
    for s in ("box", "near", "rollout"):
        for n in sys.state_names:
            r = res[s][n]
            lines.append(f"| {s} | {n} | {r['median']:.3g} | {r['p95']:.3g} | {r['max']:.3g} |")
    ex = res["extrapolation"]
    for part in ("inside", "outside"):
        if ex[part]:
            for n in sys.state_names:
                r = ex[part][n]
                lines.append(f"| extrapolation ({part}) | {n} | {r['median']:.3g} | {r['p95']:.3g}"
                             f" | {r['max']:.3g} |")
    return "\n".join(lines)

