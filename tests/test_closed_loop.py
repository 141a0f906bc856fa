import json

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop as CL
from pinn_jax import model as M
from pinn_jax import training
from pinn_jax.cli import config
from pinn_jax.cli import setup as S
from tests.helpers import tiny_cfg

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


@pytest.fixture(scope="module")
def tiny_models():
    out = {}
    for sys in (CSTR, DAE):
        res = training.train(sys, tiny_cfg(sys.name, **{"adam.steps": 20}).train, seed=0,
                             progress=False)
        out[sys.name] = M.from_training(res, sys)
    return out


def _settings(sys, **kw):
    cfg = config.compose("mpc", [f"case={sys.name}", "mpc.maxiter=10", "mpc.starts=3"])
    s = S.mpc_settings(sys, cfg.mpc)
    return s._replace(**kw)


def test_setpoint_schedule_and_initial_state():
    sp = CL.setpoint_schedule([0, 10, 50, 90], [0.265, 0.30, 0.22, 0.265], 130)
    assert sp[9] == 0.265 and sp[10] == 0.30 and sp[49] == 0.30 and sp[50] == 0.22
    assert sp[129] == 0.265
    with pytest.raises(ValueError, match="must start at 0"):
        CL.setpoint_schedule([1, 10], [0.2, 0.3], 20)
    x0, u0 = CL.initial_state(DAE, None, None)
    assert x0[0] == 0.05 and u0[0] == 298.15
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    assert abs(float(DAE.g(x0[:1], x0[1:], u0, p)[0])) < 1e-10


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_closed_loop_records_and_summary(name, tiny_models, tmp_path):
    sys = pj.systems.get(name)
    n = 5
    sp = np.full(n, 0.27 if name == "cstr" else 0.3)
    x0, u0 = CL.initial_state(sys, None, None)
    res = CL.run(sys, CL.pinn_controller(tiny_models[name]), _settings(sys), steps=n,
                 setpoint=sp, tracked=0, seed=3, x0=x0, u_prev=u0, progress=False)
    rec, s = res["records"], res["summary"]
    assert rec["x_plant"].shape == (n + 1, sys.nx) and rec["u"].shape == (n, sys.nu)
    noise = np.random.default_rng(3).normal(0.0, sys.noise_std, size=(n, sys.nx))
    np.testing.assert_allclose(rec["x_measured"], rec["x_plant"][:-1] + noise)
    # the plant is the reference model under the applied inputs
    np.testing.assert_allclose(rec["x_plant"][1:], pj.reference.rollout(sys, x0, rec["u"]),
                               rtol=1e-10)
    err = rec["x_plant"][1:, 0] - sp
    assert s["ise"] == pytest.approx(np.sum(err**2))
    assert s["iae"] == pytest.approx(np.sum(np.abs(err)))
    du = np.diff(np.concatenate([u0[None], rec["u"]]), axis=0)
    np.testing.assert_allclose(s["du_abs_sum"], np.abs(du).sum(0))
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert s["solver_failures"] == 0
    CL.save(res, str(tmp_path))
    loaded = json.loads((tmp_path / "summary.json").read_text())
    assert loaded["steps"] == n and set(loaded["solve_time_ms"]) == {"median", "p95", "max"}
    npz = np.load(tmp_path / "closed_loop.npz")
    for key in ("t", "x_plant", "x_measured", "u", "setpoint", "solve_time_s"):
        assert key in npz


def test_nan_measurement_falls_back_and_stays_feasible(tiny_models):
    n = 6
    x0, u0 = CL.initial_state(CSTR, None, None)

    def hook(k, xm):
        if k in (2, 3):
            xm[0] = np.nan
        return xm

    res = CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=n,
                 setpoint=np.full(n, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False,
                 measurement_hook=hook)
    rec, s = res["records"], res["summary"]
    assert rec["fallback"].tolist() == [False, False, True, True, False, False]
    assert np.all(np.isfinite(rec["u"]))
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert s["fallbacks"] == 2
    assert s["solver_failures"] == 0  # measurement faults are not solver failures
    assert not rec["solver_failed"].any()


def test_diverging_predictor_never_gives_a_nan_move():
    n = 4
    x0, u0 = CL.initial_state(CSTR, None, None)
    bad = CL.Controller(lambda x, u: x * jnp.nan, None, "broken")
    res = CL.run(CSTR, bad, _settings(CSTR), steps=n, setpoint=np.full(n, 0.3), tracked=0,
                 seed=0, x0=x0, u_prev=u0, progress=False)
    assert np.all(res["records"]["fallback"])
    assert res["summary"]["solver_failures"] == n
    np.testing.assert_array_equal(res["records"]["u"], np.tile(u0, (n, 1)))


def test_setpoint_outside_bounds_is_rejected(tiny_models):
    x0, u0 = CL.initial_state(CSTR, None, None)
    with pytest.raises(ValueError, match=r"setpoint 1.5 of CA lies outside"):
        CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=3,
               setpoint=np.full(3, 1.5), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)


def test_closed_loop_is_reproducible(tiny_models):
    n = 4
    x0, u0 = CL.initial_state(CSTR, None, None)
    runs = [CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=n,
                   setpoint=np.full(n, 0.28), tracked=0, seed=1, x0=x0, u_prev=u0,
                   progress=False)["records"] for _ in range(2)]
    for key in ("x_plant", "u", "x_measured"):
        np.testing.assert_array_equal(runs[0][key], runs[1][key])


def test_iteration_cap_never_gives_a_worse_or_infeasible_move(tiny_models):
    n = 5
    x0, u0 = CL.initial_state(CSTR, None, None)
    res = CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), _settings(CSTR, maxiter=1),
                 steps=n, setpoint=np.full(n, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0,
                 progress=False)
    s, rec = res["summary"], res["records"]
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert np.all(np.isfinite(rec["u"]))
    assert s["not_converged"] + s["fallbacks"] >= 1


def test_trust_region_keeps_predictions_in_the_trained_domain(tiny_models):
    # a setpoint that pulls the inputs to their bounds; the penalty keeps the predicted states
    # inside the box the PINN knows
    m = tiny_models["cstr"]
    x0, u0 = CL.initial_state(CSTR, None, None)
    n = 3
    free = CL.run(CSTR, CL.pinn_controller(m), _settings(CSTR), steps=n,
                  setpoint=np.full(n, 0.85), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)
    kept = CL.run(CSTR, CL.pinn_controller(m), _settings(CSTR, trust_region=1e8), steps=n,
                  setpoint=np.full(n, 0.85), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)
    assert kept["summary"]["max_domain_excess"] <= free["summary"]["max_domain_excess"]


def test_mpc_cli_runs_and_rejects_bad_values(tmp_path):
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    bad = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "case=cstr", "mpc.M=30",
                          f"hydra.run.dir={tmp_path / 'bad'}"], cwd=root, env=env,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2, bad.stderr[-2000:]
    assert "mpc.M=30: must satisfy 1 <= M <= P (P=20)" in bad.stderr
    assert not (tmp_path / "bad" / "summary.json").exists()
    out = tmp_path / "run"
    ok = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "case=electrochem", "model=pinn",
                         "closed_loop.steps=2", "eval.figures=false", f"hydra.run.dir={out}"],
                        cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["case"] == "electrochem"


def _biased_true_controller(bias):
    """The fast nonlinear model with a constant one-step error ``bias`` (nx,)."""
    true = CL.true_controller(CSTR, "fast")
    return CL.Controller(lambda x, u: true.predictor(x, u) + jnp.asarray(bias), None, "biased")


@pytest.mark.parametrize("gain", [pytest.param(1.0, marks=pytest.mark.slow), 0.3])
def test_offset_free_estimate_is_the_filtered_innovation(gain):
    n = 5
    x0, u0 = CL.initial_state(CSTR, None, None)
    ctrl = _biased_true_controller([0.004, 0.0])
    res = CL.run(CSTR, ctrl, _settings(CSTR, P=4, M=2, offset_free=True, offset_filter=gain),
                 steps=n, setpoint=np.full(n, 0.27), tracked=0, seed=2, x0=x0, u_prev=u0,
                 progress=False)
    rec = res["records"]
    d = np.zeros(CSTR.nx)
    np.testing.assert_array_equal(rec["disturbance"][0], d)
    for k in range(1, n):
        innov = rec["x_measured"][k] - np.asarray(ctrl.predictor(rec["x_measured"][k - 1],
                                                                 rec["u"][k - 1]))
        d = d + gain * (innov - d)
        np.testing.assert_allclose(rec["disturbance"][k], d, rtol=1e-9, atol=1e-12)


@pytest.mark.slow  # a full closed loop on a biased model
def test_offset_free_removes_the_offset_of_a_biased_model():
    # a model whose one-step CA prediction is 0.002 too high settles the plant below the
    # setpoint; the filtered offset-free estimate removes most of that offset
    n = 40
    x0, u0 = CL.initial_state(CSTR, None, None)
    ctrl = _biased_true_controller([0.002, 0.0])
    sp = np.full(n, 0.265)
    off = {}
    for free in (False, True):
        res = CL.run(CSTR, ctrl, _settings(CSTR, P=6, M=2, offset_free=free),
                     steps=n, setpoint=sp, tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)
        off[free] = abs(np.mean(res["records"]["x_plant"][-10:, 0]) - 0.265)
    assert off[True] < 0.3 * off[False]


@pytest.mark.parametrize("gain", [0.0, 1.5])
def test_bad_offset_filter_is_rejected(gain):
    cfg = config.compose("mpc", ["case=cstr", f"mpc.offset_filter={gain}"])
    with pytest.raises(ValueError, match=rf"mpc.offset_filter={gain}"):
        S.mpc_settings(CSTR, cfg.mpc)


def test_other_offset_mode_switches_only_offset_free():
    s = _settings(CSTR)
    label, alt = CL.other_offset_mode(s)
    assert (label, alt.offset_free) == (("plain", False) if s.offset_free else ("offset-free", True))
    assert alt._replace(offset_free=s.offset_free) == s


def test_comparison_runs_pair_each_model_with_both_offset_modes():
    from types import SimpleNamespace

    from pinn_jax import casadi_nmpc

    exp = S.experiment(config.compose("mpc", ["case=cstr"]))
    s = exp.settings
    model = SimpleNamespace(step=lambda x, u: x, domain_excess=lambda xs, us: 0.0)
    runs = S.comparison_runs(exp, model)
    alt, alt_s = CL.other_offset_mode(s)
    want = ["pinn", f"pinn-{alt}", "true", f"true-{alt}"]
    if casadi_nmpc.available():
        want.append("casadi-ipopt")
    assert [r[0] for r in runs] == want
    assert [r[2] for r in runs] == [s, alt_s, s, alt_s] + [s] * (len(want) - 4)
    assert [r[1].name for r in runs[:4]] == ["pinn", "pinn", "true[fast]", "true[fast]"]
    assert runs[0][1].predictor is model.step


def test_state_limits_are_reported_and_rti_survives_faults(tiny_models):
    """A limit the start violates (T 5 K below it): the loop runs, reports the plant's and
    the plans' excess, and applies finite, feasible inputs; in rti mode a NaN measurement
    falls back and the next step linearises around a fresh rollout."""
    n = 6
    x0, u0 = CL.initial_state(CSTR, None, None)
    limit = float(x0[1]) - 5.0

    def hook(k, xm):
        if k == 2:
            xm[1] = np.nan
        return xm

    for mode in ("converged", "rti"):
        s = _settings(CSTR, x_max=(np.inf, limit), x_scale=tuple(CSTR.x_hi - CSTR.x_lo),
                      mode=mode)
        res = CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), s, steps=n,
                     setpoint=np.full(n, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0,
                     progress=False, measurement_hook=hook)
        sm, rec = res["summary"], res["records"]
        assert sm["state_limits"] == {"x_min": [None, None], "x_max": [None, limit],
                                      "enforced": True}
        assert sm["state_violation_max"] == pytest.approx(
            float(np.max(rec["x_plant"][1:, 1] - limit)), rel=1e-12)
        assert sm["state_violation_steps"] == int(np.sum(rec["x_plant"][1:, 1] > limit)) >= 1
        assert sm["state_violation_per_state"][0] == 0.0
        assert sm["predicted_state_violation_max"] > 0
        assert rec["fallback"].tolist() == [False, False, True, False, False, False]
        assert np.all(np.isfinite(rec["u"]))
        assert sm["max_bound_violation"] <= 1e-9 and sm["max_move_violation"] <= 1e-9
    plain = CL.run(CSTR, CL.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=2,
                   setpoint=np.full(2, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0,
                   progress=False)["summary"]
    assert plain["state_limits"] is None and plain["state_violation_max"] == 0.0
