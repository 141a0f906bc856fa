"""The EKF and MHE of pinn_jax.estimation: linear-Gaussian exactness, window-1 MHE = EKF,
the box, skipped measurements, DAE consistency, observability, the closed loop and the config."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, estimation, mpc, reference
from pinn_jax.systems.base import System

AD = np.array([[0.9, 0.1], [-0.05, 0.8]])
BD = np.array([[0.1], [0.05]])


def _linear_system(nx_box: float = 100.0) -> System:
    return System(
        name="lin2", state_names=("x1", "x2"), state_units=("-", "-"), input_names=("u",),
        input_units=("-",), n_diff=2, f=lambda x, z, u, p: -x + u[0], g=None, params={},
        x_lo=(-nx_box, -nx_box), x_hi=(nx_box, nx_box), u_lo=(-1.0,), u_hi=(1.0,),
        du_max=(0.5,), dt=1.0, t_max=1.0, x_nominal=(0.0, 0.0), u_nominal=(0.0,),
        noise_std=(0.1, 0.2))


def _linear_predictor(x, u):
    return jnp.asarray(AD) @ x + jnp.asarray(BD) @ u


def _kalman(es: estimation.EstimatorSettings, x0, u_prev, ys, us):
    """Textbook linear Kalman filter on the augmented model (numpy)."""
    meas = list(es.measured)
    nd = len(meas) if es.disturbance else 0
    na = 2 + nd
    A = np.eye(na)
    A[:2, :2] = AD
    B = np.zeros((na, 1))
    B[:2] = BD
    C = np.zeros((len(meas), na))
    C[np.arange(len(meas)), meas] = 1.0
    if nd:
        C[:, 2:] = np.eye(nd)
    Q = np.diag(np.r_[es.q, es.q_dist[:nd]] ** 2)
    R = np.diag(np.asarray(es.r) ** 2)
    a = np.r_[x0, np.zeros(nd)]
    P = np.diag(np.r_[es.p0, es.p0_dist[:nd]] ** 2)
    out = []
    for y, u in zip(ys, us, strict=True):
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        a = a + K @ (y - C @ a)
        P = (np.eye(na) - K @ C) @ P
        out.append(a.copy())
        a = A @ a + B @ u
        P = A @ P @ A.T + Q
    return np.array(out)


def _data(n=25, seed=0, measured=(0,)):
    rng = np.random.default_rng(seed)
    x = np.array([1.0, -0.5])
    xs, us = [], []
    for _ in range(n):
        xs.append(x)
        u = rng.uniform(-1, 1, 1)
        us.append(u)
        x = AD @ x + BD @ u + rng.normal(0, 0.02, 2)
    xs = np.array(xs)
    ys = xs[:, list(measured)] + rng.normal(0, 0.1, (n, len(measured)))
    return xs, np.array(us), ys


def _run(est, x0, u_prev, ys, us):
    st = est.init(x0, u_prev)
    outs = []
    for y, u in zip(ys, us, strict=True):
        st, o = est.correct(st, y)
        outs.append(o)
        st = est.predict(st, u)
    return outs


@pytest.mark.parametrize("disturbance", [False, True])
def test_ekf_on_a_linear_system_is_the_kalman_filter(disturbance):
    system = _linear_system()
    es = estimation.default_settings(system, "ekf", (0,), disturbance, q=[0.02, 0.03], r=[0.1],
                            p0=[1.0, 1.0], q_dist=[0.01], p0_dist=[0.5])
    _, us, ys = _data()
    x0 = np.array([0.3, 0.2])
    outs = _run(estimation.make_estimator(_linear_predictor, system, es), x0, np.zeros(1), ys, us)
    ref = _kalman(es, x0, None, ys, us)
    got = np.array([np.r_[np.asarray(o.x), np.asarray(o.dist)[:1] if disturbance else []]
                    for o in outs])
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    assert not any(bool(o.skipped) for o in outs)


@pytest.mark.parametrize("window", [1, 5])
def test_mhe_on_a_linear_system_equals_the_ekf(window):
    # window 1: one MHE update is the EKF update; with the EKF's (filtering) arrival cost an
    # unconstrained linear-Gaussian MHE equals the Kalman filter for any window
    system = _linear_system()
    kw = dict(q=[0.02, 0.03], r=[0.1], p0=[1.0, 1.0], q_dist=[0.01], p0_dist=[0.5])
    _, us, ys = _data(n=20, seed=1)
    x0 = np.array([0.3, 0.2])
    es_ekf = estimation.default_settings(system, "ekf", (0,), True, **kw)
    es_mhe = estimation.default_settings(system, "mhe", (0,), True, window=window, tol=1e-12, **kw)
    ekf = _run(estimation.make_estimator(_linear_predictor, system, es_ekf), x0, np.zeros(1), ys,
               us)
    mhe = _run(estimation.make_estimator(_linear_predictor, system, es_mhe), x0, np.zeros(1), ys,
               us)
    for a, b in zip(ekf, mhe, strict=True):
        np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(np.asarray(b.dist), np.asarray(a.dist), rtol=1e-7, atol=1e-8)
        assert bool(b.converged)
    assert max(int(o.iters) for o in mhe) >= 1


@pytest.mark.parametrize("kind", ["ekf", "mhe"])
def test_estimates_stay_in_the_box(kind):
    system = _linear_system(nx_box=2.0)
    es = estimation.default_settings(system, kind, (0, 1), False, window=3)
    est = estimation.make_estimator(_linear_predictor, system, es)
    st = est.init(np.zeros(2), np.zeros(1))
    for y in ([50.0, -50.0], [40.0, -3.0], [1.0, 1.0]):
        st, o = est.correct(st, np.asarray(y))
        x = np.asarray(o.x)
        assert np.all(x >= system.x_lo - 1e-12) and np.all(x <= system.x_hi + 1e-12), x
        st = est.predict(st, np.ones(1))
    assert np.all(np.isfinite(np.asarray(st.P)))


@pytest.mark.parametrize("kind", ["ekf", "mhe"])
def test_a_nan_measurement_is_skipped_and_flagged(kind):
    system = _linear_system()
    es = estimation.default_settings(system, kind, (0, 1), True, window=4, tol=1e-12)
    est = estimation.make_estimator(_linear_predictor, system, es)
    st = est.init(np.array([1.0, 1.0]), np.zeros(1))
    st, o = est.correct(st, np.array([1.1, 0.9]))
    st = est.predict(st, np.array([0.5]))
    prior = np.asarray(st.a)
    st, o = est.correct(st, np.array([np.nan, np.nan]))
    assert bool(o.skipped)
    np.testing.assert_allclose(np.asarray(o.x), prior[:2], rtol=1e-8, atol=1e-10)
    st = est.predict(st, np.array([0.5]))
    prior_a, prior_P = np.asarray(st.a), np.asarray(st.P)
    st, o = est.correct(st, np.array([np.nan, 0.7]))  # partly missing: the rest is used
    assert bool(o.skipped) and np.all(np.isfinite(np.asarray(o.x)))
    # the Kalman update with the finite entry alone (y_2 = x_2 + d_2)
    H = np.array([[0.0, 1.0, 0.0, 1.0]])
    K = prior_P @ H.T / (H @ prior_P @ H.T + es.r[1] ** 2)
    expect = prior_a + K[:, 0] * (0.7 - H @ prior_a)
    assert abs(expect[1] - prior_a[1]) > 0.05  # the finite entry moves the estimate
    np.testing.assert_allclose(np.asarray(o.x), expect[:2], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.asarray(o.dist), expect[2:], rtol=1e-7, atol=1e-9)
    assert abs(float(o.x[1]) - float(st.a[1])) < 1e-12  # posterior recorded in the state
    st2, o2 = est.correct(est.predict(st, np.zeros(1)), np.array([0.8, 0.7]))
    assert not bool(o2.skipped)


def test_dae_estimate_keeps_the_algebraic_state_consistent():
    system = pj.systems.get("electrochem")
    pred = closed_loop.true_controller(system, "rk4", 2).predictor
    es = estimation.default_settings(system, "ekf", (0,), True)
    est = estimation.make_estimator(pred, system, es)
    x0 = np.asarray(system.x_nominal)
    u = np.asarray(system.u_nominal)
    st = est.init(x0 * np.array([1.2, 1.0]), u)
    x_true = x0
    for _ in range(3):
        st, o = est.correct(st, x_true[:1] + 1e-3)
        st = est.predict(st, u)
        x_true = np.asarray(reference.simulate(system, x_true, u, system.dt))
    x = np.asarray(o.x)
    g = np.asarray(system.g(jnp.asarray(x[:1]), jnp.asarray(x[1:]), jnp.asarray(u),
                         reference.params(system, None)))
    assert np.max(np.abs(g)) < 1e-9
    assert float(o.std[1]) == 0.0 and float(o.std[0]) > 0.0


def test_unobservable_measurement_is_rejected():
    system = System(
        name="decoupled", state_names=("a", "b"), state_units=("-", "-"), input_names=("u",),
        input_units=("-",), n_diff=2, f=lambda x, z, u, p: -x + u[0], g=None, params={},
        x_lo=(-5.0, -5.0), x_hi=(5.0, 5.0), u_lo=(-1.0,), u_hi=(1.0,), du_max=(0.5,), dt=1.0,
        t_max=1.0, x_nominal=(0.0, 0.0), u_nominal=(0.0,), noise_std=(0.1, 0.1))

    def pred(x, u):
        return jnp.array([0.5 * x[0] + u[0], 0.7 * x[1]])

    es = estimation.default_settings(system, "ekf", (0,), False)
    with pytest.raises(ValueError, match=r"closed_loop.measured=\[0\].*not observable"):
        estimation.check_observable(pred, system, es, np.zeros(2), np.zeros(1))
    assert estimation.check_observable(pred, system, es._replace(measured=(0, 1), q_dist=(1.0, 1.0),
                                                     r=(0.1, 0.1), p0_dist=(1.0, 1.0)),
                              np.zeros(2), np.zeros(1))["observable"]
    # an output disturbance on a state that integrates (A = 1) is not observable
    es_i = estimation.default_settings(system, "ekf", (0, 1), True)
    assert estimation.check_observable(lambda x, u: jnp.array([0.5 * x[0], 0.7 * x[1]]), system, es_i,
                              np.zeros(2), np.zeros(1))["observable"]
    with pytest.raises(ValueError, match="offset_free=false"):
        estimation.check_observable(lambda x, u: jnp.array([0.5 * x[0], x[1]]), system, es_i, np.zeros(2),
                           np.zeros(1))


@pytest.mark.parametrize("key, value, match", [
    ("q", [0.0, 1.0], "estimator.q"),
    ("r", [-1.0], "estimator.r"),
    ("window", 0, "estimator.window"),
    ("measured", (0, 0), "closed_loop.measured"),
    ("measured", (2,), "closed_loop.measured"),
])
def test_validate_names_the_key(key, value, match):
    system = _linear_system()
    es = estimation.default_settings(system, "mhe", (0,), True)._replace(**{key: value})
    with pytest.raises(ValueError, match=match):
        estimation.validate(es, system)


CSTR = pj.systems.get("cstr")


def _cstr_settings(**kw):
    return mpc.MPCSettings(P=10, M=3, alpha=(1e4, 0.0), beta=(1.0, 1.0),
                           u_lo=tuple(CSTR.u_lo), u_hi=tuple(CSTR.u_hi),
                           du_max=tuple(CSTR.du_max), **kw)


@pytest.mark.parametrize("kind", ["ekf", "mhe"])
def test_closed_loop_with_only_temperature_measured(kind, tmp_path):
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    ctrl = closed_loop.true_controller(CSTR, "rk4", 16)
    n = 12
    es = estimation.default_settings(CSTR, kind, (1,), True, window=4)
    nan_at = 6

    def hook(k, xm):
        if k == nan_at:
            xm[1] = np.nan
        return xm

    res = closed_loop.run(CSTR, ctrl, _cstr_settings(), steps=n, setpoint=np.full(n, 0.3), tracked=0,
                 seed=0, x0=x0, u_prev=u0, progress=False, measured=(1,), estimator=es,
                 measurement_hook=hook)
    s, r = res["summary"], res["records"]
    assert s["estimator"]["kind"] == kind and s["estimator"]["measured"] == [1]
    assert s["estimator"]["observability"]["observable"]
    assert s["estimator"]["skipped"] == 1 and r["estimator_skipped"][nan_at]
    assert s["fallbacks"] == 0  # the MPC solves from the prediction at the skipped sample
    assert np.all(np.isnan(r["x_measured"][:, 0]))
    assert len(s["estimation_rmse"]) == 2 and all(np.isfinite(s["estimation_rmse"]))
    # CA is estimated from T alone to better than its own measurement noise would give
    assert s["estimation_rmse"][0] < 3 * CSTR.noise_std[0]
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    from pinn_jax import plots

    fig = plots.estimation_figure(CSTR, [res], str(tmp_path / "est.png"))
    assert (tmp_path / "est.png").stat().st_size > 10_000 and fig.endswith("est.png")


def test_study_setpoint_reached_criterion():
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "scripts"))
    import estimation_study

    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case("cstr"))
    x = np.tile(exp.x0, (exp.steps + 1, 1))
    x[1:, 0] = exp.setpoint[:, 0]
    r = estimation_study.reached(exp, {"x_plant": x})
    assert r["setpoints_reached"] and r["settled_at_segment_ends"]
    assert max(r["segment_end_error_std"]) == 0.0
    x[50, 0] += 4 * CSTR.noise_std[0]  # the end of the 0.30 segment (steps 10-49)
    r = estimation_study.reached(exp, {"x_plant": x})
    assert r["setpoints_reached"] and not r["settled_at_segment_ends"]
    assert r["segment_end_error_std"][1] == pytest.approx(4.0)
    x[11:51, 0] = 0.29  # never within 3 std of 0.30 in that segment
    r = estimation_study.reached(exp, {"x_plant": x})
    assert not r["setpoints_reached"] and r["closest_approach_std"][1] > 3.0


def test_closed_loop_needs_an_estimator_for_a_partial_measurement():
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    with pytest.raises(ValueError, match="estimator"):
        closed_loop.run(CSTR, closed_loop.true_controller(CSTR, "rk4", 16), _cstr_settings(), steps=2,
               setpoint=np.full(2, 0.3), tracked=0, seed=0, x0=x0, u_prev=u0, progress=False,
               measured=(1,))


def test_full_measurement_without_estimator_reports_the_noise_as_rmse():
    x0, u0 = closed_loop.initial_state(CSTR, None, None)
    n = 30
    res = closed_loop.run(CSTR, closed_loop.true_controller(CSTR, "rk4", 16), _cstr_settings(), steps=n,
                 setpoint=np.full(n, 0.265), tracked=0, seed=3, x0=x0, u_prev=u0,
                 progress=False)
    s, r = res["summary"], res["records"]
    assert s["estimator"]["kind"] == "none"
    noise = r["x_measured"] - r["x_plant"][:-1]
    np.testing.assert_allclose(s["estimation_rmse"], np.sqrt(np.mean(noise**2, axis=0)))


@pytest.mark.parametrize("overrides, key", [
    (["closed_loop.measured=[1]"], "estimator.kind"),
    (["closed_loop.measured=[1,1]", "estimator.kind=ekf"], "closed_loop.measured"),
    (["closed_loop.measured=[2]", "estimator.kind=ekf"], "closed_loop.measured"),
    (["closed_loop.measured=[1]", "estimator.kind=ekf", "estimator.q=[0.0,1.0]"], "estimator.q"),
    (["closed_loop.measured=[1]", "estimator.kind=ekf", "estimator.r=[-0.1]"], "estimator.r"),
    (["closed_loop.measured=[1]", "estimator.kind=mhe", "estimator.window=0"],
     "estimator.window"),
    (["closed_loop.measured=[1]", "estimator.kind=ukf"], "estimator.kind"),
])
def test_config_rejects_bad_estimator_settings(overrides, key):
    from pinn_jax.cli import setup

    cfg = setup.compose_case("cstr", overrides)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        setup.experiment(cfg)


def test_config_builds_the_estimator():
    from pinn_jax.cli import setup

    exp = setup.experiment(setup.compose_case("cstr", ["closed_loop.measured=[1]", "estimator.kind=mhe",
                                               "estimator.window=7"]))
    assert exp.measured == (1,) and exp.estimator.kind == "mhe" and exp.estimator.window == 7
    assert exp.estimator.r == (CSTR.noise_std[1],)
    assert setup.experiment(setup.compose_case("cstr")).estimator is None


def test_mpc_cli_exits_2_on_a_partial_measurement_without_estimator(tmp_path):
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    out = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "case=cstr",
                          "closed_loop.measured=[1]", f"hydra.run.dir={tmp_path / 'run'}"],
                         cwd=root, env=dict(os.environ, JAX_PLATFORMS="cpu"),
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "estimator.kind='none'" in out.stderr
    assert not (tmp_path / "run").exists()


def test_a_large_model_needs_its_slow_modes_seen_not_every_mode():
    """Above KALMAN_MAX augmented states the check is the Hautus test of the slow modes: fast
    unmeasured modes pass (detectable), an unmeasured integrator does not."""
    n = estimation.KALMAN_MAX + 2
    system = System(
        name="chain", state_names=tuple(f"x{i}" for i in range(n)), state_units=("-",) * n,
        input_names=("u",), input_units=("-",), n_diff=n, f=lambda x, z, u, p: -x + u[0],
        g=None, params={}, x_lo=(-5.0,) * n, x_hi=(5.0,) * n, u_lo=(-1.0,), u_hi=(1.0,),
        du_max=(0.5,), dt=1.0, t_max=1.0, x_nominal=(0.0,) * n, u_nominal=(0.0,),
        noise_std=(0.1,) * n)
    decay = jnp.linspace(0.2, 0.9, n)
    es = estimation.default_settings(system, "ekf", (0,), False)
    obs = estimation.check_observable(lambda x, u: decay * x + u[0], system, es, np.zeros(n),
                                      np.zeros(1))
    assert obs["test"] == "hautus" and obs["observable"]
    with pytest.raises(ValueError, match="Hautus matrix"):
        estimation.check_observable(lambda x, u: (decay * x).at[3].set(x[3]) + u[0], system, es,
                                    np.zeros(n), np.zeros(1))
