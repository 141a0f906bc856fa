"""The PINN outside JAX (``export``): agreement of the CasADi, C and ONNX exports with the JAX
predictor on box points, and the latency of one call of each, the C one also from a C harness
without Python in between."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import export

from ._case import Case
from ._timing import latency

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "%(base)s.h"
int main(int argc, char** argv) {
  long n = atol(argv[1]);
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real* arg[64]; casadi_real* res[64];
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw + 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w + 1));
  casadi_real x[%(nx)d] = {%(x)s}, u[%(nu)d] = {%(u)s}, y[%(nx)d];
  arg[0] = x; arg[1] = u; res[0] = y;
  struct timespec t0, t1;
  double acc = 0.0;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (long i = 0; i < n; ++i) { step(arg, res, iw, w, 0); acc += y[0]; x[0] += 1e-15; }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%%.9f %%.17g\n", ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / n, acc);
  return 0;
}
"""


def _points(case: Case, n: int):
    s = case.exp.system
    rng = np.random.default_rng(20_261)
    x = rng.uniform(s.x_lo, s.x_hi, (n, s.nx))
    u = rng.uniform(s.u_lo, s.u_hi, (n, s.nu))
    return x, u, rng.uniform(0.0, s.dt, n)


def _err(a, ref, scale) -> dict:
    d = np.abs(np.asarray(a, float) - ref)
    return {"max_abs_over_range": float(np.max(d / scale)),
            "max_rel": float(np.max(d / np.maximum(np.abs(ref), 1e-300)))}


def _compile(d: str, base: str, cc: str, extra: list[str]) -> None:
    subprocess.run([cc, "-O2", *extra, os.path.join(d, f"{base}.c")], check=True, cwd=d,
                   capture_output=True)


def _c_timing(case: Case, funcs: dict, d: str, cc: str) -> dict:
    """Latency of the compiled C step from a C loop, and through casadi.external."""
    import casadi

    s = case.exp.system
    base = f"{s.name}_pinn"
    t = time.perf_counter()
    export.write_c(funcs, d, base)
    fmt = lambda v: ", ".join(repr(float(a)) for a in v)  # noqa: E731
    with open(os.path.join(d, "harness.c"), "w") as fh:
        fh.write(HARNESS % {"base": base, "nx": s.nx, "nu": s.nu, "x": fmt(s.x_nominal),
                            "u": fmt(s.u_nominal)})
    _compile(d, base, cc, ["-shared", "-fPIC", "-o", "libstep.so"])
    compile_s = time.perf_counter() - t
    subprocess.run([cc, "-O2", "-o", "harness", "harness.c", f"{base}.c", "-lm"], check=True,
                   cwd=d, capture_output=True)
    n = 20000
    out = subprocess.run([os.path.join(d, "harness"), str(n)], check=True, capture_output=True,
                         text=True, cwd=d).stdout.split()
    ext = casadi.external("step", os.path.join(d, "libstep.so"))
    return {"c_harness_ms": 1e3 * float(out[0]), "generate_and_compile_s": compile_s,
            "external": ext}


def export_section(case: Case) -> dict:
    """Agreement on 10 000 box points and latency per call of each export against JAX."""
    model, s = case.model, case.exp.system
    scale = s.x_hi - s.x_lo
    x, u, t = _points(case, 10_000)
    step_ref = np.asarray(jax.jit(jax.vmap(model.step))(x, u))
    pred_ref = np.asarray(jax.jit(jax.vmap(model.predict))(x, u, t))
    t0 = time.perf_counter()
    funcs = export.casadi_functions(model)
    out = {"casadi_build_s": time.perf_counter() - t0, "points": int(x.shape[0])}
    out["agreement"] = {
        "casadi_step": _err(export.evaluate_map(funcs["step"], x, u), step_ref, scale),
        "casadi_predict": _err(export.evaluate_map(funcs["predict"], x, u, t[:, None]),
                               pred_ref, scale)}
    step_jit = jax.jit(model.step)
    x0, u0 = jnp.asarray(s.x_nominal), jnp.asarray(s.u_nominal)
    lat = {"jax_jit_step_ms": latency(step_jit, x0, u0, n=3000)}
    fn, xn, un = funcs["step"], np.asarray(s.x_nominal), np.asarray(s.u_nominal)
    lat["casadi_function_ms"] = latency(lambda: fn(xn, un), n=3000)
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is not None:
        with tempfile.TemporaryDirectory() as d:
            c = _c_timing(case, funcs, d, cc)
            ext = c.pop("external")
            out["agreement"]["c_step"] = _err(export.evaluate_map(ext, x, u), step_ref, scale)
            lat["c_external_from_python_ms"] = latency(lambda: ext(xn, un), n=3000)
            lat.update(c)
    else:
        out["c"] = "skipped: no C compiler on this machine"
    out.update(_onnx(model, x, u, t, pred_ref, scale, lat))
    lat["c_harness_speedup_vs_jax"] = (lat["jax_jit_step_ms"] / lat["c_harness_ms"]
                                       if "c_harness_ms" in lat else None)
    out["latency"] = lat
    return out


def _onnx(model, x, u, t, pred_ref, scale, lat: dict) -> dict:
    try:
        import onnxruntime
    except ImportError:
        return {"onnx": f"skipped: {export.ONNX_INSTALL_HINT}"}
    m32 = dataclasses.replace(model, params=jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float32), model.params))
    own32 = np.asarray(jax.vmap(m32.predict)(x.astype(np.float32), u.astype(np.float32),
                                             t.astype(np.float32)))
    protos = {dtype: export.onnx_model(model, dtype) for dtype in ("float32", "float64")}
    res = {f"onnx_{dtype}": _err(export.run_onnx(proto, x, u, t), pred_ref, scale)
           for dtype, proto in protos.items()}
    res["jax_float32_predict"] = _err(own32, pred_ref, scale)
    res["onnx_float32_vs_jax_float32"] = _err(export.run_onnx(protos["float32"], x, u, t),
                                              own32, scale)
    sess = onnxruntime.InferenceSession(protos["float32"].SerializeToString(),
                                        providers=["CPUExecutionProvider"])
    feed = {"x": x[:1].astype(np.float32), "u": u[:1].astype(np.float32),
            "t": np.full((1, 1), model.system.dt, np.float32)}
    lat["onnxruntime_predict_ms"] = latency(lambda: sess.run(["x_t"], feed), n=3000)
    return {"agreement_onnx": res}

