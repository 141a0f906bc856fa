"""Independent NumPy/SciPy implementations of both systems (not diffrax), for the tests."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


def cstr_rhs(t, x, u, p):
    ca, temp = x
    fc, feed = u
    r = p["k0"] * ca * math.exp(-p["E_R"] / temp)
    q = p["a"] * fc ** (p["b"] + 1) / (fc + p["a"] * fc ** p["b"] / (2 * p["rho_c"] * p["Cp_c"]))
    q *= temp - p["Tcin"]
    return [
        feed / p["V"] * (p["CA0"] - ca) - r,
        feed / p["V"] * (p["T0"] - temp) + (-p["dHr"]) / (p["rho"] * p["Cp"]) * r
        - q / (p["V"] * p["rho"] * p["Cp"]),
    ]


def electro_y2(y1, temp, p):
    def g(y2):
        frt = p["F"] / (p["R"] * temp)
        e1 = 0.5 * frt * (y2 - p["phi_eq1"])
        e2 = frt * (y2 - p["phi_eq2"])
        j1 = p["i01"] * (2 * (1 - y1) * math.exp(e1) - 2 * y1 * math.exp(-e1))
        j2 = p["i02"] * (math.exp(e2) - math.exp(-e2))
        return j1 + j2 - p["i_app"]

    return brentq(g, 0.0, 1.2, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)


def electro_rhs(t, y, temp, p):
    y1 = y[0]
    y2 = electro_y2(y1, temp, p)
    frt = p["F"] / (p["R"] * temp)
    e1 = 0.5 * frt * (y2 - p["phi_eq1"])
    j1 = p["i01"] * (2 * (1 - y1) * math.exp(e1) - 2 * y1 * math.exp(-e1))
    return [j1 * p["W"] / (p["F"] * p["rho"] * p["V"])]


def simulate(name: str, p: dict, x0, u, t: float, method: str = "Radau") -> np.ndarray:
    """State at time t from x0 under constant u, by scipy's stiff integrators at tight tolerances."""
    if t == 0.0:
        x = np.array(x0, float)
        if name == "electrochem":
            x[1] = electro_y2(x[0], u[0], p)
        return x
    if name == "cstr":
        sol = solve_ivp(cstr_rhs, (0.0, t), list(x0), args=(list(u), p), method=method,
                        rtol=1e-13, atol=1e-14)
        assert sol.success, sol.message
        return sol.y[:, -1]
    sol = solve_ivp(electro_rhs, (0.0, t), [x0[0]], args=(u[0], p), method=method,
                    rtol=1e-13, atol=1e-14)
    assert sol.success, sol.message
    y1 = sol.y[0, -1]
    return np.array([y1, electro_y2(y1, u[0], p)])


def rollout(name: str, p: dict, x0, us, dt: float) -> np.ndarray:
    xs, x = [], np.array(x0, float)
    for u in us:
        x = simulate(name, p, x, u, dt)
        xs.append(x)
    return np.array(xs)
