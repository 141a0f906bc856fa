"""The control-oriented residual PINN: a ResNet MLP with scaled inputs and a hard initial condition.

Input  (x_k, U, t): the differential part of the state at the start of a step, the input held
over the step, and the time since its start; each scaled to [-1, 1] from the training box.
Output X(t), shape (nx,):

    x(t) = x_k + (t / t_max) * S_x * NN_x(z)        differential states: x(0) = x_k exactly
    z(t) = c_z + S_z * NN_z(z)                      algebraic states (DAE): fixed by (x, U)

With ``ansatz="exponential"`` (ODEs) the differential states carry the exponential-Euler step
of the model linearised at (x_k, U), exact for linear dynamics, and the network learns the
remainder (a factor t, not t^2, so that it can carry the fast transients of stiff starts):

    x(t) = x_k + S * sat(phi_1(t J) t f) + (t / t_max) * S * NN(z),
    phi_1(A) = A^-1 (e^A - I),   J, f in units of S at (x_k, U),

where ``sat`` is a soft clip at 5 state ranges, and growth rates beyond e^8 over the step are
capped (ignition makes e^{tJ} explode; the network then carries the transient).
phi_1(tJ) t f is the top-right block of expm([[tJ, tf], [0, 0]]) (up to ``DENSE_MAX`` states; above it the
same by matrix-vector products, ``phi1_action``).

With ``ansatz="manifold"`` (DAEs) a second network gives the algebraic states from the
predicted differential states and the input, z(t) = c_z + S_z * NN_alg(x(t), U): the algebraic
states depend on t only through x(t), as in the DAE itself.  The head sees x(t) without
gradient in training, so the two networks are trained by their own residuals.

With ``ansatz="guided"`` (DAEs with a closed-form ``z_guess``) the algebraic states are the
guess at the predicted differential states plus a learned correction,
z(t) = z_guess(x(t), U) + S_z * NN_z(z), so the network only learns where the guess is off.

The algebraic states at the start of a step are not an input: they follow from (x_k, U).

A ``Windowed`` network blends a second, local network into the global one near the states
and inputs visited in operation, by a window (a partition of unity, as in finite-basis
PINNs): NN(z) = w(z) NN_local(z) + (1 - w(z)) NN_global(z), w = 1 within ``radius[0]`` of the
nearest window centre and 0 beyond ``radius[1]`` (distances in units of the local pool's
spread), so that the operating region gets a network of its own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import expm

from pinn_jax import sparsity
from pinn_jax._types import Array
from pinn_jax.systems.base import System

_ACTIVATIONS = {"tanh": jnp.tanh, "sin": jnp.sin, "gelu": nn.gelu, "swish": nn.swish}


class ResMLP(nn.Module):
    """MLP whose hidden layers after the first are residual: h <- h + act(W h + b).

    Attributes:
        width: hidden width; depth: number of hidden layers (>= 1); out: output size;
        activation: one of "tanh", "sin", "gelu", "swish"; dtype: parameter dtype.
    """

    width: int = 64
    depth: int = 4
    out: int = 2
    activation: str = "tanh"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, z: Array) -> Array:
        act = _ACTIVATIONS[self.activation]
        init = nn.initializers.glorot_normal()
        h = act(nn.Dense(self.width, kernel_init=init, param_dtype=self.dtype, dtype=self.dtype)(z))
        for _ in range(self.depth - 1):
            h = h + act(nn.Dense(self.width, kernel_init=init, param_dtype=self.dtype,
                                 dtype=self.dtype)(h))
        return nn.Dense(self.out, kernel_init=init, param_dtype=self.dtype, dtype=self.dtype)(h)


class SplitNet(nn.Module):
    """Two ResMLPs for a DAE: ``diff`` maps the step input (x_k, U, t) to the differential
    outputs, ``alg`` maps (x(t), U) to the algebraic outputs, so that the algebraic states are a
    function of the current differential states and the input only (the "manifold" ansatz)."""

    width: int = 64
    depth: int = 4
    n_diff: int = 1
    n_alg: int = 1
    activation: str = "tanh"
    dtype: Any = jnp.float32

    def setup(self) -> None:
        kw = dict(width=self.width, depth=self.depth, activation=self.activation,
                  dtype=self.dtype)
        self.diff_net = ResMLP(out=self.n_diff, **kw)
        self.alg_net = ResMLP(out=self.n_alg, **kw)

    @property
    def out(self) -> int:
        return self.n_diff + self.n_alg

    def __call__(self, z: Array, z_alg: Array) -> tuple[Array, Array]:
        return self.diff_net(z), self.alg_net(z_alg)

    def diff(self, z: Array) -> Array:
        return self.diff_net(z)

    def alg(self, z_alg: Array) -> Array:
        return self.alg_net(z_alg)


class Windowed(nn.Module):
    """A global and a local ResMLP blended by the operating window:
    out(z) = w(z) local(z) + (1 - w(z)) global(z) for the network input z (..., n_in).

    The window reads the first ``n_in - 1`` inputs (the state and the input, not t):
    d^2 = min_k sum_i ((z_i - c_ki) / s_i)^2 over the ``centres`` c (K, n_in - 1) with the
    ``spread`` s (n_in - 1,), both in network-input units and stored in the ``window``
    collection (fixed, not trained); w = 1 - smoothstep((d^2 - r0^2) / (r1^2 - r0^2)) for
    ``radius`` (r0, r1).  ``width``, ``depth``: the global network; ``local_width``,
    ``local_depth``: the local one."""

    width: int = 24
    depth: int = 3
    out: int = 2
    activation: str = "tanh"
    local_width: int = 24
    local_depth: int = 3
    centres: int = 32
    n_window: int = 4
    radius: tuple[float, float] = (2.5, 4.0)
    dtype: Any = jnp.float32

    def setup(self) -> None:
        self.global_net = ResMLP(self.width, self.depth, self.out, self.activation, self.dtype)
        self.local_net = ResMLP(self.local_width, self.local_depth, self.out, self.activation,
                                self.dtype)
        self.window_centres = self.variable(
            "window", "centres", lambda: jnp.zeros((self.centres, self.n_window), self.dtype))
        self.window_spread = self.variable(
            "window", "spread", lambda: jnp.ones((self.n_window,), self.dtype))

    def weight(self, z: Array) -> Array:
        """w(z) (...,) in [0, 1]: 1 in the operating region, 0 outside it."""
        s = jnp.asarray(self.window_spread.value, z.dtype)
        c = jnp.asarray(self.window_centres.value, z.dtype) / s
        y = z[..., : self.n_window] / s
        # |y - c|^2 = |y|^2 - 2 y.c + |c|^2: one matrix product, no (..., K, m) intermediate
        d2 = jnp.sum(y * y, axis=-1, keepdims=True) - 2.0 * (y @ c.T) + jnp.sum(c * c, axis=-1)
        d2 = jnp.min(d2, axis=-1)
        r0, r1 = (float(r) ** 2 for r in self.radius)
        a = jnp.clip((d2 - r0) / (r1 - r0), 0.0, 1.0)
        return 1.0 - a * a * (3.0 - 2.0 * a)

    def __call__(self, z: Array) -> Array:
        w = self.weight(z)[..., None]
        return w * self.local_net(z) + (1.0 - w) * self.global_net(z)


def make_module(n_diff: int, n_alg: int, ansatz: str, width: int, depth: int, activation: str,
                dtype: Any, local: dict[str, Any] | None = None) -> nn.Module:
    """The flax module for an ansatz: a SplitNet for "manifold", a ``Windowed`` network when
    ``local`` ({"width", "depth", "centres", "n_window", "radius"}) is given, else one
    ResMLP."""
    if local is not None:
        if ansatz == "manifold":
            raise ValueError("a local network does not combine with the manifold ansatz")
        return Windowed(width=width, depth=depth, out=n_diff + n_alg, activation=activation,
                        local_width=int(local["width"]), local_depth=int(local["depth"]),
                        centres=int(local["centres"]), n_window=int(local["n_window"]),
                        radius=tuple(float(r) for r in local["radius"]), dtype=dtype)
    if ansatz == "manifold":
        return SplitNet(width=width, depth=depth, n_diff=n_diff, n_alg=n_alg,
                        activation=activation, dtype=dtype)
    return ResMLP(width=width, depth=depth, out=n_diff + n_alg, activation=activation,
                  dtype=dtype)


def init_module(net: nn.Module, scaling: Scaling, key: Array) -> Any:
    """The module's initial parameters; under the exponential ansatz the output layer of a
    ``ResMLP`` is zero, so that training starts from the prior itself."""
    n_in = len(scaling.in_lo)
    z = jnp.zeros((1, n_in), net.dtype)
    if isinstance(net, SplitNet):
        return net.init(key, z, z[:, :-1])
    params = net.init(key, z)
    if scaling.ansatz == "exponential" and isinstance(net, ResMLP):
        inner = dict(params["params"])
        last = f"Dense_{net.depth}"
        inner[last] = jax.tree_util.tree_map(jnp.zeros_like, inner[last])
        params = {**params, "params": inner}
    return params


class Scaling(NamedTuple):
    """Affine maps between physical and network units (all float64 NumPy arrays).

    Attributes:
        in_lo, in_hi: (n_in,) box of the network input (x_k differential, U, t).
        out_scale: (nx,) S: characteristic change over t_max of each differential state, and
            the half-range of each algebraic state.
        out_center: (nx,) centre of each algebraic state (unused for differential states).
        t_max: the time range of one step.
        n_diff: number of differential states.
        ansatz: "plain" or "exponential" (see the module docstring).
        jac_pattern: (n_diff, n_diff) bool, the nonzeros of df/dx (``sparsity.pattern_of``):
            the exponential ansatz above ``DENSE_MAX`` states forms J from one tangent per
            colour of it; None: ``jax.jacfwd``.
    """

    in_lo: np.ndarray
    in_hi: np.ndarray
    out_scale: np.ndarray
    out_center: np.ndarray
    t_max: float
    n_diff: int
    ansatz: str = "plain"
    jac_pattern: np.ndarray | None = None


ANSATZES = ("plain", "exponential", "guided", "manifold")


def make_scaling(system: System, out_scale: Sequence[float] | None = None, ansatz: str = "plain"
                 ) -> Scaling:
    """Scaling from the system's box; ``out_scale`` defaults to the state ranges (full range
    for differential states, half range for algebraic states)."""
    if ansatz not in ANSATZES:
        raise ValueError(f"ansatz must be one of {ANSATZES}, got {ansatz!r}")
    if ansatz == "exponential" and system.is_dae:
        raise ValueError(f"ansatz 'exponential' needs an ODE; system {system.name!r} is a DAE")
    if ansatz == "manifold" and not system.is_dae:
        raise ValueError(f"ansatz 'manifold' needs a DAE; system {system.name!r} is an ODE")
    if ansatz == "guided" and (not system.is_dae or system.z_guess is None):
        raise ValueError(f"ansatz 'guided' needs a DAE with a z_guess; {system.name!r} has none")
    rng = system.x_hi - system.x_lo
    default = np.concatenate([rng[: system.n_diff], 0.5 * rng[system.n_diff :]])
    scale = default if out_scale is None else np.asarray(out_scale, np.float64)
    if scale.shape != (system.nx,) or np.any(~np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f"out_scale must be {system.nx} positive numbers, got {out_scale}")
    center = 0.5 * (system.x_lo + system.x_hi)
    in_lo = np.concatenate([system.x_lo[: system.n_diff], system.u_lo, [0.0]])
    in_hi = np.concatenate([system.x_hi[: system.n_diff], system.u_hi, [system.t_max]])
    pattern = rhs_pattern(system) if ansatz == "exponential" and system.n_diff > DENSE_MAX \
        else None
    return Scaling(in_lo, in_hi, scale, center, float(system.t_max), system.n_diff, ansatz,
                   pattern)


def rhs_pattern(system: System) -> np.ndarray:
    """(n_diff, n_diff) bool: the nonzeros of the ODE's df/dx over its box
    (``sparsity.pattern_of``)."""
    p = {k: jnp.asarray(v, jnp.float64) for k, v in system.params.items()}
    empty = jnp.zeros((0,), jnp.float64)
    jac = jax.jit(jax.jacfwd(lambda x, u: system.f(x, empty, u, p)))
    return sparsity.pattern_of(
        lambda x, u: jac(jnp.asarray(x, jnp.float64), jnp.asarray(u, jnp.float64)),
        system.x_lo, system.x_hi, system.u_lo, system.u_hi,
        np.asarray(system.x_nominal, np.float64), np.asarray(system.u_nominal, np.float64))


def network_input(scaling: Scaling, x: Array, u: Array, t: Array) -> Array:
    """(..., n_in) input in [-1, 1] on the box, from x (..., n_diff), u (..., nu), t (...)."""
    v = jnp.concatenate([x, u, t[..., None]], axis=-1)
    lo, hi = jnp.asarray(scaling.in_lo, v.dtype), jnp.asarray(scaling.in_hi, v.dtype)
    return 2.0 * (v - lo) / (hi - lo) - 1.0


DENSE_MAX = 8
"""Up to this many states the exponential ansatz takes the dense matrix exponential (any norm,
ignition included, at negligible cost); above it the matrix-vector ``phi1_action``."""
ACTION_STEPS, ACTION_TERMS, ACTION_THETA = 16, 12, 4.0
"""``phi1_action``: at most 16 substeps of a degree-12 Taylor step, each of 1-norm at most 4
(accurate to about 1e-7 of the step's displacement up to ||A||_1 = 64)."""
IMPLICIT_STEPS = 4
"""``phi1_action`` beyond ||A||_1 = 64: linearly implicit Euler substeps (L-stable: the fast
modes settle at their quasi-steady state however stiff they are)."""


def phi1_action(a: Array, b: Array, offsets: tuple[int, ...] | None = None,
                pattern: np.ndarray | None = None) -> Array:
    """phi_1(A) b (n,) for A (n, n) (or, with ``offsets`` and ``pattern``, its diagonals
    (diagonals, n), ``sparsity.band_values``), b (n,): y(1) of y' = A y + b, y(0) = 0, by
    ceil(||A||_inf / 4) (at most ``ACTION_STEPS``) Taylor steps of degree ``ACTION_TERMS`` of
    matrix-vector products only (n^2 per product, or n per diagonal, against n^3 for
    ``expm``); a fixed number of masked iterations, so that it differentiates in both modes.
    Where ||A||_inf exceeds ``ACTION_STEPS * ACTION_THETA`` (stiff states no plant visits,
    such as random profiles of a large unit) ``IMPLICIT_STEPS`` linearly implicit Euler steps
    instead."""
    n = b.shape[0]
    if offsets is None:
        mv = lambda a, v: a @ v  # noqa: E731
        to_dense = lambda a: a  # noqa: E731
        norm = jnp.max(jnp.sum(jnp.abs(a), axis=1))
    else:
        mv = lambda a, v: sparsity.band_matvec(a, offsets, v)  # noqa: E731
        to_dense = lambda a: sparsity.band_dense(a, pattern)  # noqa: E731
        norm = jnp.max(jnp.sum(jnp.abs(a), axis=0))
    k = jnp.clip(jnp.ceil(norm / ACTION_THETA), 1.0, float(ACTION_STEPS))
    h = 1.0 / k

    def taylor(a, b):
        def step(j, y):
            v = h * (mv(a, y) + b)
            acc = y + v
            for i in range(2, ACTION_TERMS + 1):
                v = (h / i) * mv(a, v)
                acc = acc + v
            return jnp.where(j < k, acc, y)

        return jax.lax.fori_loop(0, ACTION_STEPS, step, jnp.zeros_like(b))

    def implicit(a, b):
        hi = 1.0 / IMPLICIT_STEPS
        lu = jax.scipy.linalg.lu_factor(jnp.eye(n, dtype=b.dtype) - hi * to_dense(a))
        y = jnp.zeros_like(b)
        for _ in range(IMPLICIT_STEPS):
            y = jax.scipy.linalg.lu_solve(lu, y + hi * b)
        return y

    # a cond: one branch runs per point unbatched (the MPC's nodes); under vmap both do
    return jax.lax.cond(norm <= ACTION_STEPS * ACTION_THETA, taylor, implicit, a, b)


def exponential_euler(system: System, scaling: Scaling, x_k: Array, u: Array, t: Array) -> Array:
    """S * sat(phi_1(t J) t f) (..., n_diff): the exponential-Euler displacement over t of the
    model linearised at (x_k, u), in physical units (ODE systems)."""
    dtype = x_k.dtype
    p = {k: jnp.asarray(v, dtype) for k, v in system.params.items()}
    s = jnp.asarray(scaling.out_scale[: scaling.n_diff], dtype)
    empty = jnp.zeros((0,), dtype)
    n = scaling.n_diff

    def one(xk, uk, tk):
        fs = lambda y: system.f(xk + s * y, empty, uk, p) / s  # noqa: E731
        zero = jnp.zeros((n,), dtype)
        f0 = fs(zero)
        pattern = scaling.jac_pattern
        if pattern is not None and _banded(pattern):
            return s * _sat(_band_step(fs, zero, pattern, tk, f0))
        jac = jax.jacfwd(fs)(zero) if pattern is None \
            else sparsity.sparse_jacobian(fs, zero, pattern)
        a = tk * jac
        # cap the growth rate: the logarithmic norm bounds ||e^A|| <= e^mu; shifting A by
        # (mu - 8) I where mu > 8 keeps expm finite (displacements that large are clipped anyway)
        mu = jnp.max(jnp.diagonal(a) + jnp.sum(jnp.abs(a), axis=1) - jnp.abs(jnp.diagonal(a)))
        a = a - jnp.maximum(mu - 8.0, 0.0) * jnp.eye(n, dtype=dtype)
        if n > DENSE_MAX:
            v = phi1_action(a, tk * f0)
        else:
            aug = jnp.zeros((n + 1, n + 1), dtype)
            aug = aug.at[:n, :n].set(a).at[:n, n].set(tk * f0)
            v = expm(aug)[:n, n]
        return s * _sat(v)

    batch = x_k.shape[:-1]
    flat = lambda a, k: a.reshape((-1,) + a.shape[len(batch):]) if k else a.reshape(-1)  # noqa: E731
    out = jax.vmap(one)(flat(x_k, 1), flat(u, 1), flat(t, 0))
    return out.reshape(batch + (n,))


def _sat(v: Array) -> Array:
    """The soft clip of a displacement at 5 state ranges."""
    return v / jnp.sqrt(1.0 + (v / 5.0) ** 2)


def _banded(pattern: np.ndarray) -> bool:
    """Whether J is kept by diagonals: they are at most a quarter of n."""
    return len(sparsity.offsets_of(pattern)) <= pattern.shape[0] // 4


def _band_step(fs: Callable[[Array], Array], zero: Array, pattern: np.ndarray, t: Array,
               f0: Array) -> Array:
    """phi_1(t J) t f of ``exponential_euler`` with J (the Jacobian of ``fs`` at ``zero``)
    kept by the diagonals of ``pattern`` (which holds the main one,
    ``sparsity.band_values``), its growth rate capped as there."""
    offsets = sparsity.offsets_of(pattern)
    a = t * sparsity.band_values(fs, zero, pattern)
    k0 = offsets.index(0)
    mu = jnp.max(a[k0] + jnp.sum(jnp.abs(a), axis=0) - jnp.abs(a[k0]))
    a = a.at[k0].add(-jnp.maximum(mu - 8.0, 0.0))
    return phi1_action(a, t * f0, offsets, pattern)


def assemble(scaling: Scaling, x_k: Array, t: Array, out: Array, prior: Array | None = None,
             z_guess: Callable[[Array], Array] | None = None) -> Array:
    """Physical state X(t) (..., nx) from the raw network output ``out`` (..., nx);
    ``z_guess(x)`` (..., n_alg) centres the algebraic states (guided ansatz)."""
    nd = scaling.n_diff
    s = jnp.asarray(scaling.out_scale, out.dtype)
    c = jnp.asarray(scaling.out_center, out.dtype)
    frac = (t / scaling.t_max)[..., None]
    if prior is None:
        diff = x_k + frac * s[:nd] * out[..., :nd]
    else:
        diff = x_k + prior + frac * s[:nd] * out[..., :nd]
    centre = c[nd:] if z_guess is None else z_guess(diff)
    alg = centre + s[nd:] * out[..., nd:]
    return jnp.concatenate([diff, alg], axis=-1)


def apply_pinn(net: nn.Module, params: Any, scaling: Scaling, x_k: Array, u: Array, t: Array,
               system: System | None = None, detach: bool = False,
               prior: Array | None = None) -> Array:
    """X(t) (..., nx) for the differential start state x_k (..., n_diff), input u (..., nu) and
    time t (...); all arrays share their leading batch shape.  ``system`` is needed by the
    exponential and guided ansatzes; ``detach`` (training, manifold ansatz) stops gradients
    from the algebraic head into the differential prediction; ``prior`` (..., n_diff) the
    exponential ansatz's ``exponential_euler`` displacement at these points when already
    computed (training pools)."""
    if scaling.ansatz == "manifold":
        nd = scaling.n_diff
        out_d = net.apply(params, network_input(scaling, x_k, u, t), method=SplitNet.diff)
        s = jnp.asarray(scaling.out_scale, out_d.dtype)
        c = jnp.asarray(scaling.out_center, out_d.dtype)
        x_t = x_k + (t / scaling.t_max)[..., None] * s[:nd] * out_d
        # in training the algebraic head sees x(t) without gradient: the algebraic residual
        # trains the head only and cannot pull the differential prediction off its own residual
        x_in = jax.lax.stop_gradient(x_t) if detach else x_t
        v = jnp.concatenate([x_in, u], axis=-1)
        lo = jnp.asarray(scaling.in_lo[:-1], v.dtype)
        hi = jnp.asarray(scaling.in_hi[:-1], v.dtype)
        out_a = net.apply(params, 2.0 * (v - lo) / (hi - lo) - 1.0, method=SplitNet.alg)
        return jnp.concatenate([x_t, c[nd:] + s[nd:] * out_a], axis=-1)
    out = net.apply(params, network_input(scaling, x_k, u, t))
    if scaling.ansatz != "exponential":
        prior = None
    elif prior is None:
        if system is None:
            raise ValueError("the exponential ansatz needs the system")
        prior = exponential_euler(system, scaling, x_k, u, t)
    guess = None
    if scaling.ansatz == "guided":
        if system is None:
            raise ValueError("the guided ansatz needs the system")
        guess = _guess_fn(system, u)
    return assemble(scaling, x_k, t, out, prior, guess)


def _guess_fn(system: System, u: Array) -> Callable[[Array], Array]:
    def guess(x: Array) -> Array:
        p = {k: jnp.asarray(v, x.dtype) for k, v in system.params.items()}
        lo = jnp.asarray(system.x_lo[: system.n_diff], x.dtype)
        hi = jnp.asarray(system.x_hi[: system.n_diff], x.dtype)
        xc = jnp.clip(x, lo, hi)
        batch = x.shape[:-1]
        fx = xc.reshape((-1, x.shape[-1]))
        fu = jnp.broadcast_to(u, batch + u.shape[-1:]).reshape((-1, u.shape[-1]))
        out = jax.vmap(lambda a, b: system.z_guess(a, None, b, p))(fx, fu)
        return out.reshape(batch + (system.n_alg,))

    return guess
