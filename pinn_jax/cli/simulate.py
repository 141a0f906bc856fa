"""Hydra entry point: ``python -m pinn_jax.simulate case=NAME [plant.params.P=V ...]``.

Simulates the plant (the case's system with ``plant.params`` applied) for ``simulate.steps``
sampling steps and writes the measured trajectory to ``simulate.out`` in the CSV format of
``pinn_jax.data``.  ``simulate.inputs=walk``: from the closed loop's start state, inputs from a
random walk within the bounds and the move limits (a move every ``simulate.hold`` steps, drawn
with ``seed``), the system's measurement noise added (``simulate.noise``);
``simulate.inputs=closed_loop``: the closed loop of the config (``model=...``, its setpoints,
its noise) on the plant.  A bad config exits with code 2 and writes nothing.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig

from pinn_jax.cli import config, setup
from pinn_jax.cli.runs import discard_run_dir

config.register()

INPUTS = ("walk", "closed_loop")


def _check(cfg: Any, system: Any) -> tuple[int, ...]:
    """The checks of the ``simulate`` section; the measured state indices."""
    sim = cfg.simulate
    if int(sim.steps) < 2:
        config.fail("simulate.steps", sim.steps, "must be >= 2")
    if sim.inputs not in INPUTS:
        config.fail("simulate.inputs", sim.inputs, f"must be one of {list(INPUTS)}")
    if int(sim.hold) < 1:
        config.fail("simulate.hold", sim.hold, "must be >= 1")
    if not str(sim.out).lower().endswith(".csv"):
        config.fail("simulate.out", sim.out, "must name a .csv file")
    meas = tuple(range(system.nx)) if sim.measured is None else tuple(int(i) for i in sim.measured)
    if not meas or any(not 0 <= i < system.nx for i in meas) or len(set(meas)) != len(meas):
        config.fail("simulate.measured", list(meas), f"must list distinct state indices in "
                        f"[0, {system.nx - 1}]")
    return meas


def walk_data(exp: config.Experiment, steps: int, hold: int, noise: bool, seed: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (N,), u (N, nu), x (N, nx)): the plant under a random input walk from the
    experiment's start, measured with the system's noise when ``noise``."""
    import jax

    from pinn_jax import reference
    from pinn_jax.training import random_input_sequences

    system = exp.system
    plant = exp.plant_system or system
    us = np.asarray(random_input_sequences(system, jax.random.PRNGKey(seed), 1, steps, hold,
                                           u0=exp.u_prev))[0]
    xs = np.asarray(reference.rollout(plant, exp.x0, us[:-1]))
    x = np.vstack([exp.x0[None], xs])
    if noise:
        x = x + np.random.default_rng(seed).normal(0.0, system.noise_std, x.shape)
    return np.arange(steps) * system.dt, us, x


def simulate(cfg: Any) -> dict[str, Any]:
    """Check ``cfg``, simulate, write ``simulate.out``; returns a summary of the file."""
    from pinn_jax import data

    exp = setup.experiment(cfg, steps=int(cfg.simulate.steps))
    system = exp.system
    meas = _check(cfg, system)
    sim = cfg.simulate
    if sim.inputs == "walk":
        t, u, x = walk_data(exp, int(sim.steps), int(sim.hold), bool(sim.noise), int(cfg.seed))
    else:
        res = exp.run(setup.controller(exp), progress=False)
        rec = res["records"]
        t, u, x = np.asarray(rec["t"])[: exp.steps], rec["u"], rec["x_measured"]
    out = os.path.abspath(str(sim.out))
    data.write_csv(out, system, t, u, x, meas)  # checked as users' files are, then written
    return {"out": out, "rows": int(len(t)), "inputs": str(sim.inputs),
            "measured": [system.state_names[i] for i in meas],
            "plant_params": dict((exp.plant_system or system).params)}


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="simulate")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    try:
        summary = simulate(cfg)
    except (ValueError, ImportError) as err:
        discard_run_dir(HydraConfig.get().runtime.output_dir)
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from err
    print(json.dumps(summary, indent=1))


__all__ = ["INPUTS", "main", "simulate", "walk_data"]
