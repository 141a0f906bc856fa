"""Physics loss terms of the PINN, scaled to O(1).

For a batch of collocation points (x_k, U, t) with the PINN prediction X(t) = (x, z):

* differential residual of state i:  r_i = (dx_i/dt - f_i(x, z, U)) * t_max / S_i, with dx/dt by
  forward-mode AD (``jax.jvp`` in t).  With stiffness weighting, r_i is divided by
  (1 + t_max * ||J||_F), J = diag(1/S) df/dx diag(S) at the prediction (gradient stopped): a
  residual r at a point with local rate lambda moves the state by about r / (lambda + 1/t_max),
  so the weighted residual measures the state error it causes, and the stiff (igniting) part of
  the box does not drown the slow part.  ``stiffness_weighting="start"`` takes J at the start
  state x_k (a fixed weight per collocation point, so that the loss is exactly the sum of
  squares whose Jacobian the Gauss-Newton stage forms); ``True`` or ``"prediction"`` at the
  prediction x(t).
* DAE, ``dae_residual="reduced"`` (default): the differential residual uses f(x, z*(x, U), U)
  with z* the exact root of g = 0 (Newton, float64), not the network's z: the rate dy1/dt of the
  electrode is so sensitive to y2 (a 1 mV error changes it by ~17 %) that the coupled residual
  f(x, z_net, U) leaves the loss ill-conditioned.  The network's algebraic output is trained by
  the algebraic residual alone.  ``"coupled"`` keeps f(x, z_net, U).
* algebraic residual of state j:  g_j(x, z, U) / (|dg_j/dz_j| * S_j) (gradient stopped in the
  denominator, x clipped to the box): the error in z_j, in units of its half-range, that the
  residual implies.

``residuals`` returns per-point residuals (dict of (B,) arrays); ``loss_terms`` their mean squares.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from pinn_jax._types import Array
from pinn_jax.nets import Scaling, apply_pinn, exponential_euler
from pinn_jax.reference import solve_algebraic
from pinn_jax.systems.base import System


class Batch(NamedTuple):
    """Collocation points: x (B, n_diff) start states, u (B, nu) inputs, t (B,) times;
    ``stiff`` (B,) the stiffness weights of ``stiffness_weighting="start"`` when precomputed
    for the pool (``with_stiffness``; None: computed with the residuals); ``prior`` and
    ``prior_rate`` (B, n_diff) the exponential ansatz's exponential-Euler displacement and its
    time derivative, which depend on the point alone, when precomputed (``with_prior``)."""

    x: Array
    u: Array
    t: Array
    stiff: Array | None = None
    prior: Array | None = None
    prior_rate: Array | None = None


def point_extras(batch: Batch) -> tuple[Array | None, ...] | None:
    """The precomputed per-point fields of ``batch`` (stiff, prior, prior_rate), None when it
    has none."""
    extra = (batch.stiff, batch.prior, batch.prior_rate)
    return None if all(e is None for e in extra) else extra


STIFF_CHUNK = 256
"""Points per vectorised chunk of ``with_stiffness`` (bounds the (chunk, n, n) Jacobians)."""


def stiffness_weight(system: System, scaling: Scaling, rate: Any, x: Array, z: Array,
                     u: Array) -> Array:
    """1 / (1 + t_max ||diag(1/S) df/dx diag(S)||_F) per point (B,) at states x (B, n_diff),
    algebraic states z (B, n_alg) and inputs u (B, nu), gradient stopped."""
    dtype = x.dtype
    s = jnp.asarray(scaling.out_scale, dtype)[: system.n_diff]
    jac = jax.vmap(jax.jacfwd(rate))(
        jax.lax.stop_gradient(x), jax.lax.stop_gradient(z), jax.lax.stop_gradient(u))
    jac = jac * s[None, None, :] / s[None, :, None]
    return 1.0 / (1.0 + scaling.t_max * jnp.sqrt(jnp.sum(jac**2, axis=(1, 2))))


def with_stiffness(system: System, scaling: Scaling, batch: Batch,
                   stiffness_weighting: bool | str, dae_residual: str = "reduced") -> Batch:
    """``batch`` with its ``stiff`` weights computed once (an ODE under
    ``stiffness_weighting="start"``, where they depend on the point alone); else unchanged.
    The Jacobians are formed ``STIFF_CHUNK`` points at a time."""
    if stiffness_weighting != "start" or system.is_dae or batch.stiff is not None:
        return batch
    rate = _rate_fn(system, batch.t.dtype, dae_residual)
    nz = jnp.zeros((0,), batch.t.dtype)

    def one(xu):
        x, u = xu
        return stiffness_weight(system, scaling, rate, x[None], nz[None], u[None])[0]

    w = jax.lax.map(one, (batch.x, batch.u), batch_size=STIFF_CHUNK)
    return batch._replace(stiff=w)


def with_prior(system: System, scaling: Scaling, batch: Batch) -> Batch:
    """``batch`` with the exponential ansatz's prior and its time derivative computed once
    (they do not depend on the network), ``STIFF_CHUNK`` points at a time; else unchanged."""
    if scaling.ansatz != "exponential" or batch.prior is not None:
        return batch

    def one(xut):
        x, u, t = xut
        fn = lambda tt: exponential_euler(system, scaling, x[None], u[None], tt[None])[0]  # noqa: E731
        return jax.jvp(fn, (t,), (jnp.ones_like(t),))

    prior, rate = jax.lax.map(one, (batch.x, batch.u, batch.t), batch_size=STIFF_CHUNK)
    return batch._replace(prior=prior, prior_rate=rate)


def term_names(system: System) -> tuple[str, ...]:
    """Loss term names: "res_<state>" per differential state, "alg_<state>" per algebraic one."""
    nd = system.n_diff
    return tuple(f"res_{n}" for n in system.state_names[:nd]) + tuple(
        f"alg_{n}" for n in system.state_names[nd:]
    )


def predict_with_rate(net: nn.Module, params: Any, scaling: Scaling, batch: Batch,
                      system: System | None = None) -> tuple[Array, Array]:
    """PINN states X(t) (B, nx) and their time derivatives dX/dt (B, nx) by ``jax.jvp`` in t
    (as seen by the loss: see ``apply_pinn(detach=True)``)."""
    fn = lambda t: apply_pinn(net, params, scaling, batch.x, batch.u, t, system,  # noqa: E731
                              detach=True, prior=batch.prior)
    X, dX = jax.jvp(fn, (batch.t,), (jnp.ones_like(batch.t),))
    if batch.prior is not None:
        # the precomputed prior is constant in t here: its rate is added
        dX = dX + jnp.pad(batch.prior_rate, ((0, 0), (0, dX.shape[1] - batch.prior_rate.shape[1])))
    return X, dX


def physical_params(system: System, dtype: Any, phys: Mapping[str, Array] | None = None
                    ) -> dict[str, Array]:
    """``system.params`` as ``dtype`` scalars, with the (traced) values ``phys`` replacing some."""
    p = {k: jnp.asarray(v, dtype) for k, v in system.params.items()}
    if phys:
        p.update({k: jnp.asarray(v, dtype) for k, v in phys.items()})
    return p


def _rate_fn(system: System, dtype: Any, dae_residual: str,
             phys: Mapping[str, Array] | None = None):
    """f(x, z, u) for one point, as the differential residual uses it."""
    p: Mapping[str, Array] = physical_params(system, dtype, phys)
    if not system.is_dae or dae_residual == "coupled":
        return lambda x, z, u: system.f(x, z, u, p)
    if dae_residual != "reduced":
        raise ValueError(f"dae_residual must be 'reduced' or 'coupled', got {dae_residual!r}")
    p64 = physical_params(system, jnp.float64, phys)
    lo, hi = system.x_lo[: system.n_diff], system.x_hi[: system.n_diff]

    def reduced(x, z, u):
        # z* at x clipped to the box: outside it (an untrained network) the root need not exist
        del z
        x64, u64 = x.astype(jnp.float64), u.astype(jnp.float64)
        z_star = solve_algebraic(system, jnp.clip(x64, lo, hi), u64, p64)
        return system.f(x64, z_star, u64, p64).astype(dtype)

    return reduced


def residuals(net: nn.Module, params: Any, scaling: Scaling, system: System, batch: Batch,
              stiffness_weighting: bool | str = True, dae_residual: str = "reduced",
              phys: Mapping[str, Array] | None = None) -> dict[str, Array]:
    """Scaled residuals per point, a dict of (B,) arrays keyed by ``term_names(system)``;
    ``phys`` (name -> value, may be traced) replaces some of ``system.params``."""
    dtype = batch.t.dtype
    p: Mapping[str, Array] = physical_params(system, dtype, phys)
    X, dX = predict_with_rate(net, params, scaling, batch, system)
    nd = system.n_diff
    s = jnp.asarray(scaling.out_scale, dtype)
    x, z = X[:, :nd], X[:, nd:]
    rate = _rate_fn(system, dtype, dae_residual, phys)
    f = jax.vmap(rate)
    r = (dX[:, :nd] - f(x, z, batch.u)) * (scaling.t_max / s[:nd])
    if stiffness_weighting == "start" and batch.stiff is not None:
        r = r * batch.stiff[:, None]
    elif stiffness_weighting:
        at = batch.x if stiffness_weighting == "start" else x
        r = r * stiffness_weight(system, scaling, rate, at, z, batch.u)[:, None]
    names = term_names(system)
    # one split (its transpose one concatenate): per-column slices cost a scatter each in the
    # reverse pass, 5x the whole residual's gradient at 82 states
    out = dict(zip(names[:nd], (c[0] for c in jnp.split(r.T, nd, axis=0)), strict=True))
    if system.is_dae:
        # the algebraic equation is posed on the box: outside it (an untrained network) g(z)
        # need not be monotone and dg/dz may vanish
        xc = jnp.clip(x, jnp.asarray(system.x_lo[:nd], dtype), jnp.asarray(system.x_hi[:nd], dtype))
        g = jax.vmap(lambda xi, zi, ui: system.g(xi, zi, ui, p))
        res = g(xc, z, batch.u)
        dgdz = jax.vmap(jax.jacfwd(lambda xi, zi, ui: system.g(xi, zi, ui, p), argnums=1))(
            jax.lax.stop_gradient(xc), jax.lax.stop_gradient(z), batch.u)
        diag = jnp.abs(jnp.diagonal(dgdz, axis1=1, axis2=2))
        res = res / (jax.lax.stop_gradient(diag) * s[nd:] + jnp.finfo(dtype).tiny)
        for j in range(system.n_alg):
            out[names[nd + j]] = res[:, j]
    return out


def loss_terms(net: nn.Module, params: Any, scaling: Scaling, system: System, batch: Batch,
               stiffness_weighting: bool | str = True, dae_residual: str = "reduced",
               phys: Mapping[str, Array] | None = None) -> dict[str, Array]:
    """Mean squared scaled residual per term (dict of scalars)."""
    res = residuals(net, params, scaling, system, batch, stiffness_weighting, dae_residual,
                    phys)
    return {k: jnp.mean(v**2) for k, v in res.items()}


def total_loss(terms: Mapping[str, Array], weights: Mapping[str, Array]) -> Array:
    """Sum of ``weights[k] * terms[k]`` over the terms (jaxpi style: same keys in both dicts)."""
    if set(terms) != set(weights):
        raise ValueError(f"loss terms {sorted(terms)} and weights {sorted(weights)} differ")
    return sum(weights[k] * terms[k] for k in terms)
