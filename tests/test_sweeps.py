"""Hydra launchers and sweepers for sweeps (the ``sweeps`` extra): joblib runs a local multirun
in parallel jobs; the Slurm and local submitit launchers compose with the project's configs;
the Optuna sweeper (``+sweep=optuna_recipe``) minimises the near-operation error that
``pinn_jax.train`` returns; ``hydra/launcher=ray`` composes without its plugin (the ``ray``
extra) and then fails before any job runs."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pinn_jax.cli import config, train

ROOT = os.path.join(os.path.dirname(__file__), "..")


@pytest.mark.slow  # two parallel CLI jobs
def test_joblib_launcher_runs_a_seed_sweep_in_parallel(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "-m", "hydra/launcher=joblib",
                        "hydra.launcher.n_jobs=2", "case=cstr", "model=pinn",
                        f"model_dir={os.path.join(ROOT, 'pinn_jax', 'models', 'cstr')}", "seed=0,1",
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
    config.register()
    with initialize_config_dir(version_base="1.3", config_dir=config.CONF_DIR):
        slurm = compose("mpc", overrides=["case=cstr", "hydra/launcher=submitit_slurm",
                                          "hydra.launcher.partition=cpu",
                                          "hydra.launcher.timeout_min=30"],
                        return_hydra_config=True)
        local = compose("scenarios", overrides=["case=cstr", "hydra/launcher=submitit_local"],
                        return_hydra_config=True)
        train_cfg = compose("train", overrides=["case=cstr", "hydra/launcher=joblib"],
                            return_hydra_config=True)
    assert slurm.hydra.launcher._target_.endswith("submitit_launcher.SlurmLauncher")
    assert slurm.hydra.launcher.partition == "cpu" and slurm.hydra.launcher.timeout_min == 30
    assert local.hydra.launcher._target_.endswith("submitit_launcher.LocalLauncher")
    assert train_cfg.hydra.launcher._target_.endswith("joblib_launcher.JoblibLauncher")
    assert slurm.mpc.P == 20 and local.scenarios.n == 16


# a PINN recipe small enough for a test: a few Adam steps, no L-BFGS, tiny evaluation sets
TINY_TRAIN = ["train.net.depth=2", "train.adam.steps=30", "train.adam.warmup=5",
              "train.adam.batch=64", "train.sampling.points=256", "train.sampling.resample_every=0",
              "train.sampling.operating_trajectories=4", "train.sampling.operating_steps=20",
              "train.ntk.points=32", "train.chunk=10", "eval.box_samples=32",
              "eval.near_trajectories=2", "eval.near_steps=10", "eval.near_samples=32",
              "eval.rollouts=2", "eval.rollout_steps=10", "eval.extrapolation_steps=12"]


def _train_multirun(tmp_path, *overrides, timeout=600):
    return subprocess.run([sys.executable, "-m", "pinn_jax.train", "-m", "case=cstr", *overrides],
                          cwd=str(tmp_path), env=dict(os.environ, JAX_PLATFORMS="cpu"),
                          capture_output=True, text=True, timeout=timeout)


def test_optuna_recipe_sweep_composes_with_real_keys():
    config.register()
    with initialize_config_dir(version_base="1.3", config_dir=config.CONF_DIR):
        cfg = compose("train", overrides=["case=cstr", "+sweep=optuna_recipe"],
                      return_hydra_config=True)
    sw = cfg.hydra.sweeper
    assert sw._target_.endswith("optuna_sweeper.OptunaSweeper")
    assert str(sw.direction) in ("minimize", "Direction.minimize")
    assert sw.sampler._target_ == "optuna.samplers.TPESampler" and sw.sampler.seed == 0
    assert sw.max_failure_rate == 0.0  # a failed trial fails the sweep
    assert "train.adam.lr" in sw.params and "log" in sw.params["train.adam.lr"]
    for key in sw.params:  # every searched key is a real key of the train config
        assert OmegaConf.select(cfg, key, default="<missing>") != "<missing>", key
    assert cfg.train.lbfgs.steps == 0 and cfg.train.adam.steps == 20000  # the screening budget


def test_near_operation_error_is_the_worst_state_median_and_never_a_stand_in():
    acc = {"near": {"CA": {"median": 0.02, "p95": 0.1}, "T": {"median": 0.005, "p95": 0.01}}}
    assert train.near_operation_error({"accuracy": acc}) == 0.02
    with pytest.raises(ValueError, match="no near-operation error"):
        train.near_operation_error({"accuracy_error": "the evaluation failed"})
    with pytest.raises(ValueError, match="diverged"):
        train.near_operation_error({"accuracy": {"near": {"CA": {"median": float("nan")}}}})


def test_optuna_sweep_fails_loudly_when_a_trial_fails(tmp_path):
    sweep = tmp_path / "sweep"
    p = _train_multirun(tmp_path, "+sweep=optuna_recipe", "hydra.sweeper.n_trials=2",
                        "train.adam.batch=999999", f"hydra.sweep.dir={sweep}", timeout=300)
    assert p.returncode == 2, p.stderr[-3000:]
    assert "error: config train.adam.batch=999999" in p.stderr
    assert not (sweep / "optimization_results.yaml").exists()


@pytest.mark.slow
def test_optuna_sweep_minimises_the_near_operation_error(tmp_path):
    sweep = tmp_path / "sweep"
    p = _train_multirun(tmp_path, "+sweep=optuna_recipe", "hydra.sweeper.n_trials=2",
                        "hydra.sweeper.n_jobs=1", "train.net.width=choice(8,16)", *TINY_TRAIN,
                        f"hydra.sweep.dir={sweep}")
    assert p.returncode == 0, p.stderr[-3000:]
    errors = []
    for i in (0, 1):
        acc = json.loads((sweep / str(i) / "metrics.json").read_text())["accuracy"]
        errors.append(max(s["median"] for s in acc["near"].values()))
    best = OmegaConf.load(sweep / "optimization_results.yaml")
    assert best.name == "optuna"
    assert best.best_value == pytest.approx(min(errors), rel=1e-12)
    trial = OmegaConf.load(sweep / str(errors.index(min(errors))) / "config.yaml")
    assert trial.train.adam.lr == pytest.approx(best.best_params["train.adam.lr"], rel=1e-12)
    assert trial.train.net.width == best.best_params["train.net.width"] in (8, 16)
    assert trial.train.lbfgs.steps == 0 and trial.train.adam.steps == 30


def test_ray_launcher_composes_without_the_plugin():
    config.register()
    with initialize_config_dir(version_base="1.3", config_dir=config.CONF_DIR):
        cfg = compose("train", overrides=["case=cstr", "hydra/launcher=ray",
                                          "+hydra.launcher.ray.init.num_cpus=2"],
                      return_hydra_config=True)
    assert cfg.hydra.launcher._target_ == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    assert cfg.hydra.launcher.ray.init.address is None and cfg.hydra.launcher.ray.init.num_cpus == 2
    assert OmegaConf.to_container(cfg.hydra.launcher.ray.remote) == {}


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None,
                    reason="hydra-ray-launcher is installed")
def test_ray_launcher_without_the_plugin_fails_before_any_job(tmp_path):
    sweep = tmp_path / "sweep"
    p = _train_multirun(tmp_path, "hydra/launcher=ray", "seed=0,1", f"hydra.sweep.dir={sweep}",
                        timeout=300)
    assert p.returncode != 0
    assert "Unknown plugin class : 'hydra_plugins.hydra_ray_launcher" in p.stderr
    assert not sweep.exists()  # nothing ran locally instead
