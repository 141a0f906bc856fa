import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

from pinn_jax.cli import config

BAD = (ConfigAttributeError, ConfigKeyError, ValidationError, ConfigCompositionException)


def test_compose_train_and_mpc_configs():
    c = config.compose("train", ["case=electrochem"])
    assert c.system == "electrochem" and c.train.sampling.points == 10000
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
