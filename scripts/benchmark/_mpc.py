"""The MPC: closed loops of the shipped configuration and its variants on the PINN, the true
model and the CasADi peer (``mpc``), where the time of one step goes (``step_breakdown``), and
``python -m pinn_jax.mpc`` as a user runs it (``plain_command``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import closed_loop, mpc
from pinn_jax.cli import setup
from pinn_jax.model import PINNModel

from ._case import Case, pinn_dtype, rk4_substeps
from ._timing import latency, timeit

LBFGSB_STEPS = 40
# (name, PINN-MPC row, reference row) of the side-by-side MPC ratios
MPC_COMPARISONS = (("default_vs_true", "pinn_default", "true_fast_default"),
                   ("default_vs_true_rk4", "pinn_default", "true_rk4_default"),
                   ("rti_vs_true_rk4_rti", "pinn_rti", "true_rk4_rti"),
                   ("rti_vs_true_fast_rti", "pinn_rti", "true_fast_rti"),
                   ("rti_vs_default", "pinn_rti", "pinn_default"),
                   ("lbfgsb_vs_true", "pinn_lbfgsb", "true_fast_lbfgsb"),
                   ("default_vs_casadi", "pinn_default", "casadi_ipopt"))
RUN_KEYS = ("predictor", "ise", "iae", "solve_time_ms", "compile_time_s", "fallbacks",
            "not_converged", "iterations", "max_bound_violation", "max_move_violation")


def _mpc_cases(exp: setup.Experiment, model64: PINNModel) -> list[tuple[str, Any, Any]]:
    """(label, controller, settings) of every closed loop of the ``mpc`` section."""
    default = exp.settings
    m32 = setup.load_model(exp, model64.path, dtype=jnp.float32)
    pinn = {"float32": closed_loop.pinn_controller(m32),
            "float64": closed_loop.pinn_controller(model64)}
    shipped = pinn_dtype(exp)
    other_dtype = "float64" if shipped == "float32" else "float32"
    true_fast = closed_loop.true_controller(exp.system, "fast")
    true_rk4 = closed_loop.true_controller(exp.system, "rk4", rk4_substeps(exp))
    rti = default._replace(mode="rti")
    other = "always" if default.multistart == "on_bounds" else "on_bounds"
    return [
        ("pinn_default", pinn[shipped], default),
        (f"pinn_gn_{other_dtype}", pinn[other_dtype], default),
        (f"pinn_gn_multistart_{other}", pinn[shipped], default._replace(multistart=other)),
        ("pinn_lbfgsb", pinn[shipped], default._replace(solver="lbfgsb")),
        ("pinn_rti", pinn[shipped], rti),
        ("true_fast_default", true_fast, default),
        ("true_rk4_default", true_rk4, default),
        ("true_fast_rti", true_fast, rti),
        ("true_rk4_rti", true_rk4, rti),
        ("true_fast_lbfgsb", true_fast, default._replace(solver="lbfgsb")),
    ]


def mpc_runs(case: Case) -> dict:
    """Closed loops on noise seed 0 (the full schedule unless ``--mpc-steps``): the shipped MPC
    configuration (``conf/mpc.yaml``) and variants of it on the PINN, the same MPC on the true
    model, and the CasADi + IPOPT peer when it can run.  The L-BFGS-B pair runs the first
    ``LBFGSB_STEPS`` steps only (its true-model row is the slowest of the benchmark)."""
    exp, steps = case.exp, case.args.mpc_steps
    n = exp.steps if steps is None else min(steps, exp.steps)
    cases = _mpc_cases(exp, case.model)
    why_no_peer = setup.peer_unavailable(exp)
    if why_no_peer is None:
        cases.append(("casadi_ipopt", setup.casadi_controller(exp), exp.settings))
    runs: dict[str, Any] = {"steps": n, "seed": 0, "default_settings": exp.settings._asdict(),
                            "pinn_dtype_default": pinn_dtype(exp)}
    for label, ctrl, st in cases:
        n_run = min(n, LBFGSB_STEPS) if st.solver == "lbfgsb" else n
        s = exp.run(ctrl, st, seed=0, steps=n_run, progress=False)["summary"]
        runs[label] = {k: s[k] for k in RUN_KEYS}
        runs[label].update(solver=st.solver, steps=n_run, multistart=st.multistart, mode=st.mode)
    for name, a, b in MPC_COMPARISONS:
        if b in runs:
            runs[f"speedup_median_{name}"] = (runs[b]["solve_time_ms"]["median"]
                                              / runs[a]["solve_time_ms"]["median"])
            runs[f"ise_ratio_{name}"] = runs[a]["ise"] / runs[b]["ise"]
    if "casadi_ipopt" not in runs:
        runs["casadi_ipopt"] = f"skipped: {why_no_peer}"
    return runs


def _breakdown_parts(exp: setup.Experiment, model_path: str | None) -> tuple[dict, Any]:
    """The parts of one PINN-MPC step (shipped dtype) after a setpoint change, each as
    (jitted function, arguments), and the converged step with its arguments."""
    system, s = exp.system, exp.settings
    m = setup.load_model(exp, model_path)
    pred = m.step
    x0, up = jnp.asarray(exp.x0), jnp.asarray(exp.u_prev)
    # the setpoint of the second segment, from the initial steady state: a setpoint change
    change = next((k for k in range(1, exp.steps) if np.any(exp.setpoint[k] != exp.setpoint[0])),
                  exp.steps - 1)
    ref = jnp.zeros(system.nx).at[jnp.asarray(exp.tracked)].set(jnp.asarray(exp.setpoint[change]))
    dist = jnp.zeros(system.nx)
    W = jnp.tile(up, (s.M, 1))
    d = mpc.inputs_to_decision(W, up, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                               jnp.asarray(s.du_max))
    U, Up, xs = mpc.plan_horizon(d, x0, up, pred, s)
    nodes = mpc.step_starts(x0, xs)
    res_plan = lambda U, xs: mpc.tracking_residual(U, xs, up, ref, dist, s)  # noqa: E731
    lin = mpc.linearise(pred, d, x0, up, nodes, s)
    r, jac = mpc.residual_jacobian(res_plan, lin)
    dom = closed_loop.pinn_controller(m).domain_fn
    conv = mpc.make_step(pred, s, dom)
    rti = mpc.make_step(pred, s._replace(mode="rti"), dom)
    X_warm = rti(x0, up, ref, dist, W, None).x_pred
    parts = {
        "jit_call_floor": (jax.jit(lambda a: a + 1.0), (x0,)),
        "rollout_P_steps": (jax.jit(lambda d: mpc.plan_horizon(d, x0, up, pred, s)[2]), (d,)),
        "node_jacobians_batched": (jax.jit(lambda n, u: mpc.node_jacobians(pred, n, u)),
                                   (nodes, Up)),
        "linearise": (jax.jit(lambda d, n: mpc.linearise(pred, d, x0, up, n, s)), (d, nodes)),
        "residual_jacobian": (jax.jit(lambda l: mpc.residual_jacobian(res_plan, l)), (lin,)),
        "gauss_newton_step": (jax.jit(lambda d, r, J: mpc.gn_step(d, r, J, jnp.asarray(
            s.rti_damping))), (d.reshape(-1), r, jac)),
        "jacfwd_of_residual_(previous_method)": (jax.jit(jax.jacfwd(
            lambda d: mpc.residual_vector(d, x0, up, ref, dist, pred, s))), (d,)),
        "step_converged_after_setpoint_change": (conv, (x0, up, ref, dist, W)),
        "step_rti_after_setpoint_change": (rti, (x0, up, ref, dist, W, X_warm)),
    }
    return parts, conv


def step_breakdown(case: Case) -> dict:
    """Where the time of one PINN-MPC step goes (shipped PINN dtype, the step after a setpoint
    change, then at rest): each part jitted alone, as throughput (``timeit``, calls
    pipelined) and as latency (one call waited for), and the full steps of both modes."""
    exp = case.exp
    parts, conv = _breakdown_parts(exp, case.model.path)
    out: dict[str, Any] = {}
    for name, (fn, args) in parts.items():
        out[name] = {"throughput_ms": timeit(fn, *args, repeats=5)["median_ms"],
                     "latency_ms": latency(fn, *args, n=500 if "step" in name else 2000)}
    x0, up, ref, dist, W = parts["step_converged_after_setpoint_change"][1]
    out["converged_iterations_after_setpoint_change"] = int(conv(x0, up, ref, dist, W).iters)
    # at rest on the setpoint: the converged step from the steady state
    rest_ref = jnp.asarray(x0) * jnp.asarray(exp.settings.alpha, bool)
    o = conv(x0, up, rest_ref, dist, W)
    out["step_converged_at_rest"] = {"latency_ms": latency(conv, x0, up, rest_ref, dist, o.plan,
                                                           n=500), "iterations": int(o.iters)}
    out["units"] = ("ms; throughput: calls pipelined (timeit); latency: each call waited for. "
                    "The closed-loop medians in 'mpc' include the plant and the records between "
                    "calls (cold caches): see solve_time_ms there")
    return out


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
PLAIN_STEPS = 60


def _plain_run(case: str, config_dir: str | None, extra: dict, mode: str, pinned: bool,
               steps: int) -> dict:
    """One ``python -m pinn_jax.mpc`` in a child process; its ``summary.json``."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "OMP_NUM_THREADS", "PINN_JAX_DISPATCH",
                        "JAX_CPU_ENABLE_ASYNC_DISPATCH")}
    env.update(extra)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pinn_jax.mpc", f"case={case}", "model=pinn",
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
            return json.load(fh)


def plain_command(case: Case) -> dict:
    """Median time per step of ``python -m pinn_jax.mpc`` as a user runs it: no Makefile
    environment, unpinned (the child may use every core) unless a row says pinned, with the
    entry point's defaults (one XLA compute thread, synchronous dispatch) and with each
    changed alone (``PINN_JAX_THREADS=auto``: XLA's own threads; ``PINN_JAX_DISPATCH=async``:
    JAX's asynchronous CPU dispatch), in both modes."""
    out = {}
    for label, extra, mode, pinned in PLAIN_COMMANDS:
        sm = _plain_run(case.name, case.args.config_dir, extra, mode, pinned, PLAIN_STEPS)
        out[label] = {"median_ms": sm["solve_time_ms"]["median"], "runtime": sm.get("runtime"),
                      "steps": PLAIN_STEPS, "mode": mode, "pinned": pinned}
    for a, b in PLAIN_DISPATCH_PAIRS:
        out[f"ratio_{a}_over_sync"] = out[a]["median_ms"] / out[b]["median_ms"]
    return out
