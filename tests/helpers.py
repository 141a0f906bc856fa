"""Tiny training configs for fast tests."""

from __future__ import annotations

from pinn_jax.cli import config


def tiny_cfg(system: str = "cstr", **train_overrides):
    base = {
        "system": system,
        "train": {
            "stages": ["adam", "lbfgs"],
            "precision": "float32",
            "chunk": 10,
            "checkpoint_every": 20,
            "net": {"width": 8, "depth": 2,
                    "ansatz": "plain"},
            "sampling": {"points": 256, "operating_fraction": 0.0, "resample_every": 20},
            "adam": {"steps": 40, "batch": 64, "warmup": 5},
            "lbfgs": {"steps": 0, "points": 128},
            "ntk": {"every": 20, "points": 16},
        },
        "eval": {"box_samples": 16, "near_trajectories": 2, "near_steps": 6, "near_samples": 8,
                 "rollouts": 2, "rollout_steps": 6, "rollout_hold": 3, "extrapolation_steps": 12,
                 "figures": False},
    }
    for k, v in train_overrides.items():
        node = base["train"]
        *path, last = k.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    return config.structured(base)


def tiny_settings(system: str = "cstr", **train_overrides):
    """The ``training.TrainSettings`` of ``tiny_cfg(system, **train_overrides)``."""
    return config.train_settings(tiny_cfg(system, **train_overrides))
