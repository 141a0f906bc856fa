"""The operating window: a local network for the states and inputs visited in operation,
trained after the global one and blended into it (``pinn_jax.nets.Windowed``).

The local run is the recipe's own stages on a pool concentrated on an operating bank of
input walks (``LocalSettings``); the window's centres are farthest-point samples of that
bank, its distances in units of the pool's spread around the bank."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from pinn_jax.nets import Scaling, Windowed
from pinn_jax.systems.base import System
from pinn_jax.training._settings import TrainSettings
from pinn_jax.training._state import TrainResult


def local_run_settings(settings: TrainSettings, time_budget_s: float | None = None
                       ) -> TrainSettings:
    """The local network's recipe: ``settings`` with the local network's size, its pool
    (``operating_fraction``, ``operating_level_fraction``), its Gauss-Newton iterations and
    residual weights and ``time_budget_s``; no local network of its own."""
    loc = settings.local
    return dataclasses.replace(
        settings,
        net=dataclasses.replace(settings.net, width=int(loc.width), depth=int(loc.depth)),
        sampling=dataclasses.replace(
            settings.sampling, operating_fraction=float(loc.operating_fraction),
            operating_level_fraction=float(loc.operating_level_fraction)),
        gauss_newton=dataclasses.replace(settings.gauss_newton,
                                         steps=int(loc.gauss_newton_steps),
                                         robust_scale=float(loc.robust_scale)),
        local=dataclasses.replace(loc, enabled=False), time_budget_s=time_budget_s)


def window_spread(system: System, scaling: Scaling, settings: TrainSettings) -> np.ndarray:
    """(n_diff + nu,) the window's distance unit per input, in network-input units: the
    pool's jitter (``operating_jitter`` of each state's range) and input spread
    (``operating_u_spread`` max moves)."""
    s = settings.sampling
    width = scaling.in_hi[:-1] - scaling.in_lo[:-1]
    phys = np.concatenate([float(s.operating_jitter) * (system.x_hi - system.x_lo)[: system.n_diff],
                           float(s.operating_u_spread) * np.asarray(system.du_max, np.float64)])
    return 2.0 * phys / width


def window_centres(bank: tuple[np.ndarray, np.ndarray], scaling: Scaling, spread: np.ndarray,
                   k: int) -> np.ndarray:
    """(k', n_diff + nu) centres in network-input units, k' = min(k, bank size): the
    farthest-point samples of the bank's (x, u) in units of ``spread``, from its first point
    (deterministic)."""
    v = np.concatenate([np.asarray(bank[0], np.float64), np.asarray(bank[1], np.float64)], axis=1)
    lo, hi = scaling.in_lo[:-1], scaling.in_hi[:-1]
    z = 2.0 * (v - lo) / (hi - lo) - 1.0
    y = z / spread
    k = min(int(k), y.shape[0])
    idx = [0]
    d2 = np.sum((y - y[0]) ** 2, axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d2))
        idx.append(i)
        d2 = np.minimum(d2, np.sum((y - y[i]) ** 2, axis=1))
    return z[np.asarray(idx)]


def split_init(init: Any) -> tuple[Any, Any]:
    """The global and local starting parameters from ``init``: a windowed model's parameters
    split into its two networks; a single network's for the global one (the local one then
    starts at random, None)."""
    if init is None:
        return None, None
    inner = init["params"]
    if "global_net" in inner:
        return {"params": inner["global_net"]}, {"params": inner["local_net"]}
    return init, None


def combine(system: System, settings: TrainSettings, glob: TrainResult, loc: TrainResult,
            bank: tuple[np.ndarray, np.ndarray]) -> TrainResult:
    """The windowed model from the global and local runs: the ``Windowed`` network, its
    parameters (both networks and the window), the global run's history and info with the
    local run's under ``"local"``."""
    spread = window_spread(system, glob.scaling, settings)
    centres = window_centres(bank, glob.scaling, spread, int(settings.local.centres))
    g = glob.net
    net = Windowed(width=g.width, depth=g.depth, out=g.out, activation=g.activation,
                   local_width=loc.net.width, local_depth=loc.net.depth,
                   centres=centres.shape[0], n_window=centres.shape[1],
                   radius=tuple(float(r) for r in settings.local.radius), dtype=g.dtype)
    params = {"params": {"global_net": glob.params["params"], "local_net": loc.params["params"]},
              "window": {"centres": jnp.asarray(centres, g.dtype),
                         "spread": jnp.asarray(spread, g.dtype)}}
    info = dict(glob.info)
    info["n_params"] = int(glob.info["n_params"]) + int(loc.info["n_params"])
    info["local"] = {**loc.info, "centres": int(centres.shape[0]),
                     "radius": [float(r) for r in settings.local.radius]}
    history = dict(glob.history)
    history["local"] = loc.history
    return TrainResult(params, net, glob.scaling, history, info)
