"""Training on plant data with learned parameters: the checks of learn_params, the coordinates,
the standard errors, the calibration recorded in model.json and returned by load_pinn, the
CLIs' refusals (exit 2, nothing written) and the data generator."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import data, model, reference, training
from pinn_jax.cli import config
from pinn_jax.training import random_input_sequences
from tests.helpers import tiny_settings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = "tests.userplant:make"
TRUE_SPEED = 1.2


def _plant_csv(path, system, steps=60, seed=0, speed=TRUE_SPEED):
    plant = training.calibrated(system, {"speed": speed})
    us = np.asarray(random_input_sequences(system, jax.random.PRNGKey(seed), 1, steps, 3))[0]
    xs = np.asarray(reference.rollout(plant, system.x_nominal, us[:-1]))
    x = np.vstack([system.x_nominal, xs])
    x = x + np.random.default_rng(seed).normal(0.0, system.noise_std, x.shape)
    data.write_csv(str(path), system, np.arange(steps) * system.dt, us, x)
    return str(path)


def _settings(paths, **kw):
    return tiny_settings(SPEC, precision="float64", stages=["adam", "gauss_newton"],
                         data=list(paths), learn_params=["speed"],
                         **{"gauss_newton.steps": 15, "gauss_newton.points": 128,
                            "adam.steps": 200, "polish_steps": 5, **kw})


def test_learn_params_checks_name_the_key():
    lags = pj.systems.get(SPEC)
    spare = pj.systems.get("tests.userplant:make_spare")
    base = training.TrainSettings()
    import dataclasses

    def s(**kw):
        return dataclasses.replace(base, **kw)

    with pytest.raises(ValueError, match=r"learn_params=\['nope'\]: 'nope' is not a parameter"):
        training.check_learnable(lags, s(learn_params=("nope",)), True)
    with pytest.raises(ValueError, match=r"do not use the parameter 'spare'"):
        training.check_learnable(spare, s(learn_params=("spare",)), True)
    with pytest.raises(ValueError, match="needs plant data"):
        training.check_learnable(lags, s(learn_params=("speed",)), False)
    with pytest.raises(ValueError, match=r"param_bounds.speed=\[1.5, 2.0\]"):
        training.check_learnable(lags, s(learn_params=("speed",),
                                         param_bounds={"speed": [1.5, 2.0]}), True)
    with pytest.raises(ValueError, match="bounds need train.learn_params"):
        training.check_learnable(lags, s(param_bounds={"speed": [0.5, 2.0]}), True)
    training.check_learnable(spare, s(learn_params=("speed",)), True)


def test_coordinates_start_at_the_nominal_values_and_respect_bounds():
    import dataclasses

    from pinn_jax.training import initial_coords, to_physical

    spare = pj.systems.get("tests.userplant:make_spare")
    st = dataclasses.replace(training.TrainSettings(), learn_params=("speed", "spare"),
                             param_bounds={"spare": [1.0, 4.0]})
    c = initial_coords(spare, st, jnp.float64)
    v = to_physical(spare, st, c)
    assert float(v["speed"]) == pytest.approx(1.0) and float(v["spare"]) == pytest.approx(2.0)
    far = to_physical(spare, st, {"speed": jnp.asarray(50.0), "spare": jnp.asarray(50.0)})
    assert float(far["spare"]) <= 4.0 and float(far["speed"]) > 0


def test_standard_errors_cover_the_truth_on_the_equations(tmp_path):
    lags = pj.systems.get(SPEC)
    tr = data.load([_plant_csv(tmp_path / "d.csv", lags, steps=120)], lags)
    se = training.standard_errors(lags, {"speed": TRUE_SPEED}, tr, np.asarray(lags.noise_std))
    assert se["rows"] == 2 * 119 and 0 < se["std_errors"]["speed"] < 0.05
    assert 0.3 < se["s2"] < 5.0


def test_training_with_data_learns_the_parameter_and_records_it(tmp_path):
    lags = pj.systems.get(SPEC)
    path = _plant_csv(tmp_path / "d.csv", lags)
    st = _settings([])  # data given in Python: the record names its files
    tr = data.load([path], lags)
    res = training.train(lags, st, data=tr, progress=False)
    cal = res.info["calibration"]
    est = cal["params"]["speed"]
    assert abs(est - TRUE_SPEED) < abs(1.0 - TRUE_SPEED) / 2, cal
    assert cal["std_errors"]["speed"] > 0 and cal["nominal"] == {"speed": 1.0}
    assert cal["data"] == [path] and tr.sources == (path,)
    assert cal["refinement"]["sse"] <= cal["refinement"]["sse_joint"]
    # the joint run is Adam alone, with the data terms; the network is then the recipe's
    assert cal["joint"]["stages"] == ["adam"] and "polish" not in cal
    assert "data_y1" in res.history["joint"]["adam"] and "data_y2" in cal["joint"]["final_weights"]
    assert set(res.info["final_weights"]) == {"res_y1", "res_y2"}
    assert len(res.history["gauss_newton"]["iter"]) == 15
    plain = dataclasses.replace(st, data=(), learn_params=())
    ref = training.train(training.calibrated(lags, cal["params"]), plain, progress=False)
    for a, b in zip(jax.tree_util.tree_leaves(res.params), jax.tree_util.tree_leaves(ref.params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    out = str(tmp_path / "m")
    model.save_model(out, lags, res.net, res.params, res.scaling, calibration=cal)
    with open(os.path.join(out, "model.json")) as fh:
        assert json.load(fh)["calibration"]["params"]["speed"] == est
    m = pj.load_pinn(out, system=SPEC)
    assert m.system.params["speed"] == est and lags.params["speed"] == 1.0
    assert model.calibration_of(out)["std_errors"] == cal["std_errors"]


def test_polish_calibration_trains_jointly_then_polishes(tmp_path):
    lags = pj.systems.get(SPEC)
    tr = data.load([_plant_csv(tmp_path / "d.csv", lags)], lags)
    st = _settings([], calibration="polish", polish_share=0.25)
    res = training.train(lags, st, data=tr, progress=False)
    cal = res.info["calibration"]
    assert abs(cal["params"]["speed"] - TRUE_SPEED) < abs(1.0 - TRUE_SPEED) / 2, cal
    assert cal["polish"]["steps"] == 5 and cal["polish"]["loss_end"] <= cal["polish"]["loss_start"]
    assert cal["polish"]["points"] == 32  # a quarter of the stage's 128
    assert len(res.history["gauss_newton"]["iter"]) == 15  # the polish's come after the stage's
    assert "data_y1" in res.history["adam"] and "data_y2" in res.info["final_weights"]
    assert "joint" not in cal


def test_training_without_data_keeps_the_physics_terms():
    lags = pj.systems.get(SPEC)
    st = tiny_settings(SPEC, **{"adam.steps": 20})
    res = training.train(lags, st, progress=False)
    assert "calibration" not in res.info
    assert set(res.info["final_weights"]) == {"res_y1", "res_y2"}


def _cli(module, args, cwd):
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("overrides, key", [
    (["train.learn_params=[speed]"], "config train.learn_params=['speed']: learning parameters "
                                     "needs plant data"),
    (["train.learn_params=[nope]", "train.data=[DATA]"], "'nope' is not a parameter"),
    (["train.data=[BAD]"], "column 'y1', row 2"),
    (["train.data=[DATA]", "train.data_horizon=0"], "config train.data_horizon=0"),
    (["train.data=[DATA]", "train.polish_steps=-1"], "config train.polish_steps=-1"),
    (["train.data=[DATA]", "train.polish_share=0"], "config train.polish_share=0"),
    (["train.data=[DATA]", "train.polish_share=1.5"], "config train.polish_share=1.5"),
    (["train.data=[DATA]", "train.calibration=joint"], "config train.calibration='joint'"),
    (["train.data=[DATA]", "train.calibration_stages=[adam,sgd]"],
     "config train.calibration_stages=['adam', 'sgd']"),
    (["train.data=[DATA]", "train.calibration_stages=[]"], "config train.calibration_stages=[]"),
])
def test_train_cli_refuses_bad_data_input_with_exit_2(tmp_path, overrides, key):
    lags = pj.systems.get(SPEC)
    good = _plant_csv(tmp_path / "d.csv", lags, steps=10)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1,q2,y1,y2\n0,0.9,0.6,0.5,0.5\n2,0.9,0.6,inf,0.5\n")
    run_dir = tmp_path / "run"
    args = [f"system={SPEC}", f"hydra.run.dir={run_dir}",
            *(o.replace("DATA", good).replace("BAD", str(bad)) for o in overrides)]
    p = _cli("pinn_jax.train", args, str(tmp_path))
    assert p.returncode == 2, p.stderr[-2000:]
    assert key in p.stderr
    assert not run_dir.exists()


def test_simulate_cli_writes_plant_data_and_refuses_bad_input(tmp_path):
    out = tmp_path / "plant.csv"
    p = _cli("pinn_jax.simulate", [f"system={SPEC}", "closed_loop.setpoint_values=[0.5]",
                                   "closed_loop.setpoint_steps=[0]", "closed_loop.tracked=[0]",
                                   "plant.params.speed=1.2",
                                   "simulate.steps=30", f"simulate.out={out}",
                                   f"hydra.run.dir={tmp_path / 'run'}"], str(tmp_path))
    assert p.returncode == 0, p.stderr[-2000:]
    tr = data.read(str(out), pj.systems.get(SPEC))
    assert tr.x.shape == (30, 2) and json.loads(p.stdout)["plant_params"]["speed"] == 1.2
    bad_out = tmp_path / "bad.csv"
    p = _cli("pinn_jax.simulate", [f"system={SPEC}", "plant.params.nope=1.2",
                                   f"simulate.out={bad_out}",
                                   f"hydra.run.dir={tmp_path / 'run2'}"], str(tmp_path))
    assert p.returncode == 2 and "config plant.params.nope=1.2" in p.stderr
    assert not bad_out.exists() and not (tmp_path / "run2").exists()


def test_plant_params_and_calibrated_build_the_experiment(tmp_path):
    cfg = config.compose("mpc", ["case=cstr", "plant.params.k0=1.15e10"])
    exp = config.experiment(cfg)
    assert exp.plant_system.params["k0"] == 1.15e10 and exp.system.params["k0"] == 1.0e10
    cfg = config.compose("mpc", ["case=cstr", "calibrated=true"])
    with pytest.raises(ValueError, match="config calibrated=True: .*records no calibration"):
        config.experiment(cfg)


def test_simulate_from_a_closed_loop_on_the_mismatched_plant(tmp_path):
    from pinn_jax.cli import simulate

    out = tmp_path / "cl.csv"
    cfg = config.compose("simulate", [f"system={SPEC}", "model=true", "closed_loop.tracked=[0]",
                                      "closed_loop.setpoint_steps=[0]",
                                      "closed_loop.setpoint_values=[0.6]", "mpc.alpha=[1.0,0.0]",
                                      "plant.params.speed=1.2", "simulate.inputs=closed_loop",
                                      "simulate.steps=8", "simulate.measured=[0,1]",
                                      "mpc.polish=1", f"simulate.out={out}"])
    summary = simulate.simulate(cfg)
    tr = data.read(str(out), pj.systems.get(SPEC))
    assert summary["rows"] == 8 and tr.x.shape == (8, 2)
    assert np.all(np.abs(np.diff(tr.u[:-1], axis=0)) <= 0.5 + 1e-9)  # the move limits
