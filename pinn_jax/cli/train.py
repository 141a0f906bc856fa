"""Hydra entry point: ``python -m pinn_jax.train case=cstr`` (or ``case=electrochem``, or a
user's ``--config-dir DIR case=NAME``).

Overrides as usual (``train.adam.steps=2000 seed=3``), ``-m`` for multirun sweeps,
``preset=paper`` for the paper's own setting.  Writes a model directory at ``out_dir`` (by
default Hydra's run directory): parameters, the resolved config, metrics (loss, NTK weights,
accuracy) and figures.  A bad config exits with code 2 before any file is written.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from pinn_jax.cli import config
from pinn_jax.cli.provenance import versions
from pinn_jax.cli.runs import discard_run_dir

config.register()


def _initial(run: config.TrainRun) -> tuple[Any, dict[str, Any] | None]:
    """The parameters of ``train.init_from`` (checked against the configured network) and a
    record of that model (its path and accuracy), or (None, None) for a random start."""
    from pinn_jax import model

    if not run.init_from:
        return None, None
    net = run.train.net
    base_model = model.load_pinn(run.init_from, system=run.system,
                                 net={"width": net.width, "depth": net.depth,
                                      "activation": net.activation})
    if base_model.scaling.ansatz != str(net.ansatz):
        raise ValueError(f"config train.init_from={run.init_from!r}: that model uses "
                         f"ansatz {base_model.scaling.ansatz!r}, the config {net.ansatz!r}")
    base = {"path": os.path.abspath(run.init_from)}
    base_metrics = os.path.join(run.init_from, "metrics.json")
    if os.path.exists(base_metrics):
        with open(base_metrics) as fh:
            base["accuracy"] = json.load(fh).get("accuracy")
    return base_model.params, base


def _evaluate(run: config.TrainRun, result: Any, trained: Any, metrics: dict[str, Any],
              out_dir: str, cfg_yaml: str) -> dict[str, Any]:
    """The accuracy of the ``trained`` model into ``metrics``; a failed evaluation saves the
    model first, then raises ``ValueError`` saying so."""
    from pinn_jax import evaluate, model

    t1 = time.perf_counter()
    try:
        res = evaluate.evaluate(trained, run.eval)
    except ValueError as err:  # keep the trained model: save it, then report
        metrics["accuracy_error"] = str(err)
        model.save_model(out_dir, run.system, result.net, result.params, result.scaling,
                         config_yaml=cfg_yaml, metrics=metrics,
                         calibration=result.info.get("calibration"))
        raise ValueError(f"the model is saved in {out_dir}, but its evaluation failed: "
                         f"{err}") from err
    metrics["accuracy"] = evaluate.public(res)
    metrics["eval_time_s"] = time.perf_counter() - t1
    return res


def train_and_evaluate(cfg: Any, out_dir: str, progress: bool = True,
                       evaluate_model: bool = True, run: config.TrainRun | None = None
                       ) -> dict[str, Any]:
    """Train per ``cfg`` (an AppConfig DictConfig; ``run``: its ``config.train_run`` when
    already built), evaluate, write the model to ``out_dir``; returns the metrics."""
    import jax

    from pinn_jax import evaluate, model, training

    run = config.train_run(cfg) if run is None else run
    system = run.system
    init, base = _initial(run)
    os.makedirs(out_dir, exist_ok=True)
    ckpt = os.path.join(out_dir, "checkpoint.msgpack")
    t0 = time.perf_counter()
    result = training.train(system, run.train, seed=run.seed, checkpoint_path=ckpt,
                            progress=progress, init=init, data=run.data)
    t_train = time.perf_counter() - t0
    metrics: dict[str, Any] = {"system": system.source or system.name, "train_time_s": t_train,
                               **result.info, "history": result.history, "versions": versions(),
                               "devices": [str(d) for d in jax.devices()]}
    if base is not None:
        metrics["init_from"] = base
    cfg_yaml = OmegaConf.to_yaml(config.with_sizes(cfg, system), resolve=True)
    res = None
    calib = result.info.get("calibration")
    if evaluate_model:  # a calibrated model is evaluated on the equations it was trained on
        fitted = system if calib is None else training.calibrated(system, calib["params"])
        res = _evaluate(run, result, model.from_training(result, fitted), metrics, out_dir,
                        cfg_yaml)
    model.save_model(out_dir, system, result.net, result.params, result.scaling,
                     config_yaml=cfg_yaml, metrics=metrics,
                     calibration=calib)
    for path in (ckpt, f"{ckpt}.local", f"{ckpt}.joint"):
        if os.path.exists(path):
            os.unlink(path)
    if res is not None and run.figures:
        from pinn_jax import plots

        loaded = model.load_pinn(out_dir, system=system)
        plots.model_figures(loaded, res, out_dir, history=result.history)
    if res is not None:
        print(evaluate.format_table(metrics["accuracy"], system))
    return metrics


def near_operation_error(metrics: dict[str, Any]) -> float:
    """The objective of a sweep (``hydra/sweeper=optuna``): the near-operation one-step error
    of the evaluation, ``metrics["accuracy"]["near"]``, as the median of its worst state (the
    states scaled as in the accuracy table).  A missing or non-finite figure raises
    ``ValueError``: a sweep never sees a stand-in number."""
    try:
        near = metrics["accuracy"]["near"]
        value = max(float(s["median"]) for s in near.values())
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"the evaluation gave no near-operation error: {err!r}") from err
    if not math.isfinite(value):
        raise ValueError(f"the near-operation error is {value}: the training diverged")
    return value


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    """Train and evaluate; returns ``near_operation_error`` (what a sweeper minimises).  A bad
    config or a failed run exits with code 2 (in a multirun: the whole sweep)."""
    from hydra.core.hydra_config import HydraConfig

    out_dir = cfg.out_dir
    try:
        run = config.train_run(cfg)
    except ValueError as err:
        discard_run_dir(HydraConfig.get().runtime.output_dir)
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from err
    try:
        error = near_operation_error(train_and_evaluate(cfg, out_dir, progress=True, run=run))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from err
    print(json.dumps({"model_dir": os.path.abspath(out_dir), "near_operation_error": error}))
    return error
