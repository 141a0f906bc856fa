"""The trained network as CasADi functions (MX matrix products or traced SX), and their
generated C source."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from pinn_jax.model import PINNModel
from pinn_jax.nets import Windowed
from pinn_jax.symbolic import import_casadi, to_casadi

C_FUNCTIONS = ("step", "step_jacobian")
"""The functions of the generated C source, by their C names."""


GRAPHS = ("auto", "mx", "sx")
"""How the network is expressed: ``mx`` dense matrix products (compact generated C, plain
ansatz), ``sx`` the traced scalar expressions (any ansatz), ``auto`` mx where it applies."""


def dense_layers(model: PINNModel, part: str | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(kernel (n_in, n_out), bias (n_out,)) of the ResMLP's dense layers, in order, float64
    (exact for float32 parameters); the layers both the MX and the ONNX graph are built from.
    ``part``: the network of a windowed model (``"global_net"`` or ``"local_net"``)."""
    dense = model.params["params"] if part is None else model.params["params"][part]
    names = sorted(dense, key=lambda k: int(k.split("_")[-1]))
    return [(np.asarray(dense[k]["kernel"], np.float64), np.asarray(dense[k]["bias"], np.float64))
            for k in names]


def window_constants(model: PINNModel) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The window of a windowed model, float64: centres (K, m), spread (m,), r0^2, r1^2."""
    w = model.params["window"]
    r0, r1 = (float(r) for r in model.net.radius)
    return (np.asarray(w["centres"], np.float64), np.asarray(w["spread"], np.float64),
            r0 * r0, r1 * r1)


def window_mx(model: PINNModel, z: Any, ca: Any) -> Any:
    """The window w (1 x 1) of a windowed model at the state and input z (m,) in network-input
    units, an MX expression (as ``nets.Windowed.weight``)."""
    centres, spread, r0, r1 = window_constants(model)
    K = centres.shape[0]
    y = (ca.repmat(z.T, K, 1) - ca.DM(centres)) / ca.repmat(ca.DM(spread).T, K, 1)
    a = ca.fmin(ca.fmax((ca.mmin(ca.sum2(y * y)) - r0) / (r1 - r0), 0.0), 1.0)
    return 1.0 - a * a * (3.0 - 2.0 * a)


def _mlp_mx(layers: list, h: Any, act: Any, ca: Any) -> Any:
    for i, (w, b) in enumerate(layers):
        a = ca.mtimes(ca.DM(w.T), h) + ca.DM(b)
        h = a if i == len(layers) - 1 else act(a) if i == 0 else h + act(a)
    return h


def _network_mx(model: PINNModel, h: Any, ca: Any) -> Any:
    """The raw network output for the scaled input h (n_in,): one ResMLP, or a windowed
    model's blend of its two (``nets.Windowed``)."""
    act = {"tanh": ca.tanh, "sin": ca.sin}[model.net.activation]
    if not isinstance(model.net, Windowed):
        return _mlp_mx(dense_layers(model), h, act, ca)
    w = window_mx(model, h[: model.net.n_window], ca)
    return w * _mlp_mx(dense_layers(model, "local_net"), h, act, ca) \
        + (1.0 - w) * _mlp_mx(dense_layers(model, "global_net"), h, act, ca)


def _predict_mx(model: PINNModel, ca: Any) -> Any:
    """``predict`` as an MX function of dense matrix products (plain ansatz, as ``nets``)."""
    s, sc = model.system, model.scaling
    nd, nx, nu = s.n_diff, s.nx, s.nu
    x, u, t = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("t", 1)
    lo, hi = ca.DM(np.asarray(sc.in_lo, float)), ca.DM(np.asarray(sc.in_hi, float))
    h = _network_mx(model, 2.0 * (ca.vertcat(x[:nd], u, t) - lo) / (hi - lo) - 1.0, ca)
    scale, centre = np.asarray(sc.out_scale, float), np.asarray(sc.out_center, float)
    diff = x[:nd] + (t / sc.t_max) * ca.DM(scale[:nd]) * h[:nd]
    out = diff if nx == nd else ca.vertcat(diff, ca.DM(centre[nd:]) + ca.DM(scale[nd:]) * h[nd:])
    return ca.Function("predict", [x, u, t], [out], ["x", "u", "t"], ["x_t"])


def casadi_functions(model: PINNModel, graph: str = "auto", casadi_module: Any = None
                     ) -> dict[str, Any]:
    """The model as CasADi functions (float64, no callbacks, derivatives exact):

    * ``step(x (nx,), u (nu,)) -> x_next (nx,)``: one sampling step ``model.step``;
    * ``predict(x (nx,), u (nu,), t (1,)) -> X(t) (nx,)``: the state a time t into the step;
    * ``step_jacobian(x, u) -> (x_next (nx,), dx_next/dx (nx, nx), dx_next/du (nx, nu))``.

    ``graph`` (``GRAPHS``): ``mx`` builds the network from its weight matrices (plain ansatz,
    tanh or sin), ``sx`` traces ``model.predict`` to scalar SX expressions
    (``symbolic.to_casadi``; any ansatz, ``UnsupportedOperation`` naming an operation without a
    CasADi rule), ``auto`` takes mx where it applies.  ``Function.expand()`` turns an mx
    function into SX.  For a DAE only the differential part of ``x`` is read, as in
    ``model.predict``.
    """
    ca = casadi_module if casadi_module is not None else import_casadi()
    if graph not in GRAPHS:
        raise ValueError(f"casadi export: graph {graph!r} is not one of {GRAPHS}")
    mx_ok = getattr(model, "scaling", None) is not None and model.scaling.ansatz == "plain" \
        and model.net.activation in ("tanh", "sin")
    if graph == "mx" and not mx_ok:
        raise ValueError("casadi export: graph 'mx' needs the plain ansatz with tanh or sin; "
                         "use graph='sx'")
    nx, nu = model.system.nx, model.system.nu
    if graph == "sx" or (graph == "auto" and not mx_ok):
        sym, traced = ca.SX, to_casadi(lambda x, u, t: model.predict(x, u, t[0]), [nx, nu, 1],
                                       "predict", casadi_module=ca)
    else:
        sym, traced = ca.MX, _predict_mx(model, ca)
    x, u, t = sym.sym("x", nx), sym.sym("u", nu), sym.sym("t", 1)
    predict = ca.Function("predict", [x, u, t], [traced(x, u, t)], ["x", "u", "t"], ["x_t"])
    y = traced(x, u, float(model.system.dt))
    step = ca.Function("step", [x, u], [y], ["x", "u"], ["x_next"])
    jac = ca.Function("step_jacobian", [x, u], [y, ca.jacobian(y, x), ca.jacobian(y, u)],
                      ["x", "u"], ["x_next", "dx_next_dx", "dx_next_du"])
    return {"step": step, "predict": predict, "step_jacobian": jac}


def write_casadi(functions: dict[str, Any], out: str) -> list[str]:
    """Serialize each function to ``out/<name>.casadi`` (``casadi.Function.load`` reads it);
    the file names written."""
    names = []
    for name, fn in functions.items():
        fn.save(os.path.join(out, f"{name}.casadi"))
        names.append(f"{name}.casadi")
    return names


def write_c(functions: dict[str, Any], out: str, basename: str, casadi_module: Any = None
            ) -> list[str]:
    """CasADi-generated C source ``out/<basename>.c`` and header ``<basename>.h`` of
    ``step`` and ``step_jacobian`` (CasADi's C API: ``step``, ``step_work``, ...); the file
    names written."""
    ca = casadi_module if casadi_module is not None else import_casadi()
    gen = ca.CodeGenerator(f"{basename}.c", {"with_header": True, "casadi_real": "double"})
    for name in C_FUNCTIONS:
        gen.add(functions[name])
    gen.generate(os.path.join(out, ""))  # a prefix with a trailing separator: into ``out``
    return [f"{basename}.c", f"{basename}.h"]


def evaluate_map(fn: Any, *args: np.ndarray) -> np.ndarray:
    """``fn`` on N stacked points at once (``Function.map``): args (N, n_i), returns (N, m)."""
    n = args[0].shape[0]
    mapped = fn.map(n)
    out = mapped(*[np.asarray(a, float).T for a in args])
    return np.asarray(out).T
