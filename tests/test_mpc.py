import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pinn_jax as pj
from pinn_jax import mpc

CSTR = pj.systems.get("cstr")
_to_inputs = jax.jit(mpc.decision_to_inputs)
_to_decision = jax.jit(mpc.inputs_to_decision)


def _settings(**kw):
    base = dict(P=6, M=3, alpha=(1e4, 0.0), beta=(1.0, 1.0), u_lo=tuple(CSTR.u_lo),
                u_hi=tuple(CSTR.u_hi), du_max=tuple(CSTR.du_max), maxiter=30, starts=4)
    base.update(kw)
    return mpc.MPCSettings(**base)


def _linear_predictor(x, u):
    # a toy stable linear plant (CA-like state driven by F), exact optimum known qualitatively
    a = jnp.array([0.5, 0.9])
    return a * x + (1 - a) * jnp.array([0.4 - 0.1 * u[1], 390.0 + 0.5 * (u[0] - 15.0)])


@given(
    lo=st.lists(st.floats(-5, 5), min_size=2, max_size=2),
    width=st.lists(st.floats(0.1, 10), min_size=2, max_size=2),
    du=st.lists(st.floats(0.01, 3), min_size=2, max_size=2),
    prev_frac=st.lists(st.floats(0, 1), min_size=2, max_size=2),
    d=st.lists(st.floats(-3, 3), min_size=10, max_size=10),
)
@settings(max_examples=150, deadline=None)
def test_constraint_map_always_feasible(lo, width, du, prev_frac, d):
    lo, hi = np.array(lo), np.array(lo) + np.array(width)
    du = np.array(du)
    u_prev = lo + np.array(prev_frac) * (hi - lo)
    dd = jnp.asarray(np.array(d).reshape(5, 2))
    U = np.asarray(_to_inputs(dd, u_prev, lo, hi, du))
    assert np.all(U >= lo - 1e-12) and np.all(U <= hi + 1e-12)
    prev = np.concatenate([u_prev[None], U[:-1]])
    assert np.all(np.abs(U - prev) <= du + 1e-12)
    # the inverse map recovers any feasible sequence
    d2 = _to_decision(jnp.asarray(U), u_prev, lo, hi, du)
    assert np.all(np.abs(np.asarray(d2)) <= 1.0)
    np.testing.assert_allclose(_to_inputs(d2, u_prev, lo, hi, du), U, atol=1e-9)


def test_horizon_holds_last_input_and_shift():
    U = jnp.arange(6.0).reshape(3, 2)
    Up = mpc.horizon_inputs(U, 5)
    assert Up.shape == (5, 2)
    np.testing.assert_array_equal(Up[3:], jnp.tile(U[-1], (2, 1)))
    np.testing.assert_array_equal(mpc.shift_plan(U), jnp.array([[2, 3], [4, 5], [4, 5.0]]))


def test_objective_is_eq7():
    s = _settings()
    d = jnp.zeros((3, 2))
    u_prev = jnp.asarray(CSTR.u_nominal)
    x0 = jnp.asarray(CSTR.x_nominal)
    ref = jnp.array([0.3, 0.0])
    J = mpc.objective(d, x0, u_prev, ref, jnp.zeros(2), _linear_predictor, s)
    U = mpc.decision_to_inputs(d, u_prev, CSTR.u_lo, CSTR.u_hi, CSTR.du_max)
    xs = mpc.predict_horizon(_linear_predictor, x0, mpc.horizon_inputs(U, 6))
    du = np.diff(np.concatenate([np.asarray(u_prev)[None], np.asarray(U)]), axis=0)
    expect = 1e4 * np.sum((0.3 - np.asarray(xs[:, 0])) ** 2) + np.sum(du**2)
    assert float(J) == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize("solver", mpc.SOLVERS)
def test_solvers_reduce_objective_and_stay_feasible(solver):
    s = _settings(solver=solver)
    step = mpc.make_step(_linear_predictor, s)
    x0 = jnp.asarray(CSTR.x_nominal)
    u_prev = jnp.asarray(CSTR.u_nominal)
    ref = jnp.array([0.31, 0.0])
    warm = jnp.tile(u_prev, (3, 1))
    out = step(x0, u_prev, ref, jnp.zeros(2), warm)
    J_hold = mpc.objective(jnp.zeros((3, 2)), x0, u_prev, ref, jnp.zeros(2), _linear_predictor, s)
    assert float(out.value) < 0.5 * float(J_hold)
    b, m = mpc.feasibility(np.asarray(out.u), np.asarray(u_prev), CSTR)
    assert b == 0.0 and m <= 1e-12
    # to raise CA the toy plant needs a lower F: the first move goes down
    assert float(out.u[1]) < 1.0


def test_solvers_agree_on_the_optimum():
    vals = {}
    for solver in mpc.SOLVERS:
        s = _settings(solver=solver, maxiter=200, tol=1e-10)
        out = mpc.make_step(_linear_predictor, s)(
            jnp.asarray(CSTR.x_nominal), jnp.asarray(CSTR.u_nominal), jnp.array([0.31, 0.0]),
            jnp.zeros(2), jnp.tile(jnp.asarray(CSTR.u_nominal), (3, 1)))
        vals[solver] = float(out.value)
    best = min(vals.values())
    for v in vals.values():
        assert v <= best * 1.01 + 1e-9, vals


def _wavy_predictor(x, u):
    # CA settles at 0.3 + 0.1 cos(2 pi (F - 0.6) / 0.8): a local optimum of the CA = 0.2
    # setpoint at the bound F = 0.5, the global one inside the box at F = 1.0
    h = 0.3 + 0.1 * jnp.cos(2 * jnp.pi * (u[1] - 0.6) / 0.8)
    a = jnp.array([0.5, 0.9])
    return a * x + (1 - a) * jnp.array([h, 390.0 + 0.5 * (u[0] - 15.0)])


def test_multistart_escapes_a_trapped_warm_start():
    # the warm plan sits in the wavy plant's local optimum at the bound F = 0.5: a single start
    # keeps it, the other starts (the ramp toward the centre of the box) reach the global one
    x0, u_prev = jnp.array([0.37, 390.0]), jnp.array([15.0, 0.5])
    ref = jnp.array([0.2, 0.0])
    trapped = jnp.tile(u_prev, (3, 1))
    one = mpc.make_step(_wavy_predictor, _settings(starts=1, polish=1))(
        x0, u_prev, ref, jnp.zeros(2), trapped)
    four = mpc.make_step(_wavy_predictor, _settings(starts=4))(
        x0, u_prev, ref, jnp.zeros(2), trapped)
    np.testing.assert_array_equal(one.plan, trapped)  # one start: trapped at the bound
    assert float(four.value) < 0.5 * float(one.value)
    assert float(four.plan[-1, 1]) > 0.9  # toward the interior optimum at F = 1.0


def test_on_bounds_multistart_escapes_a_bound_optimum_and_skips_interior_ones():
    kw = dict(solver="gn", starts=4, polish=3)
    x0 = jnp.array([0.37, 390.0])
    ref = jnp.array([0.2, 0.0])

    def solve(u_prev, **settings):
        step = mpc.make_step(_wavy_predictor, _settings(**settings))
        return step(x0, u_prev, ref, jnp.zeros(2), jnp.tile(u_prev, (3, 1)))

    u_prev = jnp.array([15.0, 0.5])  # at the trapping bound
    one = solve(u_prev, solver="gn", starts=1, polish=1)
    lazy = solve(u_prev, multistart="on_bounds", **kw)
    full = solve(u_prev, **kw)
    assert float(np.asarray(one.plan)[:, 1].min()) <= 0.5 + 1e-6  # the warm start is trapped
    assert float(lazy.value) < 0.5 * float(one.value)
    np.testing.assert_allclose(float(lazy.value), float(full.value), rtol=1e-6)
    # an interior optimum: only the warm start is solved
    u_mid = jnp.array([15.0, 1.0])
    one = solve(u_mid, solver="gn", starts=1, polish=1)
    lazy = solve(u_mid, multistart="on_bounds", **kw)
    assert int(lazy.iters) == int(one.iters)
    np.testing.assert_allclose(np.asarray(lazy.u), np.asarray(one.u), rtol=1e-12)


def test_gn_start_at_the_optimum_costs_no_iteration():
    s = _settings(solver="gn", starts=1, polish=1)
    step = mpc.make_step(_linear_predictor, s)
    x0, u_prev = jnp.asarray(CSTR.x_nominal), jnp.asarray(CSTR.u_nominal)
    ref = jnp.array([0.31, 0.0])
    first = step(x0, u_prev, ref, jnp.zeros(2), jnp.tile(u_prev, (3, 1)))
    assert bool(first.converged) and int(first.iters) > 0
    again = step(x0, u_prev, ref, jnp.zeros(2), first.plan)
    assert int(again.iters) == 0
    np.testing.assert_allclose(float(again.value), float(first.value), rtol=1e-12)


def test_settings_validation():
    with pytest.raises(ValueError, match=r"mpc.M=8: must satisfy 1 <= M <= P \(P=6\)"):
        mpc.validate(_settings(M=8), CSTR)
    with pytest.raises(ValueError, match="mpc.alpha"):
        mpc.validate(_settings(alpha=(1.0,)), CSTR)
    with pytest.raises(ValueError, match="mpc.solver='newton'"):
        mpc.validate(_settings(solver="newton"), CSTR)
    with pytest.raises(ValueError, match="mpc.beta"):
        mpc.validate(_settings(beta=(-1.0, 1.0)), CSTR)
    with pytest.raises(ValueError, match="mpc.multistart='sometimes'"):
        mpc.validate(_settings(multistart="sometimes"), CSTR)


def test_step_is_compiled_once():
    s = _settings()
    step = mpc.make_step(_linear_predictor, s)
    x0, u_prev = jnp.asarray(CSTR.x_nominal), jnp.asarray(CSTR.u_nominal)
    warm = jnp.tile(u_prev, (3, 1))
    step(x0, u_prev, jnp.array([0.3, 0.0]), jnp.zeros(2), warm)
    n = step._cache_size()
    step(x0 * 1.01, u_prev + 0.1, jnp.array([0.25, 0.0]), jnp.ones(2) * 1e-3, warm + 0.1)
    assert step._cache_size() == n


def test_inputs_and_jacobian_equal_jacfwd_of_the_input_map_ties_included():
    """The carried derivative of the move chain equals ``jax.jacfwd`` of ``decision_to_inputs``
    exactly, also at decisions on +-1 and previous inputs one move from a bound (the ties of
    the max / min, where JAX's derivative is 1/2)."""
    rng = np.random.default_rng(0)
    lo, hi, du = jnp.array([0.0, -1.0]), jnp.array([1.0, 2.0]), jnp.array([0.3, 0.5])
    carried = jax.jit(mpc.inputs_and_jacobian)
    ref_jac = jax.jit(jax.jacfwd(mpc.decision_to_inputs))
    inputs = jax.jit(mpc.decision_to_inputs)
    for _ in range(40):
        d = rng.uniform(-1.5, 1.5, (5, 2))
        d = np.where(rng.random((5, 2)) < 0.3, np.sign(d), d)
        u_prev = jnp.array([rng.choice([0.0, 0.3, 0.7, 1.0]), rng.choice([-1.0, 1.5, 2.0])])
        U, dU = carried(jnp.asarray(d), u_prev, lo, hi, du)
        ref = ref_jac(jnp.asarray(d), u_prev, lo, hi, du)
        np.testing.assert_array_equal(U, inputs(jnp.asarray(d), u_prev, lo, hi, du))
        np.testing.assert_allclose(dU, ref.reshape(5, 2, 10), rtol=0, atol=1e-15)


def _coupled_predictor(x, u):
    """A nonlinear six-state map driven by two inputs (nodes need not lie on its trajectory)."""
    A = 0.9 * jnp.eye(6) + 0.05 * jnp.roll(jnp.eye(6), 1, axis=1)
    return A @ jnp.tanh(x) + 0.1 * jnp.array([u[0], u[1], u[0] * u[1], u[0] ** 2, 0.0, u[1]])


def test_forward_linearisation_equals_the_reverse_mode_one_off_the_trajectory():
    s = mpc.MPCSettings(P=7, M=3, alpha=(1.0,) * 6, beta=(0.1, 0.1), u_lo=(-1.0, -1.0),
                        u_hi=(1.0, 1.0), du_max=(0.5, 0.5))
    rng = np.random.default_rng(0)
    x0, up = jnp.asarray(rng.uniform(-1, 1, 6)), jnp.array([0.2, -0.3])
    d = jnp.asarray(rng.uniform(-0.9, 0.9, (3, 2)))
    nodes = jnp.asarray(rng.uniform(-1, 1, (7, 6))).at[0].set(x0)
    lin = {j: mpc.linearise(_coupled_predictor, d, x0, up, nodes, s._replace(jacobian=j))
           for j in ("forward", "reverse")}
    for a, b in zip(lin["forward"], lin["reverse"], strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-13)
    assert mpc.jacobian_mode(s, 6) == "reverse"  # 3 * 2 + 1 >= 6: the node Jacobians
    assert mpc.jacobian_mode(s, 8) == "forward"  # 7 tangents, 8 cotangents
    assert mpc.jacobian_mode(s, 82) == "forward"

    @jax.custom_vjp
    def reverse_only(x, u):  # as an adaptive solve: a reverse derivative only
        return 0.9 * x + jnp.sum(u)

    reverse_only.defvjp(lambda x, u: (reverse_only(x, u), u.shape),
                        lambda shape, g: (0.9 * g, jnp.full(shape, jnp.sum(g))))
    assert mpc.jacobian_mode(s, 82, reverse_only) == "reverse"
    assert mpc.jacobian_mode(s, 82, lambda x, u: 0.9 * x + jnp.sum(u)) == "forward"
    with pytest.raises(ValueError, match=r"mpc\.jacobian='sideways'"):
        mpc.validate(_settings(jacobian="sideways"), CSTR)
