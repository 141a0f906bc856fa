"""Peer NMPC: the same setpoint-tracking problem (paper eq. 7) in CasADi, solved by IPOPT.

The way a process-control engineer writes it (do-mpc style): the nonlinear model in CasADi
symbols, direct collocation on Radau IIA points (``degree`` points in each of ``elements``
finite elements per sampling step; the last point is the step's end, so algebraic states are
consistent there), the same horizons P and M, input bounds, move limits and objective as
``pinn_jax.mpc``, one ``nlpsol`` built once with the measured state, the previous input, the
setpoint and the output-disturbance estimate as parameters, and every solve warm-started from
the previous solution shifted by one step (primal and dual).

Optional dependency: ``pip install -e .[peers]``.  ``available()`` says whether CasADi (with
IPOPT) can be imported; ``make_step`` raises ``ImportError`` with the install command otherwise.
The returned step has the signature of ``pinn_jax.mpc.make_step``'s, so the closed loop runs it
unchanged (``python -m pinn_jax.mpc case=cstr model=casadi``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from pinn_jax.mpc import MPCSettings, StepOutput
from pinn_jax.systems.base import System

INSTALL_HINT = "pip install -e .[peers]  (CasADi 3.8 with IPOPT)"


def available() -> bool:
    """True when CasADi with the IPOPT plugin can be imported."""
    try:
        import casadi
    except ImportError:
        return False
    return bool(casadi.has_nlpsol("ipopt"))


def _casadi():
    try:
        import casadi
    except ImportError as e:
        raise ImportError(f"the CasADi peer NMPC needs CasADi: {INSTALL_HINT}") from e
    if not casadi.has_nlpsol("ipopt"):
        raise ImportError(f"this CasADi build has no IPOPT plugin: {INSTALL_HINT}")
    return casadi


# ----------------------------------------------------------------------------- models


def _cstr(ca, x, z, u, p):
    """CSTR right-hand side in CasADi symbols (same equations as ``systems.cstr.rhs``)."""
    conc, temp = x[0], x[1]
    fc, feed = u[0], u[1]
    rate = p["k0"] * conc * ca.exp(-p["E_R"] / temp)
    q = (p["a"] * fc ** (p["b"] + 1.0) / (fc + p["a"] * fc ** p["b"] / (2.0 * p["rho_c"] * p["Cp_c"]))
         * (temp - p["Tcin"]))
    dca = feed / p["V"] * (p["CA0"] - conc) - rate
    dtemp = (feed / p["V"] * (p["T0"] - temp) + (-p["dHr"]) / (p["rho"] * p["Cp"]) * rate
             - q / (p["V"] * p["rho"] * p["Cp"]))
    return ca.vertcat(dca, dtemp), None


def _electrochem(ca, x, z, u, p):
    """Electrode DAE in CasADi symbols (same equations as ``systems.electrochem``)."""
    y1, y2, temp = x[0], z[0], u[0]
    f_rt = p["F"] / (p["R"] * temp)
    e1 = 0.5 * f_rt * (y2 - p["phi_eq1"])
    j1 = p["i01"] * (2.0 * (1.0 - y1) * ca.exp(e1) - 2.0 * y1 * ca.exp(-e1))
    e2 = f_rt * (y2 - p["phi_eq2"])
    j2 = p["i02"] * (ca.exp(e2) - ca.exp(-e2))
    dy1 = j1 * p["W"] / (p["F"] * p["rho"] * p["V"])
    return dy1, (j1 + j2 - p["i_app"]) / p["i_app"]


MODELS: dict[str, Callable] = {"cstr": _cstr, "electrochem": _electrochem}


def model_functions(sys: System) -> tuple[Any, Any | None]:
    """CasADi Functions ``f(x, z, u)`` and ``g(x, z, u)`` (None for an ODE) of ``sys``."""
    ca = _casadi()
    if sys.name not in MODELS:
        raise ValueError(f"no CasADi model for system {sys.name!r}; available: {sorted(MODELS)}")
    p = {k: float(v) for k, v in sys.params.items()}
    x = ca.SX.sym("x", sys.n_diff)
    z = ca.SX.sym("z", sys.n_alg)
    u = ca.SX.sym("u", sys.nu)
    fx, gx = MODELS[sys.name](ca, x, z, u, p)
    f = ca.Function("f", [x, z, u], [fx])
    g = None if gx is None else ca.Function("g", [x, z, u], [gx])
    return f, g


# ----------------------------------------------------------------------------- NLP


def _radau(ca, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau IIA collocation: C (d+1, d) with dX/dtau at point r = sum_j C[j, r] X_j (X_0 the
    element's start), tau in (0, 1]."""
    tau = np.concatenate([[0.0], np.asarray(ca.collocation_points(degree, "radau"))])
    C = np.zeros((degree + 1, degree))
    for j in range(degree + 1):
        coeffs = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                coeffs *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dcoeffs = np.polyder(coeffs)
        for r in range(1, degree + 1):
            C[j, r - 1] = dcoeffs(tau[r])
    return tau, C


def make_step(sys: System, s: MPCSettings, *, elements: int = 2, degree: int = 3,
              ipopt: dict[str, Any] | None = None):
    """A CasADi + IPOPT NMPC step ``step(x, u_prev, x_ref, dist, U_warm) -> StepOutput``
    (NumPy arrays), the interface of ``pinn_jax.mpc.make_step``.

    The step keeps the last solution and warm-starts the next solve from it, shifted by one
    sampling step (``U_warm`` seeds the inputs only on the first call).  ``StepOutput.iters`` is
    IPOPT's iteration count, ``converged`` its success flag; the applied input is projected onto
    the feasible interval (IPOPT meets the move constraints to its tolerance, ~1e-8).
    ``warm_value`` is -inf: the closed loop never applies an unsuccessful IPOPT solve and falls
    back to the previous plan instead.
    """
    ca = _casadi()
    if elements < 1 or degree < 1:
        raise ValueError(f"casadi peer: elements={elements} and degree={degree} must be >= 1")
    f, g = model_functions(sys)
    nd, na, nu, nx = sys.n_diff, sys.n_alg, sys.nu, sys.nx
    P, M = s.P, s.M
    x_scale = np.asarray(sys.x_hi - sys.x_lo, float)
    u_lo, u_hi, du_max = (np.asarray(v, float) for v in (s.u_lo, s.u_hi, s.du_max))
    _, C = _radau(ca, degree)
    h = sys.dt / elements
    n_pts = elements * degree  # collocation points per sampling step
    blk = n_pts * nx  # state variables per step (differential and algebraic at every point)

    # parameters: measured state, previous input, setpoint, disturbance
    x0_p = ca.SX.sym("x0", nx)
    up_p = ca.SX.sym("u_prev", nu)
    ref_p = ca.SX.sym("x_ref", nx)
    dist_p = ca.SX.sym("dist", nx)
    U = ca.SX.sym("U", M, nu)  # physical inputs (rows: moves)
    W = ca.SX.sym("W", P * blk)  # scaled states: x = x_lo + x_scale * w at every point
    lo_x = np.asarray(sys.x_lo, float)

    def state(k, e, r):  # physical (x_diff, z) at point r (1..degree) of element e of step k
        i = k * blk + (e * degree + r - 1) * nx
        w = W[i: i + nx]
        return lo_x[:nd] + x_scale[:nd] * w[:nd], lo_x[nd:] + x_scale[nd:] * w[nd:]

    eqs, x_end = [], []
    xd_start = x0_p[:nd]
    for k in range(P):
        uk = U[min(k, M - 1), :].T
        for e in range(elements):
            pts = [state(k, e, r) for r in range(1, degree + 1)]
            for r in range(degree):
                xr, zr = pts[r]
                dx = C[0, r] * xd_start + sum(C[j + 1, r] * pts[j][0] for j in range(degree))
                eqs.append((dx - h * f(xr, zr, uk)) / (h * x_scale[:nd]) * sys.dt)
                if g is not None:
                    eqs.append(g(xr, zr, uk))
            xd_start = pts[-1][0]
        xe, ze = state(k, elements - 1, degree)
        x_end.append(ca.vertcat(xe, ze))
    X = ca.horzcat(*x_end).T  # (P, nx) predicted states at the step ends
    alpha = ca.DM(np.asarray(s.alpha, float)).T
    beta = ca.DM(np.asarray(s.beta, float)).T
    err = ca.repmat(ref_p.T, P, 1) - X - ca.repmat(dist_p.T, P, 1)
    dU = U - ca.vertcat(up_p.T, U[:-1, :])
    J = ca.sum1(ca.sum2(ca.repmat(alpha, P, 1) * err**2)) + ca.sum1(ca.sum2(
        ca.repmat(beta, M, 1) * dU**2))
    moves = ca.reshape(dU.T, -1, 1)  # (M*nu,), step-major
    w_all = ca.vertcat(ca.reshape(U.T, -1, 1), W)  # inputs step-major, then states
    g_all = ca.vertcat(moves, *eqs)
    n_eq_blk = n_pts * (nd + (na if g is not None else 0))
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-8, "ipopt.max_iter": int(s.maxiter) * 5,
            "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3,
            "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9}
    opts.update(ipopt or {})
    solver = ca.nlpsol("peer", "ipopt",
                       {"x": w_all, "p": ca.vertcat(x0_p, up_p, ref_p, dist_p), "f": J,
                        "g": g_all}, opts)
    pred_fn = ca.Function("pred", [w_all], [X])
    lbx = np.concatenate([np.tile(u_lo, M), np.full(P * blk, -np.inf)])
    ubx = np.concatenate([np.tile(u_hi, M), np.full(P * blk, np.inf)])
    lbg = np.concatenate([np.tile(-du_max, M), np.zeros(P * n_eq_blk)])
    ubg = np.concatenate([np.tile(du_max, M), np.zeros(P * n_eq_blk)])
    n_u = M * nu
    memory: dict[str, np.ndarray] = {}

    def shift(v: np.ndarray, head: int, head_blk: int, tail_blk: int) -> np.ndarray:
        a, b = v[:head], v[head:]
        a = np.concatenate([a[head_blk:], a[-head_blk:]])
        b = np.concatenate([b[tail_blk:], b[-tail_blk:]])
        return np.concatenate([a, b])

    def step(x, u_prev, x_ref, dist, U_warm) -> StepOutput:
        x = np.asarray(x, float)
        u_prev = np.asarray(u_prev, float)
        par = np.concatenate([x, u_prev, np.asarray(x_ref, float), np.asarray(dist, float)])
        args: dict[str, Any] = {"p": par, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if memory:
            args["x0"] = shift(memory["w"], n_u, nu, blk)
            args["lam_x0"] = shift(memory["lam_x"], n_u, nu, blk)
            args["lam_g0"] = shift(memory["lam_g"], n_u, nu, n_eq_blk)
        else:
            w_states = np.tile((x - lo_x) / x_scale, P * n_pts)
            U0 = np.clip(np.asarray(U_warm, float), u_lo, u_hi)
            args["x0"] = np.concatenate([U0.reshape(-1), w_states])
        sol = solver(**args)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        memory.update(w=w, lam_x=np.asarray(sol["lam_x"]).ravel(),
                      lam_g=np.asarray(sol["lam_g"]).ravel())
        plan = w[:n_u].reshape(M, nu)
        lo_i = np.maximum(u_lo, u_prev - du_max)
        hi_i = np.minimum(u_hi, u_prev + du_max)
        u0 = np.clip(plan[0], lo_i, hi_i)
        xs = np.asarray(pred_fn(w))
        return StepOutput(u0, plan, xs, np.asarray(float(sol["f"])),
                          np.asarray(int(stats.get("iter_count", -1))),
                          np.asarray(bool(stats["success"])), np.asarray(0.0),
                          np.asarray(-np.inf))

    def reset() -> None:
        """Forget the stored solution (the next solve starts cold)."""
        memory.clear()

    step.reset = reset  # type: ignore[attr-defined]
    return step


__all__ = ["INSTALL_HINT", "MODELS", "available", "make_step", "model_functions"]
