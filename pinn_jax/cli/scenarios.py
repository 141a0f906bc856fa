"""Hydra entry point: batched closed loops, ``python -m pinn_jax.scenarios``.

    python -m pinn_jax.scenarios case=cstr model=pinn scenarios.n=256 seed=0
    python -m pinn_jax.scenarios case=cstr model=true scenarios.n=64 scenarios.randomize=true \\
        scenarios.param_spread='{k0: 0.05}'

With ``scenarios.randomize=false`` scenario i is the closed loop of
``python -m pinn_jax.mpc seed=S+i`` (the same noise and settings).  Writes
``scenarios.json``, ``scenarios.npz`` and ``fig_scenarios.png`` (the envelope of the tracked
outputs, or of their tracking errors when the setpoints differ, and the ISE histogram) into
Hydra's run directory.  A bad config exits with code 2 naming the key, and leaves no run
directory behind.
"""

from __future__ import annotations

import json
import os
import sys as _sys
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from pinn_jax import closed_loop as CL
from pinn_jax import scenarios as SC
from pinn_jax.cli import config as C
from pinn_jax.cli import setup as S
from pinn_jax.cli._runs import discard_run_dir

C.register()


def scenario_set(exp: S.Experiment, n: int | None = None, seed: int | None = None,
                 steady: tuple[np.ndarray, np.ndarray] | None = None) -> SC.ScenarioSet:
    """The scenarios of the config: seeds ``seed .. seed + n - 1`` of the shipped schedule, or
    ``randomize=true`` draws from the steady-state map (``n`` and ``seed`` default to
    ``scenarios.n`` and the config's ``seed``; ``steady``: a map already computed)."""
    sc, sys = exp.cfg.scenarios, exp.system
    n = int(sc.n) if n is None else int(n)
    seed = exp.seed if seed is None else int(seed)
    if not sc.randomize:
        return SC.from_seeds(sys, exp.x0, exp.u_prev, exp.setpoint, seed + np.arange(n))
    if steady is None:
        steady = steady_map(exp)
    spread = OmegaConf.to_container(sc.param_spread) if sc.param_spread else {}
    return SC.randomized(sys, n=n, steps=exp.steps, tracked=exp.tracked,
                         segments=int(sc.segments), seed=seed, steady=steady,
                         param_spread=spread)


def steady_map(exp: S.Experiment) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state map of reachable setpoints (``scenarios.steady_samples`` inputs, drawn
    with the config's ``seed``)."""
    return SC.steady_state_map(exp.system, int(exp.cfg.scenarios.steady_samples), seed=exp.seed)


def plant_integrator(exp: S.Experiment):
    name = str(exp.cfg.scenarios.plant)
    if name == "accurate":
        return None
    return CL.true_integrator(name, int(exp.cfg.mpc.rk4_substeps))


def prepare(cfg: Any) -> tuple[S.Experiment, CL.Controller]:
    C.validate_scenarios(cfg)
    exp = S.experiment(cfg)
    return exp, S.controller(exp)


def finish(exp: S.Experiment, ctrl: CL.Controller, out_dir: str, progress: bool = True
           ) -> dict[str, Any]:
    from pinn_jax.io import write_json, write_npz

    scen = scenario_set(exp)
    sc = exp.cfg.scenarios
    res = SC.run_batch(exp.system, ctrl, exp.settings, scen, tracked=exp.tracked,
                       chunk=None if sc.chunk is None else int(sc.chunk),
                       plant=plant_integrator(exp),
                       capacity=None if sc.capacity is None else int(sc.capacity),
                       progress=progress)
    summary = dict(res["summary"], randomize=bool(sc.randomize),
                   param_spread=OmegaConf.to_container(sc.param_spread) if sc.param_spread
                   else {}, plant=str(sc.plant), **S.provenance(exp.cfg))
    write_npz(os.path.join(out_dir, "scenarios.npz"),
              {**res["records"], **{f"param_{k}": v for k, v in scen.params.items()}})
    write_json(os.path.join(out_dir, "scenarios.json"), summary)
    if exp.cfg.eval.figures:
        from pinn_jax import plots

        plots.scenarios_figure(exp.system, res, os.path.join(out_dir, "fig_scenarios.png"))
    return {"summary": summary, "records": res["records"]}


@hydra.main(version_base="1.3", config_path=C.CONF_DIR, config_name="scenarios")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    try:
        exp, ctrl = prepare(cfg)
    except (ValueError, ImportError) as err:
        discard_run_dir(out_dir)
        print(f"error: {err}", file=_sys.stderr)
        raise SystemExit(2) from err
    res = finish(exp, ctrl, out_dir)
    s = res["summary"]
    keys = ("case", "predictor", "n", "steps_total", "steps_per_s", "wall_s", "compile_s",
            "bound_violation_max", "move_violation_max", "fallbacks_total")
    print(json.dumps({k: s[k] for k in keys}, indent=1))


__all__ = ["finish", "main", "plant_integrator", "prepare", "scenario_set", "steady_map"]
