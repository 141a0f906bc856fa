"""The train state pytree, the result of a training run, checkpoints, and the divergence error."""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import flax.serialization

from pinn_jax._types import Array
from pinn_jax.io import write_bytes
from pinn_jax.nets import Scaling


class TrainingDiverged(RuntimeError):
    """A non-finite loss or weight appeared; the message names the step and the term."""


class TrainState(NamedTuple):
    """Parameters, Adam state, loss weights by term, PRNG key and Adam step count."""

    params: Any
    opt_state: Any
    weights: dict[str, Array]
    key: Array
    step: Array


class TrainResult(NamedTuple):
    """Trained parameters of ``net`` under ``scaling``; ``history`` (``adam``, ``ntk_weights``,
    ``ntk_traces``, ``lbfgs``) and ``info`` (sizes, times, final weights, devices)."""

    params: Any
    net: nn.Module
    scaling: Scaling
    history: dict[str, Any]
    info: dict[str, Any]


def save_checkpoint(path: str, state: TrainState) -> None:
    """Write the train state atomically (temporary file, then rename)."""
    write_bytes(path, flax.serialization.to_bytes(state))


def load_checkpoint(path: str, template: TrainState) -> TrainState:
    """The train state of ``path``, shaped like ``template``."""
    with open(path, "rb") as fh:
        return flax.serialization.from_bytes(template, fh.read())
