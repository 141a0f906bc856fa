import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import pinn_jax as pj
from pinn_jax import nets, ntk, residuals

DAE = pj.systems.get("electrochem")


def test_ntk_diagonal_matches_brute_force_jacobian():
    net = nets.ResMLP(width=5, depth=2, out=2, dtype=jnp.float64)
    sc = nets.make_scaling(DAE)
    params = net.init(jax.random.PRNGKey(3), jnp.zeros((1, 3)))
    rng = np.random.default_rng(0)
    b = residuals.Batch(jnp.asarray(rng.uniform(0.01, 1, (7, 1))),
                        jnp.asarray(rng.uniform(273, 343, (7, 1))),
                        jnp.asarray(rng.uniform(0, 500, 7)))
    # the coupled DAE residual (no Newton solve for z inside: the same terms, a far smaller
    # program to differentiate twice)
    res_fn = lambda p, bb: residuals.residuals(net, p, sc, DAE, bb,  # noqa: E731
                                               dae_residual="coupled")
    diag = ntk.ntk_diagonals(res_fn, params, b)
    flat, unravel = ravel_pytree(params)
    for k in ("res_y1", "alg_y2"):
        # brute force: forward-mode Jacobian of the whole residual vector, K = J J^T
        jac = jax.jit(jax.jacfwd(lambda th, k=k: res_fn(unravel(th), b)[k]))(flat)
        kernel = jac @ jac.T
        np.testing.assert_allclose(diag[k], np.diag(kernel), rtol=1e-9)
    tr = ntk.ntk_traces(res_fn, params, b)
    w = ntk.weights_from_traces(tr)
    total = float(tr["res_y1"] + tr["alg_y2"])
    assert float(w["res_y1"]) == pytest.approx(total / float(tr["res_y1"]))
    assert float(w["alg_y2"]) == pytest.approx(total / float(tr["alg_y2"]))


def test_weights_and_moving_average():
    w = ntk.weights_from_traces({"a": jnp.array(1.0), "b": jnp.array(3.0), "c": jnp.array(0.0)})
    assert float(w["a"]) == 4.0 and float(w["b"]) == pytest.approx(4 / 3) and float(w["c"]) == 0
    m = ntk.ema_update({"a": 1.0}, {"a": 3.0}, 0.75)
    assert float(m["a"]) == 1.5
    with pytest.raises(ValueError, match="decay"):
        ntk.ema_update({"a": 1.0}, {"a": 3.0}, 1.0)
