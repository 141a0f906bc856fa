import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax.reference import Integrator
from tests import scipy_reference as sref

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b)))


@pytest.fixture(scope="module")
def batched():
    return {
        s.name: jax.jit(jax.vmap(lambda x, u, t, s=s: pj.reference.simulate(s, x, u, t)))
        for s in (CSTR, DAE)
    }


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_simulate_matches_scipy_over_box(name, batched):
    s = pj.systems.get(name)
    rng = np.random.default_rng(11)
    n = 16
    x0 = rng.uniform(s.x_lo, s.x_hi, (n, s.nx))
    u = rng.uniform(s.u_lo, s.u_hi, (n, s.nu))
    t = rng.uniform(0.0, s.t_max, n)
    t[0] = s.t_max
    out = np.asarray(batched[name](x0, u, t))
    for i in range(n):
        ref = sref.simulate(name, s.params, x0[i], u[i], t[i])
        assert _rel(out[i], ref) < 1e-7, (i, x0[i], u[i], t[i], out[i], ref)


def test_cstr_runaway_start_matches_scipy_lsoda_and_radau():
    # cold reactor with a high concentration and low coolant flow ignites within a step
    x0, u = np.array([0.9, 400.0]), np.array([12.0, 0.5])
    out = pj.reference.simulate(CSTR, x0, u, 0.8)
    traj = [pj.reference.simulate(CSTR, x0, u, t)[1] for t in (0.1, 0.2, 0.4)]
    assert max(float(v) for v in traj) > 450.0
    for method in ("Radau", "LSODA"):
        ref = sref.simulate("cstr", CSTR.params, x0, u, 0.8, method=method)
        assert _rel(out, ref) < 1e-7, method


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_rollout_matches_scipy(name):
    s = pj.systems.get(name)
    rng = np.random.default_rng(5)
    n = 30
    us = np.clip(s.u_nominal + np.cumsum(rng.uniform(-1, 1, (n, s.nu)) * s.du_max * 0.5, 0),
                 s.u_lo, s.u_hi)
    x0 = pj.reference.consistent(s, s.x_nominal, s.u_nominal)
    xs = np.asarray(pj.reference.rollout(s, x0, us))
    assert xs.shape == (n, s.nx)
    ref = sref.rollout(name, s.params, np.asarray(x0), us, s.dt)
    assert _rel(xs, ref) < 1e-7


def test_simulate_at_zero_time_is_identity_or_consistent():
    np.testing.assert_array_equal(
        pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.0), CSTR.x_nominal)
    x = pj.reference.simulate(DAE, jnp.array([0.3, 0.0]), jnp.array([300.0]), 0.0)
    assert float(x[0]) == 0.3
    assert abs(x[1] - sref.electro_y2(0.3, 300.0, DAE.params)) < 1e-12


def test_dae_algebraic_residual_along_trajectory_and_after_jump():
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    us = jnp.array([[298.15]] * 5 + [[318.15]] * 5 + [[278.15]] * 5)
    x0 = pj.reference.consistent(DAE, DAE.x_nominal, us[0])
    xs = pj.reference.rollout(DAE, x0, us)
    for x, u in zip(xs, us, strict=True):
        assert abs(float(DAE.g(x[:1], x[1:], u, p)[0])) < 1e-10
    # a jump in T moves y2 at once (y1 unchanged)
    before = xs[4]
    after = pj.reference.consistent(DAE, before, jnp.array([318.15]))
    assert float(after[0]) == float(before[0])
    assert abs(float(after[1] - before[1])) > 1e-3
    assert abs(float(DAE.g(after[:1], after[1:], jnp.array([318.15]), p)[0])) < 1e-10


def test_consistent_is_identity_for_ode():
    x = jnp.array([0.3, 350.0])
    np.testing.assert_array_equal(pj.reference.consistent(CSTR, x, CSTR.u_nominal), x)


def test_vmap_equals_loop(batched):
    rng = np.random.default_rng(2)
    for s in (CSTR, DAE):
        x0 = rng.uniform(s.x_lo, s.x_hi, (4, s.nx))
        u = rng.uniform(s.u_lo, s.u_hi, (4, s.nu))
        t = np.full(4, s.dt)
        out = batched[s.name](x0, u, t)
        loop = np.stack([pj.reference.simulate(s, x0[i], u[i], t[i]) for i in range(4)])
        # the batched program's vectorised arithmetic differs from the single one's in the last
        # bits, and the adaptive steps follow them: equal to 100x below the rtol of 1e-10
        np.testing.assert_allclose(out, loop, rtol=1e-11, atol=0)


@pytest.mark.slow  # finite differences through the adaptive integrator
def test_gradients_match_finite_differences():
    for s, h in ((CSTR, np.array([1e-4, 1e-5])), (DAE, np.array([1e-3]))):
        x0 = pj.reference.consistent(s, s.x_nominal, s.u_nominal)
        f = jax.jit(lambda u, s=s, x0=x0: pj.reference.rollout(s, x0, jnp.tile(u, (3, 1)))[-1, 0])
        g = np.asarray(jax.grad(f)(jnp.asarray(s.u_nominal)))
        for i in range(s.nu):
            e = np.zeros(s.nu)
            e[i] = h[i]
            fd = (f(s.u_nominal + e) - f(s.u_nominal - e)) / (2 * h[i])
            assert abs(g[i] - fd) <= 1e-5 * abs(fd) + 1e-10, (s.name, i, g[i], fd)


def test_fixed_step_integrator_is_close_near_nominal():
    u = CSTR.u_nominal + np.array([1.0, -0.1])
    b = pj.reference.simulate(CSTR, CSTR.x_nominal, u, CSTR.dt)
    errs = []
    for n in (5, 10):
        fast = Integrator(solver="kvaerno5", fixed_steps=n)
        errs.append(_rel(pj.reference.simulate(CSTR, CSTR.x_nominal, u, CSTR.dt, integrator=fast), b))
    assert errs[1] < 1e-5
    assert errs[1] < errs[0] / 8  # 5th order: halving the step cuts the error ~32x


def test_params_override_changes_result_and_is_checked():
    a = pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.6, params={"CA0": 2.1})
    b = pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.6)
    assert _rel(a, b) > 1e-3
    with pytest.raises(ValueError, match="unknown parameters.*'k1'"):
        pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.6, params={"k1": 1.0})


def test_sample_step_is_one_dt_under_the_overrides_over_the_nominal_parameters():
    step = jax.jit(pj.reference.sample_step(CSTR))
    x, u = CSTR.x_nominal, CSTR.u_nominal
    a = step(x, u, {"CA0": jnp.asarray(2.1)})
    b = pj.reference.simulate(CSTR, x, u, CSTR.dt, params={"CA0": 2.1})
    np.testing.assert_allclose(a, b, rtol=1e-12)
    np.testing.assert_allclose(step(x, u, {}), pj.reference.simulate(CSTR, x, u, CSTR.dt),
                               rtol=1e-12)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: pj.reference.simulate(CSTR, np.zeros(3), CSTR.u_nominal, 0.6),
         r"x0 must have shape \(2,\), got shape \(3,\)"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, np.zeros((1, 2)), 0.6),
         r"u must have shape \(2,\), got shape \(1, 2\)"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, -0.1),
         r"t=-0.1"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, np.nan),
         r"t=nan"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, np.ones(2)),
         r"t must be a scalar, got shape \(2,\)"),
        (lambda: pj.reference.simulate(CSTR, [np.nan, 300.0], CSTR.u_nominal, 0.6),
         r"x0 must be finite, got \[nan, 300.0\]"),
        (lambda: pj.reference.rollout(CSTR, CSTR.x_nominal, np.zeros((5, 3))),
         r"us must have shape \(N, 2\).*\(5, 3\)"),
        (lambda: pj.reference.rollout(DAE, DAE.x_nominal, np.zeros(5)),
         r"us must have shape \(N, 1\).*\(5,\)"),
        (lambda: pj.reference.consistent(DAE, np.zeros(1), DAE.u_nominal),
         r"consistent: x0 must have shape \(2,\)"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.6,
                                       integrator=Integrator(solver="rk45")),
         r"unknown solver 'rk45'"),
        (lambda: pj.reference.simulate(CSTR, CSTR.x_nominal, CSTR.u_nominal, 0.6,
                                       integrator=Integrator(solver="dopri8", fixed_steps=5)),
         r"solver 'dopri8' is adaptive \(fixed_steps must be 0, got 5\)"),
    ],
)
def test_bad_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_shape_errors_raise_under_jit_and_vmap():
    f = jax.jit(lambda x: pj.reference.simulate(CSTR, x, CSTR.u_nominal, 0.6))
    with pytest.raises(ValueError, match="x0 must have shape"):
        f(jnp.zeros(3))
    g = jax.vmap(lambda x: pj.reference.simulate(CSTR, x, CSTR.u_nominal, 0.6))
    with pytest.raises(ValueError, match="x0 must have shape"):
        g(jnp.zeros((4, 3)))


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(y1=st.floats(0.01, 1.0), temp=st.floats(273.0, 343.0), y2=st.floats(-1.0, 2.0))
@settings(max_examples=100, deadline=None)
def test_consistent_initialisation_solves_the_charge_balance(y1, temp, y2):
    x = pj.reference.consistent(DAE, np.array([y1, y2]), np.array([temp]))
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    assert float(x[0]) == y1
    assert abs(float(DAE.g(x[:1], x[1:], jnp.array([temp]), p)[0])) < 1e-9
    assert DAE.x_lo[1] - 0.05 < float(x[1]) < DAE.x_hi[1] + 0.05


def test_accurate_reference_agrees_with_kvaerno5():
    """The explicit ground truth (Dopri8) and adaptive Kvaerno5 at the same tolerances agree
    over the box on both systems, the DAE's algebraic state included."""
    rng = np.random.default_rng(5)
    stiff = Integrator(solver="kvaerno5")
    for s in (CSTR, DAE):
        for _ in range(3):
            x0 = pj.reference.consistent(s, rng.uniform(s.x_lo, s.x_hi), s.u_nominal)
            u = rng.uniform(s.u_lo, s.u_hi)
            a = pj.reference.simulate(s, x0, u, s.dt)
            b = pj.reference.simulate(s, x0, u, s.dt, integrator=stiff)
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)
