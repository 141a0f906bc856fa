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
import sys as _sys
import time
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from pinn_jax.cli import config as C
from pinn_jax.cli._runs import discard_run_dir
from pinn_jax.cli.setup import versions

C.register()


def train_and_evaluate(cfg: Any, out_dir: str, progress: bool = True,
                       evaluate_model: bool = True) -> dict[str, Any]:
    """Train per ``cfg`` (an AppConfig DictConfig), evaluate, write the model to ``out_dir``."""
    import jax

    from pinn_jax import evaluate as E
    from pinn_jax import model as M
    from pinn_jax import training

    C.validate_train(cfg)
    sys = C.system(cfg)
    init, base = None, None
    if cfg.train.init_from:
        base_model = M.load_pinn(str(cfg.train.init_from), system=sys,
                                 net={k: cfg.train.net[k] for k in ("width", "depth", "activation")})
        if base_model.scaling.ansatz != str(cfg.train.net.ansatz):
            raise ValueError(f"config train.init_from={cfg.train.init_from!r}: that model uses "
                             f"ansatz {base_model.scaling.ansatz!r}, the config "
                             f"{cfg.train.net.ansatz!r}")
        init = base_model.params
        base = {"path": os.path.abspath(str(cfg.train.init_from))}
        base_metrics = os.path.join(str(cfg.train.init_from), "metrics.json")
        if os.path.exists(base_metrics):
            with open(base_metrics) as fh:
                base["accuracy"] = json.load(fh).get("accuracy")
    os.makedirs(out_dir, exist_ok=True)
    ckpt = os.path.join(out_dir, "checkpoint.msgpack")
    t0 = time.perf_counter()
    result = training.train(sys, cfg.train, seed=int(cfg.seed), checkpoint_path=ckpt,
                            progress=progress, init=init)
    t_train = time.perf_counter() - t0
    model = M.from_training(result, sys)
    metrics: dict[str, Any] = {"system": sys.source or sys.name, "train_time_s": t_train,
                               **result.info, "history": result.history, "versions": versions(),
                               "devices": [str(d) for d in jax.devices()]}
    if base is not None:
        metrics["init_from"] = base
    res = None
    cfg_yaml = OmegaConf.to_yaml(cfg, resolve=True)
    if evaluate_model:
        t1 = time.perf_counter()
        try:
            res = E.evaluate(model, cfg.eval)
        except ValueError as err:  # keep the trained model: save it, then report
            metrics["accuracy_error"] = str(err)
            M.save_model(out_dir, sys, result.net, result.params, result.scaling,
                         config_yaml=cfg_yaml, metrics=metrics)
            raise ValueError(f"the model is saved in {out_dir}, but its evaluation failed: "
                             f"{err}") from err
        metrics["accuracy"] = E.public(res)
        metrics["eval_time_s"] = time.perf_counter() - t1
    M.save_model(out_dir, sys, result.net, result.params, result.scaling, config_yaml=cfg_yaml,
                 metrics=metrics)
    if os.path.exists(ckpt):
        os.unlink(ckpt)
    if res is not None and cfg.eval.figures:
        from pinn_jax import plots

        loaded = M.load_pinn(out_dir, system=sys)
        plots.model_figures(loaded, res, out_dir, history=result.history)
    if res is not None:
        print(E.format_table(metrics["accuracy"], sys))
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


@hydra.main(version_base="1.3", config_path=C.CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    """Train and evaluate; returns ``near_operation_error`` (what a sweeper minimises).  A bad
    config or a failed run exits with code 2 (in a multirun: the whole sweep)."""
    from hydra.core.hydra_config import HydraConfig

    out_dir = cfg.out_dir
    try:
        C.validate_train(cfg)
    except ValueError as err:
        discard_run_dir(HydraConfig.get().runtime.output_dir)
        print(f"error: {err}", file=_sys.stderr)
        raise SystemExit(2) from err
    try:
        error = near_operation_error(train_and_evaluate(cfg, out_dir, progress=True))
    except ValueError as err:
        print(f"error: {err}", file=_sys.stderr)
        raise SystemExit(2) from err
    print(json.dumps({"model_dir": os.path.abspath(out_dir), "near_operation_error": error}))
    return error
