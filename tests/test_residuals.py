from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import pinn_jax as pj
from pinn_jax import nets, residuals

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def _setup(system):
    net = nets.ResMLP(width=8, depth=2, out=system.nx, dtype=jnp.float64)
    sc = nets.make_scaling(system)
    params = net.init(jax.random.PRNGKey(1), jnp.zeros((1, len(sc.in_lo))))
    rng = np.random.default_rng(0)
    b = residuals.Batch(
        jnp.asarray(rng.uniform(system.x_lo, system.x_hi, (6, system.nx))[:, : system.n_diff]),
        jnp.asarray(rng.uniform(system.u_lo, system.u_hi, (6, system.nu))),
        jnp.asarray(rng.uniform(0, system.t_max, 6)))
    return net, sc, params, b


def test_term_names():
    assert residuals.term_names(CSTR) == ("res_CA", "res_T")
    assert residuals.term_names(DAE) == ("res_y1", "alg_y2")


@pytest.mark.parametrize("system", [CSTR, DAE])
def test_time_derivative_matches_finite_difference(system):
    net, sc, params, b = _setup(system)
    X, dX = residuals.predict_with_rate(net, params, sc, b, system)
    h = 1e-6 * system.t_max
    Xp = nets.apply_pinn(net, params, sc, b.x, b.u, b.t + h, system)
    Xm = nets.apply_pinn(net, params, sc, b.x, b.u, b.t - h, system)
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


class _OnTheManifold(nn.Module):
    """A stand-in network for the DAE: no differential change, and the algebraic output that
    puts X = (x_k, z*(x_k, u) + offset) with z* the consistent y2 of ``reference``."""

    scaling: nets.Scaling
    offset: float = 0.0
    dtype: Any = jnp.float64

    @nn.compact
    def __call__(self, v):
        sc, nd = self.scaling, self.scaling.n_diff
        phys = sc.in_lo + 0.5 * (v + 1.0) * (sc.in_hi - sc.in_lo)
        x, u = phys[:, :nd], phys[:, nd:-1]
        p = pj.reference.params(DAE)
        z = jax.vmap(lambda a, b: pj.reference.solve_algebraic(DAE, a, b, p))(x, u)
        alg = (z + self.offset - sc.out_center[nd:]) / sc.out_scale[nd:]
        return jnp.concatenate([jnp.zeros_like(x), alg], axis=-1)


def test_dae_algebraic_residual_is_zero_on_the_true_manifold():
    _, sc, _, b = _setup(DAE)
    on = residuals.residuals(_OnTheManifold(sc), {}, sc, DAE, b)["alg_y2"]
    assert np.max(np.abs(np.asarray(on))) < 1e-9
    # 0.1 mV off the manifold: the residual is that error in units of the y2 half-range
    delta = 1e-4
    off = residuals.residuals(_OnTheManifold(sc, offset=delta), {}, sc, DAE, b)["alg_y2"]
    np.testing.assert_allclose(np.abs(np.asarray(off)), delta / sc.out_scale[1], rtol=1e-2)


def test_total_loss_needs_matching_keys():
    assert float(residuals.total_loss({"a": 2.0, "b": 3.0}, {"a": 1.0, "b": 10.0})) == 32.0
    with pytest.raises(ValueError, match="differ"):
        residuals.total_loss({"a": 1.0}, {"b": 1.0})


def test_start_state_stiffness_weight_makes_the_jacobian_the_residuals_own():
    """With the weight at the start state the residual's parameter Jacobian (what the
    Gauss-Newton stage forms) is its true derivative; at the prediction it is not."""
    net, sc, params, b = _setup(CSTR)
    flat, unravel = ravel_pytree(params)
    v = jnp.asarray(np.random.default_rng(3).normal(size=flat.shape))
    gaps = {}
    for mode in ("start", "prediction"):
        def r(th, mode=mode):
            res = residuals.residuals(net, unravel(th), sc, CSTR, b, mode)
            return jnp.concatenate([res[k] for k in residuals.term_names(CSTR)])

        jvp = jax.jvp(r, (flat,), (v,))[1]
        eps = 1e-6
        fd = (r(flat + eps * v) - r(flat - eps * v)) / (2 * eps)
        gaps[mode] = float(jnp.max(jnp.abs(jvp - fd)) / jnp.max(jnp.abs(fd)))
    assert gaps["start"] <= 1e-6, gaps
    assert gaps["prediction"] >= 1e-4, gaps


def test_a_precomputed_prior_gives_the_residuals_of_the_inline_one():
    sc = nets.make_scaling(CSTR, None, "exponential")
    net = nets.ResMLP(width=8, depth=2, out=CSTR.nx, dtype=jnp.float64)
    params = nets.init_module(net, sc, jax.random.PRNGKey(2))
    params = jax.tree_util.tree_map(lambda p: p + 0.1, params)  # a nonzero network output
    _, _, _, b = _setup(CSTR)
    pre = residuals.with_prior(CSTR, sc, b)
    assert pre.prior.shape == b.x.shape and pre.prior_rate.shape == b.x.shape
    inline = residuals.residuals(net, params, sc, CSTR, b, "start")
    stored = residuals.residuals(net, params, sc, CSTR, pre, "start")
    for k in inline:
        np.testing.assert_allclose(stored[k], inline[k], rtol=1e-10, atol=1e-14)
    assert residuals.with_prior(CSTR, nets.make_scaling(CSTR), b) is b  # plain ansatz: none
