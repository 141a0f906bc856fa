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

The plant (``scenarios.plant``) is by default the ``checked`` one: explicit RK4 with
``scenarios.plant_substeps`` steps per sampling step, after the run checked against the
accurate integrator on ``scenarios.plant_check`` of the visited steps
(``pinn_jax.scenarios.check_plant``, reported as ``plant_check`` in ``scenarios.json``).  When
the check fails (a deviation above ``scenarios.plant_tol`` relative per step) the run says so
on stderr and, for the ``checked`` plant, exits with code 3 after writing its files.
``scenarios.plant=accurate`` is the sequential loop's plant (no check needed).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig

from pinn_jax import closed_loop, reference, scenarios
from pinn_jax.cli import config, setup
from pinn_jax.cli.runs import or_exit

config.register()

PLANT_CHECK_FAILED = 3
"""The exit code of a run whose ``checked`` plant failed its check (the files are written)."""


def scenario_set(exp: setup.Experiment, n: int | None = None, seed: int | None = None,
                 steady: tuple[np.ndarray, np.ndarray] | None = None) -> scenarios.ScenarioSet:
    """The scenarios of the config: seeds ``seed .. seed + n - 1`` of the shipped schedule, or
    ``randomize=true`` draws from the steady-state map (``n`` and ``seed`` default to
    ``scenarios.n`` and the config's ``seed``; ``steady``: a map already computed)."""
    sc, system = exp.scenarios, exp.system
    n = int(sc.n) if n is None else int(n)
    seed = exp.seed if seed is None else int(seed)
    if not sc.randomize:
        return scenarios.from_seeds(system, exp.x0, exp.u_prev, exp.setpoint, seed + np.arange(n))
    if steady is None:
        steady = steady_map(exp)
    return scenarios.randomized(system, n=n, steps=exp.steps, tracked=exp.tracked,
                                segments=int(sc.segments), seed=seed, steady=steady,
                                param_spread=dict(sc.param_spread))


def steady_map(exp: setup.Experiment) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state map of reachable setpoints (``scenarios.steady_samples`` inputs, drawn
    with the config's ``seed``)."""
    return scenarios.steady_state_map(exp.system, exp.scenarios.steady_samples, seed=exp.seed)


def plant_integrator(exp: setup.Experiment) -> reference.Integrator | None:
    """The plant integrator of ``scenarios.plant`` (None: the accurate one)."""
    return scenarios.plant_integrator(exp.scenarios.plant, rk4_substeps=exp.rk4_substeps,
                                      substeps=exp.scenarios.plant_substeps)


def prepare(cfg: Any) -> tuple[setup.Experiment, closed_loop.Controller]:
    exp = setup.experiment(cfg, batch=True)
    return exp, setup.controller(exp)


def finish(exp: setup.Experiment, ctrl: closed_loop.Controller, out_dir: str,
           progress: bool = True) -> dict[str, Any]:
    """Run the batch, write ``scenarios.json``, ``scenarios.npz`` and the figure; returns the
    summary and the records."""
    from pinn_jax.io import write_json, write_npz

    scen = scenario_set(exp)
    sc = exp.scenarios
    res = scenarios.run_batch(exp.system, ctrl, exp.settings, scen, tracked=exp.tracked,
                              chunk=sc.chunk, plant=plant_integrator(exp), capacity=sc.capacity,
                              progress=progress, plant_check=sc.plant_check,
                              plant_tol=sc.plant_tol)
    summary = dict(res["summary"], randomize=bool(sc.randomize),
                   param_spread=dict(sc.param_spread), plant=str(sc.plant), **exp.provenance)
    write_npz(os.path.join(out_dir, "scenarios.npz"),
              {**res["records"], **{f"param_{k}": v for k, v in scen.params.items()}})
    write_json(os.path.join(out_dir, "scenarios.json"), summary)
    if exp.figures:
        from pinn_jax import plots

        plots.scenarios_figure(exp.system, res, os.path.join(out_dir, "fig_scenarios.png"))
    return {"summary": summary, "records": res["records"]}


def plant_check_failed(summary: dict[str, Any]) -> str | None:
    """A message for stderr when the run's plant check failed, else None."""
    check = summary.get("plant_check")
    if check is None or check["ok"]:
        return None
    return (f"PLANT CHECK FAILED: the {check['plant']} plant deviates from the accurate "
            f"integrator by up to {check['max_rel_error']:.3g} relative per step (tolerance "
            f"{check['tol']:g}, {check['plant_failures']} failed steps; worst: scenario "
            f"{(check['worst'] or {}).get('scenario')} step {(check['worst'] or {}).get('step')})"
            f": raise scenarios.plant_substeps or use scenarios.plant=accurate")


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="scenarios")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    exp, ctrl = or_exit(prepare, cfg, run_dir=out_dir)
    res = finish(exp, ctrl, out_dir)
    s = res["summary"]
    keys = ("case", "predictor", "n", "steps_total", "steps_per_s", "wall_s", "compile_time_s",
            "max_bound_violation", "max_move_violation", "fallbacks", "plant_integrator")
    brief = {k: s[k] for k in keys}
    if s["plant_check"] is not None:
        brief["plant_check"] = {k: s["plant_check"][k]
                                for k in ("ok", "max_rel_error", "tol", "states_checked")}
    print(json.dumps(brief, indent=1))
    failed = plant_check_failed(s)
    if failed:
        print("\n" + "!" * 79 + f"\n{failed}\n" + "!" * 79, file=sys.stderr)
        if exp.scenarios.plant == "checked":
            raise SystemExit(PLANT_CHECK_FAILED)


__all__ = ["PLANT_CHECK_FAILED", "finish", "main", "plant_check_failed", "plant_integrator",
           "prepare", "scenario_set", "steady_map"]
