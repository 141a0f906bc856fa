"""The ``train`` and ``eval`` sections as typed settings (``training.TrainSettings``,
``evaluate.EvalSettings``), every check where the settings are built."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from typing import Any, NamedTuple

from omegaconf import OmegaConf

from pinn_jax import evaluate, reference, training
from pinn_jax.cli.config import _checks
from pinn_jax.cli.config._checks import fail, plain
from pinn_jax.systems.base import System


def _fill(cls: type, node: Any) -> Any:
    """An instance of the frozen dataclass ``cls`` from the config node of the same fields
    (nested dataclasses recursively, lists as tuples; keys ``cls`` lacks are left out)."""
    values = {}
    for f in dataclasses.fields(cls):
        v = node[f.name]
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(
                f.default_factory):
            values[f.name] = _fill(f.default_factory, v)
            continue
        v = plain(v)
        values[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**values)


def _check_stages(t: Any) -> None:
    """``train.stages``, the Gauss-Newton and validation sections, the budget and the target."""
    stages = list(plain(t.stages))
    for name in stages:
        if name not in training.STAGES:
            fail("train.stages", stages, f"unknown stage {name!r}; the stages are "
                 f"{list(training.STAGES)}")
    if not stages or len(set(stages)) != len(stages):
        fail("train.stages", stages, "must list each stage at most once, at least one")
    if sum(int(t[name].steps) for name in stages) == 0:
        fail("train.stages", stages, "the listed stages have no steps (every <stage>.steps is 0)")
    for key in ("gauss_newton.points", "gauss_newton.resample_every", "gauss_newton.line_search",
                "gauss_newton.damping", "gauss_newton.max_params", "gauss_newton.self_loop_steps",
                "validation.samples"):
        v = OmegaConf.select(t, key)
        if not v > 0:
            fail(f"train.{key}", v, "must be > 0")
    for key in ("gauss_newton.steps", "gauss_newton.rar_candidates", "validation.adam_every",
                "validation.lbfgs_every", "validation.gauss_newton_every"):
        v = OmegaConf.select(t, key)
        if v < 0:
            fail(f"train.{key}", v, "must be >= 0")
    gn = t.gauss_newton
    if gn.gram not in ("float64", "float32"):
        fail("train.gauss_newton.gram", gn.gram, "must be float64 or float32")
    if gn.linalg not in ("auto", "host", "xla", "matrix_free"):
        fail("train.gauss_newton.linalg", gn.linalg, "must be auto, host, xla or matrix_free")
    for key in ("max_jacobian_mb", "matrix_free_steps", "matrix_free_tol"):
        if not (math.isfinite(gn[key]) and gn[key] > 0):
            fail(f"train.gauss_newton.{key}", gn[key], "must be a finite number > 0")
    if not (math.isfinite(gn.box_weight) and gn.box_weight > 0):
        fail("train.gauss_newton.box_weight", gn.box_weight, "must be a finite number > 0")
    if gn.box_weight != 1.0 and gn.rar_candidates > 0:
        fail("train.gauss_newton.box_weight", gn.box_weight,
             "must be 1 with pools chosen by residual (gauss_newton.rar_candidates > 0)")
    if not (math.isfinite(gn.robust_scale) and gn.robust_scale >= 0):
        fail("train.gauss_newton.robust_scale", gn.robust_scale,
             "must be 0 (off) or a finite number > 0")
    if not (math.isfinite(gn.short_step) and 0 < gn.short_step < 1):
        fail("train.gauss_newton.short_step", gn.short_step, "must be in (0, 1)")
    if not (math.isfinite(gn.short_growth) and gn.short_growth >= 1):
        fail("train.gauss_newton.short_growth", gn.short_growth, "must be a finite number >= 1")
    if gn.cg_steps < 0:
        fail("train.gauss_newton.cg_steps", gn.cg_steps, "must be >= 0")
    if not 0.0 <= gn.self_loop_fraction < 1.0:
        fail("train.gauss_newton.self_loop_fraction", gn.self_loop_fraction, "must be in [0, 1)")
    if 0 < gn.rar_candidates < gn.points:
        fail("train.gauss_newton.rar_candidates", gn.rar_candidates,
             f"must be 0 (off) or at least gauss_newton.points={gn.points}")
    for key in ("time_budget_s", "target_error"):
        v = t[key]
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v) and v > 0):
            fail(f"train.{key}", v, "must be a finite number > 0 (or null: none)")


def _check_local(t: Any) -> None:
    """``train.local``: the local network's size, pool, weights and window."""
    loc = t.local
    if not loc.enabled:
        return
    for key in ("width", "depth", "centres"):
        if not int(loc[key]) > 0:
            fail(f"train.local.{key}", loc[key], "must be > 0")
    if int(loc.gauss_newton_steps) < 0:
        fail("train.local.gauss_newton_steps", loc.gauss_newton_steps, "must be >= 0")
    for key in ("operating_fraction", "operating_level_fraction"):
        if not 0.0 <= float(loc[key]) <= 1.0:
            fail(f"train.local.{key}", loc[key], "must be in [0, 1]")
    if not float(loc.operating_fraction) > 0:
        fail("train.local.operating_fraction", loc.operating_fraction,
             "must be > 0: the window's centres are the local pool's bank")
    if not (math.isfinite(loc.robust_scale) and loc.robust_scale >= 0):
        fail("train.local.robust_scale", loc.robust_scale, "must be 0 (off) or a finite number > 0")
    r = list(plain(loc.radius))
    if len(r) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in r) \
            or not 0 <= r[0] < r[1]:
        fail("train.local.radius", r, "must be two finite numbers 0 <= r0 < r1")
    if not (t.sampling.operating_jitter > 0 and t.sampling.operating_u_spread > 0):
        fail("train.sampling.operating_jitter", t.sampling.operating_jitter,
             "a local network needs operating_jitter > 0 and operating_u_spread > 0 (the "
             "window's distance unit)")
    if t.net.ansatz == "manifold":
        fail("train.local.enabled", True, "a local network does not combine with the "
             "manifold ansatz")


def _check_train(t: Any) -> None:
    if t.precision not in ("float32", "float64"):
        fail("train.precision", t.precision, "must be float32 or float64")
    if t.stiffness_state not in ("start", "prediction"):
        fail("train.stiffness_state", t.stiffness_state, "must be 'start' or 'prediction'")
    for key in ("net.width", "net.depth", "sampling.points", "adam.batch", "chunk",
                "checkpoint_every", "ntk.every", "ntk.points", "lbfgs.points", "lbfgs.memory"):
        v = OmegaConf.select(t, key)
        if v <= 0:
            fail(f"train.{key}", v, "must be > 0")
    for key in ("adam.steps", "lbfgs.steps", "adam.warmup", "sampling.resample_every"):
        v = OmegaConf.select(t, key)
        if v < 0:
            fail(f"train.{key}", v, "must be >= 0")
    _check_stages(t)
    if t.adam.batch > t.sampling.points:
        fail("train.adam.batch", t.adam.batch, f"exceeds sampling.points={t.sampling.points}")
    for key in ("sampling.t0_fraction", "sampling.operating_fraction",
                "sampling.operating_level_fraction", "sampling.operating_jump_fraction"):
        v = OmegaConf.select(t, key)
        if not 0.0 <= v <= 1.0:
            fail(f"train.{key}", v, "must be in [0, 1]")
    if not (t.adam.lr > 0 and t.adam.lr_final > 0):
        fail("train.adam.lr", t.adam.lr, "lr and lr_final must be > 0")
    if t.dae_residual not in ("reduced", "coupled"):
        fail("train.dae_residual", t.dae_residual, "must be 'reduced' or 'coupled'")
    if t.ntk.weighting not in ("ntk", "fixed"):
        fail("train.ntk.weighting", t.ntk.weighting, "must be 'ntk' or 'fixed'")
    if not 0.0 <= t.ntk.decay < 1.0:
        fail("train.ntk.decay", t.ntk.decay, "must be in [0, 1)")
    if t.net.activation not in ("tanh", "sin", "gelu", "swish"):
        fail("train.net.activation", t.net.activation, "must be tanh, sin, gelu or swish")
    if t.sampling.bank_solver not in reference.ADAPTIVE:
        fail("train.sampling.bank_solver", t.sampling.bank_solver,
             f"must be an adaptive solver, one of {list(reference.ADAPTIVE)}")
    if t.sampling.operating_jitter < 0 or t.sampling.operating_u_spread < 0:
        fail("train.sampling.operating_jitter", t.sampling.operating_jitter, "must be >= 0")
    _check_local(t)


def sized(node: Any, defaults: dict[str, Any]) -> Any:
    """A copy of the config ``node`` with each dotted key of ``defaults`` that is null (set
    by the plant's size) given its value there."""
    out = copy.deepcopy(node)
    for key, value in defaults.items():
        if OmegaConf.select(out, key) is None:
            OmegaConf.update(out, key, value)
    return out


def with_sizes(cfg: Any, system: System) -> Any:
    """A copy of ``cfg`` with the size-dependent ``train`` and ``eval`` entries it leaves null
    resolved for ``system`` (the configuration a trained model records)."""
    out = copy.deepcopy(cfg)
    out.train = _sized_train(cfg.train, system)
    out.eval = _sized_eval(cfg.eval, system.nx)
    return out


def _sized_train(node: Any, system: System) -> Any:
    return sized(node, training.size_defaults(system.nx, system.is_dae))


def _sized_eval(node: Any, nx: int) -> Any:
    return sized(node, {"rollout_inputs": "levels" if nx <= training.LARGE_PLANT else "walk"})


def train_settings(cfg: Any, system: System | None = None) -> training.TrainSettings:
    """The ``train`` section of ``cfg`` (an AppConfig) as ``training.TrainSettings``, its
    size-dependent entries left null resolved for ``system`` (default: ``cfg.system``'s) by
    ``training.size_defaults``; a meaningless value raises ``ValueError`` naming the key and
    the value (``train.devices`` is resolved against ``jax.devices()``)."""
    t = _sized_train(cfg.train, _checks.system(cfg) if system is None else system)
    _check_train(t)
    settings = _fill(training.TrainSettings, t)
    if isinstance(settings.devices, bool) or settings.devices != 1:
        training.data_devices(settings)
    return settings


def eval_settings(cfg: Any, system: System | None = None) -> evaluate.EvalSettings:
    """The ``eval`` section of ``cfg`` as ``evaluate.EvalSettings``, checked; a null
    ``rollout_inputs`` is ``"levels"`` up to ``training.LARGE_PLANT`` states of ``system``
    (default: ``cfg.system``'s), else ``"walk"``."""
    ev = cfg.eval
    if ev.rollout_inputs is None:
        ev = _sized_eval(ev, (_checks.system(cfg) if system is None else system).nx)
    if ev.rollout_inputs not in ("levels", "walk"):
        fail("eval.rollout_inputs", ev.rollout_inputs, "must be 'levels' or 'walk'")
    if not ev.rollout_walk_moves > 0:
        fail("eval.rollout_walk_moves", ev.rollout_walk_moves, "must be > 0")
    for key in ("box_samples", "near_trajectories", "near_steps", "near_samples", "near_hold",
                "rollouts", "rollout_steps", "rollout_hold", "extrapolation_steps"):
        if int(ev[key]) < 1:
            fail(f"eval.{key}", ev[key], "must be >= 1")
    return _fill(evaluate.EvalSettings, ev)


class TrainRun(NamedTuple):
    """One training run as the config defines it: the system, the typed training and
    evaluation settings, the seed, the model whose parameters start the training (None: a
    random start), whether figures are drawn, and the plant data (``pinn_jax.data.Transitions``
    of ``train.data``; None: none)."""

    system: System
    train: training.TrainSettings
    eval: evaluate.EvalSettings
    seed: int
    init_from: str | None
    figures: bool
    data: Any = None


def train_run(cfg: Any) -> TrainRun:
    """Check ``cfg`` (an AppConfig) for training and build its ``TrainRun``; a meaningless
    value raises ``ValueError`` naming the key and the value, before any work starts."""
    system = _checks.system(cfg)
    settings = train_settings(cfg, system)
    ev = eval_settings(cfg, system)
    t = cfg.train
    if t.fine_tune and t.init_from is None:
        fail("train.init_from", None, "preset=finetune needs train.init_from=<model directory>")
    init_from = None if t.init_from is None else init_from_dir(str(t.init_from))
    gn = settings.gauss_newton
    if "gauss_newton" in settings.stages and gn.steps > 0:
        runs = [settings] + ([training.local_run_settings(settings)]
                             if settings.local.enabled else [])
        for run in runs:
            n = training.n_params(system, run)
            if n > gn.max_params and gn.linalg in ("host", "xla"):
                fail("train.gauss_newton.max_params", gn.max_params,
                     f"the {run.net.depth} x {run.net.width} network has {n} parameters; "
                     f"gauss_newton.linalg={gn.linalg} forms J^T J explicitly: use a smaller "
                     "network, raise the limit or set linalg to auto or matrix_free")
    return TrainRun(system, settings, ev, int(cfg.seed), init_from, bool(cfg.eval.figures),
                    _plant_data(system, settings))


def init_from_dir(path: str) -> str:
    """The model directory that ``train.init_from=path`` names, resolved as ``load_pinn`` and
    ``model_dir`` resolve theirs (``pinn_jax.model.find_model_dir``: a relative
    ``models/NAME`` that does not exist here is the shipped model ``NAME``), as an absolute
    path.  Raises ``ValueError`` naming the key, the value and the locations tried."""
    from pinn_jax.model import ModelFileError, find_model_dir

    try:
        found = find_model_dir(path)
    except ModelFileError as err:
        fail("train.init_from", path, f"is not a model directory: {err}")
    if not os.path.isfile(os.path.join(found, "model.json")):
        fail("train.init_from", path, f"is not a model directory (no model.json in {found})")
    return found


def _plant_data(system: System, settings: training.TrainSettings) -> Any:
    """The transitions of ``train.data`` (None without data), after the checks of the data
    keys and of ``learn_params``; a file's problem raises ``pinn_jax.data.DataError`` naming
    the file, the column and the row."""
    from pinn_jax import data

    if int(settings.data_horizon) < 1:
        fail("train.data_horizon", settings.data_horizon, "must be >= 1")
    if settings.calibration not in ("retrain", "polish"):
        fail("train.calibration", settings.calibration, "must be 'retrain' or 'polish'")
    stages = list(settings.calibration_stages)
    if not stages or len(set(stages)) != len(stages) or not set(stages) <= set(training.STAGES):
        fail("train.calibration_stages", stages, "must list each of the stages "
             f"{list(training.STAGES)} at most once, at least one")
    if int(settings.polish_steps) < 0:
        fail("train.polish_steps", settings.polish_steps, "must be >= 0")
    if not 0.0 < float(settings.polish_share) <= 1.0:
        fail("train.polish_share", settings.polish_share, "must be in (0, 1]")
    if not 0.0 <= float(settings.data_collocation) < 1.0:
        fail("train.data_collocation", settings.data_collocation, "must be in [0, 1)")
    if settings.data_noise is not None:
        noise = list(settings.data_noise)
        if len(noise) != system.nx or not all(math.isfinite(v) and v >= 0 for v in noise):
            fail("train.data_noise", noise, f"must list {system.nx} finite stds >= 0, one per "
                 f"state {list(system.state_names)}")
    training.check_learnable(system, settings, bool(settings.data))
    if not settings.data:
        return None
    return data.load(list(settings.data), system, int(settings.data_horizon))


def validate_train(cfg: Any) -> TrainRun:
    """``train_run``: reject meaningless training settings, return the typed run."""
    return train_run(cfg)
