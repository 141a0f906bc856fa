import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import nets, sparsity


def _banded(n: int):
    """A tridiagonal-plus-far-diagonal right-hand side (like a column's stages and holdups)."""
    def f(x):
        left = jnp.concatenate([jnp.zeros(1), x[:-1]])
        right = jnp.concatenate([x[1:], jnp.zeros(1)])
        far = jnp.concatenate([x[n // 2:], jnp.zeros(n // 2)])
        return -3.0 * x + jnp.tanh(left) + 0.5 * right ** 2 + 0.1 * far
    return f


def test_pattern_colours_and_jacobians_match_jacfwd():
    n = 12
    f = _banded(n)
    jac = jax.jacfwd(f)
    lo, hi = -np.ones(n), np.ones(n)
    pattern = sparsity.pattern_of(lambda x, u: jac(jnp.asarray(x)), lo, hi, np.zeros(1),
                                  np.ones(1), np.zeros(n), np.zeros(1))
    assert pattern.sum() == 3 * n - 2 + n // 2
    colors = sparsity.column_colors(pattern)
    assert colors.max() + 1 <= n // 2  # fewer tangents than n
    for j in range(n):  # no row sees two columns of one colour
        for k in range(j + 1, n):
            if colors[j] == colors[k]:
                assert not np.any(pattern[:, j] & pattern[:, k])
    x = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, n))
    full = jac(x)
    np.testing.assert_allclose(sparsity.sparse_jacobian(f, x, pattern), full, rtol=1e-14)
    offsets = sparsity.offsets_of(pattern)
    assert offsets == (-1, 0, 1, n // 2)
    band = sparsity.band_values(f, x, pattern)
    np.testing.assert_allclose(sparsity.band_dense(band, pattern), full, rtol=1e-14)
    v = jnp.asarray(np.random.default_rng(1).normal(size=n))
    np.testing.assert_allclose(sparsity.band_matvec(band, offsets, v), full @ v, rtol=1e-12)
    # the banded phi_1 action is the dense one
    np.testing.assert_allclose(nets.phi1_action(0.5 * band, v, offsets, pattern),
                               nets.phi1_action(0.5 * full, v), rtol=1e-12)
