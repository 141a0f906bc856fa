"""The quadruple-tank process (Johansson 2000, minimum-phase setting) as a pinn_jax plant.

Four tanks in two pairs: pump 1 feeds tank 1 (share gamma1) and tank 4 (the rest), pump 2
feeds tank 2 (share gamma2) and tank 3; tank 3 drains into tank 1, tank 4 into tank 2.
States h1..h4 [cm], inputs v1, v2 [V], time in seconds.  With gamma1 + gamma2 > 1 the
multivariable zero lies in the left half plane (minimum phase).

This module is a user's plant written against the public API only: ``make()`` returns the
``System``; the case file ``case/fourtank.yaml`` beside it names it as ``system: fourtank:make``
and the CLIs find it with ``PYTHONPATH=examples/fourtank`` and ``--config-dir examples/fourtank``.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

import pinn_jax as pj

PARAMS: dict[str, float] = {
    "A1": 28.0, "A2": 32.0, "A3": 28.0, "A4": 32.0,  # tank cross-sections, cm2
    "a1": 0.071, "a2": 0.057, "a3": 0.071, "a4": 0.057,  # outlet cross-sections, cm2
    "k1": 3.33, "k2": 3.35,  # pump gains, cm3/(V s)
    "gamma1": 0.7, "gamma2": 0.6,  # valve splits
    "g": 981.0,  # cm/s2
}
V_NOMINAL = (3.0, 3.0)


def outflow(a, h, g):
    """Torricelli outflow a sqrt(2 g h) in cm3/s, zero for an empty tank (h <= 0); written with
    a double ``where`` so that its derivative stays finite there (a network in training may
    predict any level)."""
    full = h > 0.0
    return jnp.where(full, a * jnp.sqrt(2.0 * g * jnp.where(full, h, 1.0)), 0.0)


def rhs(x, z, u, p: Mapping[str, float]):
    """dh/dt (4,) in cm/s for levels x = h (4,) in cm and pump voltages u = v (2,) in V."""
    del z
    h1, h2, h3, h4 = x[0], x[1], x[2], x[3]
    v1, v2 = u[0], u[1]
    q = lambda a, h: outflow(a, h, p["g"])  # noqa: E731
    dh1 = (-q(p["a1"], h1) + q(p["a3"], h3) + p["gamma1"] * p["k1"] * v1) / p["A1"]
    dh2 = (-q(p["a2"], h2) + q(p["a4"], h4) + p["gamma2"] * p["k2"] * v2) / p["A2"]
    dh3 = (-q(p["a3"], h3) + (1.0 - p["gamma2"]) * p["k2"] * v2) / p["A3"]
    dh4 = (-q(p["a4"], h4) + (1.0 - p["gamma1"]) * p["k1"] * v1) / p["A4"]
    return jnp.stack([dh1, dh2, dh3, dh4])


def steady_state(v, p: Mapping[str, float] = PARAMS) -> np.ndarray:
    """Levels (4,) in cm at which the tanks are stationary under constant voltages v (2,)."""
    v1, v2 = float(v[0]), float(v[1])
    s = 2.0 * p["g"]
    f3, f4 = (1.0 - p["gamma2"]) * p["k2"] * v2, (1.0 - p["gamma1"]) * p["k1"] * v1
    f1, f2 = p["gamma1"] * p["k1"] * v1 + f3, p["gamma2"] * p["k2"] * v2 + f4
    return np.array([f1**2 / (p["a1"] ** 2 * s), f2**2 / (p["a2"] ** 2 * s),
                     f3**2 / (p["a3"] ** 2 * s), f4**2 / (p["a4"] ** 2 * s)])


def make() -> pj.System:
    """The four-tank plant; nominal point: the steady state at v = (3, 3) V."""
    return pj.System(
        name="fourtank",
        description="Quadruple-tank process, minimum-phase setting (Johansson 2000)",
        state_names=("h1", "h2", "h3", "h4"),
        state_units=("cm", "cm", "cm", "cm"),
        input_names=("v1", "v2"),
        input_units=("V", "V"),
        n_diff=4,
        f=rhs,
        g=None,
        params=PARAMS,
        x_lo=(0.5, 0.5, 0.5, 0.5),
        x_hi=(20.0, 20.0, 20.0, 20.0),
        u_lo=(0.0, 0.0),
        u_hi=(6.0, 6.0),
        du_max=(0.5, 0.5),
        dt=10.0,
        t_max=10.0,
        x_nominal=steady_state(V_NOMINAL),
        u_nominal=V_NOMINAL,
        noise_std=(0.05, 0.05, 0.05, 0.05),
        time_unit="s",
        u_phys_lo=(0.0, 0.0),  # the pumps' supply range: no voltage beyond the bounds
        u_phys_hi=(6.0, 6.0),
    )
