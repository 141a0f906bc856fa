"""Hydra entry point: one closed loop, ``python -m pinn_jax.mpc``.

    python -m pinn_jax.mpc case=cstr model=pinn seed=0        # MPC on the shipped PINN
    python -m pinn_jax.mpc case=cstr model=true seed=0        # the same MPC on the true model
    python -m pinn_jax.mpc case=cstr model=casadi seed=0      # peer: CasADi + IPOPT (extra "peers")
    python -m pinn_jax.mpc --config-dir DIR case=NAME         # a user's case/NAME.yaml

Writes ``summary.json``, ``closed_loop.npz`` and ``fig_closed_loop.png`` (with an estimator,
``closed_loop.measured=[...] estimator.kind=ekf|mhe``, also ``fig_estimation.png``) into Hydra's run
directory (``hydra.run.dir=DIR`` places it).  A bad config exits with code 2 and a message
naming the key and the value, and leaves no run directory behind.
"""

from __future__ import annotations

import json
import os
from typing import Any

import hydra
from omegaconf import DictConfig

from pinn_jax import closed_loop
from pinn_jax.cli import config, setup
from pinn_jax.cli.runs import or_exit

config.register()


def prepare(cfg: Any) -> tuple[config.Experiment, closed_loop.Controller]:
    """The checked experiment of ``cfg`` and its controller (the model loaded); raises
    ``ValueError`` / ``ImportError`` before any work or file."""
    exp = setup.experiment(cfg)
    return exp, setup.controller(exp)


def finish(exp: config.Experiment, ctrl: closed_loop.Controller, out_dir: str,
           progress: bool = True) -> dict[str, Any]:
    """Run the closed loop, save ``summary.json`` / ``closed_loop.npz`` (and the figure when
    ``eval.figures``) into ``out_dir``."""
    res = exp.run(ctrl, progress=progress)
    closed_loop.save(res, out_dir, exp.provenance, system=exp.system)
    if exp.figures:
        from pinn_jax import plots

        plots.closed_loop_figure(exp.system, [res], os.path.join(out_dir, "fig_closed_loop.png"))
        if exp.estimator is not None:
            plots.estimation_figure(exp.system, [res], os.path.join(out_dir, "fig_estimation.png"))
    return res


def run_from_config(cfg: Any, out_dir: str, progress: bool = True) -> dict[str, Any]:
    """Check ``cfg`` (AppConfig), run its closed loop, save the results into ``out_dir``."""
    return finish(*prepare(cfg), out_dir, progress)


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="mpc")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    exp, ctrl = or_exit(prepare, cfg, run_dir=out_dir)
    res = finish(exp, ctrl, out_dir)
    print(json.dumps(res["summary"], indent=1, default=str))


__all__ = ["finish", "main", "prepare", "run_from_config"]
