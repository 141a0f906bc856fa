"""Case A: non-isothermal CSTR with an irreversible first-order exothermic reaction.

States X = (CA [kmol/m3], T [K]); inputs U = (Fc [m3/min], F [m3/min]); time in minutes.
Parameters from table S1, bounds from table S3, equations (8)-(9) of the paper.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax.systems.base import Array, System

PARAMS: dict[str, float] = {
    "CA0": 2.0,  # kmol/m3
    "k0": 1.0e10,  # 1/min
    "rho": 1.0e6,  # g/m3
    "Cp": 1.0,  # cal/(g K)
    "dHr": -130.0e6,  # cal/kmol
    "rho_c": 1.0e6,  # g/m3
    "Cp_c": 1.0,  # cal/(g K)
    "V": 1.0,  # m3
    "Tcin": 365.0,  # K
    "T0": 323.0,  # K
    "a": 1.678e6,  # (cal/min)/K
    "E_R": 8330.0,  # K
    "b": 0.5,
}

U_NOMINAL = (15.0, 1.0)
X_NOMINAL_PAPER = (0.265, 393.954)


def rhs(x: Array, z: Array, u: Array, p: Mapping[str, Array]) -> Array:
    """dX/dt (2,) in (kmol/m3/min, K/min) for X = x (2,), u = (Fc, F); ``z`` is empty."""
    del z
    ca, temp = x[0], x[1]
    fc, feed = u[0], u[1]
    rate = p["k0"] * ca * jnp.exp(-p["E_R"] / temp)
    q = (
        p["a"] * fc ** (p["b"] + 1.0)
        / (fc + p["a"] * fc ** p["b"] / (2.0 * p["rho_c"] * p["Cp_c"]))
        * (temp - p["Tcin"])
    )
    dca = feed / p["V"] * (p["CA0"] - ca) - rate
    dtemp = (
        feed / p["V"] * (p["T0"] - temp)
        + (-p["dHr"]) / (p["rho"] * p["Cp"]) * rate
        - q / (p["V"] * p["rho"] * p["Cp"])
    )
    return jnp.stack([dca, dtemp])


def steady_state(u: Array, x_guess: Array, params: Mapping[str, float] = PARAMS,
                 iters: int = 50) -> np.ndarray:
    """Steady state (2,) of the CSTR at constant input ``u`` by Newton's method from ``x_guess``.

    Raises ``RuntimeError`` when Newton does not converge to a stationary point.
    """
    u = jnp.asarray(u, jnp.float64)
    p = {k: jnp.float64(v) for k, v in params.items()}
    empty = jnp.zeros((0,), jnp.float64)
    fun = lambda x: rhs(x, empty, u, p)  # noqa: E731
    x = jnp.asarray(x_guess, jnp.float64)
    for _ in range(iters):
        step = jnp.linalg.solve(jax.jacfwd(fun)(x), fun(x))
        x = x - step
        if float(jnp.max(jnp.abs(step) / jnp.abs(x))) < 1e-15:
            break
    res = np.asarray(fun(x))
    if not np.all(np.abs(res) < 1e-9 * np.array([1.0, 100.0])):
        raise RuntimeError(f"CSTR steady-state Newton did not converge: residual {res.tolist()}")
    return np.asarray(x)


def make() -> System:
    """The CSTR of case A, nominal point = the exact steady state at U = (15, 1)."""
    x_ss = steady_state(U_NOMINAL, X_NOMINAL_PAPER)
    return System(
        name="cstr",
        description="Non-isothermal CSTR, A -> B exothermic (Marlin 1995); paper case A",
        state_names=("CA", "T"),
        state_units=("kmol/m3", "K"),
        input_names=("Fc", "F"),
        input_units=("m3/min", "m3/min"),
        n_diff=2,
        f=rhs,
        g=None,
        params=PARAMS,
        x_lo=(0.01, 330.0),
        x_hi=(0.9, 450.0),
        u_lo=(12.0, 0.5),
        u_hi=(18.0, 1.5),
        du_max=(1.2, 0.2),
        dt=0.6,
        t_max=0.8,
        x_nominal=x_ss,
        u_nominal=U_NOMINAL,
        noise_std=(2.64e-4, 3.93e-1),
        time_unit="min",
        error_scale=np.abs(x_ss),  # accuracy figures relative to the nominal state
    )
