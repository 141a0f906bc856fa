"""examples/column: the 82-state column as a user plant, its Jacobian's structure and the
exponential ansatz's prior on it (slow: against the reference integration)."""

import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import nets, sparsity, training

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.join(ROOT, "examples", "column")


@pytest.fixture(scope="module")
def column(request):
    sys.path.insert(0, HERE)
    request.addfinalizer(lambda: sys.path.remove(HERE))
    return pj.systems.get("column:make")


def test_the_column_is_steady_at_its_nominal_point_and_banded(column):
    assert column.nx == 82 and column.nu == 2
    p = {k: jnp.asarray(v) for k, v in column.params.items()}
    rate = column.f(jnp.asarray(column.x_nominal), jnp.zeros(0), jnp.asarray(column.u_nominal), p)
    assert float(jnp.max(jnp.abs(rate))) < 1e-8
    pattern = nets.rhs_pattern(column)
    assert sparsity.offsets_of(pattern) == (-1, 0, 1, 41, 42)
    assert sparsity.column_colors(pattern).max() + 1 == 5
    sc = nets.make_scaling(column, None, "exponential")
    np.testing.assert_array_equal(sc.jac_pattern, pattern)
    assert training.size_defaults(column.nx)["net.ansatz"] == "exponential"


@pytest.mark.slow
def test_the_exponential_prior_alone_is_within_1e4_of_the_range_near_operation(column):
    x, u, true = training.validation_set(column, 16, 7919)
    sc = nets.make_scaling(column, None, "exponential")
    prior = nets.exponential_euler(column, sc, jnp.asarray(x), jnp.asarray(u),
                                   jnp.full(16, column.dt))
    err = np.abs(x + np.asarray(prior) - true) / column.accuracy_scale
    assert np.max(np.median(err, axis=0)) < 1e-4
    assert np.max(np.median(np.abs(true - x) / column.accuracy_scale, axis=0)) > 1e-2


@pytest.mark.slow
def test_the_disturbance_study_runs(tmp_path, column):
    model = tmp_path / "model"
    env = {**os.environ, "PYTHONPATH": HERE + os.pathsep + os.environ.get("PYTHONPATH", "")}
    train = [sys.executable, "-m", "pinn_jax.train", "--config-dir", HERE, "case=column",
             f"model_dir={model}", f"hydra.run.dir={model}", "train.adam.steps=20",
             "train.stages=[adam]", "train.sampling.points=256", "train.adam.batch=64",
             "train.sampling.operating_trajectories=2", "eval.box_samples=4",
             "eval.near_samples=4", "eval.near_trajectories=1", "eval.rollouts=1",
             "eval.figures=false"]
    subprocess.run(train, check=True, env=env, cwd=ROOT, capture_output=True)
    out = tmp_path / "study"
    subprocess.run([sys.executable, os.path.join(HERE, "closed_loop.py"), "--model", str(model),
                    "--seeds", "1", "--steps", "2", "--out", str(out)], check=True, env=env,
                   cwd=ROOT, capture_output=True)
    import json

    rec = json.loads((out / "column.json").read_text())
    assert rec["disturbance"]["F_factor"] == 1.2 and len(rec["ise"]["pinn"]) == 1
    assert np.isfinite(rec["ise_ratio_summed"])
