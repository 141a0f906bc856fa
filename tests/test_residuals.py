import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import nets, residuals

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def _setup(sys):
    net = nets.ResMLP(width=8, depth=2, out=sys.nx, dtype=jnp.float64)
    sc = nets.make_scaling(sys)
    params = net.init(jax.random.PRNGKey(1), jnp.zeros((1, len(sc.in_lo))))
    rng = np.random.default_rng(0)
    b = residuals.Batch(
        jnp.asarray(rng.uniform(sys.x_lo, sys.x_hi, (6, sys.nx))[:, : sys.n_diff]),
        jnp.asarray(rng.uniform(sys.u_lo, sys.u_hi, (6, sys.nu))),
        jnp.asarray(rng.uniform(0, sys.t_max, 6)))
    return net, sc, params, b


def test_term_names():
    assert residuals.term_names(CSTR) == ("res_CA", "res_T")
    assert residuals.term_names(DAE) == ("res_y1", "alg_y2")


@pytest.mark.parametrize("sys", [CSTR, DAE])
def test_time_derivative_matches_finite_difference(sys):
    net, sc, params, b = _setup(sys)
    X, dX = residuals.predict_with_rate(net, params, sc, b, sys)
    h = 1e-6 * sys.t_max
    Xp = nets.apply_pinn(net, params, sc, b.x, b.u, b.t + h, sys)
    Xm = nets.apply_pinn(net, params, sc, b.x, b.u, b.t - h, sys)
    np.testing.assert_allclose(dX, (Xp - Xm) / (2 * h), rtol=1e-5, atol=1e-9)


def test_residual_definition_without_weighting():
    net, sc, params, b = _setup(CSTR)
    res = residuals.residuals(net, params, sc, CSTR, b, stiffness_weighting=False)
    X, dX = residuals.predict_with_rate(net, params, sc, b, CSTR)
    p = {k: jnp.float64(v) for k, v in CSTR.params.items()}
    f = jax.vmap(lambda x, u: CSTR.f(x, jnp.zeros(0), u, p))(X, b.u)
    expect = (dX - f) * CSTR.t_max / sc.out_scale
    np.testing.assert_allclose(res["res_CA"], expect[:, 0], rtol=1e-12)
    np.testing.assert_allclose(res["res_T"], expect[:, 1], rtol=1e-12)


def test_stiffness_weighting_shrinks_residuals_only_where_stiff():
    net, sc, params, b = _setup(CSTR)
    plain = residuals.residuals(net, params, sc, CSTR, b, stiffness_weighting=False)
    stiff = residuals.residuals(net, params, sc, CSTR, b, stiffness_weighting=True)
    ratio = np.asarray(stiff["res_T"] / plain["res_T"])
    assert np.all(ratio > 0) and np.all(ratio < 1)
    np.testing.assert_allclose(ratio, stiff["res_CA"] / plain["res_CA"], rtol=1e-10)


def test_dae_algebraic_residual_is_zero_on_the_true_manifold():
    # a network output equal to the consistent y2 gives alg residual ~0
    net, sc, params, b = _setup(DAE)
    X, _ = residuals.predict_with_rate(net, params, sc, b, DAE)
    X = X.at[:, 0].set(jnp.clip(X[:, 0], DAE.x_lo[0], DAE.x_hi[0]))  # the box the DAE is posed on
    z = jax.vmap(lambda x, u: pj.reference.consistent(DAE, jnp.array([x[0], 0.4]), u))(X[:, :1],
                                                                                        b.u)[:, 1]
    p = {k: jnp.float64(v) for k, v in DAE.params.items()}
    g = jax.vmap(lambda x, z, u: DAE.g(x, z, u, p))(X[:, :1], z[:, None], b.u)
    assert np.max(np.abs(g)) < 1e-9
    res = residuals.residuals(net, params, sc, DAE, b)
    assert np.all(np.isfinite(res["alg_y2"]))


def test_total_loss_needs_matching_keys():
    assert float(residuals.total_loss({"a": 2.0, "b": 3.0}, {"a": 1.0, "b": 10.0})) == 32.0
    with pytest.raises(ValueError, match="differ"):
        residuals.total_loss({"a": 1.0}, {"b": 1.0})
