"""Checks on the shipped models in models/ (skipped when a model directory is absent)."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop as CL
from pinn_jax import evaluate
from pinn_jax.cli import config
from pinn_jax.cli.setup import mpc_settings

ROOT = os.path.join(os.path.dirname(__file__), "..", "models")


def _model(name):
    path = os.path.join(ROOT, name)
    if not os.path.exists(os.path.join(path, "model.json")):
        pytest.skip(f"no shipped model at {path}")
    return pj.load_pinn(path, system=name)


def test_cstr_one_step_accuracy_near_operation():
    m = _model("cstr")
    sys = m.system
    x, u = evaluate.near_set(sys, jax.random.PRNGKey(7), 4, 20, 60, 3)
    true = evaluate._batched(evaluate.true_step_fn(sys), x, u)
    err = np.abs(np.asarray(m.step(jnp.asarray(x), jnp.asarray(u))) - true) / np.abs(sys.x_nominal)
    assert np.median(err[:, 0]) < 0.01 and np.median(err[:, 1]) < 0.001


def test_electrochem_one_step_accuracy_over_box():
    m = _model("electrochem")
    sys = m.system
    x, u = evaluate.box_set(sys, jax.random.PRNGKey(8), 60)
    true = evaluate._batched(evaluate.true_step_fn(sys), x, u)
    err = np.abs(np.asarray(m.step(jnp.asarray(x), jnp.asarray(u))) - true)
    assert np.median(err[:, 0]) < 5e-3 and np.median(err[:, 1]) < 2e-3


@pytest.mark.slow
def test_cstr_pinn_mpc_reaches_the_first_setpoint():
    m = _model("cstr")
    sys = m.system
    cfg = config.compose("mpc", ["case=cstr"])
    s = mpc_settings(sys, cfg.mpc)
    n = 40
    sp = CL.setpoint_schedule([0, 10], [0.265, 0.30], n)
    x0, u0 = CL.initial_state(sys, None, None)
    res = CL.run(sys, CL.pinn_controller(m), s, steps=n, setpoint=sp, tracked=0, seed=0, x0=x0,
                 u_prev=u0, progress=False)
    x = res["records"]["x_plant"]
    assert abs(x[-1, 0] - 0.30) < 0.005
    assert res["summary"]["max_move_violation"] <= 1e-9
    assert res["summary"]["max_bound_violation"] <= 1e-9
    assert res["summary"]["solver_failures"] == 0
