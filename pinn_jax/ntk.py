"""Neural-tangent-kernel loss weights (Wang, Yu & Perdikaris 2022).

For loss term i with per-point residuals r_i(x_j; theta), the diagonal of its NTK block is
K_ii[j, j] = ||d r_i(x_j) / d theta||^2.  Its mean over the points (the trace normalised by the
point count, so terms with different counts compare fairly) gives the weights

    lambda_i = sum_k tr K_kk / tr K_ii,

which equalise the convergence rates of the terms.  They are recomputed every few hundred
steps on a subset of points and smoothed with an exponential moving average.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

from pinn_jax._types import Array

ResidualFn = Callable[[Any, Any], Mapping[str, Array]]


def _sq_norm(tree: Any) -> Array:
    return sum(jnp.sum(leaf**2) for leaf in jax.tree_util.tree_leaves(tree))


def ntk_diagonals(residual_fn: ResidualFn, params: Any, batch: Any) -> dict[str, Array]:
    """Per-point NTK diagonals K_ii[j, j] (dict of (B,) arrays).

    ``residual_fn(params, batch) -> {term: (B,) residuals}`` must treat points independently;
    the per-point parameter gradients are ``vmap`` of reverse-mode ``jax.vjp`` over points.
    """

    def per_point(point):
        one = jax.tree_util.tree_map(lambda a: a[None], point)
        fn = lambda p: {k: v[0] for k, v in residual_fn(p, one).items()}  # noqa: E731
        out, vjp = jax.vjp(fn, params)
        diag = {}
        for k in out:
            cot = {kk: jnp.zeros_like(vv) for kk, vv in out.items()}
            cot[k] = jnp.ones_like(out[k])
            (grad,) = vjp(cot)
            diag[k] = _sq_norm(grad)
        return diag

    return jax.vmap(per_point)(batch)


def ntk_traces(residual_fn: ResidualFn, params: Any, batch: Any) -> dict[str, Array]:
    """Mean-normalised traces tr K_ii / n_i per term (dict of scalars)."""
    return {k: jnp.mean(v) for k, v in ntk_diagonals(residual_fn, params, batch).items()}


def weights_from_traces(traces: Mapping[str, Array]) -> dict[str, Array]:
    """lambda_i = sum_k tr_k / tr_i (a term with a zero trace gets weight 0 instead of inf)."""
    total = sum(traces.values())
    return {k: jnp.where(v > 0, total / jnp.where(v > 0, v, 1.0), 0.0) for k, v in traces.items()}


def ema_update(old: Mapping[str, Array], new: Mapping[str, Array], decay: float
               ) -> dict[str, Array]:
    """Moving average: decay * old + (1 - decay) * new, per term."""
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"ntk decay must be in [0, 1), got {decay}")
    return {k: decay * old[k] + (1.0 - decay) * new[k] for k in old}
