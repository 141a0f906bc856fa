"""Steering a training run: a held-out validation error against the reference integrator, a
wall-clock budget and a target error, asked between the chunks of every stage (``Steer``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax.nets import Scaling, apply_pinn
from pinn_jax.systems.base import System
from pinn_jax.training._sampling import near_set, true_step_fn
from pinn_jax.training._settings import TrainSettings

STAGES = ("adam", "lbfgs", "gauss_newton")
"""The training stages ``train.stages`` may list, run in the listed order."""


def validation_set(system: System, samples: int, seed: int) -> tuple[np.ndarray, ...]:
    """``samples`` one-step samples near operation (``near_set`` drawn with ``seed``: the
    evaluation's kind of set, another draw): states (n, nx), inputs (n, nu) and the reference
    integrator's next states (n, nx)."""
    x, u = near_set(system, jax.random.PRNGKey(int(seed)), 16, 50, int(samples), 3)
    return x, u, np.asarray(true_step_fn(system)(x, u))


def make_validation(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings
                    ) -> Callable[[Any], float]:
    """``error(params) -> float``: the validation error of the network's one-step prediction on
    the held-out set (``validation_set``), the worst state's median of |pred - true| in the
    evaluation's units (``System.accuracy_scale``)."""
    vs = settings.validation
    x, u, true = validation_set(system, int(vs.samples), int(vs.seed))
    scale = np.asarray(system.accuracy_scale)
    nd = system.n_diff

    @jax.jit
    def predict(params):
        dtype = jax.tree_util.tree_leaves(params)[0].dtype
        t = jnp.full((x.shape[0],), system.dt, dtype)
        return apply_pinn(net, params, scaling, jnp.asarray(x[:, :nd], dtype),
                          jnp.asarray(u, dtype), t, system)

    def error(params) -> float:
        err = np.abs(np.asarray(predict(params), np.float64) - true) / scale
        value = float(np.max(np.median(err, axis=0)))
        return value if np.isfinite(value) else float("inf")

    return error


class Steer:
    """Asked after every chunk of every stage (``__call__(stage, step, params, loss)``): it
    records the validation error every ``validation.<stage>_every`` steps (when a budget or a
    target is set, or ``validation.record``) and returns why training stops (``"time_budget_s"``
    once the run's wall time reaches ``time_budget_s``, ``"target_error"`` once the validation
    error is at most ``target_error``) or None.  ``history``: stage, step, time_s, error.
    ``net_params`` takes the network's parameters out of what the stages train."""

    def __init__(self, net: nn.Module, scaling: Scaling, system: System,
                 settings: TrainSettings, t_start: float | None = None,
                 net_params: Callable[[Any], Any] | None = None) -> None:
        vs = settings.validation
        self.budget = settings.time_budget_s
        self.target = settings.target_error
        self.every = {"adam": int(vs.adam_every), "lbfgs": int(vs.lbfgs_every),
                      "gauss_newton": int(vs.gauss_newton_every)}
        active = self.target is not None or bool(vs.record)
        self.error_fn = make_validation(net, scaling, system, settings) if active else None
        self.t_start = time.perf_counter() if t_start is None else t_start
        self.last: dict[str, int] = {}
        self.last_error = float("nan")
        self.history: dict[str, list] = {"stage": [], "step": [], "time_s": [], "error": []}
        self.stopped: dict[str, Any] | None = None
        self.net_params = net_params

    def elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def _validate(self, stage: str, step: int, params: Any) -> None:
        every = self.every[stage]
        due = step // every > self.last.get(stage, 0) // every if every > 0 else False
        self.last[stage] = step
        if self.error_fn is None or not due:
            return
        self.last_error = self.error_fn(
            params if self.net_params is None else self.net_params(params))
        for k, v in (("stage", stage), ("step", step), ("time_s", self.elapsed()),
                     ("error", self.last_error)):
            self.history[k].append(v)

    def __call__(self, stage: str, step: int, params: Any, loss: float) -> str | None:
        del loss
        self._validate(stage, int(step), params)
        reason = None
        if self.target is not None and self.last_error <= self.target:
            reason = "target_error"
        elif self.budget is not None and self.elapsed() >= self.budget:
            reason = "time_budget_s"
        if reason is not None:
            self.stopped = {"reason": reason, "stage": stage, "step": int(step),
                            "time_s": self.elapsed(), "validation_error": self.last_error}
        return reason

    def postfix(self) -> str:
        """The validation error for a progress bar ('' before the first)."""
        return "" if not np.isfinite(self.last_error) else f" val {self.last_error:.2e}"
