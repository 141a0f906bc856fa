"""A user's own plant through the public path: registry, import paths, model files, multi-output
closed loops, the config validation and the CLIs (exit code 2, nothing written)."""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, model, mpc, training
from pinn_jax.cli import config, setup
from tests.helpers import tiny_settings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = "tests.userplant:make"


@pytest.fixture
def plant_module(tmp_path, monkeypatch):
    """A plant module in a folder of its own (as a user writes it), on sys.path."""
    d = tmp_path / "myplant"
    d.mkdir()
    (d / "myreactor.py").write_text(textwrap.dedent("""
        import jax.numpy as jnp
        import pinn_jax as pj

        def f(x, z, u, p):
            return jnp.stack([-p["k"] * x[0] + u[0]])

        def make():
            return pj.System(name="tank1", state_names=("h",), state_units=("m",),
                             input_names=("q",), input_units=("m/s",), n_diff=1, f=f, g=None,
                             params={"k": 0.5}, x_lo=(0.0,), x_hi=(4.0,), u_lo=(0.0,),
                             u_hi=(1.0,), du_max=(0.2,), dt=1.0, t_max=1.0, x_nominal=(1.0,),
                             u_nominal=(0.5,), noise_std=(0.01,))

        def broken():
            return "not a system"
    """))
    monkeypatch.syspath_prepend(str(d))
    return "myreactor"


def test_get_by_import_path_and_register(plant_module):
    s = pj.systems.get(f"{plant_module}:make")
    assert s.name == "tank1" and s.source == f"{plant_module}:make"
    assert pj.systems.get(f"{plant_module}:make") is s
    x1 = pj.reference.simulate(s, s.x_nominal, s.u_nominal, 1.0)
    np.testing.assert_allclose(float(x1[0]), 1.0, rtol=1e-9)  # 1 is stationary: k h = q
    import myreactor

    pj.systems.register("tank1_test", myreactor.make, replace=True)
    r = pj.systems.get("tank1_test")
    assert r.source == "tank1_test" and "tank1_test" in pj.systems.names()
    with pytest.raises(ValueError, match="already registered"):
        pj.systems.register("cstr", myreactor.make)
    with pytest.raises(ValueError, match="identifier"):
        pj.systems.register("a:b", myreactor.make)


@pytest.mark.parametrize("spec, why", [
    ("nosuch_module_xyz:make", "cannot import module 'nosuch_module_xyz'"),
    ("{mod}:nothere", "has no function 'nothere'"),
    ("{mod}:broken", "returned str, not a pinn_jax System"),
    ("reactor", "unknown system 'reactor'.*cstr, electrochem"),
    (":make", "package.module:function"),
])
def test_bad_specs_name_the_problem(plant_module, spec, why):
    with pytest.raises(ValueError, match=why):
        pj.systems.get(spec.format(mod=plant_module))


def test_model_directory_finds_a_user_plant_again(tmp_path, plant_module):
    system = pj.systems.get(f"{plant_module}:make")
    res = training.train(system, tiny_settings(f"{plant_module}:make", **{"adam.steps": 20}),
                         progress=False)
    d = str(tmp_path / "m")
    model.save_model(d, system, res.net, res.params, res.scaling)
    with open(os.path.join(d, "model.json")) as fh:
        assert json.load(fh)["system_spec"] == f"{plant_module}:make"
    with pytest.raises(model.ModelFileError, match="import path .*trust_system_spec=True"):
        pj.load_pinn(d)
    a = pj.load_pinn(d, trust_system_spec=True)
    b = pj.load_pinn(d, system=system)
    c = pj.load_pinn(d, system=f"{plant_module}:make")
    assert a.system is system and b.system is system and c.system is system
    x = jnp.asarray(system.x_nominal)
    np.testing.assert_array_equal(np.asarray(a.step(x, system.u_nominal)),
                                  np.asarray(b.step(x, system.u_nominal)))
    with pytest.raises(model.ModelFileError, match="trained for system 'tank1', not 'cstr'"):
        pj.load_pinn(d, system="cstr")
    with pytest.raises(model.ModelFileError, match="trained for system 'tank1', not 'cstr'"):
        pj.load_pinn(d, system=pj.systems.get("cstr"))
    with pytest.raises(model.ModelFileError, match="System or a system spec"):
        pj.load_pinn(d, system=3)


def test_model_of_an_unimportable_plant_says_how_to_load_it(tmp_path):
    system = pj.systems.get(SPEC)
    res = training.train(system, tiny_settings(SPEC, **{"adam.steps": 10}), progress=False)
    d = str(tmp_path / "m")
    model.save_model(d, system, res.net, res.params, res.scaling)
    path = os.path.join(d, "model.json")
    with open(path) as fh:
        meta = json.load(fh)
    meta["system_spec"] = "gone_module_xyz:make"
    with open(path, "w") as fh:
        json.dump(meta, fh)
    with pytest.raises(model.ModelFileError, match="gone_module_xyz.*pass system="):
        pj.load_pinn(d)
    with pytest.raises(model.ModelFileError, match="cannot import module 'gone_module_xyz'.*pass "
                                               "system="):
        pj.load_pinn(d, trust_system_spec=True)
    assert pj.load_pinn(d, system=system).system is system


def _two_output_settings(system, **kw):
    return mpc.MPCSettings(P=8, M=3, alpha=(1.0, 1.0), beta=(0.01, 0.01), u_lo=tuple(system.u_lo),
                           u_hi=tuple(system.u_hi), du_max=tuple(system.du_max), solver="gn",
                           starts=3, polish=1, **kw)


def test_closed_loop_tracks_two_outputs_and_reports_each():
    system = pj.systems.get(SPEC)
    n = 25
    sp = closed_loop.setpoint_schedule([0, 5], [[0.5, 0.8], [0.5, 0.3]], n)
    assert sp.shape == (n, 2) and np.all(sp[5:] == [0.8, 0.3]) and np.all(sp[:5] == 0.5)
    ctrl = closed_loop.true_controller(system, "fast")
    x0, u0 = closed_loop.initial_state(system, None, None)
    res = closed_loop.run(system, ctrl, _two_output_settings(system), steps=n, setpoint=sp, tracked=(0, 1),
                 seed=0, x0=x0, u_prev=u0, progress=False)
    s, rec = res["summary"], res["records"]
    err = rec["x_plant"][1:] - rec["setpoint"]
    np.testing.assert_allclose(s["ise_per_output"], np.sum(err**2, axis=0), rtol=1e-12)
    np.testing.assert_allclose(s["iae_per_output"], np.sum(np.abs(err), axis=0), rtol=1e-12)
    assert s["ise"] == pytest.approx(sum(s["ise_per_output"]), rel=1e-12)
    assert s["tracked"] == [0, 1] and s["tracked_names"] == ["y1", "y2"]
    # both outputs reach their new setpoints, which need the two inputs to move apart
    np.testing.assert_allclose(rec["x_plant"][-1], [0.8, 0.3], atol=0.02)
    assert s["max_bound_violation"] == 0.0 and s["max_move_violation"] <= 1e-9


def test_alpha_on_an_untracked_state_is_an_error():
    system = pj.systems.get(SPEC)
    x0, u0 = closed_loop.initial_state(system, None, None)
    with pytest.raises(ValueError, match=r"mpc.alpha=\[1.0, 1.0\].*\['y2'\].*not tracked"):
        closed_loop.run(system, closed_loop.true_controller(system), _two_output_settings(system), steps=3,
               setpoint=np.full(3, 0.5), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)
    with pytest.raises(ValueError, match=r"setpoint must have shape \(3, 2\)"):
        closed_loop.run(system, closed_loop.true_controller(system), _two_output_settings(system), steps=3,
               setpoint=np.full(3, 0.5), tracked=(0, 1), seed=0, x0=x0, u_prev=u0,
               progress=False)


CASE = """
# @package _global_
system: tests.userplant:make
mpc: {P: 8, M: 3, alpha: [1.0, 1.0], beta: [0.01, 0.01], starts: 3, polish: 1}
closed_loop:
  steps: 4
  tracked: [0, 1]
  setpoint_steps: [0, 2]
  setpoint_values:
    - [0.5, 0.8]
    - [0.5, 0.3]
"""


@pytest.fixture
def case_dir(tmp_path):
    d = tmp_path / "myconf"
    (d / "case").mkdir(parents=True)
    (d / "case" / "lags.yaml").write_text(CASE)
    return str(d)


def test_config_dir_composes_a_user_case_and_validates_it(case_dir):
    cfg = config.compose("mpc", ["case=lags", "model=true"], config_dir=case_dir)
    exp = setup.experiment(cfg)
    assert exp.tracked == (0, 1) and exp.setpoint.shape == (4, 2)
    np.testing.assert_array_equal(exp.setpoint[2], [0.8, 0.3])
    # a flat list stays valid for one tracked state
    one = config.compose("mpc", ["case=lags", "closed_loop.tracked=[1]", "mpc.alpha=[0.0,1.0]",
                                 "closed_loop.setpoint_values=[0.5,0.3]"], config_dir=case_dir)
    assert setup.experiment(one).setpoint.shape == (4, 1)
    bad = {
        "closed_loop.setpoint_values=[0.5,0.3]": "needs one list per tracked state",
        "closed_loop.setpoint_values=[[0.5,0.8],[0.5]]": "one value per segment",
        "closed_loop.tracked=[0] closed_loop.setpoint_values=[0.5,0.8]":
            r"mpc.alpha=\[1.0, 1.0\]: weights state\(s\) \['y2'\]",
        "closed_loop.tracked=[0,0]": "distinct state indices",
        "closed_loop.tracked=[0,5]": "distinct state indices in 0..1",
        "closed_loop.setpoint_values=[[0.5,0.8],[0.5,3.0]]": r"3.0 lies outside the bounds",
        "system=tests.userplant:not_a_system": "returned dict, not a pinn_jax System",
    }
    for override, why in bad.items():
        with pytest.raises(ValueError, match=why):
            config.validate_closed_loop(config.compose("mpc", ["case=lags", *override.split()],
                                                       config_dir=case_dir))
    with pytest.raises(ValueError, match="does not exist"):
        config.compose("mpc", ["case=lags"], config_dir=os.path.join(case_dir, "nowhere"))


def _cli(module, args, cwd, env_extra=None):
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu", **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("override, key", [
    ("system=nosuch_module_xyz:make", "config system='nosuch_module_xyz:make'"),
    ("system=tests.userplant:nothere", "config system='tests.userplant:nothere'"),
    ("system=tests.userplant:not_a_system", "not a pinn_jax System"),
    ("closed_loop.setpoint_values=[0.5,0.3]", "config closed_loop.setpoint_values=[0.5, 0.3]"),
    ("closed_loop.tracked=[0] closed_loop.setpoint_values=[0.5,0.8]",
     "config mpc.alpha=[1.0, 1.0]"),
])
def test_mpc_cli_rejects_bad_input_with_exit_2_and_no_run_dir(tmp_path, case_dir, override, key):
    run_dir = tmp_path / "run"
    p = _cli("pinn_jax.mpc", ["--config-dir", case_dir, "case=lags", "model=true",
                              *override.split(), f"hydra.run.dir={run_dir}"], cwd=str(tmp_path))
    assert p.returncode == 2, p.stderr[-2000:]
    assert key in p.stderr
    assert not run_dir.exists()


def test_train_cli_rejects_a_bad_system_with_exit_2_and_no_run_dir(tmp_path):
    run_dir = tmp_path / "run"
    p = _cli("pinn_jax.train", ["case=cstr", "system=tests.userplant:nothere",
                                f"hydra.run.dir={run_dir}"], cwd=str(tmp_path))
    assert p.returncode == 2, p.stderr[-2000:]
    assert "config system='tests.userplant:nothere'" in p.stderr
    assert not run_dir.exists()


@pytest.mark.slow
def test_mpc_cli_runs_a_user_case_outside_the_checkout(tmp_path, case_dir):
    run_dir = tmp_path / "run"
    p = _cli("pinn_jax.mpc", ["--config-dir", case_dir, "case=lags", "model=true",
                              f"hydra.run.dir={run_dir}"], cwd=str(tmp_path))
    assert p.returncode == 0, p.stderr[-3000:]
    with open(run_dir / "summary.json") as fh:
        s = json.load(fh)
    assert s["system"] == "tests.userplant:make" and len(s["ise_per_output"]) == 2
    assert (run_dir / "fig_closed_loop.png").exists()


def test_operating_bank_stays_in_the_box_and_names_a_failure():
    system = pj.systems.get(SPEC)
    x, u = training.operating_bank(system, __import__("jax").random.PRNGKey(0), 4, 40, 2)
    assert np.all(x >= system.x_lo - 1e-12) and np.all(x <= system.x_hi + 1e-12)
    bad = pj.systems.get("tests.userplant:make_nan_above")
    with pytest.raises(ValueError, match=r"system 'lags_nan'.*state \{'y1'.*input \{'q1': 3\.\d"):
        training.operating_bank(bad, __import__("jax").random.PRNGKey(0), 4, 30, 1,
                                level_fraction=1.0, level_hold=5)


def test_generic_evaluation_scales_by_the_box_and_keeps_inputs_physical():
    from pinn_jax import evaluate

    system = pj.systems.get(SPEC)
    np.testing.assert_array_equal(evaluate.error_scale(system), [2.0, 2.0])
    assert "box range" in evaluate.error_units(system)
    us, outside = evaluate.extrapolation_inputs(system, 60)
    p_lo, p_hi = system.physical_input_range
    assert np.all(us >= p_lo) and np.all(us <= p_hi) and outside.any()
    ft = pj.System(**{**{f: getattr(system, f) for f in system.__dataclass_fields__},
                      "u_phys_lo": (0.0, 0.0), "u_phys_hi": (4.0, 4.0), "source": ""})
    us, outside = evaluate.extrapolation_inputs(ft, 60)
    assert np.all(us >= 0.0) and np.all(us <= 4.0) and not outside.any()
    np.testing.assert_allclose(evaluate.error_scale(pj.systems.get("cstr")),
                               np.abs(pj.systems.get("cstr").x_nominal))


def test_mpc_integrator_turns_failures_into_nan_not_errors():
    system = pj.systems.get(SPEC)
    integ = closed_loop.TRUE_INTEGRATORS["fast"]
    assert not integ.throw and not closed_loop.TRUE_INTEGRATORS["accurate"].throw
    import jax

    step = jax.jit(lambda x, u: pj.reference.simulate(system, x, u, system.dt, integrator=integ))
    assert np.all(np.isnan(np.asarray(step(jnp.array([np.nan, 0.5]), jnp.array([1.0, 1.0])))))
    good = np.asarray(step(jnp.asarray(system.x_nominal), jnp.asarray(system.u_nominal)))
    ref = np.asarray(pj.reference.simulate(system, system.x_nominal, system.u_nominal, system.dt,
                                           integrator=integ._replace(throw=True)))
    np.testing.assert_array_equal(good, ref)
