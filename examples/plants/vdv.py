"""Isothermal Van de Vusse reactor A -> B -> C, 2A -> D: states cA, cB [mol/L], inputs the
dilution rate D [1/min] and the feed concentration cAf [mol/L]; time in minutes."""
import jax.numpy as jnp
import numpy as np
from scipy.optimize import fsolve

import pinn_jax as pj

P = {"k1": 50.0 / 60, "k2": 100.0 / 60, "k3": 10.0 / 60}


def rhs(x, z, u, p):
    """dx/dt (2,) for the states x (2,) and inputs u (2,); no algebraic states (z unused)."""
    ca, cb = x[0], x[1]
    d, caf = u[0], u[1]
    return jnp.stack([d * (caf - ca) - p["k1"] * ca - p["k3"] * ca**2,
                      -d * cb + p["k1"] * ca - p["k2"] * cb])


def steady(u) -> np.ndarray:
    """The steady state (2,) under the constant inputs u (2,)."""
    def f(x):
        return np.asarray(rhs(jnp.asarray(x), None, jnp.asarray(u), P))
    return fsolve(f, np.array([3.0, 1.0]))


def make() -> pj.System:
    """The plant; nominal point: the steady state at the nominal inputs."""
    u0 = (0.4, 10.0)
    return pj.System(name="vdv", state_names=("cA", "cB"), state_units=("mol/L", "mol/L"),
                     input_names=("D", "cAf"), input_units=("1/min", "mol/L"), n_diff=2, f=rhs,
                     g=None, params=P, x_lo=(0.5, 0.2), x_hi=(8.0, 2.0), u_lo=(0.1, 6.0),
                     u_hi=(1.0, 12.0), du_max=(0.05, 0.5), dt=0.5, t_max=0.5,
                     x_nominal=steady(u0), u_nominal=u0, noise_std=(0.01, 0.005),
                     time_unit="min", description="Van de Vusse, isothermal")
