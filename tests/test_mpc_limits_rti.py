"""State limits (exact penalty), the batched linearisation and the real-time-iteration mode."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import mpc

CSTR = pj.systems.get("cstr")


def _settings(**kw):
    base = dict(P=6, M=3, alpha=(1e4, 0.0), beta=(1.0, 1.0), u_lo=tuple(CSTR.u_lo),
                u_hi=tuple(CSTR.u_hi), du_max=tuple(CSTR.du_max), maxiter=50, starts=4,
                polish=3, multistart="on_bounds", solver="gn")
    base.update(kw)
    return mpc.MPCSettings(**base)


def _linear(x, u):
    a = jnp.array([0.5, 0.9])
    return a * x + (1 - a) * jnp.array([0.4 - 0.1 * u[1], 390.0 + 0.5 * (u[0] - 15.0)])


def _wavy(x, u):
    a = jnp.array([0.6, 0.85])
    drive = jnp.array([0.4 - 0.1 * u[1] + 0.02 * jnp.sin(u[0]), 390.0 + 0.5 * (u[0] - 15.0)
                       + 3.0 * jnp.tanh(u[1] - 1.0)])
    return a * x + (1 - a) * drive + 0.01 * jnp.sin(x[::-1])


X0 = jnp.array([0.3, 392.0])
U0 = jnp.asarray(CSTR.u_nominal)


@pytest.mark.parametrize("pred", [_linear, _wavy])
def test_linearisation_matches_rollout_and_forward_mode(pred):
    s = _settings()
    d = jnp.array([[0.3, -0.2], [0.9, 0.1], [-0.4, 0.5]])
    U, _, xs = mpc.plan_horizon(d, X0, U0, pred, s)
    lin = mpc.linearise(pred, d, X0, U0, mpc.step_starts(X0, xs), s)
    np.testing.assert_allclose(lin.xs, xs, rtol=1e-12)
    np.testing.assert_allclose(lin.U, U, rtol=1e-12)
    ref = jax.jacfwd(lambda d: mpc.plan_horizon(d, X0, U0, pred, s)[2])(d)
    np.testing.assert_allclose(lin.dxs, ref.reshape(s.P, 2, -1), rtol=1e-9, atol=1e-9)
    # the long-horizon chain (a scan) agrees with the rollout too
    s_long = _settings(P=130, M=3)  # P nx > 256: the scan
    _, _, xl = mpc.plan_horizon(d, X0, U0, pred, s_long)
    lin_l = mpc.linearise(pred, d, X0, U0, mpc.step_starts(X0, xl), s_long)
    np.testing.assert_allclose(lin_l.xs, xl, rtol=1e-10)
    ref_l = jax.jacfwd(lambda d: mpc.plan_horizon(d, X0, U0, pred, s_long)[2])(d)
    np.testing.assert_allclose(lin_l.dxs, ref_l.reshape(130, 2, -1), rtol=1e-8, atol=1e-8)


def test_multiple_shooting_linearisation_closes_the_gaps():
    """Around nodes off the trajectory the condensed prediction is F_j + A_j (x_j - s_j): for
    a linear predictor it is the exact rollout whatever the nodes."""
    s = _settings()
    d = jnp.zeros((3, 2)) + 0.2
    xs = mpc.plan_horizon(d, X0, U0, _linear, s)[2]
    nodes = mpc.step_starts(X0, xs) + jnp.array([0.05, 3.0])
    nodes = nodes.at[0].set(X0)
    lin = mpc.linearise(_linear, d, X0, U0, nodes, s)
    np.testing.assert_allclose(lin.xs, xs, rtol=1e-12)


def _hot(x, u):
    a = jnp.array([0.5, 0.8])
    return a * x + (1 - a) * jnp.array([0.4 - 0.1 * u[1], 390.0 + 5.0 * (u[0] - 15.0)])


def test_state_limit_is_met_when_reachable_and_reported():
    # track T upward (to 400 K) against a limit of 395 K that the unconstrained plan crosses
    ref = jnp.array([0.0, 400.0])
    base = dict(alpha=(0.0, 1.0), P=12, M=4)
    W = jnp.tile(U0, (4, 1))
    free = mpc.make_step(_hot, _settings(**base))(X0, U0, ref, jnp.zeros(2), W)
    T_free = float(jnp.max(free.x_pred[:, 1]))
    limit = 395.0
    assert T_free > limit + 1.0
    s = _settings(**base, x_max=(np.inf, limit), x_scale=tuple(CSTR.x_hi - CSTR.x_lo))
    limited = mpc.make_step(_hot, s)
    out = limited(X0, U0, ref, jnp.zeros(2), W)
    assert float(jnp.max(out.x_pred[:, 1])) <= limit + 0.05  # exact penalty: at the limit
    assert float(jnp.max(out.x_pred[:, 1])) >= limit - 0.5  # and not far inside it
    assert float(out.state_excess) <= 0.05
    assert float(out.value) > float(free.value)  # the limit costs tracking
    # monitoring only (penalty 0): the same plan as without limits, the excess reported
    mon = mpc.make_step(_hot, s._replace(state_penalty=0.0))(X0, U0, ref, jnp.zeros(2), W)
    np.testing.assert_allclose(mon.plan, free.plan, rtol=1e-12)
    assert float(mon.state_excess) == pytest.approx(T_free - limit, rel=1e-9)
    # the reported objective carries no constant of the least-squares form
    inside = mpc.make_step(_hot, s._replace(x_max=(np.inf, T_free + 50.0)))(
        X0, U0, ref, jnp.zeros(2), W)
    assert float(inside.value) == pytest.approx(float(free.value), rel=1e-9)
    # a disturbance estimate shifts the constrained prediction: x_pred + dist meets the limit
    dist = jnp.array([0.0, 2.0])
    shifted = limited(X0, U0, ref, dist, W)
    assert float(jnp.max(shifted.x_pred[:, 1] + 2.0)) <= limit + 0.05


def test_unsatisfiable_limit_gives_finite_feasible_inputs():
    s = _settings(x_max=(np.inf, 300.0), x_scale=tuple(CSTR.x_hi - CSTR.x_lo),
                  state_penalty=1e4)
    out = mpc.make_step(_linear, s)(X0, U0, jnp.array([0.3, 0.0]), jnp.zeros(2),
                                    jnp.tile(U0, (3, 1)))
    assert np.all(np.isfinite(out.plan)) and np.isfinite(float(out.value))
    b, m = mpc.feasibility(np.asarray(out.u), np.asarray(U0), CSTR)
    assert b == 0.0 and m <= 1e-12
    assert float(out.state_excess) > 50.0  # reported, not hidden


def test_penalty_is_exact_l1_plus_quadratic():
    s = _settings(x_max=(np.inf, 391.0), x_scale=(1.0, 120.0), state_penalty=10.0,
                  state_penalty_width=0.01)
    xs = jnp.tile(jnp.array([0.3, 391.0 + 1.2]), (6, 1))
    r = mpc.tracking_residual(jnp.tile(U0, (3, 1)), xs, U0, jnp.array([0.3, 0.0]), jnp.zeros(2), s)
    e = 1.2 / 120.0
    pen = np.sum(np.asarray(r[-6:]) ** 2) - mpc.penalty_offset(s, 2)
    assert pen == pytest.approx(6 * 10.0 * (e + e**2 / (2 * 0.01)), rel=1e-9)


def test_rti_on_a_linear_plant_is_one_exact_gauss_newton_step():
    """Linear predictor, no active bounds, zero damping: one RTI iteration from any warm start
    is the unconstrained least-squares optimum, equal to the converged solve."""
    s = _settings(starts=1, polish=1, tol=1e-10, maxiter=200)
    ref = jnp.array([0.31, 0.0])
    W = jnp.tile(U0, (3, 1))
    conv = mpc.make_step(_linear, s)(X0, U0, ref, jnp.zeros(2), W)
    rti = mpc.make_step(_linear, s._replace(mode="rti", rti_damping=0.0, rti_iterations=1))(
        X0, U0, ref, jnp.zeros(2), W, None)
    assert not bool(jnp.any(jnp.abs(mpc.inputs_to_decision(
        conv.plan, U0, CSTR.u_lo, CSTR.u_hi, CSTR.du_max)) >= 1.0))
    np.testing.assert_allclose(rti.plan, conv.plan, rtol=1e-8)
    np.testing.assert_allclose(rti.x_pred, conv.x_pred, rtol=1e-10)
    assert float(rti.value) == pytest.approx(float(conv.value), rel=1e-8)
    assert int(rti.iters) == 1


def test_rti_takes_more_steps_only_while_they_move():
    ref = jnp.array([0.31, 0.0])
    W = jnp.tile(U0, (3, 1))
    far = mpc.make_step(_wavy, _settings(mode="rti", rti_iterations=4, rti_tol=1e-3))(
        X0, U0, ref, jnp.zeros(2), W, None)
    assert int(far.iters) > 1
    one = mpc.make_step(_wavy, _settings(mode="rti", rti_iterations=1))(
        X0, U0, ref, jnp.zeros(2), W, None)
    assert float(far.value) < float(one.value)
    # from its own solution (the problem at rest) one step suffices
    rest = mpc.make_step(_wavy, _settings(mode="rti", rti_iterations=4, rti_tol=0.05))(
        X0, U0, ref, jnp.zeros(2), far.plan, far.x_pred)
    assert int(rest.iters) == 1


def test_rti_uses_the_nodes_and_survives_bad_ones():
    s = _settings(mode="rti", rti_iterations=1)
    step = mpc.make_step(_wavy, s)
    W = jnp.tile(U0, (3, 1))
    ref = jnp.array([0.3, 0.0])
    first = step(X0, U0, ref, jnp.zeros(2), W, jnp.full((6, 2), jnp.nan))
    cold = step(X0, U0, ref, jnp.zeros(2), W, None)
    np.testing.assert_allclose(first.plan, cold.plan, rtol=1e-12)  # NaN nodes: a rollout
    # RTI steps on the same problem (no shift: the plan and prediction as they are) converge
    # to the converged solution: the multiple-shooting gaps close
    conv = mpc.make_step(_wavy, s._replace(mode="converged", tol=1e-9))(X0, U0, ref,
                                                                         jnp.zeros(2), W)
    out = first
    for _ in range(40):
        out = step(X0, U0, ref, jnp.zeros(2), out.plan, out.x_pred)
    np.testing.assert_allclose(out.plan, conv.plan, rtol=2e-5)
    assert float(out.value) == pytest.approx(float(conv.value), rel=1e-6)
    d = mpc.inputs_to_decision(out.plan, U0, CSTR.u_lo, CSTR.u_hi, CSTR.du_max)
    np.testing.assert_allclose(out.x_pred, mpc.plan_horizon(d, X0, U0, _wavy, s)[2], atol=1e-8)


def _nan_sensitivity(x, u):
    # finite values, NaN input derivatives (0 * the infinite slope of sqrt at 0)
    return _linear(x, u) + 0.0 * jnp.sqrt(u[0] - u[0])


def test_rti_holds_a_non_finite_step():
    s = _settings(mode="rti", rti_iterations=1, polish=1)
    W = jnp.tile(U0, (3, 1)).at[:, 0].add(0.5)
    out = mpc.make_step(_nan_sensitivity, s)(X0, U0, jnp.array([0.3, 0.0]), jnp.zeros(2), W)
    np.testing.assert_array_equal(out.plan, W)  # the warm plan, not a NaN
    assert int(out.iters) == 1


@pytest.mark.parametrize("bad,key", [
    (dict(x_min=(0.0, 400.0), x_max=(1.0, 399.0)), "x_min"),
    (dict(x_max=(1.0,)), "x_max"),
    (dict(state_penalty=-1.0), "state_penalty"),
    (dict(mode="fast"), "mode"),
    (dict(mode="rti", solver="lbfgsb"), "mode"),
    (dict(rti_iterations=0), "rti_iterations"),
    (dict(rti_tol=0.0), "rti_tol"),
    (dict(state_penalty_width=0.0), "state_penalty_width"),
])
def test_bad_limit_and_mode_settings_are_rejected(bad, key):
    with pytest.raises(ValueError, match=f"mpc.{key}"):
        mpc.validate(_settings(**bad), CSTR)


def test_rk4_integrator_matches_the_reference_and_differentiates():
    x0 = jnp.asarray(CSTR.x_nominal)
    u = jnp.asarray(CSTR.u_nominal) * jnp.array([1.05, 1.1])
    acc = pj.reference.simulate(CSTR, x0, u, CSTR.dt)
    rk = pj.reference.simulate(CSTR, x0, u, CSTR.dt,
                               integrator=pj.reference.Integrator(solver="rk4", fixed_steps=16))
    np.testing.assert_allclose(rk, acc, rtol=2e-5)
    g = jax.jacfwd(lambda u: pj.reference.simulate(
        CSTR, x0, u, CSTR.dt, integrator=pj.reference.Integrator(solver="rk4", fixed_steps=16)))(u)
    h = 1e-5 * jnp.abs(u)  # central differences of the accurate integration
    g_acc = jnp.stack([(pj.reference.simulate(CSTR, x0, u + h[i] * jnp.eye(2)[i], CSTR.dt)
                        - pj.reference.simulate(CSTR, x0, u - h[i] * jnp.eye(2)[i], CSTR.dt))
                       / (2 * h[i]) for i in range(2)], axis=1)
    np.testing.assert_allclose(g, g_acc, rtol=1e-3, atol=1e-6)
    with pytest.raises(ValueError, match="fixed_steps >= 1"):
        pj.reference.simulate(CSTR, x0, u, CSTR.dt,
                              integrator=pj.reference.Integrator(solver="rk4"))
    # too few steps in the stiff region: NaN with throw=False, not an exception
    hot = jnp.asarray([0.05, 440.0])
    one = pj.reference.simulate(CSTR, hot, jnp.asarray(CSTR.u_hi), CSTR.dt,
                                integrator=pj.reference.Integrator(solver="rk4", fixed_steps=1,
                                                                   throw=False))
    ok = pj.reference.simulate(CSTR, hot, jnp.asarray(CSTR.u_hi), CSTR.dt)
    assert not np.allclose(one, ok, rtol=1e-2)


def test_true_controller_rk4_and_bad_substeps():
    from pinn_jax import closed_loop

    ctrl = closed_loop.true_controller(CSTR, "rk4", 16)
    assert ctrl.name == "true[rk4x16]"
    with pytest.raises(ValueError, match="rk4_substeps"):
        closed_loop.true_controller(CSTR, "rk4", 0)
    with pytest.raises(ValueError, match="true_integrator"):
        closed_loop.true_controller(CSTR, "euler")


def test_runtime_configuration(monkeypatch):
    from pinn_jax import runtime

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("PINN_JAX_THREADS", raising=False)
    monkeypatch.setenv("PINN_JAX_DISPATCH", "async")  # this process's backend is already up
    assert runtime.configure() == "1"
    assert runtime.SINGLE_THREAD_FLAGS in __import__("os").environ["XLA_FLAGS"]
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
    runtime.configure()
    assert __import__("os").environ["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("PINN_JAX_THREADS", "auto")
    assert runtime.configure() == "auto" and __import__("os").environ["XLA_FLAGS"] == ""
    monkeypatch.setenv("PINN_JAX_THREADS", "8")
    with pytest.raises(ValueError, match="PINN_JAX_THREADS"):
        runtime.configure()
    # numpy's BLAS: one thread in mode 1, unless a thread variable says otherwise
    from threadpoolctl import threadpool_limits

    monkeypatch.setenv("PINN_JAX_THREADS", "1")
    for var in runtime.BLAS_THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    threadpool_limits(2, user_api="blas")
    assert runtime.runtime()["blas_threads"] == 2
    runtime.configure()
    assert runtime.runtime()["blas_threads"] == 1
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    threadpool_limits(2, user_api="blas")
    runtime.configure()
    assert runtime.runtime()["blas_threads"] == 2
    threadpool_limits(1, user_api="blas")
    monkeypatch.setenv("PINN_JAX_THREADS", "1")
    monkeypatch.setenv("PINN_JAX_DISPATCH", "later")
    with pytest.raises(ValueError, match="PINN_JAX_DISPATCH='later'"):
        runtime.configure()


@pytest.mark.parametrize("setting, expected", [(None, False), ("async", True), ("sync", False)])
def test_entry_point_dispatch(setting, expected):
    """The entry points' set-up makes JAX's CPU dispatch synchronous unless asked otherwise;
    computations still run and runtime() reports the setting."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items()
           if k not in ("PINN_JAX_DISPATCH", "JAX_CPU_ENABLE_ASYNC_DISPATCH")}
    env["JAX_PLATFORMS"] = "cpu"
    if setting is not None:
        env["PINN_JAX_DISPATCH"] = setting
    code = ("from pinn_jax import runtime; runtime.configure(); import jax, jax.numpy as jnp; "
            "x = jax.jit(lambda a: a @ a)(jnp.ones((64, 64))); "
            "print(float(x[0, 0]), runtime.runtime()['cpu_async_dispatch'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["64.0", str(expected)]


def test_mpc_cli_rejects_a_bad_thread_setting(tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PINN_JAX_THREADS="9", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "case=cstr",
                          f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "PINN_JAX_THREADS='9': must be '1' or 'auto'" in out.stderr
    assert not (tmp_path / "run").exists()
