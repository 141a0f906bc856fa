"""examples/cascade: the CSTR cascades of 8, 10 and 20 states as user plants (steady at their
nominal points, inside their boxes, a banded Jacobian) and the size rule they meet."""

import os
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import nets, sparsity, training

HERE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples",
                    "cascade")


@pytest.fixture(scope="module")
def cascade(request):
    sys.path.insert(0, HERE)
    request.addfinalizer(lambda: sys.path.remove(HERE))
    import cascade

    return cascade


@pytest.mark.parametrize("name, nx", [("cascade8", 8), ("cascade20", 20)])
def test_each_cascade_is_steady_at_its_nominal_point_inside_its_box(cascade, name, nx):
    system = pj.systems.get(f"cascade:{name}")
    assert system.nx == nx and system.nu == 2 and system.name == name
    x = np.asarray(system.x_nominal)
    p = {k: jnp.asarray(v) for k, v in system.params.items()}
    rate = system.f(jnp.asarray(x), jnp.zeros(0), jnp.asarray(system.u_nominal), p)
    assert float(jnp.max(jnp.abs(rate))) < 1e-8
    assert np.all(system.x_lo < x) and np.all(x < system.x_hi)
    n = nx // 2  # the outlet converts more than the first tank, and is hotter than the feed
    assert x[n - 1] < x[0] and x[nx - 1] > system.params["Tf"]
    # each tank sees itself, the tank before it and its other state: 4 diagonals
    assert sparsity.offsets_of(nets.rhs_pattern(system)) == (-n, -1, 0, n)


def test_the_size_rule_puts_20_states_on_the_large_recipe_and_8_on_the_small(cascade):
    big, small = training.size_defaults(20), training.size_defaults(8)
    assert big["net.ansatz"] == "exponential" and big["gauss_newton.linalg"] == "matrix_free"
    assert small["net.ansatz"] == "plain" and small["gauss_newton.linalg"] == "auto"


def test_a_steady_state_under_other_inputs_moves_the_outlet_the_right_way(cascade):
    hot = cascade.steady_state((100.0, 335.0), 4)
    cold = cascade.steady_state((100.0, 325.0), 4)
    assert hot[3] < cold[3] and hot[7] > cold[7]  # a warmer coolant converts more
