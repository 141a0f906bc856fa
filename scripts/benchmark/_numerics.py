"""The predictors alone: one step and a P-step rollout of the PINN against three reference
integrators (``prediction``), the MPC objective and its gradient (``gradient``), RK4's accuracy
and stability (``rk4``), and how the PINN's cost scales with horizon, width and batch
(``scaling``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import pinn_jax as pj
from pinn_jax import closed_loop, mpc, nets
from pinn_jax.model import PINNModel

from ._case import Case
from ._timing import timeit

REFERENCES = ("reference_accurate", "reference_fast", "reference_rk4")
PREDICTION_BATCHES = (1, 64, 4096)
SCALING_HORIZONS = (5, 10, 20, 40, 80)
SCALING_WIDTHS = (32, 64, 128)
SCALING_BATCHES = (1, 16, 256, 4096)


def integrators(rk4_substeps: int) -> dict[str, Any]:
    """The three reference integrators: accurate (adaptive Dopri8), fast (fixed-step
    Kvaerno5) and RK4 with ``rk4_substeps`` sub-steps per sampling step."""
    return {"reference_accurate": pj.reference.ACCURATE,
            "reference_fast": closed_loop.TRUE_INTEGRATORS["fast"],
            "reference_rk4": closed_loop.true_integrator("rk4", rk4_substeps)}


def _float32(model: PINNModel) -> PINNModel:
    return PINNModel(model.system, model.net.clone(dtype=jnp.float32),
                     jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), model.params),
                     model.scaling)


def _prediction_row(system, preds: dict, integs: dict, x0, us, b: int, quick: bool) -> dict:
    """The timings of one batch size ``b``: PINN (float64, float32) and references."""
    xb = jnp.tile(x0, (b, 1))
    ub = jnp.tile(us[0], (b, 1))
    usb = jnp.tile(us, (b, 1, 1))
    row: dict[str, Any] = {}
    for name, m in preds.items():
        row[f"{name}_step"] = timeit(jax.jit(lambda x, u, m=m: m.step(x, u)), xb, ub)
        row[f"{name}_rollout"] = timeit(jax.jit(lambda x, u, m=m: m.rollout(x, u)), xb, usb)
    for name, integ in integs.items():
        if quick and b > 64 and name == "reference_accurate":
            continue
        step = jax.jit(jax.vmap(lambda x, u, integ=integ: pj.reference.simulate(
            system, x, u, system.dt, integrator=integ)))
        roll = jax.jit(jax.vmap(lambda x, u, integ=integ: pj.reference.rollout(
            system, x, u, integrator=integ)))
        reps = 3 if b > 64 else 5
        row[f"{name}_step"] = timeit(step, xb, ub, repeats=reps)
        row[f"{name}_rollout"] = timeit(roll, xb, usb, repeats=reps)
    for ref in REFERENCES:
        if f"{ref}_rollout" in row:
            row[f"speedup_rollout_vs_{ref}"] = (row[f"{ref}_rollout"]["median_ms"]
                                                / row["pinn_float64_rollout"]["median_ms"])
            row[f"speedup_step_vs_{ref}"] = (row[f"{ref}_step"]["median_ms"]
                                             / row["pinn_float64_step"]["median_ms"])
    return row


def prediction(case: Case) -> dict:
    """One step and a P-step rollout at batch sizes ``PREDICTION_BATCHES``, PINN (float64 and
    float32) against the three references, and the rollout's accuracy against the accurate
    reference.  ``--quick`` skips the accurate reference above batch 64."""
    system, model, P = case.exp.system, case.model, case.exp.settings.P
    out: dict[str, Any] = {}
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(pj.reference.consistent(system, system.x_nominal, system.u_nominal))
    us = jnp.asarray(np.clip(system.u_nominal + rng.uniform(-1, 1, (P, system.nu))
                             * system.du_max, system.u_lo, system.u_hi))
    preds = {"pinn_float64": model, "pinn_float32": _float32(model)}
    integs = integrators(case.rk4_substeps)
    for b in PREDICTION_BATCHES:
        out[f"batch_{b}"] = _prediction_row(system, preds, integs, x0, us, b, case.args.quick)
    # accuracy of the rollout that was timed (batch 1), against the accurate reference
    true = np.asarray(pj.reference.rollout(system, x0, us))

    def error(xs) -> list[float]:
        return np.max(np.abs(np.asarray(xs) - true) / np.abs(true), 0).tolist()

    out["rollout_error_vs_accurate"] = {
        "pinn": error(model.rollout(x0, us)),
        "reference_fast": error(pj.reference.rollout(system, x0, us,
                                                     integrator=integs["reference_fast"])),
        "reference_rk4": error(pj.reference.rollout(system, x0, us,
                                                    integrator=integs["reference_rk4"])),
        "units": "max over steps of |err| / |true| per state",
    }
    return out


def gradient(case: Case) -> dict:
    """Value and gradient of the MPC objective in the decisions (ms), PINN against the three
    references, and each gradient's error against the accurate reference's."""
    system, settings = case.exp.system, case.exp.settings
    x0 = jnp.asarray(pj.reference.consistent(system, system.x_nominal, system.u_nominal))
    u0 = jnp.asarray(system.u_nominal)
    ref = x0.at[0].set(x0[0] * 1.1)
    d = jnp.zeros((settings.M, system.nu)) + 0.3
    out = {}
    preds = {"pinn_float64": case.model.step}
    for name, integ in integrators(case.rk4_substeps).items():
        preds[name] = lambda x, u, integ=integ: pj.reference.simulate(system, x, u, system.dt,
                                                                      integrator=integ)
    grads = {}
    for name, p in preds.items():
        f = jax.jit(jax.value_and_grad(lambda d, p=p: mpc.objective(
            d, x0, u0, ref, jnp.zeros(system.nx), p, settings)))
        out[name] = timeit(f, d, repeats=5)
        grads[name] = np.asarray(f(d)[1])
    for ref_name in REFERENCES:
        out[f"speedup_vs_{ref_name}"] = out[ref_name]["median_ms"] / out["pinn_float64"]["median_ms"]
    g_true = grads["reference_accurate"]
    out["gradient_rel_error_vs_accurate"] = {
        k: float(np.linalg.norm(v - g_true) / np.linalg.norm(g_true)) for k, v in grads.items()}
    return out


def _rk4_horizon_errors(system, P: int, substeps: int, rng) -> dict[int, float]:
    """The largest relative error of RK4 over 8 P-step input walks from the nominal point,
    per sub-step count."""
    x0 = jnp.asarray(pj.reference.consistent(system, system.x_nominal, system.u_nominal))
    seqs = [np.clip(system.u_nominal + np.cumsum(rng.uniform(-1, 1, (P, system.nu))
                                                 * system.du_max, 0),
                    system.u_lo, system.u_hi) for _ in range(8)]
    true = [np.asarray(pj.reference.rollout(system, x0, jnp.asarray(u))) for u in seqs]
    horizon = {}
    for n in sorted({1, 2, 3, 4, 6, 8, 12, 16, substeps}):
        integ = closed_loop.true_integrator("rk4", n)
        e = 0.0
        for u, tr in zip(seqs, true, strict=True):
            r = np.asarray(pj.reference.rollout(system, x0, jnp.asarray(u), integrator=integ))
            e = max(e, float(np.max(np.abs(r - tr) / np.abs(tr))) if np.all(np.isfinite(r))
                    else float("inf"))
        horizon[n] = e
    return horizon


def rk4(case: Case, rng_seed: int = 0) -> dict:
    """RK4's accuracy against the accurate reference over the P-step horizon near operation
    (input walks from the nominal point), for several sub-step counts, and where it is stable:
    one sampling step from states drawn uniformly in the box under inputs uniform in the
    bounds."""
    system, substeps = case.exp.system, case.rk4_substeps
    rng = np.random.default_rng(rng_seed)
    horizon = _rk4_horizon_errors(system, case.exp.settings.P, substeps, rng)
    n_box = 400
    xs = system.x_lo + rng.uniform(size=(n_box, system.nx)) * (system.x_hi - system.x_lo)
    us = system.u_lo + rng.uniform(size=(n_box, system.nu)) * (system.u_hi - system.u_lo)
    xs = np.asarray(jax.vmap(lambda x, u: pj.reference.consistent(system, x, u))(xs, us)) \
        if system.is_dae else xs
    acc = np.asarray(jax.vmap(lambda x, u: pj.reference.simulate(
        system, x, u, system.dt, integrator=pj.reference.ACCURATE._replace(throw=False)))(xs, us))
    integ = closed_loop.true_integrator("rk4", substeps)
    rk = np.asarray(jax.vmap(lambda x, u: pj.reference.simulate(
        system, x, u, system.dt, integrator=integ))(xs, us))
    scale = system.x_hi - system.x_lo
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


def _objective_settings(system, P: int) -> mpc.MPCSettings:
    return mpc.MPCSettings(P=P, M=min(6, P), alpha=(1e4,) + (0.0,) * (system.nx - 1),
                           beta=(1.0,) * system.nu, u_lo=tuple(system.u_lo),
                           u_hi=tuple(system.u_hi), du_max=tuple(system.du_max))


def scaling(case: Case) -> dict:
    """The PINN's cost against the horizon (``SCALING_HORIZONS``), the network width
    (``SCALING_WIDTHS``, untrained networks) and the batch of a 20-step rollout
    (``SCALING_BATCHES``), in ms."""
    system, model = case.exp.system, case.model
    x0 = jnp.asarray(pj.reference.consistent(system, system.x_nominal, system.u_nominal))
    u0 = jnp.asarray(system.u_nominal)
    out: dict[str, Any] = {"horizon": {}, "width": {}, "batch": {}}
    for P in SCALING_HORIZONS:
        s = _objective_settings(system, P)
        d = jnp.zeros((s.M, system.nu)) + 0.3
        f = jax.jit(jax.value_and_grad(lambda d, s=s: mpc.objective(
            d, x0, u0, x0, jnp.zeros(system.nx), model.step, s)))
        out["horizon"][P] = timeit(f, d, repeats=5)["median_ms"]
    s = _objective_settings(system, 20)
    for w in SCALING_WIDTHS:
        net = nets.make_module(system.n_diff, system.n_alg, model.scaling.ansatz, w, 4, "tanh",
                               jnp.float64)
        params = nets.init_module(net, model.scaling, jax.random.PRNGKey(0))
        m = PINNModel(system, net, params, model.scaling)
        d = jnp.zeros((6, system.nu)) + 0.3
        f = jax.jit(jax.value_and_grad(lambda d, m=m: mpc.objective(
            d, x0, u0, x0, jnp.zeros(system.nx), m.step, s)))
        out["width"][w] = timeit(f, d, repeats=5)["median_ms"]
    us = jnp.tile(u0, (20, 1))
    for b in SCALING_BATCHES:
        f = jax.jit(lambda x: model.rollout(x, us))
        out["batch"][b] = timeit(f, jnp.tile(x0, (b, 1)), repeats=5)["median_ms"]
    out["units"] = ("ms: value+grad of the P-step MPC objective (horizon, width; width timings "
                    "use untrained networks of that width); 20-step rollout (batch)")
    return out
