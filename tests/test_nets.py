import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import nets

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def _tiny(system, ansatz="plain"):
    net = nets.make_module(system.n_diff, system.n_alg, ansatz, 8, 3, "tanh", jnp.float64)
    sc = nets.make_scaling(system, None, ansatz)
    params = nets.init_module(net, sc, jax.random.PRNGKey(0))
    return net, sc, params


def test_resmlp_shapes_and_skip_connections():
    net = nets.ResMLP(width=8, depth=3, out=2, dtype=jnp.float64)
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 5)))
    assert net.apply(params, jnp.zeros((7, 5))).shape == (7, 2)
    assert len(params["params"]) == 4  # 3 hidden + output
    # the residual layers add to their input: zeroing a residual layer's weights leaves h as is
    p = jax.tree_util.tree_map(lambda a: a, params)
    p["params"]["Dense_1"]["kernel"] = jnp.zeros_like(p["params"]["Dense_1"]["kernel"])
    p["params"]["Dense_1"]["bias"] = jnp.zeros_like(p["params"]["Dense_1"]["bias"])
    p["params"]["Dense_2"]["kernel"] = jnp.zeros_like(p["params"]["Dense_2"]["kernel"])
    p["params"]["Dense_2"]["bias"] = jnp.zeros_like(p["params"]["Dense_2"]["bias"])
    h = jnp.tanh(jnp.zeros((1, 5)) @ p["params"]["Dense_0"]["kernel"] + p["params"]["Dense_0"]["bias"])
    out = h @ p["params"]["Dense_3"]["kernel"] + p["params"]["Dense_3"]["bias"]
    np.testing.assert_allclose(net.apply(p, jnp.zeros((1, 5))), out, rtol=1e-12)


def test_input_scaling_maps_box_to_unit_cube():
    sc = nets.make_scaling(CSTR)
    z_lo = nets.network_input(sc, jnp.asarray(CSTR.x_lo)[None], jnp.asarray(CSTR.u_lo)[None],
                              jnp.zeros(1))
    z_hi = nets.network_input(sc, jnp.asarray(CSTR.x_hi)[None], jnp.asarray(CSTR.u_hi)[None],
                              jnp.full(1, CSTR.t_max))
    np.testing.assert_allclose(z_lo, -1.0)
    np.testing.assert_allclose(z_hi, 1.0)
    # the DAE network sees y1, T, t only
    assert nets.make_scaling(DAE).in_lo.shape == (3,)


@pytest.mark.parametrize("system,ansatz", [(CSTR, "plain"), (CSTR, "exponential"), (DAE, "plain"),
                                        (DAE, "guided"), (DAE, "manifold")])
def test_hard_initial_condition(system, ansatz):
    net, sc, params = _tiny(system, ansatz)
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(system.x_lo, system.x_hi, (5, system.nx))[:, : system.n_diff])
    u = jnp.asarray(rng.uniform(system.u_lo, system.u_hi, (5, system.nu)))
    out = nets.apply_pinn(net, params, sc, x, u, jnp.zeros(5), system)
    np.testing.assert_array_equal(out[:, : system.n_diff], x)
    later = nets.apply_pinn(net, params, sc, x, u, jnp.full(5, system.dt), system)
    assert np.all(np.abs(np.asarray(later[:, : system.n_diff] - x)) > 0)


def test_exponential_prior_is_exact_for_a_linear_system():
    # at the steady state f = 0; nearby the CSTR is nearly linear, so the prior alone is a good
    # one-step model whose error shrinks quadratically with the displacement
    x0 = jnp.asarray(CSTR.x_nominal)
    sc = nets.make_scaling(CSTR, None, "exponential")
    errs = []
    for d in (2e-3, 1e-3):
        xk = x0 * (1 + d)
        prior = nets.exponential_euler(CSTR, sc, xk[None], jnp.asarray(CSTR.u_nominal)[None],
                                       jnp.array([0.6]))[0]
        true = pj.reference.simulate(CSTR, xk, CSTR.u_nominal, 0.6)
        errs.append(float(jnp.max(jnp.abs(xk + prior - true) / x0)))
    assert errs[0] < 5e-2
    assert errs[1] < errs[0] / 3


def test_exponential_prior_is_finite_over_the_box():
    sc = nets.make_scaling(CSTR, None, "exponential")
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.uniform(CSTR.x_lo, CSTR.x_hi, (2000, 2)), jnp.float32)
    u = jnp.asarray(rng.uniform(CSTR.u_lo, CSTR.u_hi, (2000, 2)), jnp.float32)
    t = jnp.asarray(rng.uniform(0, CSTR.t_max, 2000), jnp.float32)
    v, dv = jax.jvp(lambda t: nets.exponential_euler(CSTR, sc, x, u, t), (t,), (jnp.ones_like(t),))
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(dv))


def test_guided_and_manifold_algebraic_states():
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.uniform(0.05, 0.95, (4, 1)))
    u = jnp.asarray(rng.uniform(280, 340, (4, 1)))
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    # guided: with a zero correction the algebraic state is the closed-form guess at x(t)
    net, sc, params = _tiny(DAE, "guided")
    zero = jax.tree_util.tree_map(jnp.zeros_like, params)
    out = nets.apply_pinn(net, zero, sc, x, u, jnp.full(4, 250.0), DAE)
    guess = jax.vmap(lambda a, b: DAE.z_guess(a, None, b, p))(out[:, :1], u)
    np.testing.assert_allclose(out[:, 1:], guess, rtol=1e-12)
    # manifold: the algebraic head depends on t only through x(t)
    net, sc, params = _tiny(DAE, "manifold")
    a = nets.apply_pinn(net, params, sc, x, u, jnp.full(4, 100.0), DAE)
    z_head = net.apply(params, 2.0 * (jnp.concatenate([a[:, :1], u], -1) - sc.in_lo[:-1])
                       / (sc.in_hi[:-1] - sc.in_lo[:-1]) - 1.0, method=nets.SplitNet.alg)
    np.testing.assert_allclose(a[:, 1:], sc.out_center[1] + sc.out_scale[1] * z_head, rtol=1e-12)


def test_bad_scaling_settings():
    with pytest.raises(ValueError, match="ansatz"):
        nets.make_scaling(CSTR, None, "quadratic")
    with pytest.raises(ValueError, match="needs an ODE"):
        nets.make_scaling(DAE, None, "exponential")
    with pytest.raises(ValueError, match="out_scale"):
        nets.make_scaling(CSTR, [1.0, -2.0])


def test_phi1_action_matches_the_dense_exponential_and_stays_finite_when_stiff():
    rng = np.random.default_rng(4)
    n = 20
    a = jnp.asarray(rng.normal(size=(n, n)) * 2.0 - 6.0 * np.eye(n))  # ||A||_1 about 40
    b = jnp.asarray(rng.normal(size=n))
    aug = jnp.zeros((n + 1, n + 1)).at[:n, :n].set(a).at[:n, n].set(b)
    dense = jax.scipy.linalg.expm(aug)[:n, n]
    np.testing.assert_allclose(nets.phi1_action(a, b), dense, rtol=1e-9, atol=1e-12)
    # reverse mode through the masked iterations, against central differences
    g = jax.grad(lambda m: jnp.sum(nets.phi1_action(m, b) ** 2))(a)
    e = jnp.zeros_like(a).at[2, 3].set(1e-6)
    fd = (jnp.sum(nets.phi1_action(a + e, b) ** 2) - jnp.sum(nets.phi1_action(a - e, b) ** 2)) / 2e-6
    np.testing.assert_allclose(g[2, 3], fd, rtol=1e-6)
    # far beyond the Taylor range the implicit steps settle the stiff modes at -A^-1 b
    stiff = -1e5 * jnp.eye(n) + a
    out = nets.phi1_action(stiff, b)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, -jnp.linalg.solve(stiff, b), rtol=1e-3)
