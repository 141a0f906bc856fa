"""Checks on the models shipped in pinn_jax/models/ (skipped when a model directory is absent)."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, evaluate
from pinn_jax.cli import config
from pinn_jax.cli.setup import mpc_settings
from pinn_jax.model import SHIPPED_DIR, shipped_models

ROOT = os.path.join(os.path.dirname(__file__), "..", "pinn_jax", "models")


def _model(name):
    path = os.path.join(ROOT, name)
    if not os.path.exists(os.path.join(path, "model.json")):
        pytest.skip(f"no shipped model at {path}")
    return pj.load_pinn(path, system=name)


def test_the_package_finds_its_shipped_models():
    assert os.path.samefile(SHIPPED_DIR, ROOT)
    assert {"cstr", "electrochem", "fourtank"} <= set(shipped_models())


def test_cstr_one_step_accuracy_near_operation():
    m = _model("cstr")
    system = m.system
    x, u = evaluate.near_set(system, jax.random.PRNGKey(7), 4, 20, 60, 3)
    true = np.asarray(evaluate.true_step_fn(system)(x, u))
    err = np.abs(np.asarray(m.step(jnp.asarray(x), jnp.asarray(u))) - true) / np.abs(system.x_nominal)
    # measured: medians 1.72e-4 (CA) and 1.83e-5 (T), relative to the nominal state
    assert np.median(err[:, 0]) < 2.2e-4 and np.median(err[:, 1]) < 2.4e-5


def test_electrochem_one_step_accuracy_over_box():
    m = _model("electrochem")
    system = m.system
    x, u = evaluate.box_set(system, jax.random.PRNGKey(8), 60)
    true = np.asarray(evaluate.true_step_fn(system)(x, u))
    err = np.abs(np.asarray(m.step(jnp.asarray(x), jnp.asarray(u))) - true)
    # measured: medians 1.56e-5 (y1) and 5.44e-6 V (y2)
    assert np.median(err[:, 0]) < 2.0e-5 and np.median(err[:, 1]) < 7.1e-6


def test_cstr_pinn_mpc_reaches_the_first_setpoint():
    m = _model("cstr")
    system = m.system
    cfg = config.compose("mpc", ["case=cstr"])
    s = mpc_settings(system, cfg.mpc)
    n = 10
    sp = closed_loop.setpoint_schedule([0, 2], [0.265, 0.30], n)
    x0, u0 = closed_loop.initial_state(system, None, None)
    res = closed_loop.run(system, closed_loop.pinn_controller(m), s, steps=n, setpoint=sp,
                          tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)
    x = res["records"]["x_plant"]
    # measured: CA within 1.6e-3 of 0.30 from the third step after the change on (from 0.2645)
    assert np.max(np.abs(x[5:, 0] - 0.30)) < 0.003
    assert res["summary"]["max_move_violation"] <= 1e-9
    assert res["summary"]["max_bound_violation"] <= 1e-9
    assert res["summary"]["solver_failures"] == 0
