"""Jacketed CSTR with a second-order exothermic reaction 2A -> B (mild activation energy, one
stable steady state): states cA [mol/L] and T [K], inputs the feed flow q [L/min] and the
coolant temperature Tc [K]; time in minutes."""
import jax.numpy as jnp
import numpy as np
from scipy.optimize import fsolve

import pinn_jax as pj

P = {"V": 100.0, "caf": 2.0, "Tf": 320.0, "k0": 2.0e5, "EoR": 5000.0, "dH": 2.0e4,
     "rhoCp": 1000.0, "UA": 5.0e3}


def rhs(x, z, u, p):
    """dx/dt (2,) for the states x (2,) and inputs u (2,); no algebraic states (z unused)."""
    ca, t = x[0], x[1]
    q, tc = u[0], u[1]
    r = p["k0"] * jnp.exp(-p["EoR"] / t) * ca**2
    return jnp.stack([q / p["V"] * (p["caf"] - ca) - 2.0 * r,
                      q / p["V"] * (p["Tf"] - t) + p["dH"] / p["rhoCp"] * r
                      - p["UA"] / (p["V"] * p["rhoCp"]) * (t - tc)])


def steady(u) -> np.ndarray:
    """The steady state (2,) under the constant inputs u (2,)."""
    def f(x):
        return np.asarray(rhs(jnp.asarray(x), None, jnp.asarray(u), P))
    return fsolve(f, np.array([1.0, 330.0]))


def make() -> pj.System:
    """The plant; nominal point: the steady state at the nominal inputs."""
    u0 = (10.0, 310.0)
    return pj.System(name="heat", state_names=("cA", "T"), state_units=("mol/L", "K"),
                     input_names=("q", "Tc"), input_units=("L/min", "K"), n_diff=2, f=rhs,
                     g=None, params=P, x_lo=(0.2, 300.0), x_hi=(2.0, 360.0), u_lo=(2.0, 290.0),
                     u_hi=(20.0, 340.0), du_max=(1.0, 2.0), dt=1.0, t_max=1.0,
                     x_nominal=steady(u0), u_nominal=u0, noise_std=(0.005, 0.1),
                     time_unit="min", description="jacketed CSTR, 2A -> B")
