"""Hydra launchers for sweeps (the ``sweeps`` extra): joblib runs a local multirun in parallel
jobs; the Slurm and local submitit launchers compose with the project's configs."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from hydra import compose, initialize_config_dir

from pinn_jax.cli import config as C

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_joblib_launcher_runs_a_seed_sweep_in_parallel(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "-m", "hydra/launcher=joblib",
                        "hydra.launcher.n_jobs=2", "case=cstr", "model=pinn",
                        f"model_dir={os.path.join(ROOT, 'models', 'cstr')}", "seed=0,1",
                        "closed_loop.steps=3", "eval.figures=false",
                        f"hydra.sweep.dir={sweep}"], cwd=str(tmp_path),
                       env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    seeds = sorted(json.loads((sweep / str(i) / "summary.json").read_text())["seed"]
                   for i in (0, 1))
    assert seeds == [0, 1]
    assert "Joblib.Parallel(n_jobs=2" in p.stdout + p.stderr  # the joblib launcher ran them


def test_submitit_launchers_compose_with_the_project_configs():
    C.register()
    with initialize_config_dir(version_base="1.3", config_dir=C.CONF_DIR):
        slurm = compose("mpc", overrides=["case=cstr", "hydra/launcher=submitit_slurm",
                                          "hydra.launcher.partition=cpu",
                                          "hydra.launcher.timeout_min=30"],
                        return_hydra_config=True)
        local = compose("scenarios", overrides=["case=cstr", "hydra/launcher=submitit_local"],
                        return_hydra_config=True)
        train = compose("train", overrides=["case=cstr", "hydra/launcher=joblib"],
                        return_hydra_config=True)
    assert slurm.hydra.launcher._target_.endswith("submitit_launcher.SlurmLauncher")
    assert slurm.hydra.launcher.partition == "cpu" and slurm.hydra.launcher.timeout_min == 30
    assert local.hydra.launcher._target_.endswith("submitit_launcher.LocalLauncher")
    assert train.hydra.launcher._target_.endswith("joblib_launcher.JoblibLauncher")
    assert slurm.mpc.P == 20 and local.scenarios.n == 16
