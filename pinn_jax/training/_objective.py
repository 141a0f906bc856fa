"""The training objective: the physics residual terms, plus, with plant data, a data term per
measured state and physical parameters learned with the network.

Without data the trainable parameters are the network's and the terms are
``residuals.loss_terms``.  With data (``pinn_jax.data.Transitions``) the term ``data_<state>``
is the mean square over the windows of

    r = (X_net,h(x0, u_1..h) - y_h) / sigma,     h = 1 .. data_horizon,

the network's own h-step rollout from the measured start state against the measured state,
scaled by the measurement noise std sigma; it joins the NTK weighting like any other term.
With ``learn_params`` the trainable parameters are ``{"net": ..., "phys": {name: s}}``, the
physics residuals use the values v(s): v = v0 exp(s) for a positive nominal v0, v0 + |v0| s
otherwise (1 in place of |v0| = 0), lo + (hi - lo) sigmoid(s) within bounds (lo, hi); s starts
at the nominal value.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import ntk
from pinn_jax._types import Array
from pinn_jax.data import Transitions
from pinn_jax.nets import Scaling, apply_pinn
from pinn_jax.residuals import Batch, loss_terms, residuals, term_names
from pinn_jax.systems.base import System
from pinn_jax.training._settings import TrainSettings, stiffness_mode


class Objective(NamedTuple):
    """The loss of one training run.

    ``names``: every term (physics, then data); ``terms(params, batch)``: each term's mean
    square (physics on the collocation ``batch``, data on all windows); ``point_residuals(params,
    batch)``: the physics residuals per point (dict of (B,)); ``data_rows(params)``: the data
    residuals, dict of (M * H,) arrays (0 where a state is not measured) with ``data_counts``
    the measured entries per term; ``net_params(params)``: the network's part;
    ``physical(params)``: the learned parameters' values (empty without ``learn_params``)."""

    names: tuple[str, ...]
    terms: Callable[[Any, Batch], dict[str, Array]]
    point_residuals: Callable[[Any, Batch], dict[str, Array]]
    data_rows: Callable[[Any], dict[str, Array]] | None
    data_counts: dict[str, int]
    net_params: Callable[[Any], Any]
    physical: Callable[[Any], dict[str, Array]]
    learned: tuple[str, ...]


def data_term_names(system: System, measured: tuple[int, ...]) -> tuple[str, ...]:
    """``data_<state>`` for each measured state index."""
    return tuple(f"data_{system.state_names[i]}" for i in measured)


def to_physical(system: System, settings: TrainSettings, coords: Mapping[str, Array]
                ) -> dict[str, Array]:
    """The learned parameters' values from their unconstrained coordinates ``coords``."""
    bounds = dict(settings.param_bounds or {})
    out = {}
    for name, s in coords.items():
        v0 = float(system.params[name])
        if name in bounds:
            lo, hi = (float(b) for b in bounds[name])
            out[name] = lo + (hi - lo) * jax.nn.sigmoid(s)
        elif v0 > 0:
            out[name] = v0 * jnp.exp(s)
        else:
            out[name] = v0 + (abs(v0) or 1.0) * s
    return out


def initial_coords(system: System, settings: TrainSettings, dtype: Any) -> dict[str, Array]:
    """The coordinates of the nominal values of ``settings.learn_params``."""
    bounds = dict(settings.param_bounds or {})
    out = {}
    for name in settings.learn_params:
        v0 = float(system.params[name])
        s = 0.0
        if name in bounds:
            lo, hi = (float(b) for b in bounds[name])
            q = (v0 - lo) / (hi - lo)
            s = float(np.log(q / (1.0 - q)))
        out[name] = jnp.asarray(s, dtype)
    return out


def trainable(net_params: Any, system: System, settings: TrainSettings, dtype: Any) -> Any:
    """What the optimisers move: the network parameters, with the learned coordinates when
    ``settings.learn_params`` is set."""
    if not settings.learn_params:
        return net_params
    return {"net": net_params, "phys": initial_coords(system, settings, dtype)}


def noise_scale(system: System, settings: TrainSettings) -> np.ndarray:
    """The std (nx,) that scales the data residuals: ``data_noise`` or ``System.noise_std``."""
    return np.asarray(system.noise_std if settings.data_noise is None else settings.data_noise,
                      np.float64)


def _data_rows(net: nn.Module, scaling: Scaling, system: System, data: Transitions,
               sigma: np.ndarray, measured: tuple[int, ...], dtype: Any
               ) -> Callable[[Any], dict[str, Array]]:
    """``rows(net_params) -> {data_<state>: (M * H,)}`` (see ``Objective``)."""
    nd = system.n_diff
    x0, us = jnp.asarray(data.x0, dtype), jnp.asarray(data.u, dtype)
    y = jnp.asarray(np.nan_to_num(data.y), dtype)
    mask = jnp.asarray(data.mask, dtype)
    inv = jnp.asarray(1.0 / np.where(sigma > 0, sigma, 1.0), dtype)
    dt = jnp.full((x0.shape[0],), system.dt, dtype)
    names = data_term_names(system, measured)

    def rows(params):
        def body(x, u):
            X = apply_pinn(net, params, scaling, x, u, dt, system)
            return X[:, :nd], X

        _, Xs = jax.lax.scan(body, x0, jnp.swapaxes(us, 0, 1))  # (H, M, nx)
        r = (jnp.swapaxes(Xs, 0, 1) - y) * inv * mask  # (M, H, nx)
        return {n: r[:, :, i].reshape(-1) for n, i in zip(names, measured, strict=True)}

    return rows


def make_objective(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
                   data: Transitions | None = None, dtype: Any = jnp.float64) -> Objective:
    """The objective of ``settings`` (with the plant ``data`` when given)."""
    stiff, dae = stiffness_mode(settings), str(settings.dae_residual)
    learned = tuple(settings.learn_params)
    if learned and data is None:
        raise ValueError(f"train.learn_params={list(learned)}: learning parameters needs plant "
                         "data (train.data)")
    phys_names = term_names(system)
    if data is None:
        return Objective(
            phys_names,
            lambda p, b: loss_terms(net, p, scaling, system, b, stiff, dae),
            lambda p, b: residuals(net, p, scaling, system, b, stiff, dae),
            None, {}, lambda p: p, lambda p: {}, ())
    net_of = (lambda p: p["net"]) if learned else (lambda p: p)  # noqa: E731
    phys_of = ((lambda p: to_physical(system, settings, p["phys"])) if learned
               else (lambda p: {}))  # noqa: E731
    measured = data.measured
    sigma = noise_scale(system, settings)
    bad = [system.state_names[i] for i in measured if not sigma[i] > 0]
    if bad:
        raise ValueError(f"train.data_noise: the noise std of the measured state(s) {bad} is 0; "
                         "give train.data_noise (one std per state) to scale the data term")
    rows_fn = _data_rows(net, scaling, system, data, sigma, measured, dtype)
    counts = {n: int(data.mask[:, :, i].sum())
              for n, i in zip(data_term_names(system, measured), measured, strict=True)}

    def point_res(p, b):
        return residuals(net, net_of(p), scaling, system, b, stiff, dae, phys_of(p))

    def terms(p, b):
        out = loss_terms(net, net_of(p), scaling, system, b, stiff, dae, phys_of(p))
        rows = rows_fn(net_of(p))
        out.update({k: jnp.sum(v**2) / counts[k] for k, v in rows.items()})
        return out

    return Objective(phys_names + tuple(counts), terms, point_res,
                     lambda p: rows_fn(net_of(p)), counts, net_of, phys_of, learned)


def make_traces(objective: Objective) -> Callable[[Any, Batch], dict[str, Array]]:
    """jit of the NTK trace per loss term: the physics terms on a batch of points, the data
    terms on all their measured entries (mean over rows of ||d r / d theta||^2)."""

    def traces(p, b):
        out = ntk.ntk_traces(objective.point_residuals, p, b)
        if objective.data_rows is not None:
            jac = jax.jacrev(objective.data_rows)(p)
            for k, n in objective.data_counts.items():
                sq = sum(jnp.sum(leaf.reshape(leaf.shape[0], -1) ** 2)
                         for leaf in jax.tree_util.tree_leaves(jac[k]))
                out[k] = sq / n
        return out

    return jax.jit(traces)


def weighted_data_rows(objective: Objective, weights: Mapping[str, Array]
                       ) -> Callable[[Any], Array] | None:
    """``rows(params) -> (m,)``: the data residuals scaled by sqrt(w_k / n_k), whose sum of
    squares is the data part of the weighted loss (None without data)."""
    if objective.data_rows is None:
        return None

    def rows(p):
        r = objective.data_rows(p)
        return jnp.concatenate([jnp.sqrt(weights[k] / n) * r[k]
                                for k, n in objective.data_counts.items()])

    return rows
