"""Collocation sampling: random input sequences, the operating bank (states visited in
operation) and the collocation pool over the box and near the bank."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax._types import Array
from pinn_jax.nets import Scaling
from pinn_jax.residuals import Batch, with_prior, with_stiffness
from pinn_jax.systems.base import System
from pinn_jax.training._settings import SamplingSettings, TrainSettings, stiffness_mode


def operating_bank(system: System, key: Array, n_traj: int, n_steps: int, hold: int,
                   level_fraction: float = 0.0, level_hold: int = 10,
                   solver: str = SamplingSettings.bank_solver) -> tuple[np.ndarray, np.ndarray]:
    """States and inputs visited in operation: ``n_traj`` trajectories of ``n_steps`` steps from
    the nominal point under random piecewise-constant inputs: a share ``1 - level_fraction``
    moves each input every ``hold`` steps by up to its max move (within bounds), the rest holds
    random levels anywhere in the bounds for ``level_hold`` steps each, integrated by ``solver``
    at rtol 1e-6, atol 1e-9.  Returns x (n, n_diff)
    and u (n, nu), the state at the start of each step and the input applied over it.  No labels
    are taken from them: they only place collocation points where the plant operates.  Each
    step's end state is clipped to the box (``box_walk``); a failed or non-finite integration
    raises ``ValueError`` naming the system, the state and the input."""
    n_lev = int(round(level_fraction * n_traj))
    if n_lev == 0:
        us = random_input_sequences(system, key, n_traj, n_steps, hold)
    else:
        k_walk, k_lev = jax.random.split(key)
        us = jnp.concatenate([random_input_sequences(system, k_walk, n_traj - n_lev, n_steps, hold),
                              random_level_sequences(system, k_lev, n_lev, n_steps, level_hold)])
    loose = reference.Integrator(solver=solver, rtol=1e-6, atol=1e-9, max_steps=2000,
                                 throw=False)
    x0 = reference.consistent(system, system.x_nominal, system.u_nominal)
    starts = np.asarray(jax.jit(jax.vmap(lambda u: box_walk(system, x0, u, loose)))(us))
    us = np.asarray(us)
    bad = ~np.all(np.isfinite(starts), axis=-1)
    if np.any(bad):
        i, k = np.argwhere(bad)[0]
        x_bad = starts[i, k - 1] if k > 0 else np.asarray(x0)
        raise ValueError(
            f"operating bank of system {system.name!r}: the integration failed or left the finite "
            f"numbers in trajectory {i}, step {k - 1}, from the state "
            f"{dict(zip(system.state_names, x_bad.tolist(), strict=True))} under the input "
            f"{dict(zip(system.input_names, us[i, k - 1].tolist(), strict=True))}")
    x = np.asarray(starts[..., : system.n_diff]).reshape(-1, system.n_diff)
    u = us.reshape(-1, system.nu)
    return x, u


def box_walk(system: System, x0: Array, us: Array, integrator: Any) -> Array:
    """(N, nx) states at the start of each of N steps under ``us`` (N, nu) from ``x0``, each
    step's end state clipped to the box (``simulate`` re-solves a DAE's algebraic states), so
    that a walk stays where the model and the PINN are defined.  After a failed or non-finite
    step the walk is NaN (and integrates the nominal point, cheaply, to its end)."""
    lo, hi = jnp.asarray(system.x_lo), jnp.asarray(system.x_hi)
    x_nom, u_nom = jnp.asarray(x0, jnp.float64), jnp.asarray(system.u_nominal, jnp.float64)

    def body(carry, u):
        x, ok = carry
        xn = reference.simulate(system, jnp.where(ok, x, x_nom), jnp.where(ok, u, u_nom), system.dt,
                                integrator=integrator)
        ok_n = ok & jnp.all(jnp.isfinite(xn))
        return (jnp.where(ok_n, jnp.clip(xn, lo, hi), jnp.nan), ok_n), jnp.where(ok, x, jnp.nan)

    _, starts = jax.lax.scan(body, (x_nom, jnp.asarray(True)), jnp.asarray(us, jnp.float64))
    return starts


def random_input_sequences(system: System, key: Array, n: int, steps: int, hold: int,
                           u0: Array | None = None, du_scale: float = 1.0) -> Array:
    """(n, steps, nu) piecewise-constant inputs from ``u0`` (default nominal): every ``hold``
    steps each input moves by a uniform amount in [-du_scale du_max, du_scale du_max], clipped
    to the bounds."""
    u0 = jnp.asarray(system.u_nominal if u0 is None else u0, jnp.float64)
    n_moves = -(-steps // hold)
    moves = jax.random.uniform(key, (n, n_moves, system.nu), jnp.float64, -1.0, 1.0)
    moves = moves * (du_scale * jnp.asarray(system.du_max))
    lo, hi = jnp.asarray(system.u_lo), jnp.asarray(system.u_hi)

    def body(u, m):
        u = jnp.clip(u + m, lo, hi)
        return u, u

    _, seq = jax.lax.scan(body, jnp.broadcast_to(u0, (n, system.nu)), jnp.swapaxes(moves, 0, 1))
    seq = jnp.swapaxes(seq, 0, 1)
    return jnp.repeat(seq, hold, axis=1)[:, :steps]


def random_level_sequences(system: System, key: Array, n: int, steps: int, hold: int) -> Array:
    """(n, steps, nu) input levels uniform in the bounds, each held ``hold`` steps."""
    n_lev = -(-steps // hold)
    lev = jax.random.uniform(key, (n, n_lev, system.nu), jnp.float64, jnp.asarray(system.u_lo),
                             jnp.asarray(system.u_hi))
    return jnp.repeat(lev, hold, axis=1)[:, :steps]


def sample_pool(key: Array, system: System, scaling: Scaling, n: int, sampling: SamplingSettings,
                bank: tuple[Array, Array] | None, dtype: Any, regions: bool = False
                ) -> Batch | tuple[Batch, Array]:
    """``n`` collocation points: a share uniform over the table-S3 box, a share near the
    operating bank (jittered states; inputs within ``operating_u_spread`` max moves of the
    bank's, or, for a share ``operating_jump_fraction``, uniform in the bounds: the jumps of
    input levels), t uniform in [0, t_max] with a share at t = 0.  ``regions``: also return
    the (n,) mask of the points drawn near the bank (False: uniform over the box)."""
    k_box_x, k_box_u, k_t, k_t0, k_idx, k_jit, k_du, k_mix = jax.random.split(key, 8)
    nd = system.n_diff
    x_lo, x_hi = jnp.asarray(system.x_lo[:nd]), jnp.asarray(system.x_hi[:nd])
    u_lo, u_hi = jnp.asarray(system.u_lo), jnp.asarray(system.u_hi)
    x = jax.random.uniform(k_box_x, (n, nd), jnp.float64, x_lo, x_hi)
    u = jax.random.uniform(k_box_u, (n, system.nu), jnp.float64, u_lo, u_hi)
    frac = float(sampling.operating_fraction)
    if bank is not None and frac > 0:
        bx, bu = jnp.asarray(bank[0]), jnp.asarray(bank[1])
        idx = jax.random.randint(k_idx, (n,), 0, bx.shape[0])
        jitter = jax.random.normal(k_jit, (n, nd)) * float(sampling.operating_jitter) * (x_hi - x_lo)
        ox = jnp.clip(bx[idx] + jitter, x_lo, x_hi)
        du = jax.random.uniform(k_du, (n, system.nu), jnp.float64, -1.0, 1.0)
        ou = jnp.clip(bu[idx] + du * float(sampling.operating_u_spread) * jnp.asarray(system.du_max),
                      u_lo, u_hi)
        jump = float(sampling.operating_jump_fraction)
        if jump > 0:
            k_jump = jax.random.fold_in(key, 1)  # not in the split: pools without jumps keep their draws
            ou = jnp.where((jax.random.uniform(k_jump, (n,)) < jump)[:, None], u, ou)
        use = (jax.random.uniform(k_mix, (n,)) < frac)[:, None]
        x = jnp.where(use, ox, x)
        u = jnp.where(use, ou, u)
    else:
        use = jnp.zeros((n, 1), bool)
    t = jax.random.uniform(k_t, (n,), jnp.float64, 0.0, scaling.t_max)
    t = jnp.where(jax.random.uniform(k_t0, (n,)) < float(sampling.t0_fraction), 0.0, t)
    b = Batch(x.astype(dtype), u.astype(dtype), t.astype(dtype))
    return (b, use[:, 0]) if regions else b


def prepared(system: System, scaling: Scaling, batch: Batch, settings: TrainSettings) -> Batch:
    """``batch`` with what depends on its points alone computed once for the pool, not in
    every residual evaluation of a stage: the stiffness weights of ``settings``
    (``residuals.with_stiffness``) and the exponential ansatz's prior (``residuals.with_prior``)."""
    batch = with_stiffness(system, scaling, batch, stiffness_mode(settings),
                           str(settings.dae_residual))
    return with_prior(system, scaling, batch)


def in_box(system: System, xs: np.ndarray) -> np.ndarray:
    """(...) whether each state (..., nx) lies in the box (to 1e-9 of each range)."""
    tol = 1e-9 * (system.x_hi - system.x_lo)
    return np.all((xs >= system.x_lo - tol) & (xs <= system.x_hi + tol), axis=-1)


def near_set(system: System, key: Array, n_traj: int, steps: int, n: int, hold: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """(n, nx) states visited in operation, inside the box, and (n, nu) next inputs (an
    admissible move away)."""
    k_seq, k_pick, k_move = jax.random.split(key, 3)
    us = random_input_sequences(system, k_seq, n_traj, steps, hold)
    x0 = reference.consistent(system, system.x_nominal, system.u_nominal)
    xs = jax.jit(jax.vmap(lambda u: reference.rollout(system, x0, u)))(us)
    xs, us = np.asarray(xs).reshape(-1, system.nx), np.asarray(us).reshape(-1, system.nu)
    inside = in_box(system, xs)
    if not np.all(inside):  # the PINN is only defined in the box: pick states inside it
        xs, us = xs[inside], us[inside]
        if xs.shape[0] == 0:
            raise ValueError(f"near set of system {system.name!r}: every visited state left the box")
    idx = np.asarray(jax.random.choice(k_pick, xs.shape[0], (min(n, xs.shape[0]),), replace=False))
    move = np.asarray(jax.random.uniform(k_move, (idx.size, system.nu), jnp.float64, -1.0, 1.0))
    u_next = np.clip(us[idx] + move * system.du_max, system.u_lo, system.u_hi)
    return xs[idx], u_next


def true_step_fn(system: System) -> Callable[[Array, Array], Array]:
    """jit(vmap) of the reference one step (t = dt): (x (n, nx), u (n, nu)) -> (n, nx)."""
    return jax.jit(jax.vmap(lambda x, u: reference.simulate(system, x, u, system.dt)))
