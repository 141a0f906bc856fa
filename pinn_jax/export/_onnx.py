"""The trained network's ``predict`` as an ONNX graph (float32 or float64), built from its
layers."""

from __future__ import annotations

from typing import Any

import numpy as np

from pinn_jax.export._casadi import dense_layers, window_constants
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
    if isinstance(model.net, Windowed):
        out = _windowed_nodes(model, act, consts, nodes, helper)
    else:
        out = _mlp_nodes(dense_layers(model), "", act, consts, nodes, helper)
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


def _mlp_nodes(layers: list, prefix: str, act: str, consts: dict, nodes: list, helper: Any
               ) -> str:
    """Append the ResMLP of ``layers`` on ``h_in`` to ``nodes`` (its constants to ``consts``,
    names prefixed); the name of its output."""
    h = "h_in"
    for i, (w, b) in enumerate(layers):
        n = f"{prefix}{i}"
        consts[f"W{n}"], consts[f"b{n}"] = w, b
        nodes += [helper.make_node("MatMul", [h, f"W{n}"], [f"m{n}"]),
                  helper.make_node("Add", [f"m{n}", f"b{n}"], [f"a{n}"])]
        if i == len(layers) - 1:
            return f"a{n}"
        if i == 0:
            nodes.append(helper.make_node(act, [f"a{n}"], [f"h{n}"]))
        else:
            nodes += [helper.make_node(act, [f"a{n}"], [f"g{n}"]),
                      helper.make_node("Add", [h, f"g{n}"], [f"h{n}"])]
        h = f"h{n}"
    raise ValueError("onnx export: the network has no layers")


def _windowed_nodes(model: PINNModel, act: str, consts: dict, nodes: list, helper: Any) -> str:
    """Append a windowed model's two networks and their blend by the window (as
    ``nets.Windowed``) to ``nodes``; the name of the blended output."""
    centres, spread, r0, r1 = window_constants(model)
    glob = _mlp_nodes(dense_layers(model, "global_net"), "g", act, consts, nodes, helper)
    loc = _mlp_nodes(dense_layers(model, "local_net"), "l", act, consts, nodes, helper)
    consts.update(w_centres=centres, w_spread=spread, w_r0=np.array(r0),
                  w_width=np.array(r1 - r0), w_zero=np.array(0.0), w_two=np.array(2.0),
                  w_three=np.array(3.0), slice_m=np.array([centres.shape[1]]),
                  slice_unsq=np.array([1]), slice_sum=np.array([2]))
    nodes += [
        helper.make_node("Slice", ["h_in", "slice_0", "slice_m", "slice_axis"], ["w_z"]),
        helper.make_node("Unsqueeze", ["w_z", "slice_unsq"], ["w_z3"]),
        helper.make_node("Sub", ["w_z3", "w_centres"], ["w_dz"]),
        helper.make_node("Div", ["w_dz", "w_spread"], ["w_y"]),
        helper.make_node("Mul", ["w_y", "w_y"], ["w_y2"]),
        helper.make_node("ReduceSum", ["w_y2", "slice_sum"], ["w_d2k"], keepdims=0),
        helper.make_node("ReduceMin", ["w_d2k"], ["w_d2"], axes=[1], keepdims=1),
        helper.make_node("Sub", ["w_d2", "w_r0"], ["w_e"]),
        helper.make_node("Div", ["w_e", "w_width"], ["w_f"]),
        helper.make_node("Clip", ["w_f", "w_zero", "one"], ["w_a"]),
        helper.make_node("Mul", ["w_a", "w_a"], ["w_a2"]),
        helper.make_node("Mul", ["w_two", "w_a"], ["w_2a"]),
        helper.make_node("Sub", ["w_three", "w_2a"], ["w_p"]),
        helper.make_node("Mul", ["w_a2", "w_p"], ["w_s"]),
        helper.make_node("Sub", ["one", "w_s"], ["w"]),
        helper.make_node("Sub", ["one", "w"], ["w_c"]),
        helper.make_node("Mul", ["w", loc], ["w_loc"]),
        helper.make_node("Mul", ["w_c", glob], ["w_glob"]),
        helper.make_node("Add", ["w_loc", "w_glob"], ["a_out"]),
    ]
    return "a_out"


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

