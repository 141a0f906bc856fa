import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax.systems import cstr, electrochem


def test_get_returns_same_object_and_lists_names():
    assert pj.systems.get("cstr") is pj.systems.get("cstr")
    assert {"cstr", "electrochem"} <= set(pj.systems.names())
    with pytest.raises(ValueError, match=r"'reactor'.*cstr, electrochem"):
        pj.systems.get("reactor")
    with pytest.raises(ValueError, match="unknown system"):
        pj.systems.get(["cstr"])


def test_cstr_fields_match_tables():
    s = pj.systems.get("cstr")
    assert s.state_names == ("CA", "T") and s.input_names == ("Fc", "F")
    assert s.n_diff == 2 and not s.is_dae and s.nx == 2 and s.nu == 2
    np.testing.assert_array_equal(s.x_lo, [0.01, 330.0])
    np.testing.assert_array_equal(s.x_hi, [0.9, 450.0])
    np.testing.assert_array_equal(s.u_lo, [12.0, 0.5])
    np.testing.assert_array_equal(s.u_hi, [18.0, 1.5])
    np.testing.assert_array_equal(s.du_max, [1.2, 0.2])
    np.testing.assert_array_equal(s.noise_std, [2.64e-4, 3.93e-1])
    assert (s.dt, s.t_max, s.time_unit) == (0.6, 0.8, "min")
    np.testing.assert_array_equal(s.u_nominal, [15.0, 1.0])


def test_cstr_nominal_is_exact_steady_state():
    s = pj.systems.get("cstr")
    p = {k: jnp.float64(v) for k, v in s.params.items()}
    res = s.f(jnp.asarray(s.x_nominal), jnp.zeros(0), jnp.asarray(s.u_nominal), p)
    assert np.all(np.abs(np.asarray(res)) < 1e-10)
    # the paper's rounded point is close but not stationary
    np.testing.assert_allclose(s.x_nominal, [0.265, 393.954], rtol=3e-3)
    res_paper = s.f(jnp.array([0.265, 393.954]), jnp.zeros(0), jnp.asarray(s.u_nominal), p)
    assert np.max(np.abs(np.asarray(res_paper))) > 1e-4


def test_steady_state_reports_non_convergence():
    with pytest.raises(RuntimeError, match="did not converge"):
        cstr.steady_state((15.0, 1.0), (0.265, 393.954), iters=0)


def test_electrochem_fields_and_nominal():
    s = pj.systems.get("electrochem")
    assert s.state_names == ("y1", "y2") and s.input_names == ("T",)
    assert s.n_diff == 1 and s.n_alg == 1 and s.is_dae
    assert s.params["i02"] == 1e-8
    np.testing.assert_array_equal(s.x_lo, [0.01, 0.3])
    np.testing.assert_array_equal(s.x_hi, [1.0, 0.54])
    np.testing.assert_array_equal(s.u_lo, [273.0])
    np.testing.assert_array_equal(s.u_hi, [343.0])
    np.testing.assert_array_equal(s.du_max, [10.0])
    assert (s.dt, s.t_max, s.time_unit) == (500.0, 500.0, "s")
    p = {k: jnp.float64(v) for k, v in s.params.items()}
    x, z = s.split(jnp.asarray(s.x_nominal))
    assert abs(float(s.g(x, z, jnp.asarray(s.u_nominal), p)[0])) < 1e-9
    assert s.x_nominal[0] == 0.05


def test_electrochem_guess_is_close():
    s = pj.systems.get("electrochem")
    p = {k: jnp.float64(v) for k, v in s.params.items()}
    for y1 in (0.01, 0.5, 0.9, 1.0):
        for temp in (273.0, 343.0):
            guess = electrochem.y2_guess(jnp.array([y1]), None, jnp.array([temp]), p)
            z = pj.reference.consistent(s, jnp.array([y1, 0.4]), jnp.array([temp]))[1]
            assert np.isfinite(float(guess[0]))
            assert abs(float(guess[0]) - float(z)) < 0.05


def test_system_validates_fields():
    s = pj.systems.get("cstr")
    kwargs = {f: getattr(s, f) for f in s.__dataclass_fields__}
    bad = dict(kwargs, x_lo=(0.01, 500.0))
    with pytest.raises(ValueError, match="x_lo"):
        pj.System(**bad)
    bad = dict(kwargs, du_max=(1.2,))
    with pytest.raises(ValueError, match=r"du_max.*shape \(2,\)"):
        pj.System(**bad)
    bad = dict(kwargs, noise_std=(-1.0, 0.1))
    with pytest.raises(ValueError, match="noise_std"):
        pj.System(**bad)
    bad = dict(kwargs, dt=1.0)
    with pytest.raises(ValueError, match="t_max"):
        pj.System(**bad)


def test_system_arrays_are_read_only():
    s = pj.systems.get("cstr")
    with pytest.raises(ValueError):
        s.x_lo[0] = 5.0


def test_system_is_static_jit_argument():
    s = pj.systems.get("cstr")
    f = jax.jit(lambda system, x: system.f(x, jnp.zeros(0), jnp.asarray(system.u_nominal),
                                     {k: jnp.float64(v) for k, v in system.params.items()}),
                static_argnums=0)
    assert f(s, jnp.asarray(s.x_nominal)).shape == (2,)
