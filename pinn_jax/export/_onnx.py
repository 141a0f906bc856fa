"""The trained network's ``predict`` as an ONNX graph (float32 or float64), built from its
layers."""

from __future__ import annotations

from typing import Any

import numpy as np

from pinn_jax.export._casadi import dense_layers
from pinn_jax.model import PINNModel
from pinn_jax.nets import Windowed

OPSET = 17
ONNX_INSTALL_HINT = ("the onnx export needs onnx (and onnxruntime to check it): "
                     "pip install 'pinn_jax[interop]'")
_ACTIVATIONS = {"tanh": "Tanh", "sin": "Sin"}
DTYPES = {"float32": np.float32, "float64": np.float64}


def _onnx() -> Any:
    try:
        import onnx
    except ImportError as err:
        raise ImportError(ONNX_INSTALL_HINT) from err
    return onnx


def onnx_model(model: PINNModel, dtype: str = "float32") -> Any:
    """``predict`` as an ONNX ``ModelProto``: inputs ``x`` (N, nx), ``u`` (N, nu), ``t`` (N, 1),
    output ``x_t`` (N, nx), in ``dtype`` (``"float32"`` or ``"float64"``; N free).  For a DAE
    only the differential part of ``x`` is read.  The plain ansatz with tanh or sin
    activations; any other raises ``ValueError``."""
    onnx = _onnx()
    from onnx import TensorProto, helper, numpy_helper

    sc, system = model.scaling, model.system
    if sc.ansatz != "plain":
        raise ValueError(f"onnx export: ansatz {sc.ansatz!r} is not supported (only 'plain')")
    if isinstance(model.net, Windowed):
        raise ValueError("onnx export: a windowed network (train.local) is not supported "
                         "(only one network)")
    act = _ACTIVATIONS.get(model.net.activation)
    if act is None:
        raise ValueError(f"onnx export: activation {model.net.activation!r} is not supported "
                         f"(only {sorted(_ACTIVATIONS)})")
    if dtype not in DTYPES:
        raise ValueError(f"onnx export: dtype {dtype!r} is not one of {tuple(DTYPES)}")
    nd, nx, nu = system.n_diff, system.nx, system.nu
    lo, hi = np.asarray(sc.in_lo, np.float64), np.asarray(sc.in_hi, np.float64)
    s, c = np.asarray(sc.out_scale, np.float64), np.asarray(sc.out_center, np.float64)
    consts = {
        "in_lo": lo, "in_gain": 2.0 / (hi - lo), "one": np.array(1.0),
        "diff_scale": s[:nd] / sc.t_max,
        "slice_0": np.array([0]), "slice_nd": np.array([nd]), "slice_axis": np.array([1]),
    }
    nodes = [
        helper.make_node("Slice", ["x", "slice_0", "slice_nd", "slice_axis"], ["x_diff"]),
        helper.make_node("Concat", ["x_diff", "u", "t"], ["v"], axis=1),
        helper.make_node("Sub", ["v", "in_lo"], ["v_shift"]),
        helper.make_node("Mul", ["v_shift", "in_gain"], ["v_gain"]),
        helper.make_node("Sub", ["v_gain", "one"], ["h_in"]),
    ]
    layers = dense_layers(model)
    h = "h_in"
    for i, (w, b) in enumerate(layers):
        consts[f"W{i}"], consts[f"b{i}"] = w, b
        nodes += [helper.make_node("MatMul", [h, f"W{i}"], [f"m{i}"]),
                  helper.make_node("Add", [f"m{i}", f"b{i}"], [f"a{i}"])]
        if i == len(layers) - 1:
            out = f"a{i}"
        elif i == 0:
            nodes.append(helper.make_node(act, [f"a{i}"], [f"h{i}"]))
            h = f"h{i}"
        else:
            nodes += [helper.make_node(act, [f"a{i}"], [f"g{i}"]),
                      helper.make_node("Add", [h, f"g{i}"], [f"h{i}"])]
            h = f"h{i}"
    nodes += [
        helper.make_node("Slice", [out, "slice_0", "slice_nd", "slice_axis"], ["out_diff"]),
        helper.make_node("Mul", ["out_diff", "diff_scale"], ["d_scaled"]),
        helper.make_node("Mul", ["d_scaled", "t"], ["d_step"]),
        helper.make_node("Add", ["x_diff", "d_step"], ["x_t_diff"]),
    ]
    if nx > nd:
        consts.update(alg_scale=s[nd:], alg_center=c[nd:], slice_nx=np.array([nx]))
        nodes += [
            helper.make_node("Slice", [out, "slice_nd", "slice_nx", "slice_axis"], ["out_alg"]),
            helper.make_node("Mul", ["out_alg", "alg_scale"], ["z_scaled"]),
            helper.make_node("Add", ["z_scaled", "alg_center"], ["z_t"]),
            helper.make_node("Concat", ["x_t_diff", "z_t"], ["x_t"], axis=1),
        ]
    else:
        nodes.append(helper.make_node("Identity", ["x_t_diff"], ["x_t"]))
    real, elem = DTYPES[dtype], TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
    inits = [numpy_helper.from_array(np.asarray(v, np.int64 if k.startswith("slice") else real),
                                     k) for k, v in consts.items()]
    io = lambda name, n: helper.make_tensor_value_info(name, elem, ["N", n])  # noqa: E731
    graph = helper.make_graph(nodes, f"{system.name}_predict", [io("x", nx), io("u", nu),
                                                                  io("t", 1)],
                              [io("x_t", nx)], inits)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="pinn_jax")
    proto.ir_version = min(proto.ir_version, 9)
    onnx.checker.check_model(proto)
    return proto


def run_onnx(proto: Any, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``proto`` on (N, nx), (N, nu), (N,) arrays by onnxruntime, in the model's own float
    type; returns (N, nx)."""
    try:
        import onnxruntime
    except ImportError as err:
        raise ImportError(ONNX_INSTALL_HINT) from err
    sess = onnxruntime.InferenceSession(proto.SerializeToString(),
                                        providers=["CPUExecutionProvider"])
    real = np.float32 if sess.get_inputs()[0].type == "tensor(float)" else np.float64
    feed = {"x": np.asarray(x, real), "u": np.asarray(u, real),
            "t": np.asarray(t, real).reshape(-1, 1)}
    return sess.run(["x_t"], feed)[0]

