"""Skogestad's distillation "column A" (LV configuration) as a pinn_jax plant.

A binary column with 41 equilibrium stages counted from the bottom: the reboiler (stage 1),
39 trays and a total condenser (stage 41), feed on stage 21; constant relative volatility
(alpha = 1.5), constant molar flows, no vapour holdup, linearised (Francis weir) liquid dynamics
``L_i = L0b + (M_i - M0)/tau_l + lambda (V_{i-1} - V0)`` (tau_l = 0.063 min, lambda = 0 here).
The condenser and reboiler levels are closed by P-controllers on the products,
``D = D0 + Kc (M_D - M0)`` and ``B = B0 + Kc (M_B - M0)`` (Kc = 10 /min), which leaves the
reflux L and the boilup V as the manipulated inputs (the "LV configuration").

Source: the MATLAB files ``colamod.m`` / ``cola_lv.m`` of S. Skogestad (column A of Skogestad
& Postlethwaite, *Multivariable Feedback Control*, 1996/2005; Skogestad, "Dynamics and control
of distillation columns", Trans IChemE 75A, 1997); the equations below follow ``colamod.m``.

Units: time in minutes, flows in kmol/min, holdups in kmol, compositions as mole fractions
of the light component.  Nominal point: F = 1, zF = 0.5, qF = 1, L = 2.70629, V = 3.20629,
D = B = 0.5, holdups 0.5 on every stage, x_D = 0.99, x_B = 0.01.

States (82,): ``s_1..s_41`` then ``M_1..M_41``, where ``s_i = ln(x_i / (1 - x_i))`` is the
logit of stage i's liquid mole fraction (so x = 0.99 is s = 4.595).  Index 0 (``s_1``) is the
bottom (reboiler, x_B) and index 40 (``s_41``) the top (condenser, x_D) log composition: the
two ``closed_loop.tracked`` states.  Index 41 is the reboiler holdup M_B, index 81 the
condenser holdup M_D.  With constant relative volatility the vapour in equilibrium has the
logit ``s + ln(alpha)``, and every balance term (x_a - x_i) / (x_i (1 - x_i)) is written as
``2 sinh((s_a - s_i)/2) cosh(s_i/2) / cosh(s_a/2)``, which is exact, finite for any s and
accurate in float32 near x = 0 and x = 1.

Written against the public API only, like ``examples/fourtank``: ``case/column.yaml`` names it
as ``system: column:make`` with ``PYTHONPATH=examples/column`` and ``--config-dir examples/column``.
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

NT = 41  # stages, reboiler (1) to condenser (41)
NF = 21  # feed stage, counted from the bottom
PARAMS: dict[str, float] = {
    "F": 1.0, "zF": 0.5, "qF": 1.0,  # feed rate (kmol/min), light fraction, liquid fraction
    "alpha": 1.5,  # relative volatility
    "M0": 0.5,  # nominal holdup of every stage, reboiler and condenser (kmol)
    "tau_l": 0.063,  # time constant of the tray liquid dynamics (min)
    "lambda": 0.0,  # effect of the vapour flow on the liquid flow ("K2 effect")
    "L0": 2.70629, "V0": 3.20629,  # nominal reflux and boilup (kmol/min)
    "F0": 1.0, "qF0": 1.0,  # nominal feed rate and liquid fraction of the tray hydraulics
    "D0": 0.5, "B0": 0.5, "Kc": 10.0,  # level P-controllers: nominal products, gain (1/min)
}
U_NOMINAL = (2.70629, 3.20629)  # (L, V) kmol/min
S_CLIP = 30.0  # logits beyond +-30 (x within 1e-13 of 0 or 1) are clipped: finite for any input
M_MIN = 0.05  # holdups below 0.05 kmol divide as 0.05: finite for any (network) prediction
_STAGE = np.arange(NT)  # 0-based stage index: 0 the reboiler, NT - 1 the condenser
_FEED = _STAGE == NF - 1  # the feed stage
_FEED_VAPOUR = _STAGE >= NF - 1  # stages whose rising vapour carries the feed's vapour
_UPPER = _STAGE >= NF  # trays above the feed (nominal liquid L0 instead of L0 + qF0 F0)
_TOP = _STAGE == NT - 1  # the total condenser: no vapour leaves it


def _flows(m: Any, u: Any, p: Mapping[str, Any], xp: Any) -> tuple[Any, Any, Any, Any]:
    """Per stage (NT,) each, in kmol/min: liquid leaving downwards (B for the reboiler, L + D
    for the condenser), liquid entering from above, vapour entering from below and vapour
    leaving upwards, for holdups m (NT,) in kmol and inputs u = (L, V) in kmol/min."""
    lt, vb = u[0], u[1]
    v = vb + xp.where(_FEED_VAPOUR, (1.0 - p["qF"]) * p["F"], 0.0)  # V_i leaving stage i
    zero = xp.zeros_like(m[:1])
    v_in = xp.concatenate([zero, v[:-1]])  # V_{i-1}
    base = xp.where(_UPPER, p["L0"], p["L0"] + p["qF0"] * p["F0"])
    vref = xp.where(_UPPER, p["V0"] + (1.0 - p["qF0"]) * p["F0"], p["V0"])
    tray = base + (m - p["M0"]) / p["tau_l"] + p["lambda"] * (v_in - vref)  # Francis weir
    d = p["D0"] + p["Kc"] * (m[-1] - p["M0"])  # level P-controllers
    b = p["B0"] + p["Kc"] * (m[0] - p["M0"])
    l_out = xp.concatenate([xp.reshape(b, (1,)), tray[1:-1], xp.reshape(lt + d, (1,))])
    l_in = xp.concatenate([l_out[1:-1], xp.reshape(lt, (1,)), zero])  # L_{i+1}; reflux on top
    return l_out, l_in, v_in, xp.where(_TOP, 0.0, v)


def _dw(a: Any, s: Any, xp: Any) -> Any:
    """(sigmoid(a) - sigmoid(s)) / (sigmoid(s) (1 - sigmoid(s))), elementwise, exact and
    finite for clipped logits a and s."""
    return 2.0 * xp.sinh(0.5 * (a - s)) * xp.cosh(0.5 * s) / xp.cosh(0.5 * a)


def _derivatives(x: Any, u: Any, p: Mapping[str, Any], xp: Any) -> Any:
    """d(s, M)/dt (2 NT,) in (1/min, kmol/min) for the state x = (s, M) (2 NT,) and inputs
    u = (L, V) (2,) in kmol/min; ``xp`` is numpy or jax.numpy."""
    s = xp.clip(x[:NT], -S_CLIP, S_CLIP)
    m = x[NT:]
    l_out, l_in, v_in, v_up = _flows(m, u, p, xp)
    feed = xp.where(_FEED, p["F"], 0.0)
    dm = l_in - l_out + v_in - v_up + feed
    ln_a = xp.log(p["alpha"])
    s_above = xp.concatenate([s[1:], s[-1:]])  # liquid from above (unused at the condenser)
    s_below = xp.concatenate([s[:1], s[:-1]]) + ln_a  # vapour from below, in equilibrium
    xf = 1.0 / (1.0 + xp.exp(-s))
    ds = (l_in * _dw(s_above, s, xp) + v_in * _dw(s_below, s, xp)
          - v_up * _dw(s + ln_a, s, xp)
          + feed * (p["zF"] - xf) * 4.0 * xp.cosh(0.5 * s) ** 2) / xp.maximum(m, M_MIN)
    return xp.concatenate([ds, dm])


def rhs(x: Any, z: Any, u: Any, p: Mapping[str, Any]) -> Any:
    """d(s, M)/dt (82,) in (1/min, kmol/min) for x = (s_1..s_41, M_1..M_41) (82,) and
    u = (L, V) (2,) in kmol/min; an ODE (z unused)."""
    del z
    return _derivatives(x, u, p, jnp)


def compositions(x: Any) -> tuple[Any, Any]:
    """(x_D, x_B): the distillate (condenser, index 40) and bottoms (reboiler, index 0) light
    mole fractions of a state (..., 82)."""
    s = jnp.asarray(x)
    return 1.0 / (1.0 + jnp.exp(-s[..., NT - 1])), 1.0 / (1.0 + jnp.exp(-s[..., 0]))


def logit(xf: float) -> float:
    """ln(x / (1 - x)) of a mole fraction 0 < x < 1."""
    return float(np.log(xf / (1.0 - xf)))


def steady_state(u: Any, p: Mapping[str, float] = PARAMS, guess: np.ndarray | None = None
                 ) -> np.ndarray:
    """The state (82,) at which the column is stationary under constant inputs u = (L, V)
    (kmol/min) and parameters p: a root solve from ``guess`` (82,; default a linear logit
    profile and nominal holdups), else from the end of a 20 000 min stiff integration.  Raises
    ``RuntimeError`` when neither converges."""
    uu = np.asarray(u, np.float64)
    pp = {k: float(v) for k, v in p.items()}
    f = lambda x: _derivatives(x, uu, pp, np)  # noqa: E731
    if guess is None:
        guess = np.concatenate([np.linspace(-4.6, 4.6, NT), np.full(NT, pp["M0"])])
    sol = root(f, guess, method="hybr", tol=1e-13)
    if not sol.success:  # far from the guess: integrate towards it, then polish
        end = solve_ivp(lambda t, x: f(x), (0.0, 2.0e4), guess, method="BDF", rtol=1e-8,
                        atol=1e-10).y[:, -1]
        sol = root(f, end, method="hybr", tol=1e-13)
    res = float(np.max(np.abs(f(sol.x))))
    if res > 1e-9 or np.max(np.abs(sol.x[:NT])) >= S_CLIP:
        raise RuntimeError(f"column steady state at u={uu.tolist()}: {sol.message} (|f|={res:.1e})")
    return sol.x


# The operating region the state box covers: steady states under the inputs (L, V) moved by up
# to 0.2 kmol/min each from nominal, under the purer setpoint's inputs (x_D = 0.995,
# x_B = 0.005 at the nominal feed: about L0 + 0.65, V0 + 0.65), and under the feed disturbances
# F = 1.2 kmol/min (+20 %) and zF = 0.6 (each and both) at the nominal inputs.
U_STEPS = (-0.2, 0.0, 0.2)
U_PURE = (3.36, 3.86)
DISTURBANCES = ({"F": 1.2}, {"zF": 0.6}, {"F": 1.2, "zF": 0.6})
LOGIT_MARGIN = 0.1  # logit margin each side: this fraction of the stage's span, at least 0.5
M_BOX = (0.3, 0.7)  # kmol: levels for |D - D0|, |B - B0| up to 2 kmol/min, trays +-3 kmol/min


def operating_box(x_nom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x_lo, x_hi) (82,) each: the logit envelope of the operating region's steady states
    (started from ``x_nom``, the nominal steady state) with a margin, and the holdup box."""
    cases = [((U_NOMINAL[0] + dl, U_NOMINAL[1] + dv), {})
             for dl, dv in itertools.product(U_STEPS, U_STEPS)]
    cases += [(U_PURE, {})] + [(U_NOMINAL, d) for d in DISTURBANCES]
    ss = np.array([steady_state(u, {**PARAMS, **d}, guess=x_nom)[:NT] for u, d in cases])
    lo, hi = ss.min(axis=0), ss.max(axis=0)
    pad = np.maximum(LOGIT_MARGIN * (hi - lo), 0.5)
    return (np.concatenate([lo - pad, np.full(NT, M_BOX[0])]),
            np.concatenate([hi + pad, np.full(NT, M_BOX[1])]))


def make() -> pj.System:
    """Column A in the LV configuration; nominal point: the steady state at (L, V) =
    (2.70629, 3.20629) kmol/min (x_D = 0.99, x_B = 0.01, every holdup 0.5 kmol)."""
    x_nom = steady_state(U_NOMINAL)
    x_lo, x_hi = operating_box(x_nom)
    stages = range(1, NT + 1)
    return pj.System(
        name="column",
        description="Skogestad's distillation column A, LV configuration (41 stages)",
        state_names=tuple(f"s{i}" for i in stages) + tuple(f"M{i}" for i in stages),
        state_units=("-",) * NT + ("kmol",) * NT,
        input_names=("L", "V"),
        input_units=("kmol/min", "kmol/min"),
        n_diff=2 * NT,
        f=rhs,
        g=None,
        params=PARAMS,
        x_lo=x_lo,
        x_hi=x_hi,
        # the purer setpoint needs L, V about 0.65 above nominal (and more under F = 1.2);
        # below L = 2, V = 2.5 the products go off-spec by tens of per cent
        u_lo=(2.0, 2.5),
        u_hi=(4.0, 4.5),
        # 0.1 kmol/min per 1-min sample (3 % of the nominal flows): the input change to the
        # purer setpoint (0.65) in 7 samples, far faster than the 194 min composition mode
        du_max=(0.1, 0.1),
        dt=1.0,
        t_max=1.0,
        x_nominal=x_nom,
        u_nominal=U_NOMINAL,
        # an analyser's 0.01 in the logit (1e-4 in x at x = 0.99); a level's 1e-3 kmol
        noise_std=(0.01,) * NT + (1e-3,) * NT,
        time_unit="min",
        u_phys_lo=(0.0, 0.0),  # flows are >= 0; 5 kmol/min: an assumed pump and reboiler capacity
        u_phys_hi=(5.0, 5.0),
    )
