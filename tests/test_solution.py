"""The differentiable MPC solution map (mpc.make_solution): implicit-function derivatives
against central finite differences, on a tiny nonlinear system and on the shipped CSTR model;
held decisions, vmap, and bad tunables."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, mpc

A = jnp.array([[0.9, 0.1], [0.0, 0.8]])
B = jnp.array([[0.1], [0.3]])


def tiny(x, u):
    return A @ x + B @ u + 0.05 * jnp.tanh(x)


def _tiny_settings(**kw):
    base = dict(P=8, M=3, alpha=(1.0, 0.5), beta=(0.2,), u_lo=(-1.0,), u_hi=(1.0,),
                du_max=(0.4,), solver="gn", tol=1e-12, maxiter=200, multistart="on_bounds",
                polish=3, starts=5)
    return mpc.MPCSettings(**{**base, **kw})


def _fd(f, z, h):
    """Central differences of f (flat output) along each entry of z: (out, z.size)."""
    z = jnp.asarray(z, jnp.float64)
    cols = []
    for i in range(z.size):
        e = jnp.zeros(z.size).at[i].set(h).reshape(z.shape)
        cols.append((f(z + e) - f(z - e)) / (2 * h))
    return jnp.stack(cols, axis=-1)


def _held(s, solve_d, *args):
    d = solve_d(*args)
    return np.asarray((d <= -1.0 + 1e-12) | (d >= 1.0 - 1e-12))


def _close(a, b, rtol=1e-4):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


def _check_instance(solve, s, x, up, xr, dist, p, h) -> bool:
    """jacfwd and jacrev of U* against central differences in every argument and weight;
    False (not checked) when the active set changes within the step."""
    Uw = jnp.broadcast_to(up, (s.M, 1))

    def dec(xr_):
        U = solve(x, up, xr_, dist, Uw, p)
        return mpc.inputs_to_decision(U, up, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                                      jnp.asarray(s.du_max))

    # an instance whose active set changes within the step is not differentiable there
    if not (np.array_equal(_held(s, dec, xr + h), _held(s, dec, xr - h))
            and np.array_equal(_held(s, dec, xr), _held(s, dec, xr + h))):
        return False
    wrt = {
        "x": lambda z: solve(z, up, xr, dist, Uw, p).ravel(),
        "x_ref": lambda z: solve(x, up, z, dist, Uw, p).ravel(),
        "dist": lambda z: solve(x, up, xr, z, Uw, p).ravel(),
        "alpha": lambda z: solve(x, up, xr, dist, Uw, {**p, "alpha": z}).ravel(),
        "beta": lambda z: solve(x, up, xr, dist, Uw, {**p, "beta": z}).ravel(),
    }
    at = {"x": x, "x_ref": xr, "dist": dist, "alpha": p["alpha"], "beta": p["beta"]}
    for name, f in wrt.items():
        fd = _fd(f, at[name], h)
        _close(jax.jacfwd(f)(at[name]), fd)
        _close(jax.jacrev(f)(at[name]), fd)
    return True


@pytest.mark.slow
def test_tiny_solution_map_matches_finite_differences():
    s = _tiny_settings()
    solve = mpc.make_solution(tiny, s)
    rng = np.random.default_rng(0)
    # h: the forward solve is exact to about 1e-9 in the decisions, so smaller steps give
    # finite differences noisier than 1e-4; the map is smooth, so h^2 = 1e-8 is negligible
    tested = 0
    for _ in range(6):
        x = jnp.asarray(rng.uniform(-0.5, 0.5, 2))
        up = jnp.asarray(rng.uniform(-0.5, 0.5, 1))
        xr = jnp.asarray(rng.uniform(-0.6, 0.6, 2))
        dist = jnp.asarray(rng.uniform(-0.05, 0.05, 2))
        p = {"alpha": jnp.asarray(rng.uniform(0.2, 2.0, 2)),
             "beta": jnp.asarray(rng.uniform(0.05, 1.0, 1))}
        tested += _check_instance(solve, s, x, up, xr, dist, p, 1e-4)
    assert tested >= 4


@pytest.mark.slow
def test_held_decisions_have_zero_derivative_and_vmap_works():
    # a far setpoint: the first move is at its limit (held), later ones free
    s = _tiny_settings()
    solve = mpc.make_solution(tiny, s)
    x, up = jnp.array([0.0, 0.0]), jnp.array([0.0])
    xr = jnp.array([2.0, 0.5])
    Uw = jnp.zeros((s.M, 1))

    def dec(xr_):
        U = solve(x, up, xr_, jnp.zeros(2), Uw)
        return mpc.inputs_to_decision(U, up, jnp.asarray(s.u_lo), jnp.asarray(s.u_hi),
                                      jnp.asarray(s.du_max)).ravel()

    d = dec(xr)
    assert d[0] == pytest.approx(1.0)
    Jd = jax.jacfwd(dec)(xr)
    np.testing.assert_array_equal(Jd[0], 0.0)
    _close(Jd, _fd(dec, xr, 1e-4))
    xs = jnp.stack([x, x + 0.1, x - 0.1])
    batched = jax.vmap(lambda x_: solve(x_, up, xr, jnp.zeros(2), Uw))(xs)
    for i in range(3):
        np.testing.assert_allclose(batched[i], solve(xs[i], up, xr, jnp.zeros(2), Uw),
                                   rtol=1e-10, atol=1e-12)
    grads = jax.vmap(jax.grad(lambda x_: jnp.sum(solve(x_, up, xr, jnp.zeros(2), Uw))))(xs)
    assert grads.shape == (3, 2) and np.all(np.isfinite(grads))


def test_forward_equals_the_mpc_step():
    s = _tiny_settings(tol=1e-3)
    solve = mpc.make_solution(tiny, s)
    step = mpc.make_step(tiny, s)
    x, up, xr = jnp.array([0.3, -0.2]), jnp.array([0.1]), jnp.array([0.5, 0.0])
    Uw = jnp.broadcast_to(up, (s.M, 1))
    out = step(x, up, xr, jnp.zeros(2), Uw)
    np.testing.assert_allclose(solve(x, up, xr, jnp.zeros(2), Uw), out.plan, rtol=1e-12)


def test_bad_tunables_are_rejected():
    solve = mpc.make_solution(tiny, _tiny_settings())
    args = (jnp.zeros(2), jnp.zeros(1), jnp.zeros(2), jnp.zeros(2), jnp.zeros((3, 1)))
    with pytest.raises(ValueError, match="gamma"):
        solve(*args, {"gamma": jnp.ones(1)})
    with pytest.raises(ValueError, match="alpha"):
        solve(*args, {"alpha": jnp.ones(3)})


def test_cstr_solution_map_matches_finite_differences():
    # the shipped CSTR model (float64 predictor), shipped weights, a tight tolerance, one
    # polished start
    from pinn_jax.cli import setup

    system = pj.systems.get("cstr")
    model = pj.load_pinn(os.path.join(os.path.dirname(__file__), "..", "pinn_jax", "models", "cstr"),
                         system=system, dtype=jnp.float64)
    exp = setup.experiment(setup.compose_case("cstr", []))
    s = exp.settings._replace(tol=1e-10, maxiter=300, multistart="on_bounds", polish=1)
    ctrl = closed_loop.pinn_controller(model)
    solve = mpc.make_solution(ctrl.predictor, s, ctrl.domain_fn)
    x, up = jnp.asarray(exp.x0), jnp.asarray(exp.u_prev)
    xr = jnp.zeros(system.nx).at[jnp.asarray(exp.tracked)].set(jnp.asarray(exp.setpoint[0]) * 1.02)
    Uw = jnp.broadcast_to(up, (s.M, system.nu))
    p = {"alpha": jnp.asarray(s.alpha), "beta": jnp.asarray(s.beta)}
    f_ref = lambda z: solve(x, up, z, jnp.zeros(system.nx), Uw, p).ravel()  # noqa: E731
    f_beta = lambda z: solve(x, up, xr, jnp.zeros(system.nx), Uw, {**p, "beta": z}).ravel()  # noqa: E731
    h_ref = 1e-4 * (system.x_hi - system.x_lo)
    fd_ref = jnp.stack([(f_ref(xr.at[i].add(h_ref[i])) - f_ref(xr.at[i].add(-h_ref[i])))
                        / (2 * h_ref[i]) for i in range(system.nx)], axis=-1)
    _close(jax.jacfwd(f_ref)(xr), fd_ref)
    hb = 1e-4 * float(np.max(np.asarray(p["beta"])))
    _close(jax.jacrev(f_beta)(p["beta"]), _fd(f_beta, p["beta"], hb))


def test_batch_solution_gradient_is_the_sum_of_the_single_gradients():
    # one start, a short horizon: the batched map's value and weight gradient, problem by problem
    s = _tiny_settings(tol=1e-10, P=4, M=2, polish=1, multistart="always")
    single = mpc.make_solution(tiny, s)
    batch = mpc.make_batch_solution(tiny, s)
    xs = jnp.array([[0.3, -0.2], [0.8, 0.4], [-0.5, 0.1]])
    up = jnp.array([[0.1], [0.9], [-0.3]])
    xr = jnp.array([[0.5, 0.0], [2.0, 0.0], [-0.2, 0.0]])
    Uw = jnp.broadcast_to(up[:, None, :], (3, s.M, 1))

    def f_batch(b):
        return jnp.sum(batch(xs, up, xr, jnp.zeros((3, 2)), Uw, {"beta": b}) ** 2)

    def f_single(b):
        return sum(jnp.sum(single(xs[i], up[i], xr[i], jnp.zeros(2), Uw[i], {"beta": b}) ** 2)
                   for i in range(3))

    b0 = jnp.asarray(s.beta)
    assert float(f_batch(b0)) == pytest.approx(float(f_single(b0)), rel=1e-10)
    np.testing.assert_allclose(jax.grad(f_batch)(b0), jax.grad(f_single)(b0), rtol=1e-8)


@pytest.mark.slow
def test_batch_solution_equals_the_single_map_in_value_and_derivative():
    # mpc.make_batch_solution (the batched forward of make_batch_step) on the tiny system:
    # the same decisions and the same implicit derivatives as make_solution, problem by problem
    s = _tiny_settings(tol=1e-10)
    single = mpc.make_solution(tiny, s)
    batch = mpc.make_batch_solution(tiny, s, capacity=2)
    xs = jnp.array([[0.3, -0.2], [0.8, 0.4], [-0.5, 0.1], [0.0, 0.0]])
    up = jnp.array([[0.1], [0.9], [-0.3], [0.0]])
    xr = jnp.array([[0.5, 0.0], [2.0, 0.0], [-0.2, 0.0], [0.1, 0.0]])
    dist = jnp.zeros((4, 2))
    Uw = jnp.broadcast_to(up[:, None, :], (4, s.M, 1))
    p = {"beta": jnp.asarray(s.beta)}
    vsingle = jax.vmap(single, in_axes=(0, 0, 0, 0, 0, None))
    np.testing.assert_allclose(batch(xs, up, xr, dist, Uw, p), vsingle(xs, up, xr, dist, Uw, p),
                               rtol=1e-9, atol=1e-12)
    gb = jax.grad(lambda b: jnp.sum(batch(xs, up, xr, dist, Uw, {"beta": b}) ** 2))(p["beta"])
    gs = jax.grad(lambda b: jnp.sum(vsingle(xs, up, xr, dist, Uw, {"beta": b}) ** 2))(p["beta"])
    np.testing.assert_allclose(gb, gs, rtol=1e-8)
    jb = jax.jacfwd(lambda x: jnp.sum(batch(x, up, xr, dist, Uw, p), axis=(1, 2)))(xs)
    js = jax.vmap(jax.grad(lambda x, u, r, d, w: jnp.sum(single(x, u, r, d, w, p))))(
        xs, up, xr, dist, Uw)
    np.testing.assert_allclose(jnp.einsum("iij->ij", jb), js, rtol=1e-8, atol=1e-12)


@pytest.mark.slow
def test_closed_loop_cost_equals_the_batch_and_its_gradient_matches_differences():
    # the differentiable closed loop (scenarios.make_closed_loop_cost) on the shipped CSTR
    # model: its cost is the batched loop's mean ISE, its gradient in beta and the offset
    # filter gain matches central differences
    from pinn_jax import scenarios
    from pinn_jax.cli import setup

    system = pj.systems.get("cstr")
    model = pj.load_pinn(os.path.join(os.path.dirname(__file__), "..", "pinn_jax", "models", "cstr"),
                         system=system, dtype=jnp.float64)
    exp = setup.experiment(setup.compose_case("cstr", ["closed_loop.steps=6"]))
    ctrl = closed_loop.pinn_controller(model)
    s = exp.settings._replace(tol=1e-9, maxiter=200)
    plant = closed_loop.true_integrator("rk4", 4 * exp.rk4_substeps)
    cost = scenarios.make_closed_loop_cost(system, ctrl.predictor, s, exp.tracked, plant, ctrl.domain_fn)
    scen = scenarios.from_seeds(system, exp.x0, exp.u_prev, exp.setpoint, [0, 1])
    args = tuple(jnp.asarray(a) for a in (scen.x0, scen.u_prev, scen.setpoint, scen.noise))
    params = {"beta": jnp.asarray(s.beta), "offset_filter": jnp.asarray(s.offset_filter)}
    batch = scenarios.run_batch(system, ctrl, s, scen, tracked=exp.tracked, plant=plant, progress=False)
    assert float(cost(params, *args)) == pytest.approx(np.mean(batch["summary"]["ise"]),
                                                       rel=1e-6)
    g = jax.grad(cost)(params, *args)
    hb = 1e-4 * float(params["beta"][0])
    eb = jnp.zeros(2).at[0].set(hb)
    fd_b = (cost({**params, "beta": params["beta"] + eb}, *args)
            - cost({**params, "beta": params["beta"] - eb}, *args)) / (2 * hb)
    fd_l = (cost({**params, "offset_filter": params["offset_filter"] + 1e-4}, *args)
            - cost({**params, "offset_filter": params["offset_filter"] - 1e-4}, *args)) / 2e-4
    assert float(g["beta"][0]) == pytest.approx(float(fd_b), rel=1e-3)
    assert float(g["offset_filter"]) == pytest.approx(float(fd_l), rel=1e-3)
