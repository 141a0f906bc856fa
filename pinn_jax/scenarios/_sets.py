"""Scenario sets: the noise of the sequential loop's seeds, and random scenarios drawn from the
plant's steady-state map."""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax.systems.base import System


class ScenarioSet(NamedTuple):
    """N closed-loop scenarios.

    Attributes:
        x0: (N, nx) plant start states.
        u_prev: (N, nu) inputs applied before the first step.
        setpoint: (N, steps, n_tracked) setpoints of the tracked states at each step.
        noise: (N, steps, nx) measurement noise added to the plant state at each step.
        params: plant-parameter overrides, each (N,), or (N, steps) for a parameter that
            changes during the run (a disturbance); the model stays nominal; may be empty.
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


def noise_of_seed(system: System, seed: int, steps: int) -> np.ndarray:
    """The measurement noise (steps, nx) of ``closed_loop.run`` with ``seed``."""
    return np.random.default_rng(int(seed)).normal(0.0, system.noise_std,
                                                   size=(steps, system.nx))


def from_seeds(system: System, x0: np.ndarray, u_prev: np.ndarray, setpoint: np.ndarray,
               seeds: list[int] | np.ndarray) -> ScenarioSet:
    """One scenario per seed: the same start, inputs and setpoints (steps, n_tracked), the noise
    of ``closed_loop.run(seed=...)``."""
    seeds = np.asarray(seeds, np.int64)
    steps = setpoint.shape[0]
    n = seeds.size
    return ScenarioSet(np.tile(np.asarray(x0, np.float64), (n, 1)),
                       np.tile(np.asarray(u_prev, np.float64), (n, 1)),
                       np.tile(np.asarray(setpoint, np.float64)[None], (n, 1, 1)),
                       np.stack([noise_of_seed(system, s, steps) for s in seeds]), {}, seeds)


def steady_state_map(system: System, samples: int, seed: int = 0, settle_steps: int = 200
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Steady states of the plant: ``samples`` constant inputs drawn uniformly in the bounds,
    each held for ``settle_steps`` sampling steps from ``x_nominal`` (accurate integrator);
    returns the inputs (m, nu) and states (m, nx) of the runs that end finite, inside the state
    box and settled (the last step moves no state by more than 1e-6 of its range)."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(system.u_lo, system.u_hi, (int(samples), system.nu))
    t = settle_steps * system.dt
    acc = reference.ACCURATE._replace(throw=False)
    x0 = jnp.asarray(system.x_nominal)

    @jax.jit
    def settle(u):
        x = reference.step(system, x0, u, jnp.asarray(t - system.dt),
                           reference.params(system, None), acc)
        return x, reference.step(system, x, u, jnp.asarray(system.dt),
                                 reference.params(system, None), acc)

    X1, X2 = (np.asarray(a) for a in jax.vmap(settle)(jnp.asarray(U)))
    span = system.x_hi - system.x_lo
    keep = (np.all(np.isfinite(X2), axis=1)
            & np.all((X2 >= system.x_lo) & (X2 <= system.x_hi), axis=1)
            & np.all(np.abs(X2 - X1) <= 1e-6 * span, axis=1))
    if np.sum(keep) < 2:
        raise ValueError(f"steady-state map of {system.name!r}: only {int(np.sum(keep))} of "
                         f"{samples} input samples settle inside the state box")
    return U[keep], X2[keep]


def randomized(system: System, *, n: int, steps: int, tracked: tuple[int, ...], segments: int,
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
    noise = rng.normal(0.0, system.noise_std, size=(n, steps, system.nx))
    params = {}
    for k, v in (param_spread or {}).items():
        if k not in system.params:
            raise ValueError(f"scenarios.param_spread: {k!r} is not a parameter of "
                             f"{system.name!r}")
        params[k] = float(system.params[k]) * (1.0 + float(v) * rng.uniform(-1.0, 1.0, n))
    return ScenarioSet(X[start].copy(), U[start].copy(), setpoint, noise, params,
                       np.full(n, int(seed), np.int64))
