"""Chemostat with Haldane (substrate-inhibited) growth: states biomass X and substrate S [g/L],
inputs the dilution rate D [1/h] and the feed substrate Sf [g/L]; time in hours."""
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

import pinn_jax as pj

P = {"mu_max": 0.5, "Ks": 1.0, "Ki": 10.0, "Y": 0.5}


def mu(s, p):
    """Haldane specific growth rate [1/h] at the substrate concentration s [g/L]."""
    return p["mu_max"] * s / (p["Ks"] + s + s**2 / p["Ki"])


def rhs(x, z, u, p):
    """dx/dt (2,) for the states x (2,) and inputs u (2,); no algebraic states (z unused)."""
    b, s = x[0], x[1]
    d, sf = u[0], u[1]
    m = mu(s, p)
    return jnp.stack([(m - d) * b, d * (sf - s) - m * b / p["Y"]])


def steady(u) -> np.ndarray:
    """The steady state (2,) under the constant inputs u (2,)."""
    d, sf = u
    s = brentq(lambda s: float(mu(s, P)) - d, 1e-6, np.sqrt(P["Ks"] * P["Ki"]))
    return np.array([P["Y"] * (sf - s), s])


def make() -> pj.System:
    """The plant; nominal point: the steady state at the nominal inputs."""
    u0 = (0.2, 10.0)
    return pj.System(name="bio", state_names=("X", "S"), state_units=("g/L", "g/L"),
                     input_names=("D", "Sf"), input_units=("1/h", "g/L"), n_diff=2, f=rhs,
                     g=None, params=P, x_lo=(1.0, 0.05), x_hi=(8.0, 3.0), u_lo=(0.08, 6.0),
                     u_hi=(0.3, 16.0), du_max=(0.02, 1.0), dt=0.5, t_max=0.5,
                     x_nominal=steady(u0), u_nominal=u0, noise_std=(0.02, 0.005),
                     time_unit="h", description="Haldane chemostat")
