"""A cascade of n cooled, exothermic CSTRs in series (A -> B), a plant of 2n states.

Each tank has a volume V / n and a share UA / n of the cooling: the cascade is the tanks-in-
series model of a cooled tubular reactor.  The feed (flow q, composition CAf, temperature Tf)
enters tank 1 and each tank overflows into the next.  The first-order reaction has the rate
k0 exp(-E/R / T) CA and releases -dH per mole.

Inputs: the feed flow q (L/min) and the common coolant temperature Tc (K).  States:
CA_1..CA_n (mol/L), then T_1..T_n (K); the outlet (tank n) concentration and temperature,
indices n - 1 and 2n - 1, are tracked.  Time in minutes, one sample 0.1 min (the residence
time of one tank of the ten-tank cascade).

``cascade8``, ``cascade10`` and ``cascade20`` are the plants of 4, 5 and 10 tanks
(``case/cascade8.yaml``, ``case/cascade20.yaml``); ``make(n)`` any other.  Written against
the public API only, like ``examples/column``:

    PYTHONPATH=examples/cascade python -m pinn_jax.train --config-dir examples/cascade case=cascade20
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

import pinn_jax as pj

PARAMS: dict[str, float] = {
    "V": 100.0,  # total volume (L)
    "CAf": 1.0, "Tf": 340.0,  # feed composition (mol/L) and temperature (K)
    "k0": 1.8e6, "EoR": 5000.0,  # rate constant (1/min) and activation temperature E/R (K)
    "dH": -2.0e4,  # heat of reaction (J/mol)
    "rho": 1000.0, "Cp": 0.239,  # density (g/L) and heat capacity (J/(g K))
    "UA": 5.0e4,  # total cooling (J/(min K))
}
U_NOMINAL = (100.0, 330.0)  # (q L/min, Tc K)
U_LO, U_HI = (80.0, 320.0), (120.0, 340.0)
T_CLIP = (250.0, 600.0)  # K: the rate's temperature, finite for any (network) prediction


def _derivatives(x: Any, u: Any, p: Mapping[str, Any], n: int, xp: Any) -> Any:
    """d(CA, T)/dt (2n,) in (mol/(L min), K/min) for x = (CA_1..CA_n, T_1..T_n) (2n,) and
    u = (q, Tc) (2,); ``xp`` is numpy or jax.numpy."""
    ca, t = x[:n], x[n:]
    q, tc = u[0], u[1]
    theta = q / (p["V"] / n)  # 1 / residence time of one tank (1/min)
    ca_in = xp.concatenate([xp.reshape(p["CAf"] + 0.0 * q, (1,)), ca[:-1]])
    t_in = xp.concatenate([xp.reshape(p["Tf"] + 0.0 * q, (1,)), t[:-1]])
    r = p["k0"] * xp.exp(-p["EoR"] / xp.clip(t, *T_CLIP)) * ca
    rc = p["rho"] * p["Cp"]
    dca = theta * (ca_in - ca) - r
    dt = theta * (t_in - t) - p["dH"] / rc * r + p["UA"] / (p["V"] * rc) * (tc - t)
    return xp.concatenate([dca, dt])


def steady_state(u: Any, n: int, p: Mapping[str, float] = PARAMS) -> np.ndarray:
    """The stationary state (2n,) under constant inputs u = (q, Tc): the end of a 200 min
    stiff integration from the feed conditions, polished by a root solve.  Raises
    ``RuntimeError`` when the root solve fails."""
    uu = np.asarray(u, np.float64)
    f = lambda x: _derivatives(x, uu, p, n, np)  # noqa: E731
    x0 = np.concatenate([np.full(n, p["CAf"]), np.full(n, p["Tf"])])
    end = solve_ivp(lambda t, x: f(x), (0.0, 200.0), x0, method="BDF", rtol=1e-9,
                    atol=1e-10).y[:, -1]
    sol = root(f, end, tol=1e-12)
    if not sol.success:
        raise RuntimeError(f"cascade steady state at u={uu.tolist()}: {sol.message}")
    return sol.x


def make(n: int) -> pj.System:
    """The cascade of ``n`` tanks; nominal point: the steady state at (q, Tc) = (100 L/min,
    330 K).  The box: the envelope of the steady states at the input corners with a margin of
    10 % of its span (at least 0.02 mol/L and 2 K)."""
    x_nom = steady_state(U_NOMINAL, n)
    ss = np.array([steady_state(u, n) for u in itertools.product(*zip(U_LO, U_HI, strict=True))] + [x_nom])
    lo, hi = ss.min(axis=0), ss.max(axis=0)
    pad = np.maximum(0.1 * (hi - lo), np.concatenate([np.full(n, 0.02), np.full(n, 2.0)]))
    tanks = range(1, n + 1)
    return pj.System(
        name=f"cascade{2 * n}",
        description=f"{n} cooled exothermic CSTRs in series",
        state_names=tuple(f"CA{i}" for i in tanks) + tuple(f"T{i}" for i in tanks),
        state_units=("mol/L",) * n + ("K",) * n,
        input_names=("q", "Tc"),
        input_units=("L/min", "K"),
        n_diff=2 * n,
        f=lambda x, z, u, p: _derivatives(x, u, p, n, jnp),
        g=None,
        params=PARAMS,
        x_lo=np.maximum(lo - pad, 0.0),
        x_hi=hi + pad,
        u_lo=U_LO,
        u_hi=U_HI,
        du_max=(5.0, 2.0),  # per 0.1 min sample
        dt=0.1,
        t_max=0.1,
        x_nominal=x_nom,
        u_nominal=U_NOMINAL,
        noise_std=(0.002,) * n + (0.1,) * n,
        time_unit="min",
        u_phys_lo=(0.0, 250.0),
        u_phys_hi=(200.0, 350.0),
    )


def cascade8() -> pj.System:
    """Four tanks: 8 states."""
    return make(4)


def cascade10() -> pj.System:
    """Five tanks: 10 states."""
    return make(5)


def cascade20() -> pj.System:
    """Ten tanks: 20 states."""
    return make(10)
