"""The Adam stage: its schedule, the jitted chunk of steps on minibatches of the pool, the
NTK weight update, and the chunk boundaries."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from pinn_jax import ntk
from pinn_jax._types import Array
from pinn_jax.nets import Scaling
from pinn_jax.residuals import Batch, total_loss
from pinn_jax.systems.base import System
from pinn_jax.training._objective import Objective, make_objective
from pinn_jax.training._objective import make_traces as objective_traces
from pinn_jax.training._settings import AdamSettings, TrainSettings
from pinn_jax.training._state import TrainingDiverged, TrainState


def adam_schedule(adam: AdamSettings) -> Callable[[Array], Array]:
    """Warm-up from lr / 100 to ``lr`` over ``warmup`` steps, then cosine decay to ``lr_final``."""
    steps = max(int(adam.steps), 1)
    warm = min(int(adam.warmup), steps - 1) if steps > 1 else 0
    return optax.warmup_cosine_decay_schedule(
        init_value=float(adam.lr) * 0.01, peak_value=float(adam.lr), warmup_steps=warm,
        decay_steps=steps, end_value=float(adam.lr_final))


def make_chunk(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
               optimizer: optax.GradientTransformation, n_pool: int, data_sharding: Any,
               objective: Objective | None = None
               ) -> Callable[[TrainState, Batch, int], tuple[TrainState, dict[str, Array]]]:
    """``chunk(state, pool, n) -> (state, history)``: ``n`` jitted Adam steps, each on a batch
    of ``settings.adam.batch`` points drawn with replacement from ``pool``; ``history`` holds
    the loss and each term per step (n,).  ``objective``: the loss (default: the physics
    residuals of ``settings``)."""
    obj = make_objective(net, scaling, system, settings) if objective is None else objective
    batch_size = int(settings.adam.batch)

    def loss_fn(params, batch, weights):
        terms = obj.terms(params, batch)
        return total_loss(terms, weights), terms

    def adam_step(carry, _):
        st, pool = carry
        key, k_b = jax.random.split(st.key)
        # with replacement: a draw without replacement shuffles the whole pool, which cost
        # about twice the gradient step itself (12 800 points, batch 1024, one core)
        idx = jax.random.randint(k_b, (batch_size,), 0, n_pool)
        batch = jax.tree_util.tree_map(lambda a: a[idx], pool)
        if data_sharding is not None:  # each device takes its share of the global batch
            batch = jax.lax.with_sharding_constraint(batch, data_sharding)
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            st.params, batch, st.weights)
        updates, opt_state = optimizer.update(grads, st.opt_state, st.params)
        params = optax.apply_updates(st.params, updates)
        st = TrainState(params, opt_state, st.weights, key, st.step + 1)
        return (st, pool), {"loss": loss, **terms}

    @functools.partial(jax.jit, static_argnums=2)
    def adam_chunk(st, pool, n):
        (st, _), hist = jax.lax.scan(adam_step, (st, pool), None, length=n)
        return st, hist

    return adam_chunk


def make_traces(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
                objective: Objective | None = None) -> Callable[[Any, Batch], dict[str, Array]]:
    """jit of the NTK trace per loss term at the parameters, on a batch of points (the data
    terms of ``objective`` on all their rows)."""
    obj = make_objective(net, scaling, system, settings) if objective is None else objective
    return objective_traces(obj)


def ntk_update(state: TrainState, traces: dict[str, Array], step: int, decay: float, dtype: Any,
               names: list[str]) -> dict[str, Array]:
    """The NTK weights after ``traces`` at ``step`` (the first update replaces the weights,
    later ones move them by the moving average of ``decay``); a non-finite weight raises
    ``TrainingDiverged`` naming the step and the term."""
    new_w = ntk.weights_from_traces(traces)
    bad = [k for k in names if not np.isfinite(float(new_w[k]))]
    if bad:
        raise TrainingDiverged(f"step {step}: NTK weight of term {bad[0]!r} is not finite")
    w = new_w if step == 0 else ntk.ema_update(state.weights, new_w, float(decay))
    return {k: jnp.asarray(v, dtype) for k, v in w.items()}


def chunk_end(step: int, settings: TrainSettings, checkpointing: bool) -> int:
    """The step at which the chunk starting at ``step`` ends: the next multiple of ``chunk``,
    or an earlier NTK, resample or checkpoint boundary, or the end of Adam."""
    n_adam, chunk = int(settings.adam.steps), int(settings.chunk)
    bounds = [n_adam, (step // chunk + 1) * chunk]
    if settings.ntk.weighting == "ntk":
        bounds.append((step // int(settings.ntk.every) + 1) * int(settings.ntk.every))
    resample = int(settings.sampling.resample_every)
    if resample > 0:
        bounds.append((step // resample + 1) * resample)
    if checkpointing:
        every = int(settings.checkpoint_every)
        bounds.append((step // every + 1) * every)
    return min(bounds)


def first_bad(history_chunk: dict[str, np.ndarray], start_step: int) -> tuple[int, str] | None:
    """(step, name) of the first non-finite entry, naming a loss term rather than the total."""
    names = [k for k in history_chunk if k != "loss"] + ["loss"]
    for i in range(len(history_chunk["loss"])):
        for k in names:
            if not np.all(np.isfinite(history_chunk[k][i])):
                return start_step + i + 1, k
    return None
