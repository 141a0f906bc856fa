"""Benchmark: speed (and the accuracy that comes with it) of the PINN against numerical
integration, inside and outside the MPC.  ``make bench`` / ``python scripts/benchmark.py``.

Every timed call is jitted, warmed up (compile time reported separately) and wrapped in
``block_until_ready``; each figure is the median (and spread) of several repeats, and every
comparison is a ratio of two measurements taken side by side in the same run.  Writes
``results/benchmark.json``, ``results/benchmark.md`` and ``results/benchmark_scaling.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from estimation_study import MEASURED as ESTIMATION_MEASURED  # scripts/, beside this file

import pinn_jax as pj
from pinn_jax.runtime import configure_or_exit, runtime

configure_or_exit()  # the entry points' settings (one XLA thread, synchronous dispatch)

from pinn_jax import closed_loop as CL  # noqa: E402
from pinn_jax import mpc, nets, training  # noqa: E402
from pinn_jax.cli import setup as S  # noqa: E402
from pinn_jax.io import write_json  # noqa: E402
from pinn_jax.model import PINNModel  # noqa: E402


def timeit(fn, *args, repeats: int = 7, min_time: float = 0.05) -> dict[str, float]:
    """Compile, then time ``fn(*args)``: each repeat loops until ``min_time`` has passed."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    per_call = []
    for _ in range(repeats):
        n, t_start = 0, time.perf_counter()
        while True:
            jax.block_until_ready(fn(*args))
            n += 1
            el = time.perf_counter() - t_start
            if el >= min_time:
                break
        per_call.append(el / n)
    a = np.asarray(per_call) * 1e3
    return {"median_ms": float(np.median(a)), "min_ms": float(a.min()), "max_ms": float(a.max()),
            "iqr_ms": float(np.subtract(*np.percentile(a, [75, 25]))), "compile_s": compile_s,
            "repeats": repeats}


def _integrators(sys, rk4_substeps: int):
    return {"reference_accurate": pj.reference.ACCURATE,
            "reference_fast": CL.TRUE_INTEGRATORS["fast"],
            "reference_rk4": CL.true_integrator("rk4", rk4_substeps)}


REFERENCES = ("reference_accurate", "reference_fast", "reference_rk4")


def prediction_section(sys, model: PINNModel, P: int, batches: list[int], quick: bool,
                       rk4_substeps: int) -> dict:
    out: dict[str, Any] = {}
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(pj.reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    us = jnp.asarray(np.clip(sys.u_nominal + rng.uniform(-1, 1, (P, sys.nu)) * sys.du_max,
                             sys.u_lo, sys.u_hi))
    m32 = PINNModel(sys, model.net.clone(dtype=jnp.float32),
                    jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), model.params),
                    model.scaling)
    preds = {"pinn_float64": model, "pinn_float32": m32}
    for b in batches:
        xb = jnp.tile(x0, (b, 1))
        ub = jnp.tile(us[0], (b, 1))
        usb = jnp.tile(us, (b, 1, 1))
        row: dict[str, Any] = {}
        for name, m in preds.items():
            row[f"{name}_step"] = timeit(jax.jit(lambda x, u, m=m: m.step(x, u)), xb, ub)
            row[f"{name}_rollout"] = timeit(jax.jit(lambda x, u, m=m: m.rollout(x, u)), xb, usb)
        for name, integ in _integrators(sys, rk4_substeps).items():
            if quick and b > 64 and name == "reference_accurate":
                continue
            step = jax.jit(jax.vmap(lambda x, u, integ=integ: pj.reference.simulate(
                sys, x, u, sys.dt, integrator=integ)))
            roll = jax.jit(jax.vmap(lambda x, u, integ=integ: pj.reference.rollout(
                sys, x, u, integrator=integ)))
            reps = 3 if b > 64 else 5
            row[f"{name}_step"] = timeit(step, xb, ub, repeats=reps)
            row[f"{name}_rollout"] = timeit(roll, xb, usb, repeats=reps)
        for ref in REFERENCES:
            if f"{ref}_rollout" in row:
                row[f"speedup_rollout_vs_{ref}"] = (row[f"{ref}_rollout"]["median_ms"]
                                                    / row["pinn_float64_rollout"]["median_ms"])
                row[f"speedup_step_vs_{ref}"] = (row[f"{ref}_step"]["median_ms"]
                                                 / row["pinn_float64_step"]["median_ms"])
        out[f"batch_{b}"] = row
    # accuracy of the rollout that was timed (batch 1), against the accurate reference
    true = np.asarray(pj.reference.rollout(sys, x0, us))
    out["rollout_error_vs_accurate"] = {
        "pinn": np.max(np.abs(np.asarray(model.rollout(x0, us)) - true) / np.abs(true), 0).tolist(),
        "reference_fast": np.max(np.abs(np.asarray(pj.reference.rollout(
            sys, x0, us, integrator=CL.TRUE_INTEGRATORS["fast"])) - true) / np.abs(true),
            0).tolist(),
        "reference_rk4": np.max(np.abs(np.asarray(pj.reference.rollout(
            sys, x0, us, integrator=_integrators(sys, rk4_substeps)["reference_rk4"])) - true)
            / np.abs(true), 0).tolist(),
        "units": "max over steps of |err| / |true| per state",
    }
    return out


def gradient_section(sys, model: PINNModel, settings: mpc.MPCSettings, rk4_substeps: int
                     ) -> dict:
    x0 = jnp.asarray(pj.reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    u0 = jnp.asarray(sys.u_nominal)
    ref = x0.at[0].set(x0[0] * 1.1)
    d = jnp.zeros((settings.M, sys.nu)) + 0.3
    out = {}
    preds = {"pinn_float64": model.step}
    for name, integ in _integrators(sys, rk4_substeps).items():
        preds[name] = lambda x, u, integ=integ: pj.reference.simulate(sys, x, u, sys.dt,
                                                                      integrator=integ)
    grads = {}
    for name, p in preds.items():
        f = jax.jit(jax.value_and_grad(lambda d, p=p: mpc.objective(d, x0, u0, ref,
                                                                    jnp.zeros(sys.nx), p, settings)))
        out[name] = timeit(f, d, repeats=5)
        grads[name] = np.asarray(f(d)[1])
    for ref_name in REFERENCES:
        out[f"speedup_vs_{ref_name}"] = out[ref_name]["median_ms"] / out["pinn_float64"]["median_ms"]
    g_true = grads["reference_accurate"]
    out["gradient_rel_error_vs_accurate"] = {
        k: float(np.linalg.norm(v - g_true) / np.linalg.norm(g_true)) for k, v in grads.items()}
    return out


LBFGSB_STEPS = 40
# (name, PINN-MPC row, reference row) of the side-by-side MPC ratios
MPC_COMPARISONS = (("default_vs_true", "pinn_default", "true_fast_default"),
                   ("default_vs_true_rk4", "pinn_default", "true_rk4_default"),
                   ("rti_vs_true_rk4_rti", "pinn_rti", "true_rk4_rti"),
                   ("rti_vs_true_fast_rti", "pinn_rti", "true_fast_rti"),
                   ("rti_vs_default", "pinn_rti", "pinn_default"),
                   ("lbfgsb_vs_true", "pinn_lbfgsb", "true_fast_lbfgsb"),
                   ("default_vs_casadi", "pinn_default", "casadi_ipopt"))


def mpc_section(exp: S.Experiment, model: PINNModel, steps: int | None) -> dict:
    """Closed loops on noise seed 0 (the full schedule unless ``steps``): the shipped MPC
    configuration (``conf/mpc.yaml``) and variants of it on the PINN, the same MPC on the true
    model, and the CasADi + IPOPT peer when it can run.  The L-BFGS-B pair runs the first
    ``LBFGSB_STEPS`` steps only (its true-model row is the slowest of the benchmark)."""
    cfg, sys = exp.cfg, exp.system
    default = exp.settings
    n = exp.steps if steps is None else min(steps, exp.steps)
    m32 = S.load_model(exp, model.path, dtype=jnp.float32)
    pinn = {"float32": CL.pinn_controller(m32), "float64": CL.pinn_controller(model)}
    shipped = str(cfg.mpc.pinn_dtype)
    true_fast = CL.true_controller(sys, "fast")
    true_rk4 = CL.true_controller(sys, "rk4", int(cfg.mpc.rk4_substeps))
    rti = default._replace(mode="rti")
    other = "always" if default.multistart == "on_bounds" else "on_bounds"
    cases = [
        ("pinn_default", pinn[shipped], default),
        (f"pinn_gn_{'float64' if shipped == 'float32' else 'float32'}",
         pinn["float64" if shipped == "float32" else "float32"], default),
        (f"pinn_gn_multistart_{other}", pinn[shipped], default._replace(multistart=other)),
        ("pinn_lbfgsb", pinn[shipped], default._replace(solver="lbfgsb")),
        ("pinn_rti", pinn[shipped], rti),
        ("true_fast_default", true_fast, default),
        ("true_rk4_default", true_rk4, default),
        ("true_fast_rti", true_fast, rti),
        ("true_rk4_rti", true_rk4, rti),
        ("true_fast_lbfgsb", true_fast, default._replace(solver="lbfgsb")),
    ]
    why_no_peer = S.peer_unavailable(exp)
    if why_no_peer is None:
        cases.append(("casadi_ipopt", S.casadi_controller(exp), default))
    runs: dict[str, Any] = {"steps": n, "seed": 0, "default_settings": default._asdict(),
                            "pinn_dtype_default": shipped}
    for label, ctrl, st in cases:
        n_run = min(n, LBFGSB_STEPS) if st.solver == "lbfgsb" else n
        res = exp.run(ctrl, st, seed=0, steps=n_run, progress=False)
        s = res["summary"]
        runs[label] = {k: s[k] for k in ("predictor", "ise", "iae", "solve_time_ms",
                                         "compile_time_s", "fallbacks", "not_converged",
                                         "iterations", "max_bound_violation",
                                         "max_move_violation")}
        runs[label]["solver"] = st.solver
        runs[label]["steps"] = n_run
        runs[label]["multistart"] = st.multistart
        runs[label]["mode"] = st.mode

    for name, a, b in MPC_COMPARISONS:
        if b in runs:
            runs[f"speedup_median_{name}"] = (runs[b]["solve_time_ms"]["median"]
                                              / runs[a]["solve_time_ms"]["median"])
            runs[f"ise_ratio_{name}"] = runs[a]["ise"] / runs[b]["ise"]
    if "casadi_ipopt" not in runs:
        runs["casadi_ipopt"] = f"skipped: {why_no_peer}"
    return runs


def latency(fn, *args, n: int = 2000) -> float:
    """Median ms of one call waited for on its own (a controller's view: no pipelining)."""
    jax.block_until_ready(fn(*args))
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts[i] = time.perf_counter() - t0
    return 1e3 * float(np.median(ts))


def breakdown_section(exp: S.Experiment, model: PINNModel) -> dict:
    """Where the time of one PINN-MPC step goes (shipped PINN dtype, the step after a setpoint
    change, then at rest): each part jitted alone, as throughput (``timeit``, calls
    pipelined) and as latency (one call waited for), and the full steps of both modes."""
    sys, s = exp.system, exp.settings
    m = S.load_model(exp, model.path)
    pred = m.step
    x0 = jnp.asarray(exp.x0)
    up = jnp.asarray(exp.u_prev)
    # the setpoint of the second segment, from the initial steady state: a setpoint change
    change = next((k for k in range(1, exp.steps) if np.any(exp.setpoint[k] != exp.setpoint[0])),
                  exp.steps - 1)
    ref = jnp.zeros(sys.nx).at[jnp.asarray(exp.tracked)].set(jnp.asarray(exp.setpoint[change]))
    dist = jnp.zeros(sys.nx)
    W = jnp.tile(up, (s.M, 1))
    d = mpc.inputs_to_decision(W, up, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                               jnp.asarray(s.du_max))
    U, Up, xs = mpc.plan_horizon(d, x0, up, pred, s)
    nodes = mpc._step_starts(x0, xs)
    res_plan = lambda U, xs: mpc._residual(U, xs, up, ref, dist, s)  # noqa: E731
    lin = mpc.linearise(pred, d, x0, up, nodes, s)
    r, jac = mpc._residual_jacobian(res_plan, lin)
    dom = CL.pinn_controller(m).domain_fn
    conv = mpc.make_step(pred, s, dom)
    rti = mpc.make_step(pred, s._replace(mode="rti"), dom)
    X_warm = rti(x0, up, ref, dist, W, None).x_pred
    parts = {
        "jit_call_floor": (jax.jit(lambda a: a + 1.0), (x0,)),
        "rollout_P_steps": (jax.jit(lambda d: mpc.plan_horizon(d, x0, up, pred, s)[2]), (d,)),
        "node_jacobians_batched": (jax.jit(lambda n, u: mpc.node_jacobians(pred, n, u)),
                                   (nodes, Up)),
        "linearise": (jax.jit(lambda d, n: mpc.linearise(pred, d, x0, up, n, s)), (d, nodes)),
        "residual_jacobian": (jax.jit(lambda l: mpc._residual_jacobian(res_plan, l)), (lin,)),
        "gauss_newton_step": (jax.jit(lambda d, r, J: mpc._gn_step(d, r, J, jnp.asarray(
            s.rti_damping))), (d.reshape(-1), r, jac)),
        "jacfwd_of_residual_(previous_method)": (jax.jit(jax.jacfwd(
            lambda d: mpc.residual_vector(d, x0, up, ref, dist, pred, s))), (d,)),
        "step_converged_after_setpoint_change": (conv, (x0, up, ref, dist, W)),
        "step_rti_after_setpoint_change": (rti, (x0, up, ref, dist, W, X_warm)),
    }
    out: dict[str, Any] = {}
    for name, (fn, args) in parts.items():
        out[name] = {"throughput_ms": timeit(fn, *args, repeats=5)["median_ms"],
                     "latency_ms": latency(fn, *args, n=500 if "step" in name else 2000)}
    iters = conv(x0, up, ref, dist, W).iters
    out["converged_iterations_after_setpoint_change"] = int(iters)
    # at rest on the setpoint: the converged step from the steady state
    rest_ref = jnp.asarray(x0) * jnp.asarray(s.alpha, bool)
    o = conv(x0, up, rest_ref, dist, W)
    out["step_converged_at_rest"] = {"latency_ms": latency(conv, x0, up, rest_ref, dist, o.plan,
                                                           n=500), "iterations": int(o.iters)}
    out["units"] = ("ms; throughput: calls pipelined (timeit); latency: each call waited for. "
                    "The closed-loop medians in 'mpc' include the plant and the records between "
                    "calls (cold caches): see solve_time_ms there")
    return out


def rk4_section(sys, P: int, substeps: int, rng_seed: int = 0) -> dict:
    """RK4's accuracy against the accurate reference over the P-step horizon near operation
    (input walks from the nominal point), for several sub-step counts, and where it is stable:
    one sampling step from states drawn uniformly in the box under inputs uniform in the
    bounds."""
    rng = np.random.default_rng(rng_seed)
    x0 = jnp.asarray(pj.reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    seqs = [np.clip(sys.u_nominal + np.cumsum(rng.uniform(-1, 1, (P, sys.nu)) * sys.du_max, 0),
                    sys.u_lo, sys.u_hi) for _ in range(8)]
    true = [np.asarray(pj.reference.rollout(sys, x0, jnp.asarray(u))) for u in seqs]
    horizon = {}
    for n in sorted({1, 2, 3, 4, 6, 8, 12, 16, substeps}):
        integ = CL.true_integrator("rk4", n)
        e = 0.0
        for u, tr in zip(seqs, true, strict=True):
            r = np.asarray(pj.reference.rollout(sys, x0, jnp.asarray(u), integrator=integ))
            e = max(e, float(np.max(np.abs(r - tr) / np.abs(tr))) if np.all(np.isfinite(r))
                    else float("inf"))
        horizon[n] = e
    n_box = 400
    xs = sys.x_lo + rng.uniform(size=(n_box, sys.nx)) * (sys.x_hi - sys.x_lo)
    us = sys.u_lo + rng.uniform(size=(n_box, sys.nu)) * (sys.u_hi - sys.u_lo)
    xs = np.asarray(jax.vmap(lambda x, u: pj.reference.consistent(sys, x, u))(xs, us)) \
        if sys.is_dae else xs
    acc = np.asarray(jax.vmap(lambda x, u: pj.reference.simulate(
        sys, x, u, sys.dt, integrator=pj.reference.ACCURATE._replace(throw=False)))(xs, us))
    integ = CL.true_integrator("rk4", substeps)
    rk = np.asarray(jax.vmap(lambda x, u: pj.reference.simulate(
        sys, x, u, sys.dt, integrator=integ))(xs, us))
    scale = sys.x_hi - sys.x_lo
    err = np.max(np.abs(rk - acc) / scale, axis=1)
    ok = np.isfinite(acc).all(1)
    bad = ok & ~(err <= 1e-3)
    worst = xs[bad][np.argsort(-np.nan_to_num(err[bad], nan=np.inf))[:5]].tolist() if np.any(bad) \
        else []
    return {"substeps": substeps,
            "horizon_max_rel_error_vs_accurate": horizon,
            "box_share_error_above_1e-3_of_range": float(np.mean(bad[ok])),
            "box_samples": int(np.sum(ok)),
            "box_worst_states": worst,
            "units": "horizon: max over 8 input walks and all states of |err| / |true|; box: "
                     "one sampling step, |err| / state range"}


PLAIN_COMMANDS = (
    # label, extra environment, mode, pinned to one core
    ("default_one_thread", {}, "converged", False),
    ("xla_default_threads", {"PINN_JAX_THREADS": "auto"}, "converged", False),
    ("async_dispatch", {"PINN_JAX_DISPATCH": "async"}, "converged", False),
    ("rti", {}, "rti", False),
    ("rti_async_dispatch", {"PINN_JAX_DISPATCH": "async"}, "rti", False),
    ("rti_pinned", {}, "rti", True),
    ("rti_pinned_async_dispatch", {"PINN_JAX_DISPATCH": "async"}, "rti", True),
)
# (asynchronous, synchronous) rows that differ in the dispatch alone
PLAIN_DISPATCH_PAIRS = (("async_dispatch", "default_one_thread"), ("rti_async_dispatch", "rti"),
                        ("rti_pinned_async_dispatch", "rti_pinned"))


def plain_command_section(case: str, config_dir: str | None, steps: int = 60) -> dict:
    """Median time per step of ``python -m pinn_jax.mpc`` as a user runs it: no Makefile
    environment, unpinned (the child may use every core) unless a row says pinned, with the
    entry point's defaults (one XLA compute thread, synchronous dispatch) and with each
    changed alone (``PINN_JAX_THREADS=auto``: XLA's own threads; ``PINN_JAX_DISPATCH=async``:
    JAX's asynchronous CPU dispatch), in both modes."""
    import shutil
    import subprocess
    import sys as _sys
    import tempfile
    import warnings

    out = {}
    for label, extra, mode, pinned in PLAIN_COMMANDS:
        env = {k: v for k, v in os.environ.items()
               if k not in ("XLA_FLAGS", "OMP_NUM_THREADS", "PINN_JAX_DISPATCH",
                            "JAX_CPU_ENABLE_ASYNC_DISPATCH")}
        env.update(extra)
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [_sys.executable, "-m", "pinn_jax.mpc", f"case={case}", "model=pinn",
                   f"mpc.mode={mode}", f"closed_loop.steps={steps}", "eval.figures=false",
                   f"hydra.run.dir={tmp}"]
            if config_dir:
                cmd[3:3] = ["--config-dir", config_dir]
            if shutil.which("taskset"):  # one core, or undo this process's pinning
                cores = "0" if pinned else f"0-{(os.cpu_count() or 1) - 1}"
                cmd = ["taskset", "-c", cores, *cmd]
            with warnings.catch_warnings():  # fork + exec at once: JAX's fork warning is moot
                warnings.simplefilter("ignore", RuntimeWarning)
                subprocess.run(cmd, env=env, check=True, capture_output=True)
            with open(os.path.join(tmp, "summary.json")) as fh:
                sm = json.load(fh)
        out[label] = {"median_ms": sm["solve_time_ms"]["median"], "runtime": sm.get("runtime"),
                      "steps": steps, "mode": mode, "pinned": pinned}
    for a, b in PLAIN_DISPATCH_PAIRS:
        out[f"ratio_{a}_over_sync"] = out[a]["median_ms"] / out[b]["median_ms"]
    return out


def scaling_section(sys, model: PINNModel, horizons: list[int], widths: list[int],
                    batches: list[int]) -> dict:
    x0 = jnp.asarray(pj.reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    u0 = jnp.asarray(sys.u_nominal)
    out: dict[str, Any] = {"horizon": {}, "width": {}, "batch": {}}
    for P in horizons:
        s = mpc.MPCSettings(P=P, M=min(6, P), alpha=(1e4,) + (0.0,) * (sys.nx - 1),
                            beta=(1.0,) * sys.nu, u_lo=tuple(sys.u_lo), u_hi=tuple(sys.u_hi),
                            du_max=tuple(sys.du_max))
        d = jnp.zeros((s.M, sys.nu)) + 0.3
        f = jax.jit(jax.value_and_grad(lambda d, s=s: mpc.objective(
            d, x0, u0, x0, jnp.zeros(sys.nx), model.step, s)))
        out["horizon"][P] = timeit(f, d, repeats=5)["median_ms"]
    s = mpc.MPCSettings(P=20, M=6, alpha=(1e4,) + (0.0,) * (sys.nx - 1), beta=(1.0,) * sys.nu,
                        u_lo=tuple(sys.u_lo), u_hi=tuple(sys.u_hi), du_max=tuple(sys.du_max))
    for w in widths:
        net = nets.make_module(sys.n_diff, sys.n_alg, model.scaling.ansatz, w, 4, "tanh",
                               jnp.float64)
        params = nets.init_module(net, model.scaling, jax.random.PRNGKey(0))
        m = PINNModel(sys, net, params, model.scaling)
        d = jnp.zeros((6, sys.nu)) + 0.3
        f = jax.jit(jax.value_and_grad(lambda d, m=m: mpc.objective(
            d, x0, u0, x0, jnp.zeros(sys.nx), m.step, s)))
        out["width"][w] = timeit(f, d, repeats=5)["median_ms"]
    us = jnp.tile(u0, (20, 1))
    for b in batches:
        f = jax.jit(lambda x: model.rollout(x, us))
        out["batch"][b] = timeit(f, jnp.tile(x0, (b, 1)), repeats=5)["median_ms"]
    out["units"] = ("ms: value+grad of the P-step MPC objective (horizon, width; width timings "
                    "use untrained networks of that width); 20-step rollout (batch)")
    return out


def training_section(sys, case: str, steps: int, config_dir: str | None) -> dict:
    """Adam throughput at the case's default batch: steps/s from the chunk timestamps of one
    run, the first chunk (compilation) excluded."""
    out = {}
    chunk = max(steps // 5, 1)
    for prec in ("float32", "float64"):
        c = S.compose_case(case, [f"train.precision={prec}", f"train.adam.steps={5 * chunk}",
                                  "train.lbfgs.steps=0", f"train.chunk={chunk}",
                                  "train.ntk.every=100000", "train.sampling.operating_fraction=0.0"],
                           config_name="train", config_dir=config_dir)
        h = training.train(sys, c.train, seed=0, progress=False).history["adam"]
        per = (h["time_s"][-1] - h["time_s"][0]) / (h["step"][-1] - h["step"][0])
        out[prec] = {"adam_steps_per_s": 1.0 / per,
                     "points_per_s": int(c.train.adam.batch) / per,
                     "batch": int(c.train.adam.batch), "steps_timed": h["step"][-1] - h["step"][0]}
    return out


def accuracy_section(name: str) -> dict:
    path = os.path.join("models", name, "metrics.json")
    if not os.path.exists(path):
        return {"missing": path}
    with open(path) as fh:
        m = json.load(fh)
    return m.get("accuracy", {})


def scaling_plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    for case, r in results["cases"].items():
        sc = r["scaling"]
        for ax, key, xl in zip(axes, ("horizon", "width", "batch"),
                               ("prediction horizon P", "network width", "batch size"),
                               strict=True):
            xs = [float(k) for k in sc[key]]
            ax.loglog(xs, list(sc[key].values()), "o-", label=case)
            ax.set_xlabel(xl)
    axes[0].set_ylabel("ms per call")
    axes[0].set_title("MPC objective + gradient")
    axes[1].set_title("MPC objective + gradient (P=20)")
    axes[2].set_title("20-step PINN rollout")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sequential_steps_per_s(exp: S.Experiment, ctrl: CL.Controller, steps: int, runs: int,
                            settings: mpc.MPCSettings | None = None, plant=None) -> float:
    """Closed-loop steps per second of ``closed_loop.run`` one loop at a time: the median over
    ``runs`` seeds of the wall time per step, each run compiled before the clock starts."""
    per_step = []
    for seed in range(runs):
        exp.run(ctrl, settings, seed=seed, steps=steps, progress=False, plant=plant)
        t0 = time.perf_counter()
        exp.run(ctrl, settings, seed=seed, steps=steps, progress=False, plant=plant)
        per_step.append((time.perf_counter() - t0) / steps)
    return 1.0 / float(np.median(per_step))


def batch_section(exp: S.Experiment, sizes: tuple[int, ...] = (1, 16, 256, 1024),
                  steps: int = 20, sequential_runs: int = 3) -> dict:
    """Closed-loop throughput (closed-loop steps per second) of N scenarios in one jitted
    program (``scenarios.run_batch``, the case's schedule cut to ``steps``, the accurate plant
    and the fast RK4 plant) against N sequential runs of ``closed_loop.run`` (the median
    per-step wall time of ``sequential_runs`` runs, compile excluded), PINN (shipped dtype)
    and true model (fast Kvaerno5)."""
    from pinn_jax import scenarios as SC

    sys = exp.system
    plants = {"accurate": None,
              "rk4": CL.true_integrator("rk4", 4 * int(exp.cfg.mpc.rk4_substeps))}
    out: dict[str, Any] = {"steps": steps, "sizes": list(sizes),
                           "rk4_plant_substeps": 4 * int(exp.cfg.mpc.rk4_substeps)}
    sp = exp.setpoint[:steps]
    for kind in ("pinn", "true"):
        ctrl = S.controller(exp, kind)
        row: dict[str, Any] = {"sequential_steps_per_s": _sequential_steps_per_s(
            exp, ctrl, steps, sequential_runs)}
        for pname, plant in plants.items():
            for n in sizes:
                if kind == "true" and n > 256:
                    continue
                scen = SC.from_seeds(sys, exp.x0, exp.u_prev, sp, np.arange(n))
                r = SC.run_batch(sys, ctrl, exp.settings, scen, tracked=exp.tracked,
                                 plant=plant, progress=False)["summary"]
                row[f"{pname}_plant_N{n}"] = {
                    "steps_per_s": r["steps_per_s"], "compile_s": r["compile_s"],
                    "speedup_vs_sequential": r["steps_per_s"] / row["sequential_steps_per_s"],
                    "fallbacks": r["fallbacks_total"]}
                print(f"  batch {kind} {pname} N={n}: {r['steps_per_s']:.0f} steps/s "
                      f"({row[f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x)", flush=True)
        out[kind] = row
    return out


def batch_rti_section(exp: S.Experiment, sizes: tuple[int, ...] = (1, 16, 256, 1024),
                      steps: int = 20, sequential_runs: int = 3) -> dict:
    """``batch_section`` for the PINN-MPC in ``mpc.mode=rti`` (at most ``mpc.rti_iterations``
    Gauss-Newton steps per sample). A batch runs as many iterations as its slowest scenario,
    which the converged mode makes up to ``mpc.maxiter``; rti bounds it.  Each plant's
    speed-up is against sequential runs with the same plant integrator."""
    from pinn_jax import scenarios as SC

    sys = exp.system
    plants = {"accurate": None,
              "rk4": CL.true_integrator("rk4", 4 * int(exp.cfg.mpc.rk4_substeps))}
    sp = exp.setpoint[:steps]
    rti = exp.settings._replace(mode="rti")
    ctrl = S.controller(exp, "pinn")
    row = {"sequential_steps_per_s": _sequential_steps_per_s(exp, ctrl, steps, sequential_runs,
                                                             rti)}
    for pname, plant in plants.items():
        # the sequential baseline with the same plant integrator
        base = _sequential_steps_per_s(exp, ctrl, steps, sequential_runs, rti, plant)
        row[f"sequential_{pname}_plant_steps_per_s"] = base
        for n in sizes:
            scen = SC.from_seeds(sys, exp.x0, exp.u_prev, sp, np.arange(n))
            r = SC.run_batch(sys, ctrl, rti, scen, tracked=exp.tracked, plant=plant,
                             progress=False)
            row[f"{pname}_plant_N{n}"] = {
                "steps_per_s": r["summary"]["steps_per_s"], "compile_s": r["summary"]["compile_s"],
                "speedup_vs_sequential": r["summary"]["steps_per_s"] / base,
                "speedup_vs_sequential_accurate_plant": r["summary"]["steps_per_s"]
                / row["sequential_steps_per_s"], "fallbacks": r["summary"]["fallbacks_total"],
                "max_iterations_per_step_median": float(np.median(
                    r["records"]["iterations"].max(axis=0)))}
            print(f"  batch pinn-rti {pname} N={n}: {r['summary']['steps_per_s']:.0f} steps/s "
                  f"({row[f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x)", flush=True)
    row.update({"steps": steps, "sizes": list(sizes)})
    return row




def closed_loop_gradient_section(exp: S.Experiment, n: int = 64, steps: int | None = None,
                                 repeats: int = 3) -> dict:
    """One gradient of the mean closed-loop cost (``scenarios.make_closed_loop_cost``: N
    scenarios of the case's full schedule, the PINN in float64, the RK4 plant of
    ``mpc.rk4_substeps``) with respect to beta and the offset-filter gain: wall time against
    one forward pass of the same loop and against ``scenarios.run_batch`` on the same
    scenarios and plant (the deployed loop, ``mpc.pinn_dtype``); medians of ``repeats``."""
    from pinn_jax import scenarios as SC

    sys = exp.system
    steps = exp.steps if steps is None else int(steps)
    plant = CL.true_integrator("rk4", int(exp.cfg.mpc.rk4_substeps))
    ctrl64 = CL.pinn_controller(S.load_model(exp, dtype=jnp.float64))
    s = exp.settings
    cost = SC.make_closed_loop_cost(sys, ctrl64.predictor, s, exp.tracked, plant,
                                    ctrl64.domain_fn)
    scen = SC.from_seeds(sys, exp.x0, exp.u_prev, exp.setpoint[:steps], np.arange(n))
    args = tuple(jnp.asarray(a) for a in (scen.x0, scen.u_prev, scen.setpoint, scen.noise))
    params = {"beta": jnp.asarray(s.beta), "offset_filter": jnp.asarray(s.offset_filter)}
    out: dict[str, Any] = {"n": n, "steps": steps, "rk4_plant_substeps":
                           int(exp.cfg.mpc.rk4_substeps), "tunables": sorted(params)}
    for name, fn in (("forward", jax.jit(cost)), ("gradient", jax.jit(jax.grad(cost)))):
        t0 = time.perf_counter()
        comp = fn.lower(params, *args).compile()
        out[f"{name}_compile_s"] = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t1 = time.perf_counter()
            jax.block_until_ready(comp(params, *args))
            walls.append(time.perf_counter() - t1)
        out[f"{name}_s"] = float(np.median(walls))
    batch = SC.run_batch(sys, S.controller(exp, "pinn"), s, scen, tracked=exp.tracked,
                         plant=plant, progress=False)["summary"]
    out["run_batch_s"] = batch["wall_s"]
    out["gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
    out["gradient_over_run_batch"] = out["gradient_s"] / out["run_batch_s"]
    print(f"  closed-loop gradient N={n} x {steps}: {out['gradient_s']:.2f} s, "
          f"{out['gradient_over_forward']:.2f}x the forward ({out['forward_s']:.2f} s), "
          f"{out['gradient_over_run_batch']:.2f}x run_batch ({out['run_batch_s']:.2f} s)",
          flush=True)
    return out


def estimation_section(exp: S.Experiment, window: int = 10, n: int = 300) -> dict:
    """One estimator update (correct + predict, jitted together) with the case's partial
    measurement (``ESTIMATION_MEASURED``), EKF and MHE (``window``), on the PINN (shipped
    dtype) and on the true model (fast Kvaerno5, RK4), at a sample after an input step: latency
    medians side by side, and the ratios."""
    from pinn_jax import estimation as E

    sys = exp.system
    meas = ESTIMATION_MEASURED.get(exp.cfg.system.split(":")[0].split(".")[-1],
                                   list(range(min(1, sys.nx))))
    predictors = {
        "pinn": S.load_model(exp).step,
        "true_fast": CL.true_controller(sys, "fast").predictor,
        "true_rk4": CL.true_controller(sys, "rk4", int(exp.cfg.mpc.rk4_substeps)).predictor,
    }
    rng = np.random.default_rng(0)
    u_step = np.clip(exp.u_prev + 2.0 * sys.du_max, sys.u_lo, sys.u_hi)
    x, xs, us = np.asarray(exp.x0), [], []
    for k in range(window + 5):
        u = exp.u_prev if k < 3 else u_step
        xs.append(x)
        us.append(u)
        x = np.asarray(pj.reference.simulate(sys, x, u, sys.dt))
    ys = np.asarray(xs)[:, meas] + rng.normal(0, sys.noise_std[meas], (len(xs), len(meas)))
    out: dict[str, Any] = {"measured": meas, "window": window,
                           "measured_names": [sys.state_names[i] for i in meas]}
    for kind in ("ekf", "mhe"):
        es = E.default_settings(sys, kind, tuple(meas), True, window=window)
        row: dict[str, Any] = {}
        for name, pred in predictors.items():
            est = E.make_estimator(pred, sys, es)
            st = est.init(exp.x0, exp.u_prev)
            for k in range(len(xs) - 1):
                st, _ = est.correct(st, ys[k])
                st = est.predict(st, us[k])
            upd = jax.jit(lambda st, y, u, est=est: est.predict(est.correct(st, y)[0], u))
            _, o = est.correct(st, ys[-1])
            row[name] = {"latency_ms": latency(upd, st, ys[-1], us[-1], n=n),
                         "iterations": int(o.iters)}
        row["speedup_pinn_vs_true_fast"] = (row["true_fast"]["latency_ms"]
                                            / row["pinn"]["latency_ms"])
        row["speedup_pinn_vs_true_rk4"] = (row["true_rk4"]["latency_ms"]
                                           / row["pinn"]["latency_ms"])
        out[kind] = row
    return out


def _key(d: dict, k: Any) -> Any:
    """``d[k]``, also after a JSON round trip (keys turned to strings)."""
    return d[k] if k in d else d[str(k)]


def markdown(results: dict) -> str:
    lines = ["| case | quantity | PINN | reference | ratio |", "|---|---|---|---|---|"]
    for case, r in results["cases"].items():
        p = r["prediction"]["batch_1"]
        for ref in REFERENCES:
            lines.append(f"| {case} | P-step rollout, batch 1 (ms) | "
                         f"{p['pinn_float64_rollout']['median_ms']:.4g} | "
                         f"{p[ref + '_rollout']['median_ms']:.4g} ({ref}) | "
                         f"{p['speedup_rollout_vs_' + ref]:.3g}x |")
        g = r["gradient"]
        for ref in REFERENCES:
            lines.append(f"| {case} | MPC objective + gradient (ms) | "
                         f"{g['pinn_float64']['median_ms']:.4g} | {g[ref]['median_ms']:.4g} "
                         f"({ref}) | {g['speedup_vs_' + ref]:.3g}x |")
        m = r["mpc"]
        for key, pinn_label, ref in MPC_COMPARISONS:
            pinn_row = m[pinn_label]
            if not isinstance(m.get(ref), dict):
                lines.append(f"| {case} | MPC step median (ms) vs {ref} | "
                             f"{pinn_row['solve_time_ms']['median']:.3g} | {m.get(ref)} | |")
                continue
            lines.append(f"| {case} | MPC step median, {pinn_row['solver']} {pinn_row['mode']} (ms), "
                         f"{pinn_row['steps']} "
                         f"steps | {pinn_row['solve_time_ms']['median']:.3g} | "
                         f"{m[ref]['solve_time_ms']['median']:.3g} ({ref}) | "
                         f"{m['speedup_median_' + key]:.1f}x (ISE ratio "
                         f"{m['ise_ratio_' + key]:.3f}) |")
        b = r["step_breakdown"]
        lines.append(f"| {case} | one step, latency (ms): converged / rti / rollout / node "
                     f"Jacobians / linearise | "
                     f"{b['step_converged_after_setpoint_change']['latency_ms']:.3g} / "
                     f"{b['step_rti_after_setpoint_change']['latency_ms']:.3g} / "
                     f"{b['rollout_P_steps']['latency_ms']:.3g} / "
                     f"{b['node_jacobians_batched']['latency_ms']:.3g} / "
                     f"{b['linearise']['latency_ms']:.3g} | | |")
        pc = r["plain_command"]
        lines.append(f"| {case} | plain `python -m pinn_jax.mpc`, median ms (one thread / XLA "
                     f"threads) | {pc['default_one_thread']['median_ms']:.3g} / "
                     f"{pc['xla_default_threads']['median_ms']:.3g} | | |")
        rk = r["rk4"]
        lines.append(f"| {case} | RK4 x{rk['substeps']}: horizon error / box share off by "
                     f"> 1e-3 | {_key(rk['horizon_max_rel_error_vs_accurate'], rk['substeps']):.2g} / "
                     f"{rk['box_share_error_above_1e-3_of_range']:.3f} | | |")
        e = r.get("estimation")
        for kind in ("ekf", "mhe") if e else ():
            lines.append(f"| {case} | {kind.upper()} update, measuring "
                         f"{', '.join(e['measured_names'])} (ms) | "
                         f"{e[kind]['pinn']['latency_ms']:.3g} | "
                         f"{e[kind]['true_fast']['latency_ms']:.3g} (fast) / "
                         f"{e[kind]['true_rk4']['latency_ms']:.3g} (rk4) | "
                         f"{e[kind]['speedup_pinn_vs_true_fast']:.1f}x / "
                         f"{e[kind]['speedup_pinn_vs_true_rk4']:.1f}x |")
        bt = dict(r.get("batch") or {})
        if r.get("batch_rti"):
            bt["pinn_rti"] = r["batch_rti"]
        for kind in [k for k in ("pinn", "true", "pinn_rti") if k in bt]:
            for pname in ("accurate", "rk4"):
                cells = " / ".join(
                    f"N={n}: {bt[kind][f'{pname}_plant_N{n}']['speedup_vs_sequential']:.1f}x"
                    for n in bt["sizes"] if f"{pname}_plant_N{n}" in bt[kind])
                base = bt[kind].get(f"sequential_{pname}_plant_steps_per_s")
                label = (f"sequential, same plant ({base:.0f} steps/s)" if base else
                         f"sequential, accurate plant ({bt[kind]['sequential_steps_per_s']:.0f} "
                         "steps/s)")
                lines.append(f"| {case} | batched closed loops, {kind}, {pname} plant: "
                             f"throughput vs {label} | {cells} | | |")
        cg = r.get("closed_loop_gradient")
        if cg:
            lines.append(f"| {case} | gradient of the mean closed-loop cost, {cg['n']} scenarios "
                         f"x {cg['steps']} steps (s) | {cg['gradient_s']:.3g} | "
                         f"{cg['forward_s']:.3g} (forward) / {cg['run_batch_s']:.3g} (run_batch) "
                         f"| {cg['gradient_over_forward']:.2f}x / "
                         f"{cg['gradient_over_run_batch']:.2f}x |")
        t = r["training"]
        lines.append(f"| {case} | Adam steps/s (float32 / float64) | "
                     f"{t['float32']['adam_steps_per_s']:.0f} / "
                     f"{t['float64']['adam_steps_per_s']:.0f} | | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--cases", nargs="+", default=["cstr", "electrochem", "fourtank"])
    ap.add_argument("--config-dir", default="examples/fourtank",
                    help="a directory with more case/<name>.yaml files")
    ap.add_argument("--mpc-steps", type=int, default=None,
                    help="closed-loop steps per MPC row (default: the case's full schedule)")
    ap.add_argument("--train-steps", type=int, default=200)
    ap.add_argument("--quick", action="store_true",
                    help="skip the accurate (adaptive) reference at batch 4096, the slowest row")
    ap.add_argument("--only", nargs="+", choices=sorted(SECTIONS), default=None,
                    help="run only these sections and merge them into an existing "
                         "OUT/benchmark.json (the other sections are kept as they are)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    if args.only:
        return _update_sections(args)
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "float": "float64 (reference, true-model MPC, PINN rows of prediction/gradient/scaling) "
                 "unless a row says float32; the PINN-MPC rows use mpc.pinn_dtype",
        "platform": platform.platform(), "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__,
        "runtime": runtime(),
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
        else "unknown", "cases": {}}
    for name in args.cases:
        exp = S.experiment(S.compose_case(name, config_dir=args.config_dir))
        sys, settings = exp.system, exp.settings
        model = _model64(exp, name)
        r = {"P": settings.P}
        n_rk4 = int(exp.cfg.mpc.rk4_substeps)
        r["prediction"] = prediction_section(sys, model, settings.P, [1, 64, 4096], args.quick,
                                             n_rk4)
        r["gradient"] = gradient_section(sys, model, settings, n_rk4)
        r["rk4"] = rk4_section(sys, settings.P, n_rk4)
        r["mpc"] = mpc_section(exp, model, args.mpc_steps)
        r["step_breakdown"] = breakdown_section(exp, model)
        r["plain_command"] = plain_command_section(name, args.config_dir)
        r["scaling"] = scaling_section(sys, model, [5, 10, 20, 40, 80], [32, 64, 128],
                                       [1, 16, 256, 4096])
        r["training"] = training_section(sys, name, args.train_steps, args.config_dir)
        r["accuracy"] = accuracy_section(name)
        r["estimation"] = estimation_section(exp)
        r["batch"] = batch_section(exp)
        r["batch_rti"] = batch_rti_section(exp)
        if name != "electrochem":
            r["closed_loop_gradient"] = closed_loop_gradient_section(exp)
        results["cases"][name] = r
        print(f"{name}: done ({time.perf_counter() - t0:.0f} s)")
    results["wall_time_s"] = time.perf_counter() - t0
    write_json(os.path.join(args.out, "benchmark.json"), results)
    md = markdown(results)
    with open(os.path.join(args.out, "benchmark.md"), "w") as fh:
        fh.write(md + "\n")
    scaling_plot(results, os.path.join(args.out, "benchmark_scaling.png"))
    print(md)
    return 0


def _model64(exp: S.Experiment, name: str) -> PINNModel:
    """The shipped model of case ``name`` in float64."""
    return S.load_model(exp, os.path.join("models", name), dtype=jnp.float64)


SECTIONS = {"estimation": lambda name, exp, args: estimation_section(exp),
            "batch": lambda name, exp, args: batch_section(exp),
            "batch_rti": lambda name, exp, args: batch_rti_section(exp),
            "closed_loop_gradient": lambda name, exp, args: closed_loop_gradient_section(exp),
            "mpc": lambda name, exp, args: mpc_section(exp, _model64(exp, name),
                                                       args.mpc_steps),
            "step_breakdown": lambda name, exp, args: breakdown_section(exp,
                                                                        _model64(exp, name)),
            "plain_command": lambda name, exp, args: plain_command_section(name,
                                                                           args.config_dir)}


def _update_sections(args: argparse.Namespace) -> int:
    path = os.path.join(args.out, "benchmark.json")
    if not os.path.isfile(path):
        raise SystemExit(f"--only needs an existing {path}: run the full benchmark first")
    with open(path) as fh:
        results = json.load(fh)
    t0 = time.perf_counter()
    for name in args.cases:
        exp = S.experiment(S.compose_case(name, config_dir=args.config_dir))
        case = results["cases"].setdefault(name, {})
        for sec in args.only:
            case[sec] = SECTIONS[sec](name, exp, args)
            case.setdefault("updated", {})[sec] = {
                "xla_flags": os.environ.get("XLA_FLAGS", ""), "runtime": runtime(),
                "cpu_affinity": sorted(os.sched_getaffinity(0))
                if hasattr(os, "sched_getaffinity") else "unknown"}
        print(f"{name}: {', '.join(args.only)} done ({time.perf_counter() - t0:.0f} s)")
    write_json(path, results)
    md = markdown(results)
    with open(os.path.join(args.out, "benchmark.md"), "w") as fh:
        fh.write(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
