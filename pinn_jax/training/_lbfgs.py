"""The L-BFGS stage: optax L-BFGS (zoom line search) with frozen loss weights, a fresh pool
every round of at most 500 iterations."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from pinn_jax._types import Array
from pinn_jax.nets import Scaling
from pinn_jax.residuals import total_loss
from pinn_jax.systems.base import System
from pinn_jax.training._objective import Objective, make_objective
from pinn_jax.training._sampling import prepared, sample_pool
from pinn_jax.training._settings import TrainSettings
from pinn_jax.training._state import TrainingDiverged


def _same(tree: Any) -> Any:
    return tree


def lbfgs(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings, params: Any,
          weights: dict[str, Array], key: Array, bank: tuple[Array, Array] | None, dtype: Any,
          progress: bool, shard: Callable[[Any], Any] = _same,
          stop: Callable[[str, int, Any, float], str | None] | None = None,
          objective: Objective | None = None) -> tuple[Any, dict[str, list]]:
    """``settings.lbfgs.steps`` L-BFGS iterations from ``params`` with the loss ``weights``
    frozen; each round draws its pool (``settings.lbfgs.points`` points, ``fold_in(key, r)``),
    placed by ``shard`` (data-parallel training: split over the devices; params and weights
    arrive replicated).  A step to non-finite parameters is not taken; a non-finite loss raises
    ``TrainingDiverged``.  Returns the parameters and ``{"iter": [...], "loss": [...],
    "start_loss": [...]}``, one entry per round: the iterations so far, the loss at the last
    iteration and at the first (on the round's pool).  ``stop(stage, round, params, loss)`` is
    asked after every round and ends the stage when it returns a reason.  ``objective``: the
    loss (default: the physics residuals of ``settings``)."""
    obj = make_objective(net, scaling, system, settings) if objective is None else objective
    n_pts = int(settings.lbfgs.points)
    total = int(settings.lbfgs.steps)
    rounds = max(1, math.ceil(total / 500))
    per_round = math.ceil(total / rounds)
    opt = optax.lbfgs(memory_size=int(settings.lbfgs.memory))
    hist: dict[str, list] = {"iter": [], "loss": [], "start_loss": []}

    def make_value(batch):
        return lambda p: total_loss(obj.terms(p, batch), weights)

    @jax.jit
    def run_round(params, batch):
        value_fn = make_value(batch)
        vg = optax.value_and_grad_from_state(value_fn)

        def body(carry, _):
            p, s = carry
            value, grad = vg(p, state=s)
            updates, s = opt.update(grad, s, p, value=value, grad=grad, value_fn=value_fn)
            p_new = optax.apply_updates(p, updates)
            ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(x))
                                    for x in jax.tree_util.tree_leaves(p_new)]))
            p_new = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), p_new, p)
            return (p_new, s), value

        (p, _), values = jax.lax.scan(body, (params, opt.init(params)), None, length=per_round)
        return p, values

    bar = tqdm(total=rounds * per_round, desc=f"lbfgs {system.name}", disable=not progress,
               mininterval=2.0, dynamic_ncols=True)
    it = 0
    for r in range(rounds):
        batch = shard(prepared(system, scaling, sample_pool(
            jax.random.fold_in(key, r), system, scaling, n_pts, settings.sampling, bank, dtype),
            settings))
        params, values = run_round(params, batch)
        values = np.asarray(values)
        if not np.all(np.isfinite(values)):
            bad = int(np.argmax(~np.isfinite(values)))
            raise TrainingDiverged(f"L-BFGS iteration {it + bad + 1}: loss is not finite")
        it += per_round
        hist["iter"].append(it)
        hist["loss"].append(float(values[-1]))
        hist["start_loss"].append(float(values[0]))
        reason = None if stop is None else stop("lbfgs", r + 1, params, float(values[-1]))
        bar.update(per_round)
        bar.set_postfix_str(f"loss {values[-1]:.2e}" + getattr(stop, "postfix", str)())
        if reason is not None:
            break
    bar.close()
    return params, hist
