"""The real-time-iteration MPC step on the PINN as CasADi functions (``rti_functions``), and
their generated C (``write_rti_c``) with a C harness that replays recorded problems.

The pieces are the MPC's own JAX functions, traced to SX (``symbolic.to_casadi``): the
feasible input map and its Jacobian, the chain of the horizon linearisation, the residual and
its Jacobian, the damped projected Gauss-Newton step (its linear solve an unrolled Cholesky
factorisation) and the multi-start trigger.  The network's values and Jacobians at the P nodes
are dense matrix products over all nodes at once (``node_jacobians``); the iterations after the
first and the other starts are conditional calls (``Function.if_else``), so a sample at rest
computes one iteration only, as ``mpc.mode=rti`` does.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from pinn_jax import mpc
from pinn_jax.export._casadi import casadi_functions, dense_layers, window_mx
from pinn_jax.model import PINNModel
from pinn_jax.nets import Windowed
from pinn_jax.symbolic import import_casadi, to_casadi

RTI_FUNCTIONS = ("rti_step", "rti_iteration")
"""The functions of the generated RTI C source, by their C names."""

PROBLEM_FIELDS = ("x", "u_prev", "x_ref", "dist", "U_warm", "X_warm")
"""The inputs of ``rti_step``, in order: the fields of a recorded problem."""
OUTPUT_FIELDS = ("u", "plan", "x_pred", "value", "iterations")
"""The outputs of ``rti_step``, in order."""


def _cholesky_solve(a: Any, b: Any) -> Any:
    """x with a x = b for a symmetric positive definite (n, n) ``a``, unrolled in Python
    (scalar operations only: traceable to SX for small n)."""
    n = b.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j, j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (a[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def check_settings(s: mpc.MPCSettings) -> None:
    """Reject settings the C step does not express, naming the setting: a trust region (it
    needs the trained domain's function) and multi-start screening (``polish`` above 3)."""
    if s.trust_region > 0:
        raise ValueError(f"rti export: mpc.trust_region={s.trust_region!r} is not supported (0)")
    n_others = min(s.polish - 1, s.starts - 1)
    if s.polish > 1 and n_others > min(s.polish, 3, s.starts) - 1:
        raise ValueError(f"rti export: mpc.polish={s.polish!r} screens starts by J; "
                         "at most 3 is supported")


def _traced(s: mpc.MPCSettings, nx: int, nu: int, ca: Any) -> dict[str, Any]:
    """The SX pieces, traced from the MPC's JAX functions (flat row-major arrays)."""
    P, M = s.P, s.M
    n = M * nu
    lo, hi, dmax = (jnp.asarray(v) for v in (s.u_lo, s.u_hi, s.du_max))
    lam = float(s.rti_damping)

    def inmap(d, u_prev):
        U, dU = mpc.inputs_and_jacobian(d.reshape(M, nu), u_prev, lo, hi, dmax)
        return jnp.concatenate([U.ravel(), dU.ravel(), mpc.horizon_inputs(U, P).ravel()])

    def update(F, J, nodes, x0, U, dU, d, u_prev, x_ref, dist):
        J = J.reshape(P, nx + nu, nx).transpose(0, 2, 1)  # (nx, P (nx + nu)) column-major
        A, B = J[:, :, :nx], J[:, :, nx:]
        lin = mpc.chain_linearisation(F.reshape(P, nx), A, B, nodes.reshape(P, nx), x0,
                                      U.reshape(M, nu), dU.reshape(M, nu, n), P, batched=True)
        res = mpc.plan_residual(s, None, mpc.Problem(x0, u_prev, x_ref, dist))
        r, jac = mpc.residual_jacobian(res, lin)
        step = mpc.gn_step(d, r, jac, jnp.asarray(lam), solve=_cholesky_solve)
        d_new = jnp.clip(d + step, -1.0, 1.0)
        xs = lin.xs + lin.dxs @ (d_new - d)
        return jnp.concatenate([d_new, xs.ravel(), jnp.max(jnp.abs(d_new - d))[None]])

    def value(d, xs, x0, u_prev, x_ref, dist):
        U = mpc.decision_to_inputs(d.reshape(M, nu), u_prev, lo, hi, dmax)
        r = mpc.plan_residual(s, None, mpc.Problem(x0, u_prev, x_ref, dist))(
            U, xs.reshape(P, nx))
        return jnp.concatenate([U.ravel(), jnp.sum(r**2)[None]])

    def starts(U_warm, u_prev):
        d0s = mpc.start_guesses(U_warm.reshape(M, nu), u_prev, s)
        return jnp.concatenate([d0s[0].ravel(), d0s[1:min(s.polish, d0s.shape[0])].ravel()])

    def on_bound(d, u_prev):
        return mpc.at_box_bound(s, d.reshape(M, nu), u_prev).astype(jnp.float64)[None]

    return {
        "inmap": to_casadi(inmap, [n, nu], "rti_inmap", casadi_module=ca),
        "update": to_casadi(update, [P * nx, P * nx * (nx + nu), P * nx, nx, n, n * n, n, nu, nx,
                                     nx], "rti_update", casadi_module=ca),
        "value": to_casadi(value, [n, P * nx, nx, nu, nx, nx], "rti_value", casadi_module=ca),
        "starts": to_casadi(starts, [n, nu], "rti_starts", casadi_module=ca),
        "on_bound": to_casadi(on_bound, [n, nu], "rti_on_bound", casadi_module=ca),
    }


def _forward_layers(layers: list, h: Any, dh: Any, act: Any, dact: Any, P: int, n_t: int,
                    ca: Any) -> tuple[Any, Any]:
    """A ResMLP's output (n_out, P) and its tangents (n_out, P n_t) at the P columns of h, the
    tangents of column j the n_t columns of block j of dh (forward mode, one product per
    layer)."""
    for i, (w, b) in enumerate(layers):
        a = ca.mtimes(ca.DM(w.T), h) + ca.repmat(ca.DM(b), 1, P)
        da = ca.mtimes(ca.DM(w.T), dh)
        if i == len(layers) - 1:
            return a, da
        t = act(a)
        g = dact(a, t)
        g = ca.horzcat(*[ca.repmat(g[:, j], 1, n_t) for j in range(P)]) * da
        h, dh = (t, g) if i == 0 else (h + t, dh + g)
    raise ValueError("rti export: the network has no layers")


def _window_forward(model: PINNModel, h: Any, dh: Any, P: int, n_t: int, ca: Any
                    ) -> tuple[Any, Any]:
    """The window w (1, P) of a windowed model at the P columns of h and its tangents
    (1, P n_t) (``nets.Windowed.weight``; the derivative by CasADi's AD of one column)."""
    m = model.net.n_window
    z = ca.MX.sym("z", m)
    w = window_mx(model, z, ca)
    window = ca.Function("window", [z], [w, ca.jacobian(w, z)]).map(P)
    W, dW = window(h[:m, :])
    dw = ca.horzcat(*[ca.mtimes(dW[:, j * m:(j + 1) * m], dh[:m, j * n_t:(j + 1) * n_t])
                      for j in range(P)])
    return W, dw


def _network_forward(model: PINNModel, h: Any, dh: Any, P: int, n_t: int, ca: Any
                     ) -> tuple[Any, Any]:
    """The raw network output and its tangents (``_forward_layers``), for one ResMLP or a
    windowed model's blend of its two: d(w L + (1 - w) G) = dw (L - G) + w dL + (1 - w) dG."""
    act, dact = {"tanh": (ca.tanh, lambda a, t: 1 - t**2),
                 "sin": (ca.sin, lambda a, t: ca.cos(a))}[model.net.activation]
    if not isinstance(model.net, Windowed):
        return _forward_layers(dense_layers(model), h, dh, act, dact, P, n_t, ca)
    L, dL = _forward_layers(dense_layers(model, "local_net"), h, dh, act, dact, P, n_t, ca)
    G, dG = _forward_layers(dense_layers(model, "global_net"), h, dh, act, dact, P, n_t, ca)
    W, dW = _window_forward(model, h, dh, P, n_t, ca)
    n_out = L.shape[0]
    rep = lambda v, k: ca.repmat(v, n_out, 1) if k == 1 else ca.horzcat(  # noqa: E731
        *[ca.repmat(v[:, j], n_out, k) for j in range(P)])
    out = rep(W, 1) * L + (1.0 - rep(W, 1)) * G
    diff = ca.horzcat(*[ca.repmat(L[:, j] - G[:, j], 1, n_t) for j in range(P)])
    return out, ca.repmat(dW, n_out, 1) * diff + rep(W, n_t) * dL + (1.0 - rep(W, n_t)) * dG


def node_jacobians(model: PINNModel, P: int, casadi_module: Any = None) -> Any:
    """``node_jacobians(X (nx, P), U (nu, P)) -> (F (nx, P), J (nx, P (nx + nu)))``: the
    PINN's step at P nodes and its Jacobians [d x_next / d x, d x_next / d u] (block j of J
    for node j), forward mode with the nodes and tangents as columns of one matrix product per
    layer (plain ansatz, tanh or sin, one network or a windowed one; about 1.7x faster in
    generated C than a map of ``step_jacobian``)."""
    ca = casadi_module if casadi_module is not None else import_casadi()
    s, sc = model.system, model.scaling
    nd, nx, nu = s.n_diff, s.nx, s.nu
    X, U = ca.MX.sym("X", nx, P), ca.MX.sym("U", nu, P)
    lo, hi = np.asarray(sc.in_lo, float), np.asarray(sc.in_hi, float)
    inp = ca.vertcat(X[:nd, :], U, ca.DM.ones(1, P) * float(s.dt))
    h = 2.0 * (inp - ca.repmat(ca.DM(lo), 1, P)) / ca.repmat(ca.DM(hi - lo), 1, P) - 1.0
    seed = np.zeros((nd + nu + 1, nx + nu))
    seed[:nd, :nd] = np.diag(2.0 / (hi - lo)[:nd])
    seed[nd:nd + nu, nx:] = np.diag(2.0 / (hi - lo)[nd:nd + nu])
    h, dh = _network_forward(model, h, ca.repmat(ca.DM(seed), 1, P), P, nx + nu, ca)
    scale, centre = np.asarray(sc.out_scale, float), np.asarray(sc.out_center, float)
    tm = float(s.dt) / sc.t_max
    eye = np.zeros((nd, nx + nu))
    eye[:, :nd] = np.eye(nd)
    F = X[:nd, :] + tm * ca.repmat(ca.DM(scale[:nd]), 1, P) * h[:nd, :]
    J = ca.repmat(ca.DM(eye), 1, P) + tm * ca.repmat(ca.DM(scale[:nd]), 1, P * (nx + nu)) * dh[:nd, :]
    if nx > nd:
        F = ca.vertcat(F, ca.repmat(ca.DM(centre[nd:]), 1, P) + ca.repmat(ca.DM(scale[nd:]), 1, P)
                       * h[nd:, :])
        J = ca.vertcat(J, ca.repmat(ca.DM(scale[nd:]), 1, P * (nx + nu)) * dh[nd:, :])
    return ca.Function("node_jacobians", [X, U], [F, J], ["X", "U"], ["F", "J"])


def _iteration(parts: dict, jac_map: Any, s: mpc.MPCSettings, nx: int, nu: int, ca: Any) -> Any:
    """``rti_iteration(d, nodes, x0, u_prev, x_ref, dist) -> (d_new, xs, moved)``: one damped
    Gauss-Newton step of the horizon linearised around ``nodes`` (P nx, row-major)."""
    P, n = s.P, s.M * nu
    d, nodes = ca.MX.sym("d", n), ca.MX.sym("nodes", P * nx)
    x0, u_prev, x_ref, dist = (ca.MX.sym(k, m) for k, m in
                               (("x0", nx), ("u_prev", nu), ("x_ref", nx), ("dist", nx)))
    U, dU, Up = ca.vertsplit(parts["inmap"](d, u_prev), [0, n, n + n * n, n + n * n + P * nu])
    F, J = jac_map(ca.reshape(nodes, nx, P), ca.reshape(Up, nu, P))
    out = parts["update"](ca.vec(F), ca.vec(J), nodes, x0, U, dU, d, u_prev, x_ref, dist)
    d_new, xs, moved = ca.vertsplit(out, [0, n, n + P * nx, n + P * nx + 1])
    return ca.Function("rti_iteration", [d, nodes, x0, u_prev, x_ref, dist], [d_new, xs, moved],
                       ["d", "nodes", "x0", "u_prev", "x_ref", "dist"], ["d_new", "xs", "moved"])


def _solve(iteration: Any, s: mpc.MPCSettings, nx: int, nu: int, ca: Any) -> Any:
    """``rti_solve(d0, nodes, x0, u_prev, x_ref, dist) -> (d, xs, iterations)``: the first
    iteration, then up to ``rti_iterations`` in all while the last moved a decision by more
    than ``rti_tol`` (each a conditional call)."""
    P, n = s.P, s.M * nu
    d, xs = ca.MX.sym("d", n), ca.MX.sym("xs", P * nx)
    x0, u_prev, x_ref, dist = (ca.MX.sym(k, m) for k, m in
                               (("x0", nx), ("u_prev", nu), ("x_ref", nx), ("dist", nx)))
    prob = [x0, u_prev, x_ref, dist]
    nodes = ca.vertcat(x0, xs[: (P - 1) * nx])  # mpc.step_starts, row-major
    more = ca.Function("rti_more", [d, xs, *prob], iteration(d, nodes, *prob))
    hold = ca.Function("rti_hold", [d, xs, *prob], [d, xs, ca.MX(0.0)])
    maybe = ca.Function.if_else("rti_maybe", more, hold)
    d0, nodes0 = ca.MX.sym("d0", n), ca.MX.sym("nodes", P * nx)
    dk, xk, moved = iteration(d0, nodes0, *prob)
    iters = ca.MX(1.0)
    for _ in range(1, int(s.rti_iterations)):
        go = moved > s.rti_tol
        dk, xk, moved = maybe(go, dk, xk, *prob)
        iters = iters + go
    return ca.Function("rti_solve", [d0, nodes0, *prob], [dk, xk, iters])


def _others(parts: dict, solve: Any, roll: Any, d0s: Any, s: mpc.MPCSettings, nx: int,
            nu: int, ca: Any) -> Any:
    """``rti_others(U, xs, J, iterations, x, u_prev, x_ref, dist, U_warm)``: the other starts
    of ``d0s(U_warm, u_prev)`` (every start, stacked), each linearised around its own rollout
    and solved, and the best by J of them and the given solution (U, xs, J); iterations
    summed."""
    P, n = s.P, s.M * nu
    x, u_prev, x_ref, dist = (ca.MX.sym(k, m) for k, m in
                              (("x", nx), ("u_prev", nu), ("x_ref", nx), ("dist", nx)))
    prob = [x, u_prev, x_ref, dist]
    U_o, xs_o, J_o, it_o = (ca.MX.sym("U", n), ca.MX.sym("xs", P * nx), ca.MX.sym("J"),
                            ca.MX.sym("it"))
    U_warm = ca.MX.sym("U_warm", n)
    best, its = [U_o, xs_o, J_o], it_o
    for d0 in ca.vertsplit(d0s(U_warm, u_prev), n)[1:]:
        xr = ca.vec(roll(x, ca.reshape(parts["inmap"](d0, u_prev)[n + n * n:], nu, P)))
        d_k, xs_k, it_k = solve(d0, ca.vertcat(x, xr[: (P - 1) * nx]), *prob)
        U_k, J_k = ca.vertsplit(parts["value"](d_k, xs_k, *prob), [0, n, n + 1])
        better = J_k < best[2]  # the first of equal values is kept, as argmin does
        best = [ca.if_else(better, a, b) for a, b in zip([U_k, xs_k, J_k], best, strict=True)]
        its = its + it_k
    args = [U_o, xs_o, J_o, it_o, *prob, U_warm]
    return ca.Function("rti_others", args, [*best, its])


def _step(parts: dict, solve: Any, roll: Any, s: mpc.MPCSettings, nx: int, nu: int,
          ca: Any) -> Any:
    """``rti_step(x, u_prev, x_ref, dist, U_warm, X_warm) -> (u, plan, x_pred, value,
    iterations)``: the warm start's solve, the other starts when the multi-start trigger
    fires, and the best of them by J."""
    P, M = s.P, s.M
    n = M * nu
    x, u_prev, x_ref, dist = (ca.MX.sym(k, m) for k, m in
                              (("x", nx), ("u_prev", nu), ("x_ref", nx), ("dist", nx)))
    U_warm, X_warm = ca.MX.sym("U_warm", n), ca.MX.sym("X_warm", P * nx)
    prob = [x, u_prev, x_ref, dist]
    d0s = parts["starts"]
    d_w, xs_w, it_w = solve(d0s(U_warm, u_prev)[:n], ca.vertcat(x, X_warm[: (P - 1) * nx]), *prob)
    U_w, J_w = ca.vertsplit(parts["value"](d_w, xs_w, *prob), [0, n, n + 1])
    if d0s.size1_out(0) > n:
        others = _others(parts, solve, roll, d0s, s, nx, nu, ca)
        args = others.mx_in()
        keep = ca.Function("rti_keep", args, args[:4])
        fire = (parts["on_bound"](d_w, u_prev) > 0.5) if s.multistart == "on_bounds" else 1
        U_w, xs_w, J_w, it_w = ca.Function.if_else("rti_multistart", others, keep)(
            fire, U_w, xs_w, J_w, it_w, *prob, U_warm)
    value = J_w - mpc.penalty_offset(s, nx)
    return ca.Function("rti_step", [*prob, U_warm, X_warm], [U_w[:nu], U_w, xs_w, value, it_w],
                       ["x", "u_prev", "x_ref", "dist", "U_warm", "X_warm"],
                       ["u", "plan", "x_pred", "value", "iterations"])


def rti_functions(model: PINNModel, s: mpc.MPCSettings, casadi_module: Any = None
                  ) -> dict[str, Any]:
    """The ``mpc.mode=rti`` step of settings ``s`` on ``model``'s PINN as CasADi functions
    (float64, MX calling SX pieces; see the module docstring):

    * ``rti_step(x (nx,), u_prev (nu,), x_ref (nx,), dist (nx,), U_warm (M nu,), X_warm (P nx,))
      -> (u (nu,), plan (M nu,), x_pred (P nx,), value, iterations)``: one sample, as
      ``mpc.make_step(model.step, s._replace(mode="rti"))(x, u_prev, x_ref, dist, U_warm
      (M, nu), X_warm (P, nx))`` with a finite ``X_warm`` (the previous prediction shifted);
      arrays flattened row-major;
    * ``rti_iteration(d (M nu,), nodes (P nx,), x0, u_prev, x_ref, dist) -> (d_new, xs,
      moved)``: one damped Gauss-Newton step linearised around ``nodes``.

    A non-finite step or prediction is not detected (JAX's step holds such a step back).
    Raises ``ValueError`` for settings ``check_settings`` rejects."""
    ca = casadi_module if casadi_module is not None else import_casadi()
    check_settings(s)
    if model.scaling.ansatz != "plain" or model.net.activation not in ("tanh", "sin"):
        raise ValueError(f"rti export: the network needs the plain ansatz with tanh or sin, "
                         f"got ansatz={model.scaling.ansatz!r}, "
                         f"activation={model.net.activation!r}")
    s = s._replace(mode="rti")
    nx, nu = model.system.nx, model.system.nu
    funcs = casadi_functions(model, casadi_module=ca)
    parts = _traced(s, nx, nu, ca)
    iteration = _iteration(parts, node_jacobians(model, s.P, ca), s, nx, nu, ca)
    solve = _solve(iteration, s, nx, nu, ca)
    step = _step(parts, solve, funcs["step"].mapaccum(s.P), s, nx, nu, ca)
    return {"rti_step": step, "rti_iteration": iteration}


def write_rti_c(functions: dict[str, Any], out: str, basename: str, casadi_module: Any = None
                ) -> list[str]:
    """CasADi-generated C ``out/<basename>.c`` / ``.h`` of ``rti_step`` and ``rti_iteration``
    (CasADi's C API) and the replay harness ``out/rti_harness.c``; the file names written."""
    ca = casadi_module if casadi_module is not None else import_casadi()
    gen = ca.CodeGenerator(f"{basename}.c", {"with_header": True, "casadi_real": "double"})
    for name in RTI_FUNCTIONS:
        gen.add(functions[name])
    gen.generate(os.path.join(out, ""))
    with open(os.path.join(out, "rti_harness.c"), "w") as fh:
        fh.write(RTI_HARNESS.replace("@BASE@", basename))
    return [f"{basename}.c", f"{basename}.h", "rti_harness.c"]


def recording(make_step: Callable[..., Callable]) -> tuple[Callable[..., Callable], list]:
    """``make_step`` (settings -> MPC step) wrapped so that every call with a finite
    ``X_warm`` appends its inputs and output to the returned list, as
    ``({field: array (a copy)} over PROBLEM_FIELDS, StepOutput)``."""
    calls: list = []

    def make(settings):
        step = make_step(settings)

        def recorded(x, u_prev, x_ref, dist, U_warm, X_warm=None):
            out = step(x, u_prev, x_ref, dist, U_warm, X_warm)
            if X_warm is not None and np.all(np.isfinite(np.asarray(X_warm))):
                vals = (x, u_prev, x_ref, dist, U_warm, X_warm)
                calls.append(({k: np.array(v, np.float64) for k, v in
                               zip(PROBLEM_FIELDS, vals, strict=True)}, out))
            return out

        return recorded

    return make, calls


def replay_c(functions: dict[str, Any], problems: list[dict[str, np.ndarray]], repeats: int,
             cc: str, workdir: str | None = None, opt: str = "-O2") -> dict[str, np.ndarray]:
    """Generate, compile (``cc opt``) and run the C harness on ``problems`` (dicts of
    ``PROBLEM_FIELDS``), each solved ``repeats`` times: the outputs of the last pass
    (``OUTPUT_FIELDS``, stacked over problems) and ``seconds`` (N,), the fastest call of
    each problem.  ``workdir`` (None: a temporary directory) keeps the sources."""
    with tempfile.TemporaryDirectory() as tmp:
        d = workdir or tmp
        write_rti_c(functions, d, "rti")
        subprocess.run([cc, opt, "-o", "rti_harness", "rti_harness.c", "rti.c", "-lm"],
                       check=True, cwd=d, capture_output=True)
        x, U, X = problems[0]["x"], problems[0]["U_warm"], problems[0]["X_warm"]
        nx, nu, P = x.size, problems[0]["u_prev"].size, X.size // x.size
        M = U.size // nu
        recs = np.stack([np.concatenate([np.ravel(p[k]) for k in PROBLEM_FIELDS])
                         for p in problems])
        with open(os.path.join(d, "in.bin"), "wb") as fh:
            fh.write(np.asarray([len(problems), nx, nu, M, P], np.int32).tobytes())
            fh.write(np.ascontiguousarray(recs, np.float64).tobytes())
        subprocess.run([os.path.join(d, "rti_harness"), "in.bin", "out.bin", str(int(repeats))],
                       check=True, cwd=d, capture_output=True)
        raw = np.fromfile(os.path.join(d, "out.bin"), np.float64)
    N, sizes = len(problems), [nu, M * nu, P * nx, 1, 1]
    outs = raw[: N * sum(sizes)].reshape(N, sum(sizes))
    res = dict(zip(OUTPUT_FIELDS, np.split(outs, np.cumsum(sizes)[:-1], axis=1), strict=True))
    res["value"], res["iterations"] = res["value"][:, 0], res["iterations"][:, 0]
    res["seconds"] = raw[N * sum(sizes):]
    return res


RTI_HARNESS = r"""/* Replays recorded MPC problems through rti_step without Python in between.
   rti_harness IN OUT REPEATS: IN holds int32 N, int32 nx, nu, M, P, then N records of
   float64 (x, u_prev, x_ref, dist, U_warm, X_warm); OUT receives per record (u, plan, x_pred,
   value, iterations) and then, per record, the fastest of REPEATS timed calls in seconds. */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "@BASE@.h"
static double now(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec;
}
int main(int argc, char** argv) {
  if (argc != 4) { fprintf(stderr, "usage: rti_harness IN OUT REPEATS\n"); return 2; }
  FILE* in = fopen(argv[1], "rb"); if (!in) { perror(argv[1]); return 2; }
  int hdr[5];
  if (fread(hdr, sizeof(int), 5, in) != 5) { fprintf(stderr, "bad header\n"); return 2; }
  int N = hdr[0], nx = hdr[1], nu = hdr[2], M = hdr[3], P = hdr[4], R = atoi(argv[3]);
  int n_in = 3 * nx + nu + M * nu + P * nx, n_out = nu + M * nu + P * nx + 2;
  double* rec = malloc(sizeof(double) * (size_t)N * n_in);
  double* res_all = malloc(sizeof(double) * (size_t)N * n_out);
  double* best = malloc(sizeof(double) * (size_t)N);
  if (fread(rec, sizeof(double), (size_t)N * n_in, in) != (size_t)N * n_in) {
    fprintf(stderr, "short input\n"); return 2;
  }
  fclose(in);
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  rti_step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg + 1));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res + 1));
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw + 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w + 1));
  rti_step_incref();
  int mem = rti_step_checkout();
  for (int i = 0; i < N; ++i) best[i] = 1e30;
  for (int r = 0; r < R; ++r) {
    for (int i = 0; i < N; ++i) {
      const double* p = rec + (size_t)i * n_in;
      double* o = res_all + (size_t)i * n_out;
      arg[0] = p; arg[1] = p + nx; arg[2] = p + nx + nu; arg[3] = p + 2 * nx + nu;
      arg[4] = p + 3 * nx + nu; arg[5] = p + 3 * nx + nu + M * nu;
      res[0] = o; res[1] = o + nu; res[2] = o + nu + M * nu; res[3] = o + nu + M * nu + P * nx;
      res[4] = o + nu + M * nu + P * nx + 1;
      double t0 = now();
      if (rti_step(arg, res, iw, w, mem)) { fprintf(stderr, "rti_step failed\n"); return 1; }
      double t = now() - t0;
      if (t < best[i]) best[i] = t;
    }
  }
  rti_step_release(mem);
  rti_step_decref();
  FILE* out = fopen(argv[2], "wb"); if (!out) { perror(argv[2]); return 2; }
  fwrite(res_all, sizeof(double), (size_t)N * n_out, out);
  fwrite(best, sizeof(double), (size_t)N, out);
  fclose(out);
  return 0;
}
"""
