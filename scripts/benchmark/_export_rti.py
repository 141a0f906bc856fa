"""The rti MPC step in generated C (``export_rti``): a closed loop of ``mpc.mode=rti`` on the
PINN (float64) recorded, its problems replayed by the C harness and by the jitted JAX step,
side by side; the moves' agreement and the time per step of each."""

from __future__ import annotations

import shutil
import tempfile
import time

import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, export, mpc

from ._case import Case
from ._timing import latency

REPEATS = 20  # timed calls per recorded problem (the fastest is kept in C, the median in JAX)


def _stats(ms: np.ndarray) -> dict:
    return {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90)),
            "max": float(np.max(ms))}


def export_rti(case: Case) -> dict | None:
    """Agreement and latency of the generated-C rti step against the jitted JAX one on the
    problems of one recorded closed loop (noise seed 0, the full schedule unless
    ``--mpc-steps``).  None without a C compiler or CasADi, or for settings the C step does
    not express (the reason is returned instead)."""
    exp, model = case.exp, case.model
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return {"skipped": "no C compiler on this machine"}
    s = exp.settings._replace(mode="rti")
    try:
        export.check_settings(s)
    except ValueError as err:
        return {"skipped": str(err)}
    base = closed_loop.pinn_controller(model)
    make, calls = export.recording(lambda st: mpc.make_step(base.predictor, st, base.domain_fn))
    steps = exp.steps if case.args.mpc_steps is None else min(case.args.mpc_steps, exp.steps)
    exp.run(base._replace(make_step=make), s, seed=0, steps=steps, progress=False)
    probs = [p for p, _ in calls]
    t0 = time.perf_counter()
    funcs = export.rti_functions(model, s)
    build_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = export.replay_c(funcs, probs, REPEATS, cc, workdir=d)
        replay_s = time.perf_counter() - t0
    step = mpc.make_step(base.predictor, s, base.domain_fn)
    jax_ms = np.array([latency(step, *[jnp.asarray(p[k]) for k in export.PROBLEM_FIELDS],
                               n=REPEATS) for p in probs])
    u_ref = np.stack([np.asarray(o.u) for _, o in calls])
    plan_ref = np.stack([np.asarray(o.plan).ravel() for _, o in calls])
    iters = np.array([int(o.iters) for _, o in calls])
    c_ms = 1e3 * res["seconds"]
    return {
        "problems": len(probs), "steps": steps, "seed": 0, "dtype": "float64",
        "P": s.P, "M": s.M, "rti_iterations": s.rti_iterations,
        "network": dict(model.meta.get("net", {})),
        "max_abs_move_difference": float(np.max(np.abs(res["u"] - u_ref))),
        "max_abs_plan_difference": float(np.max(np.abs(res["plan"] - plan_ref))),
        "iterations_equal": float(np.mean(res["iterations"] == iters)),
        "iterations": {str(k): int(np.sum(iters == k)) for k in np.unique(iters)},
        "c_ms": _stats(c_ms), "c_ms_per_iteration": _stats(c_ms / iters),
        "jax_ms": _stats(jax_ms), "jax_ms_per_iteration": _stats(jax_ms / iters),
        "speedup_median_c_vs_jax": float(np.median(jax_ms) / np.median(c_ms)),
        "build_s": build_s, "generate_compile_and_replay_s": replay_s,
        "c_compiler": cc, "c_flags": "-O2",
    }
