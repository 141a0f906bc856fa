"""Training throughput (``training``) and the shipped model's recorded accuracy
(``accuracy``)."""

from __future__ import annotations

import json
import os

from pinn_jax import training
from pinn_jax.cli import config, setup

from ._case import Case


def adam_throughput(case: Case) -> dict:
    """Adam throughput at the case's default batch, float32 and float64: steps/s from the
    chunk timestamps of one run of ``--train-steps`` steps, the first chunk (compilation)
    excluded."""
    out = {}
    steps = case.args.train_steps
    chunk = max(steps // 5, 1)
    for prec in ("float32", "float64"):
        c = setup.compose_case(case.name, [
            f"train.precision={prec}", f"train.adam.steps={5 * chunk}", "train.lbfgs.steps=0",
            "train.stages=[adam]", "train.local.enabled=false",
            f"train.chunk={chunk}", "train.ntk.every=100000",
            "train.sampling.operating_fraction=0.0"],
            config_name="train", config_dir=case.args.config_dir)
        settings = config.train_settings(c)
        h = training.train(case.exp.system, settings, seed=0, progress=False).history["adam"]
        per = (h["time_s"][-1] - h["time_s"][0]) / (h["step"][-1] - h["step"][0])
        batch = int(settings.adam.batch)
        out[prec] = {"adam_steps_per_s": 1.0 / per, "points_per_s": batch / per,
                     "batch": batch, "steps_timed": h["step"][-1] - h["step"][0]}
    return out


def accuracy(case: Case) -> dict:
    """The ``accuracy`` block of the case model's ``metrics.json`` (``{"missing": path}``
    without one)."""
    path = os.path.join(str(case.model.path), "metrics.json")
    if not os.path.exists(path):
        return {"missing": path}
    with open(path) as fh:
        return json.load(fh).get("accuracy", {})


def recipes(case: Case) -> dict:
    """The validation error over wall time of the default recipe and of the Adam-only recipe
    (``preset=adam``), each trained to its end in this process, one after the other: the
    error curves (s, error in the evaluation's units), the final errors and the wall times.
    Skipped (None) unless ``--recipes`` names the case: each recipe takes minutes."""
    if case.name not in (case.args.recipes or []):
        return None
    out = {}
    for name, extra in (("default", []), ("adam", ["preset=adam"])):
        c = setup.compose_case(case.name, [*extra, "train.validation.record=true"],
                               config_name="train", config_dir=case.args.config_dir)
        settings = config.train_settings(c)
        res = training.train(case.exp.system, settings, seed=0, progress=False)
        v = res.history["validation"]
        out[name] = {"stages": list(settings.stages), "n_params": res.info["n_params"],
                     "precision": settings.precision, "time_s": v["time_s"],
                     "error": v["error"], "final_error": v["error"][-1],
                     "train_time_s": sum(res.info[f"{k}_time_s"]
                                         for k in ("adam", "lbfgs", "gauss_newton"))}
    out["final_error_ratio_adam_vs_default"] = (out["adam"]["final_error"]
                                                / out["default"]["final_error"])
    return out
