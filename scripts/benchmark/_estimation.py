"""State estimation: one EKF and one MHE update on the PINN against the same estimator on the
true model (``estimation``)."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from estimation_study import MEASURED  # scripts/, on the path that __main__ sets

import pinn_jax as pj
from pinn_jax import closed_loop, estimation
from pinn_jax.cli import setup

from ._case import Case, rk4_substeps
from ._timing import latency

WINDOW = 10
CALLS = 300


def _measurements(exp: setup.Experiment, meas: list[int], window: int):
    """States, inputs and noisy measurements of ``window + 5`` samples with an input step
    after the third: (xs, us, ys)."""
    system = exp.system
    rng = np.random.default_rng(0)
    u_step = np.clip(exp.u_prev + 2.0 * system.du_max, system.u_lo, system.u_hi)
    x, xs, us = np.asarray(exp.x0), [], []
    for k in range(window + 5):
        u = exp.u_prev if k < 3 else u_step
        xs.append(x)
        us.append(u)
        x = np.asarray(pj.reference.simulate(system, x, u, system.dt))
    ys = np.asarray(xs)[:, meas] + rng.normal(0, system.noise_std[meas], (len(xs), len(meas)))
    return xs, us, ys


def estimation_update(case: Case, window: int = WINDOW, n: int = CALLS) -> dict:
    """One estimator update (correct + predict, jitted together) with the case's partial
    measurement (``estimation_study.MEASURED``), EKF and MHE (``window``), on the PINN (shipped
    dtype) and on the true model (fast Kvaerno5, RK4), at a sample after an input step: latency
    medians side by side, and the ratios."""
    exp = case.exp
    system = exp.system
    meas = MEASURED.get(case.name, list(range(min(1, system.nx))))
    predictors = {
        "pinn": setup.load_model(exp).step,
        "true_fast": closed_loop.true_controller(system, "fast").predictor,
        "true_rk4": closed_loop.true_controller(system, "rk4", rk4_substeps(exp)).predictor,
    }
    xs, us, ys = _measurements(exp, meas, window)
    out: dict[str, Any] = {"measured": meas, "window": window,
                           "measured_names": [system.state_names[i] for i in meas]}
    for kind in ("ekf", "mhe"):
        es = estimation.default_settings(system, kind, tuple(meas), True, window=window)
        row: dict[str, Any] = {}
        for name, pred in predictors.items():
            est = estimation.make_estimator(pred, system, es)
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
