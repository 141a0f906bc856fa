"""Case B: galvanostatic charging of a thin-film nickel hydroxide electrode (index-1 DAE).

Differential state y1 (mole fraction of nickel hydroxide, -), algebraic state y2 (interface
potential difference, V), input T (K); time in seconds.  Table S2 parameters, eqs. (10)-(13).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp

from pinn_jax.systems.base import Array, System

PARAMS: dict[str, float] = {
    "F": 96487.0,  # C/mol
    "R": 8.314,  # J/(mol K)
    "phi_eq1": 0.420,  # V
    "phi_eq2": 0.303,  # V
    "rho": 3.4,  # g/cm3
    "W": 92.7,  # g/mol
    "V": 1.0e-5,  # cm3
    "i_app": 1.0e-5,  # A
    "i01": 1.0e-4,  # A
    "i02": 1.0e-8,  # A
}

T_NOMINAL = 298.15
Y1_START = 0.05


def currents(y1: Array, y2: Array, temp: Array, p: Mapping[str, Array]) -> tuple[Array, Array]:
    """Butler-Volmer currents (j1, j2) in A, eqs. (12)-(13)."""
    f_rt = p["F"] / (p["R"] * temp)
    e1 = 0.5 * f_rt * (y2 - p["phi_eq1"])
    j1 = p["i01"] * (2.0 * (1.0 - y1) * jnp.exp(e1) - 2.0 * y1 * jnp.exp(-e1))
    e2 = f_rt * (y2 - p["phi_eq2"])
    j2 = p["i02"] * (jnp.exp(e2) - jnp.exp(-e2))
    return j1, j2


def rhs(x: Array, z: Array, u: Array, p: Mapping[str, Array]) -> Array:
    """dy1/dt (1,) in 1/s, eq. (10)."""
    j1, _ = currents(x[0], z[0], u[0], p)
    return jnp.stack([j1 * p["W"] / (p["F"] * p["rho"] * p["V"])])


def algebraic(x: Array, z: Array, u: Array, p: Mapping[str, Array]) -> Array:
    """Charge balance (1,), eq. (11), scaled by i_app: (j1 + j2 - i_app) / i_app."""
    j1, j2 = currents(x[0], z[0], u[0], p)
    return jnp.stack([(j1 + j2 - p["i_app"]) / p["i_app"]])


def y2_guess(x: Array, z: Array, u: Array, p: Mapping[str, Array]) -> Array:
    """Closed-form approximation (1,) of the consistent y2: a soft minimum (width RT/(2F)) of the
    potentials at which j1 alone or j2 alone carries i_app; within 0.2 mV of the root over most
    of the box, within 40 mV where both reactions share the current (y1 near 1)."""
    del z
    eps = 1e-6  # representable next to 1 in float32 too
    y1 = jnp.clip(x[0], eps, 1.0 - eps)
    f_rt = p["F"] / (p["R"] * u[0])
    c = p["i_app"] / p["i01"]
    s = jnp.sqrt(c**2 + 16.0 * y1 * (1.0 - y1))
    y2_j1 = p["phi_eq1"] + 2.0 / f_rt * jnp.log((c + s) / (4.0 * (1.0 - y1)))
    y2_j2 = p["phi_eq2"] + jnp.arcsinh(p["i_app"] / (2.0 * p["i02"])) / f_rt
    tau = 0.5 / f_rt
    return jnp.stack([-tau * jnp.logaddexp(-y2_j1 / tau, -y2_j2 / tau)])


def _consistent_y2(y1: float, temp: float) -> float:
    """y2 solving the charge balance at (y1, T), by bisection in NumPy (used once, for x_nominal)."""
    import math

    p = PARAMS
    lo, hi = 0.0, 1.2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f_rt = p["F"] / (p["R"] * temp)
        e1 = 0.5 * f_rt * (mid - p["phi_eq1"])
        e2 = f_rt * (mid - p["phi_eq2"])
        j1 = p["i01"] * (2 * (1 - y1) * math.exp(e1) - 2 * y1 * math.exp(-e1))
        j2 = p["i02"] * (math.exp(e2) - math.exp(-e2))
        if j1 + j2 - p["i_app"] > 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def make() -> System:
    """The electrode of case B; nominal point y1 = 0.05 with consistent y2 at T = 298.15 K."""
    return System(
        name="electrochem",
        description="Thin-film nickel hydroxide electrode, galvanostatic charging (Celik et al. 2002); "
        "paper case B",
        state_names=("y1", "y2"),
        state_units=("-", "V"),
        input_names=("T",),
        input_units=("K",),
        n_diff=1,
        f=rhs,
        g=algebraic,
        params=PARAMS,
        x_lo=(0.01, 0.3),
        x_hi=(1.0, 0.54),
        u_lo=(273.0,),
        u_hi=(343.0,),
        du_max=(10.0,),
        dt=500.0,
        t_max=500.0,
        x_nominal=(Y1_START, _consistent_y2(Y1_START, T_NOMINAL)),
        u_nominal=(T_NOMINAL,),
        noise_std=(9.06e-4, 4.77e-4),
        z_bracket=((0.0, 1.2),),
        z_guess=y2_guess,
        time_unit="s",
        error_scale=(1.0, 1.0),  # accuracy figures absolute: y1 as a fraction, y2 in V
        plot_hints={"dae_starts": [(0.05,), (0.3,), (0.6,), (0.85,)],
                    "dae_inputs": [(278.15,), (298.15,), (318.15,), (338.15,)],
                    "dae_step": (20.0,)},
    )
