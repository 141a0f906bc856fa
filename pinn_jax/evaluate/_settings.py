"""The evaluation settings (the ``eval`` section of the config;
``pinn_jax.cli.config.eval_settings`` builds and checks them from a config)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EvalSettings:
    """Sizes and seed of the four accuracy sets.  ``box_samples`` one-step samples over the
    box; ``near_samples`` one-step samples from ``near_trajectories`` trajectories of
    ``near_steps`` steps (inputs moved every ``near_hold`` steps); ``rollouts`` rollouts of
    ``rollout_steps`` steps, input levels held ``rollout_hold`` steps (``rollout_inputs``
    ``"levels"``: uniform in the bounds; ``"walk"``: moves of up to ``rollout_walk_moves`` max
    moves from the last level); an extrapolation sequence of ``extrapolation_steps`` steps."""

    seed: int = 20_231
    box_samples: int = 1000
    near_trajectories: int = 20
    near_steps: int = 50
    near_samples: int = 1000
    near_hold: int = 3
    rollouts: int = 20
    rollout_steps: int = 90
    rollout_hold: int = 10
    rollout_inputs: str = "levels"
    rollout_walk_moves: float = 2.0
    extrapolation_steps: int = 90
