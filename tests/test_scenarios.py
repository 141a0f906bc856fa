"""Batched closed loops (pinn_jax.scenarios): equal to the sequential loop, fallbacks per
scenario, chunking, randomized scenarios, the CLI and its bad input."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop as CL
from pinn_jax import mpc
from pinn_jax import scenarios as SC

CSTR = pj.systems.get("cstr")
MODEL_DIR = __import__("os").path.join(__import__("os").path.dirname(__file__), "..", "models",
                                       "cstr")


@pytest.fixture(scope="module")
def tiny_models():
    """The shipped CSTR model, in float64 (``"cstr"``) and in float32 (``"cstr32"``)."""
    return {"cstr": pj.load_pinn(MODEL_DIR, system=CSTR, dtype=jnp.float64),
            "cstr32": pj.load_pinn(MODEL_DIR, system=CSTR, dtype=jnp.float32)}


def _settings(**kw):
    return mpc.MPCSettings(P=10, M=3, alpha=(1e4, 0.0), beta=(1.0, 1.0),
                           u_lo=tuple(CSTR.u_lo), u_hi=tuple(CSTR.u_hi),
                           du_max=tuple(CSTR.du_max), **kw)


def _schedule(n):
    sp = np.full(n, 0.265)
    sp[3:] = 0.30
    return sp[:, None]


@pytest.mark.parametrize("multistart", ["on_bounds", pytest.param("always",
                                                                   marks=pytest.mark.slow)])
def test_batch_equals_sequential_float64(tiny_models, multistart):
    # the shipped settings and the float64 predictor: applied inputs equal to 1e-6 relative.
    # (Batched kernels round differently in the last bits; a solve whose stopping test sits
    # on a knife edge could then stop one iteration apart, which these runs do not meet.)
    from pinn_jax.cli import setup as S

    exp = S.experiment(S.compose_case("cstr", ["closed_loop.steps=24",
                                               f"mpc.multistart={multistart}"]))
    ctrl = CL.pinn_controller(tiny_models["cstr"])
    seeds = [0, 1, 2]
    scen = SC.from_seeds(CSTR, exp.x0, exp.u_prev, exp.setpoint, seeds)
    batch = SC.run_batch(CSTR, ctrl, exp.settings, scen, tracked=exp.tracked, chunk=2,
                         capacity=1, progress=False)
    for i, seed in enumerate(seeds):
        seq = exp.run(ctrl, seed=seed, progress=False)
        np.testing.assert_allclose(batch["records"]["u"][i], seq["records"]["u"], rtol=1e-6,
                                   atol=1e-9)
        np.testing.assert_allclose(batch["records"]["x_plant"][i], seq["records"]["x_plant"],
                                   rtol=1e-6, atol=1e-9)
        assert batch["summary"]["ise"][i] == pytest.approx(seq["summary"]["ise"], rel=1e-6)
        assert batch["summary"]["fallbacks"][i] == seq["summary"]["fallbacks"]
        np.testing.assert_array_equal(batch["records"]["iterations"][i],
                                      seq["records"]["iterations"])
    n = exp.steps
    assert batch["summary"]["n"] == 3 and batch["summary"]["steps_total"] == 3 * n
    assert batch["summary"]["bound_violation_max"] <= 1e-9
    assert batch["summary"]["move_violation_max"] <= 1e-9


@pytest.mark.slow
def test_batch_equals_sequential_float32(tiny_models):
    # the float32 predictor (the shipped dtype) on the shipped schedule.  Batched kernels round
    # the network differently in the last bits; the solver's discrete decisions (accepting a
    # step, stopping, the multi-start trigger and pick) then differ now and then, so the
    # inputs differ by up to about 1.5e-3 of their range and the ISE by up to 1.4e-3 (seeds
    # 0-3: 5e-5, 2.1e-4, 5.2e-4, 1.4e-3), where float64 agrees to 1e-11.  A batching error (noise,
    # filter, fallback or plant per scenario) moves the ISE by far more than 1e-2.
    from pinn_jax.cli import setup as S

    exp = S.experiment(S.compose_case("cstr", []))
    ctrl = CL.pinn_controller(tiny_models["cstr32"])
    seeds = [0, 1, 2, 3]
    scen = SC.from_seeds(CSTR, exp.x0, exp.u_prev, exp.setpoint, seeds)
    batch = SC.run_batch(CSTR, ctrl, exp.settings, scen, tracked=exp.tracked, progress=False)
    rel = []
    for i, seed in enumerate(seeds):
        seq = exp.run(ctrl, seed=seed, progress=False)
        rel.append(abs(batch["summary"]["ise"][i] / seq["summary"]["ise"] - 1.0))
        u_range = CSTR.u_hi - CSTR.u_lo
        assert np.max(np.abs(batch["records"]["u"][i] - seq["records"]["u"]) / u_range) < 0.02
    assert max(rel) < 1e-2, rel


@pytest.mark.slow  # a batched closed loop with faults
def test_a_nan_measurement_falls_back_in_its_scenario_only(tiny_models):
    ctrl = CL.pinn_controller(tiny_models["cstr"])
    s = _settings()
    x0, u0 = CL.initial_state(CSTR, None, None)
    n = 6
    sp = _schedule(n)
    scen = SC.from_seeds(CSTR, x0, u0, sp, [0, 1])
    noise = scen.noise.copy()
    noise[1, 4, 0] = np.nan
    scen = scen._replace(noise=noise)
    batch = SC.run_batch(CSTR, ctrl, s, scen, tracked=0, progress=False)

    def hook(k, xm):
        if k == 4:
            xm[0] = np.nan
        return xm

    seq = CL.run(CSTR, ctrl, s, steps=n, setpoint=sp, tracked=0, seed=1, x0=x0, u_prev=u0,
                 progress=False, measurement_hook=hook)
    assert batch["summary"]["fallbacks"] == [0, 1]
    assert batch["records"]["fallback"][1, 4] and not batch["records"]["solver_failed"][1, 4]
    np.testing.assert_array_equal(batch["records"]["fallback"][1], seq["records"]["fallback"])
    # up to and including the fallback step (the held plan); later solves may differ at the
    # solver tolerance where batched rounding flips a stopping test
    np.testing.assert_allclose(batch["records"]["u"][1, :5], seq["records"]["u"][:5],
                               rtol=1e-6, atol=1e-9)
    assert batch["summary"]["fallbacks_total"] == 1


def test_randomized_scenarios_are_reachable_and_spread_the_plant():
    steady = SC.steady_state_map(CSTR, 32, seed=0, settle_steps=80)
    U, X = steady
    assert len(U) >= 2 and np.all((X >= CSTR.x_lo) & (X <= CSTR.x_hi))
    scen = SC.randomized(CSTR, n=5, steps=12, tracked=(0,), segments=3, seed=7, steady=steady,
                         param_spread={"k0": 0.1})
    assert scen.setpoint.shape == (5, 12, 1) and scen.noise.shape == (5, 12, 2)
    # every setpoint is the CA of a steady state of the map, every start one of its states
    assert np.all(np.isin(scen.setpoint[..., 0], X[:, 0]))
    assert all(np.any(np.all(np.isclose(X, x), axis=1)) for x in scen.x0)
    k0 = scen.params["k0"] / CSTR.params["k0"]
    assert np.all(np.abs(k0 - 1.0) <= 0.1) and np.std(k0) > 0
    with pytest.raises(ValueError, match="not a parameter"):
        SC.randomized(CSTR, n=2, steps=4, tracked=(0,), segments=1, seed=0, steady=steady,
                      param_spread={"nope": 0.1})


def test_run_batch_rejects_a_bad_chunk_and_a_peer(tiny_models):
    ctrl = CL.pinn_controller(tiny_models["cstr"])
    x0, u0 = CL.initial_state(CSTR, None, None)
    scen = SC.from_seeds(CSTR, x0, u0, _schedule(3), [0, 1])
    with pytest.raises(ValueError, match="scenarios.chunk=3"):
        SC.run_batch(CSTR, ctrl, _settings(), scen, tracked=0, chunk=3, progress=False)
    peer = ctrl._replace(make_step=lambda s: None, name="casadi")
    with pytest.raises(ValueError, match="cannot run batched"):
        SC.run_batch(CSTR, peer, _settings(), scen, tracked=0, progress=False)


@pytest.mark.parametrize("override, key", [
    ("scenarios.n=0", "scenarios.n"),
    ("scenarios.chunk=9", "scenarios.chunk"),
    ("scenarios.param_spread={foo: 0.1}", "scenarios.param_spread"),
    ("scenarios.param_spread={k0: 1.5}", "scenarios.param_spread.k0"),
    ("scenarios.plant=euler", "scenarios.plant"),
    ("model=casadi", "model"),
])
def test_config_rejects_bad_scenarios(override, key):
    from pinn_jax.cli import config as C

    cfg = C.compose("scenarios", ["case=cstr", "scenarios.n=4", override])
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        C.validate_scenarios(cfg)


def test_scenarios_cli(tmp_path, tiny_models):
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    bad = subprocess.run([sys.executable, "-m", "pinn_jax.scenarios", "case=cstr",
                          "scenarios.n=0", f"hydra.run.dir={tmp_path / 'bad'}"], cwd=root,
                         env=env, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2, bad.stderr[-2000:]
    assert "scenarios.n=0" in bad.stderr and not (tmp_path / "bad").exists()
    out = tmp_path / "run"
    ok = subprocess.run([sys.executable, "-m", "pinn_jax.scenarios", "case=cstr",
                         f"model_dir={MODEL_DIR}", "scenarios.n=3",
                         "closed_loop.steps=4", "mpc.P=5", "mpc.M=2", "scenarios.randomize=true",
                         "scenarios.steady_samples=16", "scenarios.param_spread={k0: 0.05}",
                         f"hydra.run.dir={out}"], cwd=root, env=env, capture_output=True,
                        text=True, timeout=600)
    assert ok.returncode == 0, ok.stderr[-3000:]
    s = json.loads((out / "scenarios.json").read_text())
    for key in ("n", "steps", "steps_total", "ise", "ise_per_output", "bound_violation_max",
                "move_violation_max", "state_violation_max", "fallbacks", "not_converged",
                "wall_s", "compile_s", "steps_per_s"):
        assert key in s, key
    assert s["n"] == 3 and s["steps_total"] == 12 and len(s["ise"]) == 3
    assert (out / "fig_scenarios.png").stat().st_size > 10_000
    assert "param_k0" in np.load(out / "scenarios.npz").files


def test_move_cost_is_one_definition_in_numpy_jax_and_the_summary():
    rng = np.random.default_rng(0)
    u = rng.uniform(CSTR.u_lo, CSTR.u_hi, (3, 5, 2))
    u_prev = rng.uniform(CSTR.u_lo, CSTR.u_hi, (3, 2))
    steps = np.concatenate([u_prev[:, None], u], axis=1)
    expect = np.sum((np.diff(steps, axis=1) / CSTR.du_max) ** 2, axis=(1, 2))
    per_step = SC.move_cost(u, steps[:, :-1], CSTR.du_max)
    np.testing.assert_allclose(per_step.sum(axis=1), expect, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(SC.move_cost(jnp.asarray(u), jnp.asarray(steps[:, :-1]),
                                                       jnp.asarray(CSTR.du_max))), per_step,
                               rtol=1e-14)
    x = np.tile(CSTR.x_nominal, (3, 6, 1))
    rec = {"x_plant": x, "setpoint": np.full((3, 5, 1), 0.3), "u": u, "u_prev": u_prev,
           "fallback": np.zeros((3, 5), bool), "converged": np.ones((3, 5), bool),
           "iterations": np.ones((3, 5), int)}
    summ = SC.summarise(CSTR, _settings(), rec, (0,))
    np.testing.assert_allclose(summ["move_cost"], expect, rtol=1e-14)
