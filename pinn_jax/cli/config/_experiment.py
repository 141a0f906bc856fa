"""Config to a typed closed-loop experiment in one pass: every object is built once, where its
check runs, and the experiment keeps the typed values its users need, not the raw config."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from pinn_jax import closed_loop, estimation, mpc, reference, training
from pinn_jax.cli import provenance
from pinn_jax.cli.config import _checks
from pinn_jax.cli.config._batch import ScenarioSettings, TuneSettings, scenario_settings, tune_settings
from pinn_jax.cli.config._checks import fail, model_name, plain
from pinn_jax.cli.config._closed_loop import (
    check_mpc_extras,
    estimator_settings,
    guard_settings,
    measured,
    mpc_settings,
    setpoint_table,
    tracked,
)
from pinn_jax.systems.base import System


class Experiment(NamedTuple):
    """One closed-loop experiment as the config defines it.

    ``setpoint`` is (steps, n_tracked), segments starting at ``setpoint_steps``; ``tracked``
    the tracked and ``measured`` the measured state indices; ``model`` the controller kind
    (pinn | true | casadi | casadi_pinn; ``guard``: the PINN-MPC's guard, ``mpc.guard``), the
    PINN read from ``model_dir`` in ``pinn_dtype`` (float32 |
    float64); the true-model MPC integrates with ``true_integrator`` (``rk4_substeps`` RK4
    steps per sampling step for rk4); the CasADi peer collocates with ``peer_elements`` x
    ``peer_degree``; ``figures`` whether the CLIs draw figures; ``provenance`` the versions,
    runtime settings and resolved config for a summary.  ``scenarios`` / ``tune``: the
    batched loop's and the tuning's settings, when built for them.  ``plant_system``: the
    plant's equations with ``plant.params`` applied (None: the system itself);
    ``model_system``: the physics of ``model=true | casadi`` (with ``calibrated=true`` the
    parameters calibrated in ``model_dir``; None: the system itself)."""

    system: System
    settings: mpc.MPCSettings
    steps: int
    setpoint: np.ndarray
    tracked: tuple[int, ...]
    x0: np.ndarray
    u_prev: np.ndarray
    seed: int
    measured: tuple[int, ...] | None
    estimator: estimation.EstimatorSettings | None
    setpoint_steps: tuple[int, ...]
    model: str
    model_dir: str
    pinn_dtype: str
    true_integrator: str
    rk4_substeps: int
    peer_elements: int
    peer_degree: int
    figures: bool
    provenance: dict[str, Any]
    scenarios: ScenarioSettings | None = None
    tune: TuneSettings | None = None
    plant_system: System | None = None
    model_system: System | None = None
    guard: closed_loop.GuardSettings | None = None

    def run(self, controller: closed_loop.Controller, settings: mpc.MPCSettings | None = None,
            *, seed: int | None = None, steps: int | None = None, progress: bool = True,
            **kwargs: Any) -> dict[str, Any]:
        """``closed_loop.run`` of this experiment on ``controller`` (the first ``steps`` steps
        when given, another noise ``seed`` when given)."""
        n = self.steps if steps is None else min(int(steps), self.steps)
        return closed_loop.run(self.system, controller, settings or self.settings, steps=n,
                               setpoint=self.setpoint[:n], tracked=self.tracked,
                               seed=self.seed if seed is None else int(seed), x0=self.x0,
                               u_prev=self.u_prev, progress=progress,
                               **{"measured": self.measured, "estimator": self.estimator,
                                  "plant_system": self.plant_system, **kwargs})


MODELS = ("pinn", "true", "casadi", "casadi_pinn")
"""The controllers of ``model=``: MPC on the PINN or the physics, IPOPT on the physics or the PINN."""


def _check_model(cfg: Any) -> str:
    """The model name, after the checks of ``closed_loop.steps`` and ``model``."""
    if cfg.closed_loop.steps < 1:
        fail("closed_loop.steps", cfg.closed_loop.steps, "must be > 0")
    model = model_name(cfg)
    if model not in MODELS:
        fail("model", cfg.model, f"must be one of {', '.join(MODELS)}")
    return model


def plant_system(cfg: Any, system: System) -> System | None:
    """The plant with ``plant.params`` applied (None when there are none); an unknown name or
    a non-finite value raises ``ValueError`` naming the key."""
    overrides = dict(plain(cfg.plant.params) or {})
    if not overrides:
        return None
    for name, v in overrides.items():
        if name not in system.params:
            fail(f"plant.params.{name}", v, f"is not a parameter of system {system.name!r} "
                 f"(its parameters: {sorted(system.params)})")
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            fail(f"plant.params.{name}", v, "must be a finite number")
    return training.calibrated(system, overrides)


def model_system(cfg: Any, system: System) -> System | None:
    """With ``calibrated=true``: the system with the parameters calibrated in ``model_dir``'s
    ``model.json`` (``ValueError`` when it records none); None otherwise."""
    if not bool(cfg.calibrated):
        return None
    from pinn_jax.model import ModelFileError, calibration_of

    try:
        calib = calibration_of(str(cfg.model_dir))
    except ModelFileError as err:
        fail("calibrated", True, str(err))
    if calib is None:
        fail("calibrated", True, f"model_dir={cfg.model_dir!r} records no calibration (train "
             "it with train.data and train.learn_params)")
    return training.calibrated(system, calib["params"])


def _check_weights(system: System, settings: mpc.MPCSettings, tr: tuple[int, ...]) -> None:
    """An MPC weight on a state that is not tracked is an error, never a setpoint of 0."""
    untracked = [i for i, a in enumerate(settings.alpha) if a > 0 and i not in tr]
    if untracked:
        fail("mpc.alpha", list(settings.alpha), f"weights state(s) "
             f"{[system.state_names[i] for i in untracked]} that closed_loop.tracked={list(tr)} "
             "does not track (they would be driven to a setpoint of 0); set their weight to 0 "
             "or track them")


def _observable(system: System, est: estimation.EstimatorSettings, x0: np.ndarray,
                u_prev: np.ndarray) -> None:
    """Check on the nonlinear model, before any model is loaded, that the estimator can see
    every state from its measurements."""
    integrator = closed_loop.true_integrator("fast")
    estimation.check_observable(
        lambda x, u: reference.simulate(system, x, u, system.dt, integrator=integrator),
        system, est, x0, u_prev, checked=True)


def experiment(cfg: Any, steps: int | None = None, *, batch: bool = False, tune: bool = False
               ) -> Experiment:
    """Check ``cfg`` (an AppConfig) and build its experiment; ``steps`` overrides
    ``closed_loop.steps`` (the setpoint schedule is cut or extended with its last value).
    ``batch``: also the ``scenarios`` section (the batched loop); ``tune``: also the ``tune``
    section (implies ``batch``).  A meaningless value raises ``ValueError`` naming the key and
    the value, before any model is loaded."""
    system = _checks.system(cfg)
    m, cl = cfg.mpc, cfg.closed_loop
    settings = mpc_settings(system, m)
    check_mpc_extras(m)
    model = _check_model(cfg)
    tr = tracked(cfg, system)
    table = setpoint_table(cfg, system, tr)
    meas = measured(cfg, system)
    est = estimator_settings(cfg, system, meas)
    _check_weights(system, settings, tr)
    scen = scenario_settings(cfg, system) if batch or tune else None
    tuning = tune_settings(cfg, settings, scen) if tune else None
    n = int(steps or cl.steps)
    if n < 1:
        raise ValueError(f"steps={n}: must be >= 1")
    sp_steps = tuple(int(s) for s in cl.setpoint_steps)
    sp = closed_loop.setpoint_schedule(list(cl.setpoint_steps), table, n)
    x0, u_prev = closed_loop.initial_state(system, plain(cl.x0), plain(cl.u_prev))
    if est is not None:
        _observable(system, est, x0, u_prev)
    return Experiment(
        system, settings, n, sp, tr, x0, u_prev, int(cfg.seed), meas, est, sp_steps, model,
        str(cfg.model_dir), str(m.pinn_dtype), str(m.true_integrator), int(m.rk4_substeps),
        int(m.peer_elements), int(m.peer_degree), bool(cfg.eval.figures),
        provenance.provenance(cfg), scen, tuning, plant_system(cfg, system),
        model_system(cfg, system), guard_settings(system, m, settings.P))


def validate_closed_loop(cfg: Any) -> Experiment:
    """``experiment(cfg)``: reject meaningless MPC / closed-loop settings before any work."""
    return experiment(cfg)


def validate_scenarios(cfg: Any) -> Experiment:
    """``experiment(cfg, batch=True)``: the closed loop's and the ``scenarios`` checks."""
    return experiment(cfg, batch=True)


def validate_tune(cfg: Any) -> Experiment:
    """``experiment(cfg, tune=True)``: the batched loop's and the ``tune`` checks."""
    return experiment(cfg, tune=True)
