"""The four evaluation sets: one step over the box, one step near operation, recursive
rollouts that stay in the box, and the extrapolation sequence."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax._types import Array
from pinn_jax.evaluate._settings import EvalSettings
from pinn_jax.systems.base import System
from pinn_jax.training import (
    in_box,
    near_set,
    random_input_sequences,
    random_level_sequences,
    true_step_fn,
)


class OneStep(NamedTuple):
    """One-step samples: start states x (n, nx), inputs u (n, nu), the PINN's and the true
    state after one step (n, nx) each."""

    x: np.ndarray
    u: np.ndarray
    pinn: np.ndarray
    true: np.ndarray


class Rollouts(NamedTuple):
    """Rollouts from x0 (nx,) under us (n, N, nu): the true and the PINN's states (n, N, nx)
    and the record of the draw (``rollout_set``)."""

    us: np.ndarray
    true: np.ndarray
    pinn: np.ndarray
    x0: np.ndarray
    info: dict[str, Any]


def in_blocks(fn: Any, *arrays: np.ndarray, size: int = 256) -> np.ndarray:
    """``fn`` over the leading axis of ``arrays`` in blocks of ``size`` rows, concatenated; a
    short last block is padded with copies of its last row (and those rows dropped), so that
    ``fn`` is compiled for one shape only."""
    n = arrays[0].shape[0]
    outs = []
    for i in range(0, n, size):
        rows = min(size, n - i)
        block = [a[i:i + rows] for a in arrays]
        if rows < size and n > size:
            block = [np.concatenate([b, np.repeat(b[-1:], size - rows, axis=0)]) for b in block]
        outs.append(np.asarray(fn(*block))[:rows])
    return np.concatenate(outs, axis=0)


def draw(model: Any, key: Array, settings: EvalSettings
         ) -> tuple[dict[str, OneStep], Rollouts]:
    """The box and near-operation one-step sets and the rollout set of ``settings`` from
    ``key`` (split in three, one per set), with the PINN's and the true predictions."""
    system = model.system
    k_box, k_near, k_roll = jax.random.split(key, 3)
    true_step = true_step_fn(system)
    pinn_step = jax.jit(lambda x, u: model.step(x, u))
    starts = {"box": box_set(system, k_box, int(settings.box_samples)),
              "near": near_set(system, k_near, int(settings.near_trajectories),
                               int(settings.near_steps), int(settings.near_samples),
                               int(settings.near_hold))}
    sets = {name: OneStep(x, u, in_blocks(pinn_step, x, u), in_blocks(true_step, x, u))
            for name, (x, u) in starts.items()}
    us, true_roll, x0, info = rollout_set(system, k_roll, settings)
    pinn_roll = np.asarray(jax.jit(jax.vmap(lambda v: model.rollout(x0, v)))(us))
    return sets, Rollouts(us, true_roll, pinn_roll, x0, info)


def box_set(system: System, key: Array, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, nx) states uniform over the box (a DAE's algebraic states made consistent) and
    (n, nu) inputs uniform in the bounds."""
    kx, ku = jax.random.split(key)
    x = np.asarray(jax.random.uniform(kx, (n, system.nx), jnp.float64, system.x_lo, system.x_hi))
    u = np.asarray(jax.random.uniform(ku, (n, system.nu), jnp.float64, system.u_lo, system.u_hi))
    if system.is_dae:
        x = np.asarray(jax.vmap(lambda a, b: reference.consistent(system, a, b))(x, u))
    return x, u


def rollout_inputs(system: System, key: Array, n: int, steps: int, hold: int, mode: str = "levels",
                   walk_moves: float = 2.0) -> np.ndarray:
    """(n, steps, nu) random input levels, each held ``hold`` steps; the first level is the
    nominal input.  ``mode="levels"``: the others uniform in the bounds; ``"walk"``: each level
    a uniform move of up to ``walk_moves`` max moves from the last, clipped to the bounds (for
    plants whose input box reaches far beyond the state box)."""
    if mode == "levels":
        us = np.array(random_level_sequences(system, key, n, steps, hold))
    elif mode == "walk":
        us = np.array(random_input_sequences(system, key, n, steps, hold,
                                             du_scale=float(walk_moves)))
    else:
        raise ValueError(f"config eval.rollout_inputs={mode!r}: must be 'levels' or 'walk'")
    us[:, :hold] = system.u_nominal
    return us


def rollout_set(system: System, key: Array, settings: EvalSettings, max_draws: int = 50
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """The rollout set: ``settings.rollouts`` input sequences whose true trajectories stay in
    the box (a rollout that leaves it would test extrapolation; further candidates are drawn
    in batches, ``fold_in(key, j)``, until enough stay inside).  Returns inputs (n, N, nu), true
    trajectories (n, N, nx), the start state (nx,) and a record of the draw."""
    n, steps = int(settings.rollouts), int(settings.rollout_steps)
    hold = int(settings.rollout_hold)
    mode, moves = str(settings.rollout_inputs), float(settings.rollout_walk_moves)
    x0 = np.asarray(reference.consistent(system, system.x_nominal, system.u_nominal))
    roll = jax.jit(jax.vmap(lambda v: reference.rollout(system, x0, v)))
    kept_u, kept_x, drawn = [], [], 0
    for j in range(max_draws):
        us = rollout_inputs(system, key if j == 0 else jax.random.fold_in(key, j), n, steps, hold,
                            mode, moves)
        xs = np.asarray(roll(us))
        ok = np.all(in_box(system, xs), axis=1)
        drawn += n
        kept_u.extend(us[ok])
        kept_x.extend(xs[ok])
        if len(kept_u) >= n:
            break
    if len(kept_u) < n:
        raise ValueError(f"rollout set of system {system.name!r}: only {len(kept_u)} of {drawn} "
                         f"candidate rollouts (eval.rollout_inputs={mode!r}) stay in the box; "
                         "use rollout_inputs=walk or a smaller eval.rollout_walk_moves")
    info = {"mode": mode, "candidates": drawn, "left_box": drawn - len(kept_u)}
    if mode == "walk":
        info["walk_moves"] = moves
    return np.asarray(kept_u[:n]), np.asarray(kept_x[:n]), x0, info


def extrapolation_inputs(system: System, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The Fig. 3-style sequence: inputs inside, then beyond, then back inside the trained
    bounds, never beyond the system's physical input range (``System.physical_input_range``);
    returns (steps, nu) inputs and a (steps,) mask of steps whose input is outside the bounds."""
    lo, hi, nom = system.u_lo, system.u_hi, system.u_nominal
    p_lo, p_hi = system.physical_input_range
    seg = max(steps // 6, 1)
    rng_u = hi - lo
    levels = [nom, nom + 0.4 * (hi - nom), np.minimum(hi + 0.25 * rng_u, p_hi), nom,
              np.maximum(lo - 0.25 * rng_u, p_lo), nom - 0.4 * (nom - lo)]
    us = np.concatenate([np.tile(lv, (seg, 1)) for lv in levels])
    us = np.concatenate([us, np.tile(nom, (steps - us.shape[0], 1))])[:steps]
    outside = np.any((us < lo) | (us > hi), axis=1)
    return us, outside


