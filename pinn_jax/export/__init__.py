"""Trained PINNs outside JAX: CasADi functions, generated C and ONNX.

``export(model, fmt, out)`` writes a directory ``out`` holding the model in one format plus a
``model.json`` with what a user of it needs (state and input names and units, the trained box,
dt, dtype, the system spec and the functions' signatures):

* ``casadi``: ``step.casadi``, ``predict.casadi`` and ``step_jacobian.casadi``, serialized
  ``casadi.Function`` objects (``casadi.Function.load``) built from CasADi's own operations:
  exact derivatives, no callback in the graph, float64.  The network is dense matrix products
  (MX; ``Function.expand()`` gives SX) for the plain ansatz, traced SX expressions otherwise
  (``casadi_functions(model, graph)``);
* ``c``: ``<system>_pinn.c`` / ``.h``, CasADi-generated C of ``step`` and ``step_jacobian``
  (compile with ``cc -shared -fPIC -O2``; ``casadi.external`` loads the library);
* ``onnx``: ``predict.onnx``, the batched ``predict`` in float32 (or float64; onnxruntime
  runs it);
* ``rti``: ``rti.c`` / ``.h`` and ``rti_harness.c``, the ``mpc.mode=rti`` MPC step of given
  settings on the PINN (``rti_step``, ``rti_iteration``) as CasADi-generated C, float64, and a
  C harness that replays recorded problems and times each (``rti_functions``, ``replay_c``).

``casadi_functions(model)``, ``onnx_model(model)`` and ``rti_functions(model, settings)`` give
the objects without writing them.  ``python -m pinn_jax.export MODEL_DIR --format
casadi|c|onnx|rti --out DIR`` is the command line.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from pinn_jax.export._casadi import (
    C_FUNCTIONS,
    GRAPHS,
    casadi_functions,
    evaluate_map,
    write_c,
    write_casadi,
)
from pinn_jax.export._onnx import ONNX_INSTALL_HINT, OPSET, onnx_model, run_onnx
from pinn_jax.export._rti import (
    OUTPUT_FIELDS,
    PROBLEM_FIELDS,
    RTI_FUNCTIONS,
    check_settings,
    node_jacobians,
    recording,
    replay_c,
    rti_functions,
    write_rti_c,
)
from pinn_jax.io import replace_dir, write_bytes, write_json
from pinn_jax.model import PINNModel

FORMATS = ("casadi", "c", "onnx", "rti")
"""The export formats."""

SIGNATURES = {
    "step": "step(x (nx,), u (nu,)) -> x_next (nx,): one sampling step dt",
    "predict": "predict(x (nx,), u (nu,), t (1,)) -> x_t (nx,): the state t into the step",
    "step_jacobian": "step_jacobian(x, u) -> (x_next (nx,), dx_next/dx (nx, nx), "
                     "dx_next/du (nx, nu))",
    "predict_onnx": "predict(x (N, nx), u (N, nu), t (N, 1)) -> x_t (N, nx), batched",
    "rti_step": "rti_step(x (nx,), u_prev (nu,), x_ref (nx,), dist (nx,), U_warm (M nu,), "
                "X_warm (P nx,)) -> (u (nu,), plan (M nu,), x_pred (P nx,), value, iterations): "
                "one mpc.mode=rti sample, arrays row-major",
    "rti_iteration": "rti_iteration(d (M nu,), nodes (P nx,), x0, u_prev, x_ref, dist) -> "
                     "(d_new (M nu,), xs (P nx,), moved): one damped Gauss-Newton step",
}


def metadata(model: PINNModel, fmt: str, files: list[str], dtype: str = "float64"
             ) -> dict[str, Any]:
    """The ``model.json`` beside an export: names, units, box, dt, dtype, signatures."""
    s, sc = model.system, model.scaling
    funcs = {"casadi": ["step", "predict", "step_jacobian"], "c": list(C_FUNCTIONS),
             "onnx": ["predict_onnx"], "rti": list(RTI_FUNCTIONS)}[fmt]
    return {
        "format": f"pinn_jax-export/{fmt}",
        "system": s.name,
        "system_spec": model.meta.get("system_spec") or s.source or s.name,
        "description": s.description,
        "state_names": list(s.state_names), "state_units": list(s.state_units),
        "input_names": list(s.input_names), "input_units": list(s.input_units),
        "n_diff": s.n_diff, "n_alg": s.n_alg,
        "dt": float(s.dt), "time_unit": s.time_unit,
        "trained_box": {"x_lo": np.asarray(sc.in_lo[: s.n_diff]).tolist(),
                        "x_hi": np.asarray(sc.in_hi[: s.n_diff]).tolist(),
                        "u_lo": np.asarray(sc.in_lo[s.n_diff:-1]).tolist(),
                        "u_hi": np.asarray(sc.in_hi[s.n_diff:-1]).tolist(),
                        "t_max": float(sc.t_max)},
        "dtype": dtype if fmt == "onnx" else "float64",
        "network": {**dict(model.meta.get("net", {})), "ansatz": sc.ansatz,
                    "trained_dtype": model.meta.get("dtype")},
        "source_model": model.path,
        "functions": {k: SIGNATURES[k] for k in funcs},
        "files": files,
    }


def export(model: PINNModel, fmt: str, out: str, *, force: bool = False,
           dtype: str = "float32", settings: Any = None) -> str:
    """Write ``model`` in format ``fmt`` (one of ``FORMATS``) to the new directory ``out``.

    ``dtype`` is the ONNX model's float type (CasADi and C are float64); ``settings`` the
    ``mpc.MPCSettings`` of the ``rti`` format (required there; recorded in ``model.json``).
    ``out`` must not
    exist unless ``force`` (then it is replaced whole).  The directory is
    built beside ``out`` and renamed into place, so a failure leaves nothing behind.  Returns
    the absolute path.  Raises ``ValueError`` for an unknown format or an existing ``out``
    without ``force``, ``symbolic.UnsupportedOperation`` for a network operation without a
    CasADi rule, ``ImportError`` for a missing optional package.
    """
    if fmt not in FORMATS:
        raise ValueError(f"export: format {fmt!r} is not one of {FORMATS}")
    if os.path.exists(out) and not force:
        raise ValueError(f"export: output path {out!r} exists (force=True replaces it)")
    if fmt == "rti" and settings is None:
        raise ValueError("export: format 'rti' needs the MPC settings (settings=...)")

    def fill(tmp: str) -> None:
        extra = {}
        if fmt == "rti":
            files = write_rti_c(rti_functions(model, settings), tmp, "rti")
            extra["mpc_settings"] = settings._replace(mode="rti")._asdict()
        elif fmt == "onnx":
            write_bytes(os.path.join(tmp, "predict.onnx"), onnx_model(model, dtype).SerializeToString())
            files = ["predict.onnx"]
        else:
            funcs = casadi_functions(model)
            files = (write_casadi(funcs, tmp) if fmt == "casadi"
                     else write_c(funcs, tmp, f"{model.system.name}_pinn"))
        write_json(os.path.join(tmp, "model.json"), {**metadata(model, fmt, files, dtype), **extra})

    return replace_dir(out, fill)


__all__ = ["C_FUNCTIONS", "FORMATS", "GRAPHS", "ONNX_INSTALL_HINT", "OPSET", "OUTPUT_FIELDS",
           "PROBLEM_FIELDS", "RTI_FUNCTIONS", "SIGNATURES", "casadi_functions", "check_settings",
           "evaluate_map", "export", "metadata", "node_jacobians", "onnx_model", "recording", "replay_c",
           "rti_functions", "run_onnx", "write_rti_c"]
