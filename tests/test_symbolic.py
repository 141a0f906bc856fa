"""pinn_jax.symbolic: JAX functions converted to CasADi functions through their jaxprs."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import pinn_jax as pj
from pinn_jax.symbolic import UnsupportedOperation, supported_primitives, to_casadi
from pinn_jax.systems import electrochem

casadi = pytest.importorskip("casadi")

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")
N_POINTS = 50


def _box_points(system, n=N_POINTS, seed=0):
    """n random (x, z, u) rows in the system's box: arrays (n, n_diff), (n, n_alg), (n, nu)."""
    rng = np.random.default_rng(seed)
    xz = rng.uniform(system.x_lo, system.x_hi, size=(n, system.n_diff + system.n_alg))
    u = rng.uniform(system.u_lo, system.u_hi, size=(n, system.nu))
    return xz[:, :system.n_diff], xz[:, system.n_diff:], u


def _casadi_at(F, *args):
    """F evaluated at n points: each arg (n, len_i) -> (n, m) through F.map."""
    n = args[0].shape[0]
    return np.asarray(F.map(n)(*[a.T for a in args])).T


def _jax_at(fn, *args):
    """fn evaluated at n points (jit of vmap: op-by-op dispatch of each test function is slow)."""
    return np.asarray(jax.jit(jax.vmap(fn))(*args))


def _jax_jacobian(fn, *args, argnums=0):
    return np.asarray(jax.jit(jax.jacfwd(fn, argnums=argnums))(*args))


def _jacobian(F, i=0):
    """casadi.Function of the Jacobian of F's output with respect to its input i."""
    ins = [casadi.SX.sym(f"a{k}", F.size1_in(k)) for k in range(F.n_in())]
    return casadi.Function("J", ins, [casadi.jacobian(F(*ins), ins[i])])


SHIPPED = [
    ("cstr-f", CSTR, CSTR.f),
    ("electrochem-f", DAE, DAE.f),
    ("electrochem-g", DAE, DAE.g),
    ("electrochem-y2_guess", DAE, electrochem.y2_guess),
]


@pytest.mark.parametrize("system,fn", [s[1:] for s in SHIPPED], ids=[s[0] for s in SHIPPED])
@pytest.mark.parametrize("param_kind", ["float", "jnp"])
def test_shipped_functions_match_jax(system, fn, param_kind):
    p = (dict(system.params) if param_kind == "float"
         else {k: jnp.float64(v) for k, v in system.params.items()})
    F = to_casadi(lambda x, z, u: fn(x, z, u, p), (system.n_diff, system.n_alg, system.nu), "model")
    assert F.n_in() == 3 and F.size1_in(1) == system.n_alg
    x, z, u = _box_points(system)
    want = _jax_at(lambda x, z, u: fn(x, z, u, p), x, z, u)
    got = _casadi_at(F, x, z, u)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)


@pytest.mark.parametrize("system,fn", [s[1:] for s in SHIPPED[:3]], ids=[s[0] for s in SHIPPED[:3]])
def test_shipped_jacobians_match_jacfwd(system, fn):
    p = system.params
    F = to_casadi(lambda x, z, u: fn(x, z, u, p), (system.n_diff, system.n_alg, system.nu))
    x0 = np.asarray(system.x_nominal, float)
    x, z, u = x0[:system.n_diff], x0[system.n_diff:], np.asarray(system.u_nominal, float)
    for i in range(3):
        if F.size1_in(i) == 0:
            continue
        want = _jax_jacobian(lambda *a: fn(*a, p), x, z, u, argnums=i)
        got = np.asarray(_jacobian(F, i)(x, z, u))
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-300)


M = jnp.array([[1.0, -2.0, 0.0, 0.5], [0.0, 3.0, 1.0, -1.0]])


def _mixed(x):
    """(9,) from x (4,): where / comparisons / maximum / clip / slicing / sum / matvec / logic."""
    a = jnp.where(x[0] > x[1], x[2] ** 2, -x[3])
    b = jnp.where((x[0] >= 0.0) & ~(x[1] == x[2]) | (x[3] < -0.9), jnp.exp(x[1]), jnp.sin(x[0]))
    mid = x[1:3]
    y = M @ x
    return jnp.concatenate([
        jnp.stack([a, b, jnp.sum(mid * x[2:]), jnp.max(x) - jnp.min(x)]),
        jnp.maximum(mid, 0.1) + jnp.clip(x[::2], -0.5, 0.5),
        y + x[np.array([3, 0])],
        jnp.atleast_1d(jnp.dot(x, x) / (1.0 + jnp.abs(x[3]))),
    ])


def test_jnp_constructs_match_jax_values_and_jacobian():
    F = to_casadi(_mixed, (4,), "mixed")
    xs = np.random.default_rng(3).uniform(-1.0, 1.0, size=(N_POINTS, 4))
    np.testing.assert_allclose(_casadi_at(F, xs), _jax_at(_mixed, xs), rtol=1e-12, atol=1e-15)
    x0 = np.array([0.3, -0.7, 0.2, 0.9])
    np.testing.assert_allclose(np.asarray(_jacobian(F)(x0)), _jax_jacobian(_mixed, x0),
                               rtol=1e-12, atol=1e-15)


def _elementwise(x):
    """(4,) from x (4,) in [0.1, 0.9]: one of each transcendental primitive."""
    return (jnp.sqrt(x) + lax.rsqrt(x) + jnp.cbrt(x - 0.5) + jnp.exp2(x) + jnp.log1p(x) + jnp.expm1(x)
            + jnp.tanh(x) + jnp.sinh(x) + jnp.cosh(x) + jnp.arcsinh(x) + jnp.arccosh(1.0 + x)
            + jnp.arctanh(x) + jnp.tan(x) + jnp.arcsin(x) + jnp.arccos(x) + jnp.arctan(x)
            + jnp.arctan2(x, x[::-1]) + jax.nn.sigmoid(x) + jax.scipy.special.erf(x) + jnp.square(x)
            + x ** 3 + x ** -2 + x ** 1.5 + jnp.sign(x - 0.5) * jnp.floor(3 * x) + jnp.ceil(3 * x)
            + jnp.mod(x, 0.3) + jax.nn.softplus(x) + jnp.logaddexp(x, 2 * x) + lax.stop_gradient(0 * x))


def test_elementwise_primitives_match_jax():
    F = to_casadi(_elementwise, (4,))
    xs = np.random.default_rng(4).uniform(0.1, 0.9, size=(N_POINTS, 4))
    np.testing.assert_allclose(_casadi_at(F, xs), _jax_at(_elementwise, xs), rtol=1e-12)
    x0, v = np.array([0.15, 0.35, 0.55, 0.75]), np.array([1.0, -0.5, 0.25, 2.0])
    want = np.asarray(jax.jit(lambda x, v: jax.jvp(_elementwise, (x,), (v,))[1])(x0, v))
    np.testing.assert_allclose(np.asarray(_jacobian(F)(x0)) @ v, want, rtol=1e-10)


def _structural(x):
    """(16,) from x (6,): reshape / transpose / matmul / scatter / pad / dynamic slices / captured consts."""
    A = x[:4].reshape(2, 2)
    B = (A @ A.T).reshape(-1)
    s = x.at[jnp.array([0, 0, 2])].add(x[3:]).at[1].set(-x[5])
    padded = lax.pad(x[:2], 0.25, ((1, 1, 1),))
    d = lax.dynamic_slice(x, (4,), (2,)) * jnp.arange(1.0, 3.0)
    return jnp.concatenate([B, s[:3], padded[1:4], d, jnp.linspace(0.0, 1.0, 3)[1:] * x[0]])


def test_structural_primitives_match_jax():
    F = to_casadi(_structural, (6,))
    xs = np.random.default_rng(5).normal(size=(N_POINTS, 6))
    np.testing.assert_allclose(_casadi_at(F, xs), _jax_at(_structural, xs), rtol=1e-12, atol=1e-14)


def _control_flow(x):
    """(3,) from x (2,): cond on a traced predicate, a fori_loop (scan) and a counted while loop."""
    c = lax.cond(x[0] > x[1], lambda v: 2.0 * v, lambda v: -jnp.exp(v), x)
    f = lax.fori_loop(0, 4, lambda i, v: 0.5 * v + i * x[1], x[0])
    w = lax.while_loop(lambda s: s[0] < 3, lambda s: (s[0] + 1, s[1] * x[0] + 1.0), (0, x[1]))[1]
    return jnp.stack([c[0] + c[1], f, w])


def test_control_flow_matches_jax():
    F = to_casadi(_control_flow, (2,))
    xs = np.random.default_rng(6).normal(size=(N_POINTS, 2))
    np.testing.assert_allclose(_casadi_at(F, xs), _jax_at(_control_flow, xs), rtol=1e-12, atol=1e-14)


def test_empty_argument_and_scalar_output():
    p = CSTR.params
    F = to_casadi(lambda x, z, u: CSTR.f(x, z, u, p), (2, 0, 2), "cstr_ode")
    assert F.name() == "cstr_ode" and F.size1_in(1) == 0 and F.size_out(0) == (2, 1)
    x, u = np.array([0.3, 400.0]), np.array([15.0, 1.0])
    want = np.asarray(jax.jit(lambda x, u: CSTR.f(x, jnp.zeros(0), u, p))(x, u))
    np.testing.assert_allclose(np.asarray(F(x, np.zeros(0), u)).ravel(), want, rtol=1e-13)
    E = to_casadi(lambda x, z: x * (1.0 + jnp.sum(z) + jnp.prod(z)) + jnp.max(z, initial=-1.0), (2, 0))
    assert np.asarray(E([1.0, 2.0], np.zeros(0))).ravel().tolist() == [1.0, 3.0]
    G = to_casadi(lambda x: x[0] * x[1], (2,))
    assert G.size_out(0) == (1, 1) and float(G([2.0, 3.0])) == 6.0
    H = to_casadi(lambda x: jnp.ones(2), (0,))  # constant output, no symbolic input
    assert np.asarray(H(np.zeros(0))).ravel().tolist() == [1.0, 1.0]


@pytest.mark.parametrize("fn,prim", [
    (jnp.cumsum, "cumsum"),
    (jnp.sort, "sort"),
    (lambda x: x[jnp.argmax(x)], "argmax"),
    (lambda x: lax.dynamic_slice(x, (x[0].astype(jnp.int32),), (1,)), "dynamic_slice"),
    (lambda x: lax.while_loop(lambda v: v[0] < 10.0, lambda v: 2.0 * v, x), "while"),
])
def test_unsupported_primitive_is_named(fn, prim):
    with pytest.raises(UnsupportedOperation, match=f"'{prim}'") as err:
        to_casadi(fn, (3,), "bad")
    assert isinstance(err.value, ValueError) and err.value.primitive == prim
    assert "'bad'" in str(err.value) and "pinn_jax.symbolic" in str(err.value)


def test_bad_outputs_and_shapes():
    with pytest.raises(ValueError, match="one array"):
        to_casadi(lambda x: (x, x), (2,))
    with pytest.raises(ValueError, match="1-D"):
        to_casadi(lambda x: jnp.outer(x, x), (2,))
    with pytest.raises(ValueError, match="lengths >= 0"):
        to_casadi(lambda x: x, (-1,))


def test_casadi_module_injection_and_missing_casadi(monkeypatch):
    F = to_casadi(jnp.sin, (2,), casadi_module=casadi)
    assert isinstance(F, casadi.Function)
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi now raises ImportError
    with pytest.raises(ImportError, match=r"pip install -e \.\[peers\]"):
        to_casadi(jnp.sin, (2,))


def test_supported_primitives_lists_the_core_set():
    names = set(supported_primitives())
    assert {"add", "pow", "select_n", "gather", "dot_general", "jit", "custom_jvp_call", "stack"} <= names
    assert "cumsum" not in names
