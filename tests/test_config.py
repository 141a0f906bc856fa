import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

from pinn_jax.cli import config

BAD = (ConfigAttributeError, ConfigKeyError, ValidationError, ConfigCompositionException)


def test_compose_train_and_mpc_configs():
    c = config.compose("train", ["case=electrochem"])
    assert c.system == "electrochem" and c.train.gauss_newton.steps == 600
    assert c.mpc.P == 7 and c.mpc.M == 3
    p = config.compose("train", ["case=cstr", "preset=paper"])
    assert p.train.lbfgs.steps == 0 and p.train.sampling.operating_fraction == 0.0
    assert p.train.sampling.points == 12800 and p.train.net.width == 64
    m = config.compose("mpc", ["case=cstr", "model=true"])
    assert config.model_name(m) == "true" and m.mpc.P == 20 and list(m.mpc.alpha) == [1e4, 0.0]
    config.validate_train(c)
    config.validate_closed_loop(m)


def test_unknown_keys_and_wrong_types_are_rejected():
    with pytest.raises(BAD, match="stepz"):
        config.compose("train", ["train.adam.stepz=3"])
    with pytest.raises(BAD, match="many"):
        config.compose("train", ["train.adam.steps=many"])


@pytest.mark.parametrize(
    "override, match",
    [
        ("train.adam.steps=-5", r"train.adam.steps=-5"),
        ("train.net.width=0", r"train.net.width=0"),
        ("train.precision=float16", r"train.precision='float16'"),
        ("train.ntk.weighting=adaptive", r"train.ntk.weighting='adaptive'"),
        ("train.adam.batch=999999", r"train.adam.batch=999999"),
        ("train.sampling.operating_fraction=1.5", r"operating_fraction=1.5"),
        ("train.sampling.operating_jump_fraction=-0.1", r"operating_jump_fraction=-0.1"),
        ("train.stiffness_state=middle", r"train.stiffness_state='middle'"),
    ],
)
def test_bad_training_values(override, match):
    with pytest.raises(ValueError, match=match):
        config.validate_train(config.compose("train", [override]))


@pytest.mark.parametrize(
    "override, match",
    [
        ("mpc.M=30", r"mpc.M=30: must satisfy 1 <= M <= P \(P=20\)"),
        ("mpc.P=0", r"mpc.P=0"),
        ("closed_loop.setpoint_values=[0.265,0.3,1.2,0.265]", r"1.2 lies outside the bounds"),
        ("mpc.solver=ipopt", r"mpc.solver='ipopt'"),
        ("model=linear", r"model='linear'"),
        ("mpc.beta=[1.0]", r"mpc.beta=\[1.0\]: needs 2 weights"),
        ("mpc.polish=9", r"mpc.polish=9"),
        ("mpc.multistart=sometimes", r"mpc.multistart='sometimes'"),
        ("mpc.peer_elements=0", r"mpc.peer_elements/peer_degree=\[0, 3\]"),
        ("mpc.x_min=[null,401.0] mpc.x_max=[null,400.0]", r"mpc.x_min=.*x_min >= x_max for T"),
        ("mpc.x_max=[400.0]", r"mpc.x_max=\[400.0\]: needs one entry per state \(2\)"),
        ("mpc.state_penalty=-1.0", r"mpc.state_penalty=-1.0"),
        ("mpc.mode=fast", r"mpc.mode='fast'"),
        ("mpc.rk4_substeps=0", r"mpc.rk4_substeps=0"),
        ("mpc.true_integrator=euler", r"mpc.true_integrator='euler'"),
        ("mpc.rti_iterations=0", r"mpc.rti_iterations=0"),
    ],
)
def test_bad_closed_loop_values(override, match):
    with pytest.raises(ValueError, match=match):
        config.validate_closed_loop(config.compose("mpc", override.split()))


def test_limits_group_sets_the_state_limits():
    from pinn_jax.cli import setup

    exp = setup.experiment(config.compose("mpc", ["limits=cstr"]))
    assert exp.settings.x_max == (float("inf"), 400.0) and exp.settings.x_min == ()
    assert exp.settings.state_penalty > 0 and exp.settings.x_scale == (0.89, 120.0)
    assert setup.has_limits("cstr") and not setup.has_limits("electrochem")
    plain = setup.experiment(config.compose("mpc", []))
    assert plain.settings.x_max == () and plain.settings.x_scale == ()


def test_typed_settings_mirror_the_schema():
    """``train_settings`` / ``eval_settings`` / ``scenario_settings`` carry every key of their
    section (less the CLI's own: init_from, fine_tune, figures) with the schema's defaults."""
    import dataclasses

    from pinn_jax import evaluate, training

    def fields(cls, skip=()):
        out = {}
        for f in dataclasses.fields(cls):
            if f.name in skip:
                continue
            d = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            out[f.name] = fields(type(d)) if dataclasses.is_dataclass(d) else d
        return out

    def tupled(d):
        return {k: tupled(v) if isinstance(v, dict) else tuple(v) if isinstance(v, list) else v
                for k, v in d.items()}

    schema = tupled(fields(config.TrainConfig, ("init_from", "fine_tune")))
    for key, small in training.size_defaults(2).items():  # null in the schema: by plant size
        section, name = key.split(".")
        assert schema[section][name] is None
        schema[section][name] = small
    assert fields(training.TrainSettings) == schema
    ev = fields(config.EvalConfig, ("figures",))
    assert ev["rollout_inputs"] is None
    assert fields(evaluate.EvalSettings) == {**ev, "rollout_inputs": "levels"}
    assert set(fields(config.ScenarioSettings)) == set(fields(config.ScenariosConfig))
    assert set(fields(config.TuneSettings)) == set(fields(config.TuneConfig))
    c = config.compose("train", ["case=electrochem", "train.net.out_scale=[1.0,2.0]"])
    run = config.train_run(c)
    assert isinstance(run.train, training.TrainSettings) and run.train.net.out_scale == (1.0, 2.0)
    assert run.train.gauss_newton.steps == 600 and run.eval == evaluate.EvalSettings(
        **{k: c.eval[k] for k in fields(evaluate.EvalSettings) if k != "rollout_inputs"})
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.train.adam.steps = 3  # type: ignore[misc]


def test_the_experiment_is_built_in_one_pass_and_holds_no_raw_config(monkeypatch):
    from pinn_jax import estimation, mpc, systems

    counts = {"get": 0, "mpc": 0, "estimator": 0, "estimator_check": 0}
    for mod, name, key in ((systems, "get", "get"), (mpc, "validate", "mpc"),
                           (estimation, "default_settings", "estimator"),
                           (estimation, "validate", "estimator_check")):
        real = getattr(mod, name)

        def counted(*a, _real=real, _key=key, **k):
            counts[_key] += 1
            return _real(*a, **k)

        monkeypatch.setattr(mod, name, counted)
    cfg = config.compose("mpc", ["case=cstr", "closed_loop.measured=[1]", "estimator.kind=ekf",
                                 "mpc.pinn_dtype=float64", "eval.figures=false"])
    exp = config.experiment(cfg)
    assert counts == {"get": 1, "mpc": 1, "estimator": 1, "estimator_check": 1}
    assert not any(isinstance(v, type(cfg)) for v in exp) and "cfg" not in exp._fields
    assert exp.setpoint_steps == (0, 10, 50, 90) and exp.model == "pinn"
    assert exp.model_dir == "models/cstr" and exp.pinn_dtype == "float64" and not exp.figures
    assert exp.estimator.kind == "ekf" and exp.measured == (1,)
    assert exp.provenance["config"]["closed_loop"]["measured"] == [1]
    assert exp.scenarios is None and exp.tune is None
    batch = config.experiment(config.compose("tune", ["case=cstr", "scenarios.n=4"]), tune=True)
    assert batch.scenarios.n == 4 and batch.tune.params == ("beta", "offset_filter")


def _user_dir(tmp_path, *folders):
    import shutil

    (tmp_path / "case").mkdir()
    shutil.copy(f"{config.CONF_DIR}/case/cstr.yaml", tmp_path / "case" / "mine.yaml")
    for f in folders:
        (tmp_path / f).mkdir()
        (tmp_path / f / "model.json").write_text("{}")
    return str(tmp_path)


def test_a_config_dir_folder_that_shadows_a_config_key_is_named(tmp_path):
    user = _user_dir(tmp_path, "model")
    with pytest.raises(ValueError, match=r"holds a folder 'model' .*rename that folder"):
        config.compose("mpc", ["case=mine", "model=pinn"], config_dir=user)
    assert config.shadowed_keys(user, ["case=mine", "+model=true", "mpc.P=5"]) == ["model"]
    # without an override of that key the folder is harmless
    assert config.compose("mpc", ["case=mine"], config_dir=user).model == "pinn"
    assert config.shadowed_keys(user, ["case=mine", "model_dir=model"]) == []
    assert config.config_dir_of(["--config-dir", "x", "a=1"]) == "x"
    assert config.config_dir_of(["--config-dir=y"]) == "y"
    assert config.config_dir_of(["-cd", "z"]) == "z" and config.config_dir_of(["a=1"]) is None


def test_mpc_cli_exits_2_naming_the_folder_to_rename(tmp_path):
    import os
    import subprocess
    import sys

    user = _user_dir(tmp_path, "model")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "--config-dir", ".", "case=mine",
                        "model=pinn"], cwd=user, capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=root))
    assert p.returncode == 2, p.stderr[-2000:]
    assert "holds a folder 'model'" in p.stderr and "rename that folder" in p.stderr
    assert "No match in the defaults list" not in p.stderr
    assert not (tmp_path / "outputs").exists()


def test_init_from_resolves_a_models_path_as_load_pinn_does(tmp_path, monkeypatch):
    import os

    from pinn_jax import model

    if "cstr" not in model.shipped_models():
        pytest.skip("no shipped cstr model")
    monkeypatch.chdir(tmp_path)  # no models/cstr here: the shipped model
    shipped = os.path.join(model.SHIPPED_DIR, "cstr")
    assert config.init_from_dir("models/cstr") == shipped == model.find_model_dir("models/cstr")
    run = config.train_run(config.compose("train", ["case=cstr", "train.init_from=models/cstr"]))
    assert run.init_from == shipped


def test_a_bad_init_from_names_the_key_and_the_locations_tried(tmp_path, monkeypatch):
    import os

    from pinn_jax import model

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"config train.init_from='models/nothing': is not a "
                                         r"model directory.*; tried ") as err:
        config.init_from_dir("models/nothing")
    assert str(tmp_path / "models" / "nothing") in str(err.value)
    assert os.path.join(model.SHIPPED_DIR, "nothing") in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"train.init_from='empty': is not a model directory "
                                         r"\(no model.json in "):
        config.init_from_dir("empty")


def test_the_recipe_sizes_follow_the_state_count_unless_the_config_sets_them():
    from pinn_jax import training

    small = training.size_defaults(training.LARGE_PLANT)
    net, samp = training.NetSettings, training.SamplingSettings
    assert small == {"net.width": net.width, "net.depth": net.depth, "net.ansatz": net.ansatz,
                     "sampling.operating_fraction": samp.operating_fraction,
                     "sampling.operating_level_fraction": samp.operating_level_fraction,
                     "sampling.operating_jitter": samp.operating_jitter,
                     "gauss_newton.linalg": training.GaussNewtonSettings.linalg}
    big = training.size_defaults(82)
    assert big["sampling.operating_fraction"] == 1.0 and big["sampling.operating_jitter"] == 0.0
    assert big["sampling.operating_level_fraction"] == 0.0 and big["net.width"] == net.width
    assert big["net.ansatz"] == "exponential"  # an ODE; a large DAE keeps the plain ansatz
    assert big["gauss_newton.linalg"] == "matrix_free"
    assert training.size_defaults(82, dae=True)["net.ansatz"] == net.ansatz
    c = config.compose("train", ["case=cstr", "train.net.width=16"])
    node = config.sized(c.train, big)  # a set value wins over the size rule
    assert node.net.width == 16 and node.sampling.operating_fraction == 1.0
    assert c.train.sampling.operating_fraction is None  # the config itself is left as it was


def test_a_case_without_its_file_names_the_case_and_the_config_dir():
    with pytest.raises(ValueError, match=r"case 'myplant' has no case/myplant\.yaml.*--config-dir"):
        config.compose("mpc", ["case=myplant"])
