"""Peer NMPC: the same setpoint-tracking problem (paper eq. 7) in CasADi, solved by IPOPT.

The way a process-control engineer writes it (do-mpc style): the nonlinear model in CasADi
symbols (traced from the system's own JAX functions by ``pinn_jax.symbolic``), direct
collocation on Radau IIA points (``degree`` points in each of ``elements`` finite elements per
sampling step; the last point is the step's end, so algebraic states are
consistent there), the same horizons P and M, input bounds, move limits and objective as
``pinn_jax.mpc``, one ``nlpsol`` built once with the measured state, the previous input, the
setpoint and the output-disturbance estimate as parameters, and every solve warm-started from
the previous solution shifted by one step (primal and dual).  State limits of the settings
(``x_min`` / ``x_max`` with ``state_penalty > 0``) are hard constraints on every collocation
state (with the disturbance estimate), each horizon step with one slack per limited state,
nonnegative and weighted by the exact penalty of ``pinn_jax.mpc``: the limits hold wherever
they can, and the NLP stays feasible where they cannot.

With a trained PINN (``make_step(..., model=pinn)``, ``model=casadi_pinn`` in the config) the
same NLP takes the PINN's sampling step as its model (exported to CasADi by ``pinn_jax.export``)
and is transcribed by multiple shooting: one state per horizon step, x_k = PINN(x_{k-1}, u_k),
the state limits on those states; IPOPT on the PINN against IPOPT on the physics.

Optional dependency: ``pip install -e .[peers]``.  ``available()`` says whether CasADi (with
IPOPT) can be imported; ``make_step`` raises ``ImportError`` with the install command otherwise.
The returned ``CasadiStep`` is called like the step of ``pinn_jax.mpc.make_step``, so the closed
loop runs it unchanged (``python -m pinn_jax.mpc case=cstr model=casadi``); it keeps the last
solution for the next warm start, and ``reset()`` forgets it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from pinn_jax import symbolic
from pinn_jax.mpc import MPCSettings, StepOutput, state_bounds, state_excess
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


def model_functions(system: System) -> tuple[Any, Any | None]:
    """CasADi Functions ``f(x, z, u)`` and ``g(x, z, u)`` (None for an ODE) of ``system``, traced
    from its JAX physics (``pinn_jax.symbolic``: one definition serves JAX and the peer).

    Raises ``UnsupportedOperation`` (a ``ValueError``) naming the JAX operation the CasADi
    shim cannot express."""
    _casadi()
    p = {k: float(v) for k, v in system.params.items()}
    shapes = (system.n_diff, system.n_alg, system.nu)
    f = symbolic.to_casadi(lambda x, z, u: system.f(x, z, u, p), shapes, "f")
    g = None if system.g is None else symbolic.to_casadi(lambda x, z, u: system.g(x, z, u, p), shapes, "g")
    return f, g


def unavailable_reason(system: System) -> str | None:
    """One line on why the peer cannot run on ``system`` (CasADi missing, or physics the CasADi
    shim cannot express), or None when it can."""
    if not available():
        return f"CasADi with IPOPT is not installed ({INSTALL_HINT})"
    try:
        model_functions(system)
    except symbolic.UnsupportedOperation as err:
        return f"the physics of {system.name!r} cannot be expressed in CasADi: {err}"
    return None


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


class _Transcription(NamedTuple):
    """The collocation NLP's symbols: parameters, decisions, and per horizon step its model
    equations and state-limit constraints."""

    x0: Any  # (nx,) measured state
    u_prev: Any  # (nu,) previous input
    x_ref: Any  # (nx,) setpoint
    dist: Any  # (nx,) output-disturbance estimate
    U: Any  # (M, nu) physical inputs (rows: moves)
    W: Any  # (P * blk,) scaled states: x = x_lo + x_scale * w at every point
    slack: Any  # (P * n_b,) state-limit slacks
    eqs: list[list[Any]]  # per horizon step: collocation (and algebraic) equations, = 0
    cons: list[list[Any]]  # per horizon step: state-limit constraints, <= 0
    X: Any  # (P, nx) predicted states at the step ends
    n_pts: int  # collocation points per sampling step
    blk: int  # state variables per step
    n_b: int  # limited states (slacks per step)
    w: Any = None  # the decision vector in the solver's order, when built as one symbol (MX)
    p: Any = None  # the parameter vector (x0, u_prev, x_ref, dist), when built as one symbol


def _limited(s: MPCSettings, nx: int) -> tuple[list[int], int, np.ndarray, np.ndarray]:
    """The limited states, the slacks per horizon step, and the lower and upper limits (nx,)."""
    x_lo_b, x_hi_b, _ = state_bounds(s, nx)
    bounded = [i for i in range(nx) if np.isfinite(x_lo_b[i]) or np.isfinite(x_hi_b[i])]
    return bounded, (len(bounded) if s.state_penalty > 0 else 0), x_lo_b, x_hi_b


def _limit_rows(xfull: Any, dist: Any, slack: Any, limits: tuple, x_scale: np.ndarray
                ) -> list[Any]:
    """State-limit constraints (<= 0) at the state ``xfull`` (with the disturbance estimate),
    in units of each state's range, relaxed by the step's ``slack`` (one per limited state)."""
    bounded, n_b, x_lo_b, x_hi_b = limits
    rows = []
    for jb, i in enumerate(bounded[:n_b]):
        xi = (xfull[i] + dist[i]) / x_scale[i]
        if np.isfinite(x_hi_b[i]):
            rows.append(xi - x_hi_b[i] / x_scale[i] - slack[jb])
        if np.isfinite(x_lo_b[i]):
            rows.append(x_lo_b[i] / x_scale[i] - xi - slack[jb])
    return rows


def _transcribe(ca: Any, system: System, s: MPCSettings, f: Any, g: Any, elements: int,
                degree: int) -> _Transcription:
    """Direct collocation of ``system`` over the horizon of ``s`` (Radau IIA, ``degree`` points
    in each of ``elements`` elements per sampling step), with the state limits of ``s``."""
    nd, nx = system.n_diff, system.nx
    P, M = s.P, s.M
    x_scale = np.asarray(system.x_hi - system.x_lo, float)
    _, C = _radau(ca, degree)
    h = system.dt / elements
    n_pts = elements * degree  # collocation points per sampling step
    blk = n_pts * nx  # state variables per step (differential and algebraic at every point)

    # parameters: measured state, previous input, setpoint, disturbance
    x0_p = ca.SX.sym("x0", nx)
    up_p = ca.SX.sym("u_prev", system.nu)
    ref_p = ca.SX.sym("x_ref", nx)
    dist_p = ca.SX.sym("dist", nx)
    U = ca.SX.sym("U", M, system.nu)
    W = ca.SX.sym("W", P * blk)
    lo_x = np.asarray(system.x_lo, float)

    def state(k, e, r):  # physical (x_diff, z) at point r (1..degree) of element e of step k
        i = k * blk + (e * degree + r - 1) * nx
        w = W[i: i + nx]
        return lo_x[:nd] + x_scale[:nd] * w[:nd], lo_x[nd:] + x_scale[nd:] * w[nd:]

    # state limits: hard on every collocation point, each horizon step with a slack (in
    # units of the state's range, >= 0) under the exact penalty of pinn_jax.mpc
    limits = _limited(s, nx)
    n_b = limits[1]
    Sg = ca.SX.sym("slack", P * n_b)
    cons: list[list[Any]] = [[] for _ in range(P)]
    eqs_k: list[list[Any]] = [[] for _ in range(P)]
    x_end = []
    xd_start = x0_p[:nd]
    for k in range(P):
        uk = U[min(k, M - 1), :].T
        for e in range(elements):
            pts = [state(k, e, r) for r in range(1, degree + 1)]
            for r in range(degree):
                xr, zr = pts[r]
                dx = C[0, r] * xd_start + sum(C[j + 1, r] * pts[j][0] for j in range(degree))
                eqs_k[k].append((dx - h * f(xr, zr, uk)) / (h * x_scale[:nd]) * system.dt)
                if g is not None:
                    eqs_k[k].append(g(xr, zr, uk))
                cons[k] += _limit_rows(ca.vertcat(xr, zr), dist_p, Sg[k * n_b:(k + 1) * n_b],
                                       limits, x_scale)
            xd_start = pts[-1][0]
        xe, ze = state(k, elements - 1, degree)
        x_end.append(ca.vertcat(xe, ze))
    X = ca.horzcat(*x_end).T
    return _Transcription(x0_p, up_p, ref_p, dist_p, U, W, Sg, eqs_k, cons, X, n_pts, blk, n_b)


def _transcribe_steps(ca: Any, system: System, s: MPCSettings, step: Any) -> _Transcription:
    """Multiple shooting of a discrete-time model ``step(x (nx,), u (nu,)) -> x_next`` (the
    PINN) over the horizon of ``s``: one state per horizon step, x_k = step(x_{k-1}, u_k), with
    the state limits of ``s`` on every predicted state; MX symbols, so that the network is one
    call per step rather than its scalar expansion."""
    nx, nu, P, M = system.nx, system.nu, s.P, s.M
    x_scale = np.asarray(system.x_hi - system.x_lo, float)
    lo_x = np.asarray(system.x_lo, float)
    limits = _limited(s, nx)
    n_b = limits[1]
    # MX symbols, so that the network stays one call per step (its weights dense matrices);
    # the decisions and parameters are one symbol each, sliced (the solver's order: inputs
    # step-major, then per horizon step its states and slacks)
    w = ca.MX.sym("w", M * nu + P * (nx + n_b))
    par = ca.MX.sym("p", 3 * nx + nu)
    x0_p, up_p = par[:nx], par[nx:nx + nu]
    ref_p, dist_p = par[nx + nu:2 * nx + nu], par[2 * nx + nu:]
    U = ca.reshape(w[:M * nu], nu, M).T
    blocks = [w[M * nu + k * (nx + n_b):M * nu + (k + 1) * (nx + n_b)] for k in range(P)]
    W = ca.vertcat(*[b[:nx] for b in blocks])
    Sg = ca.vertcat(*[b[nx:] for b in blocks]) if n_b else ca.MX(0, 1)
    eqs_k: list[list[Any]] = []
    cons: list[list[Any]] = []
    x_end = []
    x_prev = x0_p
    for k in range(P):
        xk = lo_x + x_scale * W[k * nx:(k + 1) * nx]
        eqs_k.append([(xk - step(x_prev, U[min(k, M - 1), :].T)) / x_scale])
        cons.append(_limit_rows(xk, dist_p, Sg[k * n_b:(k + 1) * n_b], limits, x_scale))
        x_end.append(xk)
        x_prev = xk
    X = ca.horzcat(*x_end).T
    return _Transcription(x0_p, up_p, ref_p, dist_p, U, W, Sg, eqs_k, cons, X, 1, nx, n_b, w,
                          par)


def _objective(ca: Any, s: MPCSettings, tr: _Transcription) -> tuple[Any, Any]:
    """The tracking and move cost of ``pinn_jax.mpc`` (plus the exact state-limit penalty),
    and the (M, nu) moves."""
    P, M = s.P, s.M
    alpha = ca.DM(np.asarray(s.alpha, float)).T
    beta = ca.DM(np.asarray(s.beta, float)).T
    err = ca.repmat(tr.x_ref.T, P, 1) - tr.X - ca.repmat(tr.dist.T, P, 1)
    dU = tr.U - ca.vertcat(tr.u_prev.T, tr.U[:-1, :])
    J = ca.sum1(ca.sum2(ca.repmat(alpha, P, 1) * err**2)) + ca.sum1(ca.sum2(
        ca.repmat(beta, M, 1) * dU**2))
    if tr.n_b:
        rho, wid = s.state_penalty, s.state_penalty_width
        J = J + rho * ca.sum1(tr.slack) + rho / (2.0 * wid) * ca.sumsqr(tr.slack)
    return J, dU


class CasadiStep:
    """A CasADi + IPOPT NMPC step, ``step(x, u_prev, x_ref, dist, U_warm) -> StepOutput``
    (NumPy arrays), the interface of ``pinn_jax.mpc.make_step``.

    The step keeps the last solution and warm-starts the next solve from it, shifted by one
    sampling step (``U_warm`` seeds the inputs only on the first call after construction or
    ``reset``).  ``StepOutput.iters`` is IPOPT's iteration count, ``converged`` its success flag;
    the applied input is projected onto the feasible interval (IPOPT meets the move constraints
    to its tolerance, ~1e-8).  ``warm_value`` is -inf: the closed loop never applies an
    unsuccessful IPOPT solve and falls back to the previous plan instead.
    """

    def __init__(self, system: System, s: MPCSettings, *, elements: int = 2, degree: int = 3,
                 ipopt: dict[str, Any] | None = None, model: Any = None) -> None:
        ca = _casadi()
        if elements < 1 or degree < 1:
            raise ValueError(f"casadi peer: elements={elements} and degree={degree} must be >= 1")
        nd, na, nu = system.n_diff, system.n_alg, system.nu
        P, M = s.P, s.M
        u_lo, u_hi, du_max = (np.asarray(v, float) for v in (s.u_lo, s.u_hi, s.du_max))
        if model is None:
            f, g = model_functions(system)
            tr = _transcribe(ca, system, s, f, g, elements, degree)
            self._n_eq_blk = tr.n_pts * (nd + (na if g is not None else 0))
        else:
            from pinn_jax import export

            tr = _transcribe_steps(ca, system, s, export.casadi_functions(model)["step"])
            self._n_eq_blk = system.nx
        J, dU = _objective(ca, s, tr)
        n_pts, blk, n_b = tr.n_pts, tr.blk, tr.n_b
        moves = ca.reshape(dU.T, -1, 1)  # (M*nu,), step-major
        # inputs step-major, then per horizon step its states and slacks
        w_all = tr.w if tr.w is not None else ca.vertcat(ca.reshape(tr.U.T, -1, 1), *[
            ca.vertcat(tr.W[k * blk:(k + 1) * blk], tr.slack[k * n_b:(k + 1) * n_b])
            for k in range(P)])
        g_all = ca.vertcat(moves, *[ca.vertcat(*tr.eqs[k], *tr.cons[k]) for k in range(P)])
        n_con = len(tr.cons[0])
        eq_blk = np.concatenate([np.zeros(self._n_eq_blk), np.full(n_con, -np.inf)])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-8, "ipopt.max_iter": int(s.maxiter) * 5,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3,
                "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9}
        opts.update(ipopt or {})
        params = tr.p if tr.p is not None else ca.vertcat(tr.x0, tr.u_prev, tr.x_ref, tr.dist)
        self._solver = ca.nlpsol("peer", "ipopt",
                                 {"x": w_all, "p": params, "f": J, "g": g_all}, opts)
        self._pred = ca.Function("pred", [w_all], [tr.X])
        x_blk_lo = np.concatenate([np.full(blk, -np.inf), np.zeros(n_b)])
        x_blk_hi = np.full(blk + n_b, np.inf)
        self._lbx = np.concatenate([np.tile(u_lo, M), np.tile(x_blk_lo, P)])
        self._ubx = np.concatenate([np.tile(u_hi, M), np.tile(x_blk_hi, P)])
        self._lbg = np.concatenate([np.tile(-du_max, M), np.tile(eq_blk, P)])
        self._ubg = np.concatenate([np.tile(du_max, M), np.zeros(P * (self._n_eq_blk + n_con))])
        self._n_u, self._nu, self._P, self._n_pts = M * nu, nu, P, n_pts
        self._blk = blk + n_b  # decision variables per horizon step (states, slacks)
        self._g_blk = self._n_eq_blk + n_con  # constraints per horizon step
        self._n_b = n_b
        self._settings = s
        self._M = M
        self._u_lo, self._u_hi, self._du_max = u_lo, u_hi, du_max
        self._lo_x = np.asarray(system.x_lo, float)
        self._x_scale = np.asarray(system.x_hi - system.x_lo, float)
        self._memory: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        """Forget the stored solution (the next solve starts cold)."""
        self._memory.clear()

    def _shift(self, v: np.ndarray, tail_blk: int) -> np.ndarray:
        head, head_blk = self._n_u, self._nu
        a, b = v[:head], v[head:]
        a = np.concatenate([a[head_blk:], a[-head_blk:]])
        b = np.concatenate([b[tail_blk:], b[-tail_blk:]])
        return np.concatenate([a, b])

    def __call__(self, x, u_prev, x_ref, dist, U_warm, X_warm=None) -> StepOutput:
        x = np.asarray(x, float)
        u_prev = np.asarray(u_prev, float)
        par = np.concatenate([x, u_prev, np.asarray(x_ref, float), np.asarray(dist, float)])
        args: dict[str, Any] = {"p": par, "lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg,
                                "ubg": self._ubg}
        mem = self._memory
        if mem:
            args["x0"] = self._shift(mem["w"], self._blk)
            args["lam_x0"] = self._shift(mem["lam_x"], self._blk)
            args["lam_g0"] = self._shift(mem["lam_g"], self._g_blk)
        else:
            w_states = np.tile(np.concatenate([np.tile((x - self._lo_x) / self._x_scale,
                                                       self._n_pts), np.zeros(self._n_b)]),
                               self._P)
            U0 = np.clip(np.asarray(U_warm, float), self._u_lo, self._u_hi)
            args["x0"] = np.concatenate([U0.reshape(-1), w_states])
        sol = self._solver(**args)
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        mem.update(w=w, lam_x=np.asarray(sol["lam_x"]).ravel(),
                   lam_g=np.asarray(sol["lam_g"]).ravel())
        plan = w[: self._n_u].reshape(self._M, self._nu)
        lo_i = np.maximum(self._u_lo, u_prev - self._du_max)
        hi_i = np.minimum(self._u_hi, u_prev + self._du_max)
        u0 = np.clip(plan[0], lo_i, hi_i)
        xs = np.asarray(self._pred(w))
        excess = float(np.max(np.asarray(state_excess(xs + np.asarray(dist, float)[None],
                                                      self._settings))))
        return StepOutput(u0, plan, xs, np.asarray(float(sol["f"])),
                          np.asarray(int(stats.get("iter_count", -1))),
                          np.asarray(bool(stats["success"])), np.asarray(0.0),
                          np.asarray(-np.inf), np.asarray(excess))


def make_step(system: System, s: MPCSettings, *, elements: int = 2, degree: int = 3,
              ipopt: dict[str, Any] | None = None, model: Any = None) -> CasadiStep:
    """The peer's MPC step for ``system`` and settings ``s`` (see ``CasadiStep``); with a
    ``model`` (a ``PINNModel``) the prediction model is the PINN's step (``pinn_jax.export``),
    transcribed by multiple shooting, instead of the collocated physics."""
    return CasadiStep(system, s, elements=elements, degree=degree, ipopt=ipopt, model=model)


__all__ = ["INSTALL_HINT", "CasadiStep", "available", "make_step", "model_functions",
           "unavailable_reason"]
