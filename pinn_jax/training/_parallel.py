"""Data parallelism: the devices of ``TrainSettings.devices`` and the placement of the pools."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
"""The mesh axis the collocation points are split over (``devices`` > 1)."""


def resolve_devices(spec: Any) -> list[Any]:
    """The devices of ``train.devices``: 1 (the default device), a count n (the first n of
    ``jax.devices()``) or ``"all"``; anything else, or more devices than there are, raises
    ``ValueError`` naming the key, the value and the available count."""
    if isinstance(spec, str) and spec.strip().lower() == "all":
        return list(jax.devices())
    if isinstance(spec, bool) or not isinstance(spec, (int, np.integer)) or spec < 1:
        raise ValueError(f"config train.devices={spec!r}: must be 1, a positive int or 'all'")
    avail = jax.devices()
    if spec > len(avail):
        raise ValueError(
            f"config train.devices={spec!r}: only {len(avail)} device(s) available "
            f"({avail[0].platform}, {avail[0].device_kind}); use train.devices=all or a count "
            f"<= {len(avail)} (on CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N "
            "makes N host devices)")
    return list(avail[: int(spec)])


def data_devices(settings: Any) -> list[Any]:
    """The devices of ``settings.devices`` (a ``TrainSettings``) for data-parallel training,
    after checking that every collocation axis splits evenly over them: a size not divisible
    by the device count raises ``ValueError`` naming its key."""
    spec = settings.devices
    devices = resolve_devices(spec)
    n = len(devices)
    if n > 1:
        sizes = {"train.adam.batch": int(settings.adam.batch),
                 "train.sampling.points": int(settings.sampling.points)}
        if settings.ntk.weighting == "ntk":
            sizes["train.ntk.points"] = min(int(settings.ntk.points),
                                            int(settings.sampling.points))
        if int(settings.lbfgs.steps) > 0:
            sizes["train.lbfgs.points"] = int(settings.lbfgs.points)
        for key, v in sizes.items():
            if v % n:
                raise ValueError(
                    f"config {key}={v}: must be divisible by the device count {n} of "
                    f"train.devices={spec!r} (the collocation points are split evenly over the "
                    "devices)")
    return devices


def _same(tree: Any) -> Any:
    return tree


class Placement(NamedTuple):
    """Where the training's arrays live: ``shard`` splits a pool along its point axis over the
    mesh (``data_sharding``), ``replicate`` copies parameters and weights to every device; on
    one device (``mesh`` None) both leave their argument as it is."""

    devices: list[Any]
    mesh: Mesh | None
    data_sharding: NamedSharding | None
    shard: Callable[[Any], Any]
    replicate: Callable[[Any], Any]


def placement(devices: list[Any]) -> Placement:
    """The ``Placement`` on ``devices`` (a 1-D mesh over ``DATA_AXIS`` when more than one)."""
    if len(devices) == 1:
        return Placement(devices, None, None, _same, _same)
    mesh = Mesh(np.asarray(devices), (DATA_AXIS,))
    data_sharding = NamedSharding(mesh, PartitionSpec(DATA_AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())
    return Placement(devices, mesh, data_sharding,
                     lambda tree: jax.device_put(tree, data_sharding),
                     lambda tree: jax.device_put(tree, replicated))
