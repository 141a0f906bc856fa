"""The sequential closed loop (pinn_jax.closed_loop.run): records and summary, the fallbacks,
the trust region, offset-free correction, state limits, the shipped PINN-MPC on the CSTR,
the mpc CLI; and the policy functions that every loop shares, on NumPy and JAX alike."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, model, mpc, reference, training
from pinn_jax.cli import config, setup
from tests.helpers import tiny_settings

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


@pytest.fixture(scope="module")
def tiny_models():
    out = {}
    for system in (CSTR, DAE):
        res = training.train(system, tiny_settings(system.name, **{"adam.steps": 20}), seed=0,
                             progress=False)
        out[system.name] = model.from_training(res, system)
    return out


def _settings(system, **kw):
    cfg = config.compose("mpc", [f"case={system.name}", "mpc.maxiter=10", "mpc.starts=3"])
    s = setup.mpc_settings(system, cfg.mpc)
    return s._replace(**kw)


def test_setpoint_schedule_and_initial_state():
    sp = closed_loop.setpoint_schedule([0, 10, 50, 90], [0.265, 0.30, 0.22, 0.265], 130)
    assert sp[9] == 0.265 and sp[10] == 0.30 and sp[49] == 0.30 and sp[50] == 0.22
    assert sp[129] == 0.265
    with pytest.raises(ValueError, match="must start at 0"):
        closed_loop.setpoint_schedule([1, 10], [0.2, 0.3], 20)
    x0, u0 = closed_loop.initial_state(DAE, None, None)
    assert x0[0] == 0.05 and u0[0] == 298.15
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    assert abs(float(DAE.g(x0[:1], x0[1:], u0, p)[0])) < 1e-10


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_closed_loop_records_and_summary(name, tiny_models, tmp_path):
    system = pj.systems.get(name)
    n = 5
    sp = np.full(n, 0.27 if name == "cstr" else 0.3)
    x0, u0 = closed_loop.initial_state(system, None, None)
    res = closed_loop.run(system, closed_loop.pinn_controller(tiny_models[name]),
                          _settings(system), steps=n, setpoint=sp, tracked=0, seed=3, x0=x0,
                          u_prev=u0, progress=False)
    rec, s = res["records"], res["summary"]
    assert rec["x_plant"].shape == (n + 1, system.nx) and rec["u"].shape == (n, system.nu)
    noise = np.random.default_rng(3).normal(0.0, system.noise_std, size=(n, system.nx))
    np.testing.assert_allclose(rec["x_measured"], rec["x_plant"][:-1] + noise)
    # the plant is the reference model under the applied inputs
    np.testing.assert_allclose(rec["x_plant"][1:], pj.reference.rollout(system, x0, rec["u"]),
                               rtol=1e-10)
    err = rec["x_plant"][1:, 0] - sp
    assert s["ise"] == pytest.approx(np.sum(err**2))
    assert s["iae"] == pytest.approx(np.sum(np.abs(err)))
    du = np.diff(np.concatenate([u0[None], rec["u"]]), axis=0)
    np.testing.assert_allclose(s["du_abs_sum"], np.abs(du).sum(0))
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert s["solver_failures"] == 0
    closed_loop.save(res, str(tmp_path))
    loaded = json.loads((tmp_path / "summary.json").read_text())
    assert loaded["steps"] == n and set(loaded["solve_time_ms"]) == {"median", "p95", "max"}
    npz = np.load(tmp_path / "closed_loop.npz")
    for key in ("t", "x_plant", "x_measured", "u", "setpoint", "solve_time_s"):
        assert key in npz


def test_nan_measurement_falls_back_and_stays_feasible(tiny_models):
    n = 6
    x0, u0 = closed_loop.initial_state(CSTR, None, None)

    def hook(k, xm):
        if k in (2, 3):
            xm[0] = np.nan
        return xm

    res = closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=n,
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
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    bad = closed_loop.Controller(lambda x, u: x * jnp.nan, None, "broken")
    res = closed_loop.run(CSTR, bad, _settings(CSTR), steps=n, setpoint=np.full(n, 0.3), tracked=0,
                 seed=0, x0=x0, u_prev=u0, progress=False)
    assert np.all(res["records"]["fallback"])
    assert res["summary"]["solver_failures"] == n
    np.testing.assert_array_equal(res["records"]["u"], np.tile(u0, (n, 1)))


def test_setpoint_outside_bounds_is_rejected(tiny_models):
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    with pytest.raises(ValueError, match=r"setpoint 1.5 of CA lies outside"):
        closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=3,
               setpoint=np.full(3, 1.5), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False)


def test_closed_loop_is_reproducible(tiny_models):
    n = 4
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    runs = [closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=n,
                   setpoint=np.full(n, 0.28), tracked=0, seed=1, x0=x0, u_prev=u0,
                   progress=False)["records"] for _ in range(2)]
    for key in ("x_plant", "u", "x_measured"):
        np.testing.assert_array_equal(runs[0][key], runs[1][key])


def test_iteration_cap_never_gives_a_worse_or_infeasible_move(tiny_models):
    n = 5
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    res = closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), _settings(CSTR, maxiter=1),
                 steps=n, setpoint=np.full(n, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0,
                 progress=False)
    s, rec = res["summary"], res["records"]
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert np.all(np.isfinite(rec["u"]))
    assert s["not_converged"] + s["fallbacks"] >= 1


def test_trust_region_keeps_predictions_in_the_trained_domain(tiny_models):
    # a setpoint that pulls the inputs to their bounds drives the barely trained PINN's
    # predictions far outside the box it knows (excess about 8.5 of the range); the penalty
    # holds them closer at every step (about 6.3-6.6: from the start state no input keeps the
    # tiny model inside).  Without the trust-region term (tried by removing it from
    # mpc.plan_residual) both runs are the same and this fails.
    m = tiny_models["cstr"]
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    n = 3
    runs = [closed_loop.run(CSTR, closed_loop.pinn_controller(m), _settings(CSTR, trust_region=w),
                            steps=n, setpoint=np.full(n, 0.85), tracked=0, seed=0, x0=x0,
                            u_prev=u0, progress=False) for w in (0.0, 1e8)]
    free, kept = (r["summary"]["max_domain_excess"] for r in runs)
    assert free > 1.0  # the free run leaves the trained domain: there is something to keep
    assert kept < 0.85 * free
    assert np.all(runs[1]["records"]["domain_excess"] < runs[0]["records"]["domain_excess"])


def test_mpc_cli_runs_and_rejects_bad_values(tmp_path):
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
                         "closed_loop.steps=2", "eval.figures=false", "mpc.polish=1",
                         f"hydra.run.dir={out}"],
                        cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["case"] == "electrochem"


def _biased_true_controller(bias):
    """The fast nonlinear model with a constant one-step error ``bias`` (nx,)."""
    true = closed_loop.true_controller(CSTR, "fast")
    return closed_loop.Controller(lambda x, u: true.predictor(x, u) + jnp.asarray(bias), None, "biased")


@pytest.mark.parametrize("gain", [pytest.param(1.0, marks=pytest.mark.slow), 0.3])
def test_offset_free_estimate_is_the_filtered_innovation(gain):
    n = 5
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    ctrl = _biased_linear_controller([0.004, 0.0])  # any predictor: the cheap one
    res = closed_loop.run(CSTR, ctrl, _settings(CSTR, P=4, M=2, offset_free=True, offset_filter=gain),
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
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    ctrl = _biased_true_controller([0.002, 0.0])
    sp = np.full(n, 0.265)
    off = {}
    for free in (False, True):
        res = closed_loop.run(CSTR, ctrl, _settings(CSTR, P=6, M=2, offset_free=free),
                              steps=n, setpoint=sp, tracked=0, seed=0, x0=x0, u_prev=u0,
                              progress=False)
        off[free] = abs(np.mean(res["records"]["x_plant"][-10:, 0]) - 0.265)
    assert off[True] < 0.3 * off[False]


def _biased_linear_controller(bias):
    """The CSTR's one-step map linearised at its start (RK4, 64 steps), with a constant
    one-step error ``bias`` (nx,): a predictor that compiles in seconds."""
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    rk4 = reference.Integrator(solver="rk4", fixed_steps=64)
    f = lambda x, u: reference.simulate(CSTR, x, u, CSTR.dt, integrator=rk4)  # noqa: E731
    A, B = (jnp.asarray(a) for a in jax.jacfwd(f, argnums=(0, 1))(jnp.asarray(x0),
                                                                  jnp.asarray(u0)))
    x1 = jnp.asarray(f(x0, u0)) + jnp.asarray(bias)
    return closed_loop.Controller(lambda x, u: x1 + A @ (x - x0) + B @ (u - u0), None,
                                  "linear-biased")


def test_offset_free_removes_the_offset_of_a_biased_linear_model():
    # the cheap check of the capability (the slow test above uses the nonlinear model): a
    # linear model whose CA prediction is 0.002 too high leaves the plant about 2.6e-3 below
    # the setpoint; offset-free correction (gain 0.5) brings the mean of the last 5 steps
    # within about 2e-4.  With the filter switched off (filter_offset returning d unchanged)
    # both runs are the same and this fails.
    n = 20
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    ctrl = _biased_linear_controller([0.002, 0.0])
    off = {}
    for free in (False, True):
        s = _settings(CSTR, P=4, M=1, starts=1, polish=1, offset_free=free, offset_filter=0.5)
        res = closed_loop.run(CSTR, ctrl, s, steps=n, setpoint=np.full(n, 0.265), tracked=0,
                              seed=0, x0=x0, u_prev=u0, progress=False)
        off[free] = abs(np.mean(res["records"]["x_plant"][-5:, 0]) - 0.265)
        assert res["summary"]["fallbacks"] == 0
    assert off[False] > 1.5e-3  # the bias shows as an offset without the correction
    assert off[True] < 0.25 * off[False]


def test_a_plant_parameter_schedule_moves_the_plant_from_its_step_on():
    n, at = 8, 4
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    ctrl = _biased_linear_controller([0.0, 0.0])
    s = _settings(CSTR, P=4, M=1, starts=1, polish=1)
    kw = dict(steps=n, setpoint=np.full(n, 0.265), tracked=0, seed=0, x0=x0, u_prev=u0,
              progress=False)
    base = closed_loop.run(CSTR, ctrl, s, **kw)["records"]
    feed = np.full(n, CSTR.params["CA0"])
    same = closed_loop.run(CSTR, ctrl, s, plant_params={"CA0": feed}, **kw)["records"]
    np.testing.assert_allclose(same["x_plant"], base["x_plant"], rtol=1e-10)
    feed[at:] *= 1.1  # a richer feed from step 4: the plant moves from x_plant[5] on
    rich = closed_loop.run(CSTR, ctrl, s, plant_params={"CA0": feed}, **kw)["records"]
    np.testing.assert_allclose(rich["x_plant"][: at + 1], base["x_plant"][: at + 1], rtol=1e-10)
    # more reactant releases more heat: the reactor runs hotter from that step on
    assert rich["x_plant"][at + 1, 1] > base["x_plant"][at + 1, 1] + 0.1
    with pytest.raises(ValueError, match="'CA9' is not a parameter"):
        closed_loop.run(CSTR, ctrl, s, plant_params={"CA9": feed}, **kw)
    with pytest.raises(ValueError, match=r"needs 8 finite values .* got shape \(3,\)"):
        closed_loop.run(CSTR, ctrl, s, plant_params={"CA0": feed[:3]}, **kw)


def test_the_shipped_pinn_mpc_reaches_its_setpoint():
    # the cheap check (test_shipped has the slow one with the shipped settings): the shipped
    # CSTR model in float32, a 10-step horizon with 2 moves and a single start, from the
    # steady state at CA = 0.265 to CA = 0.30; the plant gets there within 2 steps and stays
    # within 1e-3 (the noise std of CA is 2.6e-4).  A predictor that ignores the input
    # (x_next = x) leaves the plant at 0.265 and fails it.
    m = pj.load_pinn(os.path.join(model.SHIPPED_DIR, "cstr"), system=CSTR, dtype=jnp.float32)
    n = 8
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    s = _settings(CSTR, P=10, M=2, starts=1, polish=1)
    res = closed_loop.run(CSTR, closed_loop.pinn_controller(m), s, steps=n,
                          setpoint=np.full(n, 0.30), tracked=0, seed=0, x0=x0, u_prev=u0,
                          progress=False)
    ca = res["records"]["x_plant"][1:, 0]
    assert np.all(np.abs(ca[2:] - 0.30) < 1e-3), ca
    sm = res["summary"]
    assert sm["solver_failures"] == 0 and sm["fallbacks"] == 0
    assert sm["max_bound_violation"] <= 1e-9 and sm["max_move_violation"] <= 1e-9


def _policy_cases():
    """Six steps of a batch of policy decisions: finite and not, feasible and not, capped
    and worse, first steps (nu = 2, M = 3, P = 4, nx = 2)."""
    rng = np.random.default_rng(0)
    lim = closed_loop.input_limits(CSTR)
    n = 6
    u_last = np.tile(CSTR.u_nominal, (n, 1))
    u = u_last + rng.uniform(-1, 1, (n, 2)) * CSTR.du_max
    u[1] = u_last[1] + 2 * CSTR.du_max  # infeasible move
    u[2, 0] = np.nan
    plan = np.stack([u] * 3, axis=1) + rng.normal(0, 0.01, (n, 3, 2))
    plan[:, 0] = u
    x_pred = rng.normal(0.3, 0.01, (n, 4, 2))
    x_pred[3, 2, 1] = np.inf
    value = rng.uniform(1, 2, n)
    warm = value - np.array([0.5, 0.5, 0.5, 0.5, 0.5, -0.5])  # 0-4 worse than the warm plan
    sol = mpc.StepOutput(u, plan, x_pred, value, np.arange(n), np.array([1, 1, 1, 1, 0, 0], bool),
                         rng.uniform(0, 1, n), warm, rng.uniform(0, 1, n))
    prev = np.stack([u_last] * 3, axis=1) + rng.uniform(-0.5, 0.5, (n, 3, 1)) * CSTR.du_max
    return dict(sol=sol, u_last=u_last, plan=prev, limits=lim,
                meas=np.array([1, 1, 1, 1, 1, 0], bool), first=np.array([0, 0, 0, 0, 0, 1], bool),
                dist=rng.normal(0, 1e-3, (n, 2)), innov=rng.normal(0, 1e-3, (n, 2)))


def test_the_policy_is_one_function_for_numpy_and_jax():
    c = _policy_cases()
    c["innov"][4, 0] = np.nan

    def policy(sol, u_last, plan, limits, meas, first, dist, innov):
        ok = closed_loop.accept(sol, u_last, limits, meas, first)
        return (ok, closed_loop.next_move(ok, sol, plan, u_last, first, limits),
                closed_loop.step_record(ok, meas, sol),
                closed_loop.filter_offset(dist, innov, 0.3, meas & ~first))

    ok, move, rec, dist = policy(**c)
    assert isinstance(move.u, np.ndarray) and isinstance(dist, np.ndarray)  # NumPy stays NumPy
    # 0: accepted; 1: infeasible; 2: NaN move; 3: diverging prediction; 4: capped and worse
    # than the warm plan; 5: no measurement (its first step: the held input)
    assert ok.tolist() == [True, False, False, False, False, False]
    np.testing.assert_array_equal(move.u[0], c["sol"].u[0])
    np.testing.assert_array_equal(move.plan[0], np.concatenate([c["sol"].plan[0, 1:],
                                                                c["sol"].plan[0, -1:]]))
    np.testing.assert_array_equal(move.u[1:5], c["plan"][1:5, 1])  # the shifted plan
    np.testing.assert_array_equal(move.u[5], c["u_last"][5])
    assert np.all(np.isnan(move.x_warm[1:])) and np.all(move.plan[1:, 0] == move.u[1:])
    assert rec["fallback"].tolist() == [False, True, True, True, True, True]
    assert rec["solver_failed"].tolist() == [False, True, True, True, True, False]
    assert np.isnan(rec["objective"][1:]).all() and rec["iterations"][1:].sum() == 0
    expect = c["dist"] + 0.3 * (c["innov"] - c["dist"])
    np.testing.assert_array_equal(dist[[0, 1, 2, 3]], expect[[0, 1, 2, 3]])
    np.testing.assert_array_equal(dist[[4, 5]], c["dist"][[4, 5]])  # NaN innovation; first
    # the same decisions and values in JAX, traced (XLA may fuse the filter's multiply-add:
    # its last bit may differ)
    jax_out = jax.jit(policy)(**{k: jax.tree_util.tree_map(jnp.asarray, v) for k, v in c.items()})
    for a, b in zip(jax.tree_util.tree_leaves((ok, move, rec, dist)),
                    jax.tree_util.tree_leaves(jax_out), strict=True):
        np.testing.assert_allclose(np.asarray(b), a, rtol=1e-15, atol=0)


@pytest.mark.parametrize("gain", [0.0, 1.5])
def test_bad_offset_filter_is_rejected(gain):
    cfg = config.compose("mpc", ["case=cstr", f"mpc.offset_filter={gain}"])
    with pytest.raises(ValueError, match=rf"mpc.offset_filter={gain}"):
        setup.mpc_settings(CSTR, cfg.mpc)


def test_other_offset_mode_switches_only_offset_free():
    s = _settings(CSTR)
    label, alt = closed_loop.other_offset_mode(s)
    assert (label, alt.offset_free) == (("plain", False) if s.offset_free else ("offset-free", True))
    assert alt._replace(offset_free=s.offset_free) == s


def test_comparison_runs_pair_each_model_with_both_offset_modes():
    from types import SimpleNamespace

    from pinn_jax import casadi_nmpc

    exp = setup.experiment(config.compose("mpc", ["case=cstr"]))
    s = exp.settings
    model = SimpleNamespace(step=lambda x, u: x, domain_excess=lambda xs, us: 0.0,
                            system=exp.system, bound_settings=pj.certify.DEFAULT)
    runs = setup.comparison_runs(exp, model)
    alt, alt_s = closed_loop.other_offset_mode(s)
    want = ["pinn", f"pinn-{alt}", "true", f"true-{alt}"]
    if casadi_nmpc.available():
        want += ["casadi-ipopt", "casadi-ipopt-pinn"]
    assert [r[0] for r in runs] == want
    assert [r[2] for r in runs] == [s, alt_s, s, alt_s] + [s] * (len(want) - 4)
    assert [r[1].name for r in runs[:4]] == ["pinn", "pinn", "true[fast]", "true[fast]"]
    assert runs[0][1].predictor is model.step
    assert runs[0][1].guard is not None and runs[2][1].guard is None  # mpc.guard: the PINN's


def test_state_limits_are_reported_and_rti_survives_faults(tiny_models):
    """A limit the start violates (T 5 K below it): the loop runs, reports the plant's and
    the plans' excess, and applies finite, feasible inputs; in rti mode a NaN measurement
    falls back and the next step linearises around a fresh rollout."""
    n = 6
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    limit = float(x0[1]) - 5.0

    def hook(k, xm):
        if k == 2:
            xm[1] = np.nan
        return xm

    for mode in ("converged", "rti"):
        s = _settings(CSTR, x_max=(np.inf, limit), x_scale=tuple(CSTR.x_hi - CSTR.x_lo),
                      mode=mode)
        res = closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), s, steps=n,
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
    plain = closed_loop.run(CSTR, closed_loop.pinn_controller(tiny_models["cstr"]), _settings(CSTR), steps=2,
                   setpoint=np.full(2, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0,
                   progress=False)["summary"]
    assert plain["state_limits"] is None and plain["state_violation_max"] == 0.0
