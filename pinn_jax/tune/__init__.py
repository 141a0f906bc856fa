"""Gradient-based tuning of the MPC against closed-loop performance.

The tunables are the tracking weights ``alpha`` (nx,), the move weights ``beta`` (nu,) and
the offset-free filter gain ``offset_filter`` (scalar, in (0, 1)).  They are optimised with
optax's Adam in an unconstrained parametrisation that keeps them feasible:

- ``alpha`` and ``beta``: the logarithm of each positive entry; zero entries (an untracked
  state's weight) stay zero;
- ``offset_filter``: the logit of the gain, so it stays in (0, 1).

The objective is a differentiable closed-loop cost (``scenarios.make_closed_loop_cost``), so
each Adam step uses the exact gradient of the mean cost over the training scenarios.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from pinn_jax import mpc
from pinn_jax._types import Array

TUNABLES = ("alpha", "beta", "offset_filter")
"""The tunable names: ``mpc.TUNABLES`` (the weights) and the offset-free filter gain."""


def check_names(names: Sequence[str], settings: mpc.MPCSettings) -> tuple[str, ...]:
    """The tunable ``names`` as a tuple; ValueError naming an unknown or repeated one, and
    ``offset_filter`` without offset-free correction."""
    names = tuple(str(n) for n in names)
    if not names:
        raise ValueError("tune.params=[]: name at least one of " + ", ".join(TUNABLES))
    bad = [n for n in names if n not in TUNABLES]
    if bad:
        raise ValueError(f"tune.params: unknown tunable(s) {bad}; known: {list(TUNABLES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"tune.params={list(names)}: a tunable is named twice")
    if "offset_filter" in names and not settings.offset_free:
        raise ValueError("tune.params: offset_filter needs mpc.offset_free=true")
    return names


def initial_values(settings: mpc.MPCSettings, names: Sequence[str]) -> dict[str, np.ndarray]:
    """The values of the tunables ``names`` in ``settings`` (float64 arrays)."""
    out = {}
    for n in check_names(names, settings):
        v = np.asarray(getattr(settings, n), np.float64)
        if n != "offset_filter" and not np.any(v > 0):
            raise ValueError(f"tune.params: every entry of mpc.{n}={v.tolist()} is zero; "
                             "there is nothing to scale")
        if n == "offset_filter" and not 0.0 < float(v) < 1.0:
            raise ValueError(f"tune.params: mpc.offset_filter={float(v)} must be in (0, 1) to be "
                             "tuned (1 has no finite logit)")
        out[n] = v
    return out


def encode(values: Mapping[str, Any]) -> dict[str, Array]:
    """Unconstrained coordinates of ``values``: log of the positive weights (zeros map to 0
    and are masked back by ``decode``), logit of the filter gain."""
    z = {}
    for n, v in values.items():
        v = jnp.asarray(v, jnp.float64)
        if n == "offset_filter":
            z[n] = jnp.log(v) - jnp.log1p(-v)
        else:
            z[n] = jnp.where(v > 0, jnp.log(jnp.where(v > 0, v, 1.0)), 0.0)
    return z


def decode(z: Mapping[str, Any], template: Mapping[str, Any]) -> dict[str, Array]:
    """The tunables of coordinates ``z``; ``template``'s zero weights stay zero."""
    out = {}
    for n, v in z.items():
        if n == "offset_filter":
            out[n] = jax.nn.sigmoid(v)
        else:
            out[n] = jnp.where(jnp.asarray(template[n]) > 0, jnp.exp(v), 0.0)
    return out


def apply(settings: mpc.MPCSettings, values: Mapping[str, Any]) -> mpc.MPCSettings:
    """``settings`` with the tunables replaced by ``values``."""
    rep: dict[str, Any] = {}
    for n, v in values.items():
        a = np.asarray(v, np.float64)
        rep[n] = float(a) if n == "offset_filter" else tuple(float(x) for x in a.reshape(-1))
    return settings._replace(**rep)


def optimise(cost: Callable[[dict[str, Array]], Array], init: Mapping[str, Any], *,
             steps: int, lr: float, progress: bool = True, desc: str = "tune"
             ) -> dict[str, Any]:
    """``steps`` Adam steps (learning rate ``lr`` in the unconstrained coordinates) on
    ``cost(values) -> scalar``, starting from ``init``.

    Returns ``history`` (per iterate k = 0 .. steps: ``cost``, ``grad_norm`` in the unconstrained
    coordinates, and the ``values``), ``best`` (the iterate of the lowest cost, the initial
    values included), ``tuned`` (its values), ``stopped`` (None, or why the run stopped
    early: a non-finite cost or gradient, whose iterate is recorded and never chosen),
    ``compile_s`` and ``step_s`` (wall time of each cost-and-gradient evaluation)."""
    if int(steps) < 1:
        raise ValueError(f"tune.steps={steps}: must be >= 1")
    if not float(lr) > 0.0 or not math.isfinite(float(lr)):
        raise ValueError(f"tune.lr={lr}: must be a positive number")
    template = {k: np.asarray(v, np.float64) for k, v in init.items()}
    f = jax.jit(jax.value_and_grad(lambda z: cost(decode(z, template))))
    opt = optax.adam(float(lr))
    z = encode(template)
    state = opt.init(z)
    update = jax.jit(lambda g, st, z: _adam(opt, g, st, z))
    t0 = time.perf_counter()
    f = f.lower(z).compile()
    compile_s = time.perf_counter() - t0
    step_s: list[float] = []
    hist: list[dict[str, Any]] = []
    stopped = None
    bar = tqdm(range(int(steps) + 1), desc=desc, disable=not progress, dynamic_ncols=True)
    for k in bar:
        t1 = time.perf_counter()
        value, g = jax.block_until_ready(f(z))
        step_s.append(time.perf_counter() - t1)
        value = float(value)
        gnorm = float(jnp.sqrt(sum(jnp.sum(v**2) for v in jax.tree_util.tree_leaves(g))))
        vals = {n: np.asarray(v).tolist() for n, v in decode(z, template).items()}
        hist.append({"cost": value, "grad_norm": gnorm, "values": vals})
        bar.set_postfix_str(f"cost {value:.4g} |g| {gnorm:.2g}", refresh=False)
        if not (math.isfinite(value) and math.isfinite(gnorm)):
            stopped = f"non-finite cost or gradient at iterate {k} (cost {value}, |g| {gnorm})"
            break
        if k == int(steps):
            break
        z, state = update(g, state, z)
    bar.close()
    finite = [i for i, h in enumerate(hist) if math.isfinite(h["cost"])
              and math.isfinite(h["grad_norm"])]
    best = min(finite, key=lambda i: hist[i]["cost"]) if finite else 0
    return {"history": hist, "best": best, "tuned": hist[best]["values"], "stopped": stopped,
            "compile_s": compile_s, "step_s": step_s}


def _adam(opt, g, state, z):
    upd, state = opt.update(g, state, z)
    return optax.apply_updates(z, upd), state


__all__ = ["TUNABLES", "apply", "check_names", "decode", "encode", "initial_values", "optimise"]
