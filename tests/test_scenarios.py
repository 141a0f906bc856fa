"""Batched closed loops (pinn_jax.scenarios): equal to the sequential loop, one summary with
the sequential loop's names, fallbacks per scenario, chunking, randomized scenarios, the
checked plant, the CLI and its bad input."""

from __future__ import annotations

import json
import os
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, mpc, reference, scenarios
from pinn_jax.model import SHIPPED_DIR

CSTR = pj.systems.get("cstr")
MODEL_DIR = os.path.join(SHIPPED_DIR, "cstr")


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


def _assert_summaries_agree(batch: dict, seq: dict, i: int) -> None:
    """Scenario i of a batched summary against the sequential summary of the same loop:
    every shared key present in both; the per-run figures (entry i) and the per-scenario
    values of the aggregated ones equal to 1e-6 relative (batched kernels round differently
    in the last bits), counts exactly; the timing (compile_time_s) not compared."""
    assert closed_loop.SUMMARY_KEYS <= set(batch) and closed_loop.SUMMARY_KEYS <= set(seq)
    for key in closed_loop.SUMMARY_KEYS - {"compile_time_s"}:
        if key in closed_loop.PER_RUN:
            got = batch[key][i]
        elif key in closed_loop.AGGREGATED:
            got = batch[f"{key}_per_scenario"][i]
        else:
            got = batch[key]
        want = seq[key]
        if isinstance(want, dict) and key != "mpc":
            assert got.keys() == want.keys(), key
            for k in want:
                assert got[k] == pytest.approx(want[k], rel=1e-6, abs=1e-12), (key, k)
        elif isinstance(want, int) and not isinstance(want, bool):
            assert got == want, key
        elif isinstance(want, float) or (isinstance(want, list) and want
                                         and isinstance(want[0], float)):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12, err_msg=key)
        else:
            assert got == want, key


@pytest.mark.parametrize("multistart", ["on_bounds", pytest.param("always",
                                                                   marks=pytest.mark.slow)])
def test_batch_equals_sequential_float64(tiny_models, multistart):
    # the shipped settings and the float64 predictor: applied inputs equal to 1e-6 relative.
    # (Batched kernels round differently in the last bits; a solve whose stopping test sits
    # on a knife edge could then stop one iteration apart, which these runs do not meet.)
    # The summaries share their keys and agree value by value, scenario by scenario and for
    # the records of one scenario summarised as a batch of one.
    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case("cstr", ["closed_loop.steps=24",
                                                       f"mpc.multistart={multistart}"]))
    ctrl = closed_loop.pinn_controller(tiny_models["cstr"])
    seeds = [0, 1, 2]
    scen = scenarios.from_seeds(CSTR, exp.x0, exp.u_prev, exp.setpoint, seeds)
    batch = scenarios.run_batch(CSTR, ctrl, exp.settings, scen, tracked=exp.tracked, chunk=2,
                                capacity=1, progress=False)
    rec = batch["records"]
    for i, seed in enumerate(seeds):
        seq = exp.run(ctrl, seed=seed, progress=False)
        np.testing.assert_allclose(rec["u"][i], seq["records"]["u"], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(rec["x_plant"][i], seq["records"]["x_plant"], rtol=1e-6,
                                   atol=1e-9)
        np.testing.assert_array_equal(rec["iterations"][i], seq["records"]["iterations"])
        _assert_summaries_agree(batch["summary"], seq["summary"], i)
        one = scenarios.summarise(CSTR, exp.settings, {k: v[i:i + 1] for k, v in rec.items()},
                                  exp.tracked, predictor=ctrl.name, compile_time_s=0.0)
        _assert_summaries_agree(one, seq["summary"], 0)
        assert closed_loop.single(one)["ise"] == pytest.approx(seq["summary"]["ise"], rel=1e-6)
    s = batch["summary"]
    n = exp.steps
    assert s["n"] == 3 and s["steps_total"] == 3 * n
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert s["fallbacks"] == sum(s["fallbacks_per_scenario"])
    # the old names stay readable for one release
    for old, new in scenarios.DEPRECATED.items():
        assert s[old] == s[new], old
    assert s["iterations_median"] == s["iterations"]["median"]
    assert s["plant_integrator"] == "accurate" and s["plant_check"] is None


@pytest.mark.slow
def test_batch_equals_sequential_float32(tiny_models):
    # the float32 predictor (the shipped dtype) on the shipped schedule.  Batched kernels round
    # the network differently in the last bits; the solver's discrete decisions (accepting a
    # step, stopping, the multi-start trigger and pick) then differ now and then, so the
    # inputs differ by up to about 1.5e-3 of their range and the ISE by up to 1.4e-3 (seeds
    # 0-3: 5e-5, 2.1e-4, 5.2e-4, 1.4e-3), where float64 agrees to 1e-11.  A batching error (noise,
    # filter, fallback or plant per scenario) moves the ISE by far more than 1e-2.
    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case("cstr", []))
    ctrl = closed_loop.pinn_controller(tiny_models["cstr32"])
    seeds = [0, 1, 2, 3]
    scen = scenarios.from_seeds(CSTR, exp.x0, exp.u_prev, exp.setpoint, seeds)
    batch = scenarios.run_batch(CSTR, ctrl, exp.settings, scen, tracked=exp.tracked,
                                progress=False)
    rel = []
    for i, seed in enumerate(seeds):
        seq = exp.run(ctrl, seed=seed, progress=False)
        rel.append(abs(batch["summary"]["ise"][i] / seq["summary"]["ise"] - 1.0))
        u_range = CSTR.u_hi - CSTR.u_lo
        assert np.max(np.abs(batch["records"]["u"][i] - seq["records"]["u"]) / u_range) < 0.02
    assert max(rel) < 1e-2, rel


@pytest.mark.slow  # a batched closed loop with faults
def test_a_nan_measurement_falls_back_in_its_scenario_only(tiny_models):
    ctrl = closed_loop.pinn_controller(tiny_models["cstr"])
    s = _settings()
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    n = 6
    sp = _schedule(n)
    scen = scenarios.from_seeds(CSTR, x0, u0, sp, [0, 1])
    noise = scen.noise.copy()
    noise[1, 4, 0] = np.nan
    scen = scen._replace(noise=noise)
    batch = scenarios.run_batch(CSTR, ctrl, s, scen, tracked=0, progress=False)

    def hook(k, xm):
        if k == 4:
            xm[0] = np.nan
        return xm

    seq = closed_loop.run(CSTR, ctrl, s, steps=n, setpoint=sp, tracked=0, seed=1, x0=x0,
                          u_prev=u0, progress=False, measurement_hook=hook)
    assert batch["summary"]["fallbacks_per_scenario"] == [0, 1]
    assert batch["records"]["fallback"][1, 4] and not batch["records"]["solver_failed"][1, 4]
    np.testing.assert_array_equal(batch["records"]["fallback"][1], seq["records"]["fallback"])
    # up to and including the fallback step (the held plan); later solves may differ at the
    # solver tolerance where batched rounding flips a stopping test
    np.testing.assert_allclose(batch["records"]["u"][1, :5], seq["records"]["u"][:5],
                               rtol=1e-6, atol=1e-9)
    assert batch["summary"]["fallbacks"] == 1 == seq["summary"]["fallbacks"]


def test_randomized_scenarios_are_reachable_and_spread_the_plant():
    steady = scenarios.steady_state_map(CSTR, 32, seed=0, settle_steps=80)
    U, X = steady
    assert len(U) >= 2 and np.all((X >= CSTR.x_lo) & (X <= CSTR.x_hi))
    scen = scenarios.randomized(CSTR, n=5, steps=12, tracked=(0,), segments=3, seed=7,
                                steady=steady, param_spread={"k0": 0.1})
    assert scen.setpoint.shape == (5, 12, 1) and scen.noise.shape == (5, 12, 2)
    # every setpoint is the CA of a steady state of the map, every start one of its states
    assert np.all(np.isin(scen.setpoint[..., 0], X[:, 0]))
    assert all(np.any(np.all(np.isclose(X, x), axis=1)) for x in scen.x0)
    k0 = scen.params["k0"] / CSTR.params["k0"]
    assert np.all(np.abs(k0 - 1.0) <= 0.1) and np.std(k0) > 0
    with pytest.raises(ValueError, match="not a parameter"):
        scenarios.randomized(CSTR, n=2, steps=4, tracked=(0,), segments=1, seed=0,
                             steady=steady, param_spread={"nope": 0.1})


def test_run_batch_rejects_a_bad_chunk_and_a_peer(tiny_models):
    ctrl = closed_loop.pinn_controller(tiny_models["cstr"])
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    scen = scenarios.from_seeds(CSTR, x0, u0, _schedule(3), [0, 1])
    with pytest.raises(ValueError, match="scenarios.chunk=3"):
        scenarios.run_batch(CSTR, ctrl, _settings(), scen, tracked=0, chunk=3, progress=False)
    peer = ctrl._replace(make_step=lambda s: None, name="casadi")
    with pytest.raises(ValueError, match="cannot run batched"):
        scenarios.run_batch(CSTR, peer, _settings(), scen, tracked=0, progress=False)


def test_the_plant_check_passes_the_checked_plant_and_fails_a_coarse_one():
    # visited steps of two transients (inputs stepped from a steady state), integrated by
    # RK4 with 64 steps (the checked plant) and with 4 (1e-3 off on the CSTR): the check
    # passes the first, and fails the second loudly, naming the deviation
    steady = scenarios.steady_state_map(CSTR, 16, seed=1, settle_steps=80)
    x0 = steady[1][:2]
    us = np.stack([np.tile(steady[0][1], (3, 1)), np.tile(steady[0][0], (3, 1))])
    params = {"k0": np.asarray(CSTR.params["k0"]) * np.array([1.0, 1.04])}
    reports = {}
    for n_rk4 in (64, 4):
        plant = scenarios.plant_integrator("checked", substeps=n_rk4)
        xs = np.stack([np.concatenate([x0[i][None], np.asarray(reference.rollout(
            CSTR, x0[i], us[i], integrator=plant, params={"k0": params["k0"][i]}))])
            for i in range(2)])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rep = scenarios.check_plant(CSTR, plant, {"x_plant": xs, "u": us}, params, states=4)
            scenarios.warn_if_failed(rep)
        reports[n_rk4] = (rep, caught)
    good, bad = reports[64][0], reports[4][0]
    assert good["ok"] and good["max_rel_error"] < 1e-7 and good["plant"] == "rk4x64"
    assert good["states_visited"] == 6 and good["states_checked"] == 4
    assert not reports[64][1]
    assert not bad["ok"] and bad["max_rel_error"] > scenarios.CHECK_TOL
    assert [w.category for w in reports[4][1]] == [scenarios.PlantCheckWarning]
    assert "plant check FAILED" in str(reports[4][1][0].message)
    # the CLI's banner (and exit code 3 for the checked plant) says the same
    from pinn_jax.cli import scenarios as cli_scenarios

    assert cli_scenarios.plant_check_failed({"plant_check": good}) is None
    assert "PLANT CHECK FAILED: the rk4x4 plant" in cli_scenarios.plant_check_failed(
        {"plant_check": bad})
    with pytest.raises(ValueError, match="scenarios.plant='euler'"):
        scenarios.plant_integrator("euler")


@pytest.mark.parametrize("override, key", [
    ("scenarios.n=0", "scenarios.n"),
    ("scenarios.chunk=9", "scenarios.chunk"),
    ("scenarios.param_spread={foo: 0.1}", "scenarios.param_spread"),
    ("scenarios.param_spread={k0: 1.5}", "scenarios.param_spread.k0"),
    ("scenarios.plant=euler", "scenarios.plant"),
    ("scenarios.plant_substeps=0", "scenarios.plant_substeps"),
    ("scenarios.plant_check=-1", "scenarios.plant_check"),
    ("scenarios.plant_tol=0", "scenarios.plant_tol"),
    ("model=casadi", "model"),
])
def test_config_rejects_bad_scenarios(override, key):
    from pinn_jax.cli import config

    cfg = config.compose("scenarios", ["case=cstr", "scenarios.n=4", override])
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        config.validate_scenarios(cfg)


def test_scenarios_cli(tmp_path, tiny_models):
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
                         "mpc.polish=1", f"hydra.run.dir={out}"], cwd=root, env=env, capture_output=True,
                        text=True, timeout=600)
    assert ok.returncode == 0, ok.stderr[-3000:]
    s = json.loads((out / "scenarios.json").read_text())
    for key in ("n", "steps", "steps_total", "wall_s", "steps_per_s", *closed_loop.SUMMARY_KEYS,
                *scenarios.DEPRECATED):
        assert key in s, key
    assert s["n"] == 3 and s["steps_total"] == 12 and len(s["ise"]) == 3
    # the default plant: RK4 checked against the accurate integrator on the visited steps
    check = s["plant_check"]
    assert s["plant"] == "checked" and check["plant"] == "rk4x64"
    assert check["ok"] and check["max_rel_error"] <= check["tol"] == 1e-6
    assert check["states_checked"] == check["states_visited"] == 12
    assert (out / "fig_scenarios.png").stat().st_size > 10_000
    assert "param_k0" in np.load(out / "scenarios.npz").files


def test_move_cost_is_one_definition_in_numpy_jax_and_the_summary():
    rng = np.random.default_rng(0)
    u = rng.uniform(CSTR.u_lo, CSTR.u_hi, (3, 5, 2))
    u_prev = rng.uniform(CSTR.u_lo, CSTR.u_hi, (3, 2))
    steps = np.concatenate([u_prev[:, None], u], axis=1)
    expect = np.sum((np.diff(steps, axis=1) / CSTR.du_max) ** 2, axis=(1, 2))
    per_step = scenarios.move_cost(u, steps[:, :-1], CSTR.du_max)
    np.testing.assert_allclose(per_step.sum(axis=1), expect, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(scenarios.move_cost(
        jnp.asarray(u), jnp.asarray(steps[:, :-1]), jnp.asarray(CSTR.du_max))), per_step,
        rtol=1e-14)
    x = np.tile(CSTR.x_nominal, (3, 6, 1))
    shape = (3, 5)
    rec = {"x_plant": x, "setpoint": np.full((3, 5, 1), 0.3), "u": u, "u_prev": u_prev,
           "x_measured": x[:, :-1], "fallback": np.zeros(shape, bool),
           "converged": np.ones(shape, bool), "iterations": np.ones(shape, int),
           "solver_failed": np.zeros(shape, bool), "domain_excess": np.zeros(shape),
           "plan_state_excess": np.zeros(shape)}
    summ = scenarios.summarise(CSTR, _settings(), rec, (0,))
    np.testing.assert_allclose(summ["move_cost"], expect, rtol=1e-14)


def test_run_batch_rejects_a_parameter_of_the_wrong_shape(tiny_models):
    ctrl = closed_loop.pinn_controller(tiny_models["cstr"])
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    scen = scenarios.from_seeds(CSTR, x0, u0, _schedule(3), [0, 1])
    bad = scen._replace(params={"k0": np.full((2, 4), CSTR.params["k0"])})
    with pytest.raises(ValueError, match=r"'k0' has shape \(2, 4\).*\(2, 3\)"):
        scenarios.run_batch(CSTR, ctrl, _settings(), bad, tracked=0, progress=False)


def test_the_plant_check_follows_a_parameter_that_steps_during_the_run():
    # a plant whose k0 steps up 5 % after the first of three steps: checked against the
    # stepping parameter it passes, against the first value held it fails
    steady = scenarios.steady_state_map(CSTR, 16, seed=1, settle_steps=80)
    x0, u = steady[1][0], steady[0][0]
    k0 = np.asarray(CSTR.params["k0"]) * np.array([1.0, 1.05, 1.05])
    xs = [x0]
    for k in range(3):
        xs.append(np.asarray(reference.simulate(CSTR, xs[-1], u, CSTR.dt,
                                                params={"k0": k0[k]})))
    rec = {"x_plant": np.stack(xs)[None], "u": np.tile(u, (1, 3, 1))}
    stepping = scenarios.check_plant(CSTR, None, rec, {"k0": k0[None]}, states=3)
    held = scenarios.check_plant(CSTR, None, rec, {"k0": k0[:1]}, states=3)
    assert stepping["ok"] and stepping["max_rel_error"] < 1e-8
    assert not held["ok"] and held["max_rel_error"] > 1e-4


def test_masked_blocks_runs_only_the_masked_rows_in_blocks():
    x = jnp.arange(7.0)
    mask = jnp.array([True, False, True, True, False, False, True])
    calls = []

    def fn(a):
        calls.append(a.shape)
        return (10.0 * a).astype(jnp.float32)

    for k in (1, 3, 7):
        out = mpc.masked_blocks(fn, mask, (x,), -x, k)
        np.testing.assert_array_equal(out, np.where(mask, 10.0 * x, -x))
        assert out.dtype == x.dtype and calls[-1] == (k,)
    none = mpc.masked_blocks(fn, jnp.zeros(7, bool), (x,), -x, 2)
    np.testing.assert_array_equal(none, -x)
