"""Structured configuration (Hydra/OmegaConf dataclasses) and its validation.

One schema serves both entry points (``pinn_jax.train`` and ``pinn_jax.mpc``); the YAML files in
``conf/`` fill it in, a ``case`` file per system.  OmegaConf rejects unknown keys and wrong types
when the config is composed; ``validate`` rejects values that are well typed but meaningless,
naming the key and the value, before any work starts.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf


@dataclass
class NetConfig:
    width: int = 64
    depth: int = 4
    activation: str = "tanh"
    out_scale: list[float] | None = None  # S per state; None: the state ranges
    ansatz: str = "plain"  # "plain" or "exponential" (ODE only; see pinn_jax.nets)


@dataclass
class SamplingConfig:
    points: int = 12800  # collocation pool size
    t0_fraction: float = 0.0  # share of pool points at t = 0
    operating_fraction: float = 0.0  # share drawn near states visited in operation
    operating_trajectories: int = 64
    operating_steps: int = 100
    operating_hold: int = 3  # steps between input moves in the operating trajectories
    operating_level_fraction: float = 0.0  # share of trajectories under random input levels
    operating_level_hold: int = 10  # steps each random level is held
    operating_jitter: float = 0.02  # Gaussian jitter, fraction of each state range
    operating_u_spread: float = 1.5  # inputs drawn within this many max moves of the trajectory's
    operating_jump_fraction: float = 0.0  # share of operating points with inputs uniform in the bounds
    resample_every: int = 0  # Adam steps between pool resamples; 0 keeps one pool


@dataclass
class AdamConfig:
    steps: int = 20000
    batch: int = 2048
    lr: float = 1.0e-3
    lr_final: float = 1.0e-5
    warmup: int = 500


@dataclass
class LBFGSConfig:
    steps: int = 0
    points: int = 8192
    memory: int = 20


@dataclass
class NTKConfig:
    weighting: str = "ntk"  # "ntk" or "fixed" (all weights 1)
    every: int = 500
    points: int = 256
    decay: float = 0.9


@dataclass
class TrainConfig:
    precision: str = "float32"
    stiffness_weighting: bool = True
    dae_residual: str = "reduced"  # "reduced" (f with the exact z) or "coupled" (f with the net's z)
    chunk: int = 100  # steps per jitted call (progress and NaN checks between chunks)
    checkpoint_every: int = 5000
    resume: bool = False
    init_from: str | None = None  # a model directory whose parameters start the training
    fine_tune: bool = False  # a fine-tuning recipe (preset=finetune): init_from is required
    net: NetConfig = field(default_factory=NetConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    adam: AdamConfig = field(default_factory=AdamConfig)
    lbfgs: LBFGSConfig = field(default_factory=LBFGSConfig)
    ntk: NTKConfig = field(default_factory=NTKConfig)


@dataclass
class EvalConfig:
    seed: int = 20_231
    box_samples: int = 1000
    near_trajectories: int = 20
    near_steps: int = 50
    near_samples: int = 1000
    near_hold: int = 3
    rollouts: int = 20
    rollout_steps: int = 90
    rollout_hold: int = 10
    extrapolation_steps: int = 90
    figures: bool = True


@dataclass
class MPCConfig:
    P: int = 20
    M: int = 6
    alpha: list[float] = field(default_factory=lambda: [1.0e4, 0.0])
    beta: list[float] = field(default_factory=lambda: [1.0, 1.0])
    solver: str = "gn"
    maxiter: int = 100
    tol: float = 1.0e-3  # on the projected gradient of J (max abs), decisions scaled to [-1, 1]
    starts: int = 7
    polish: int = 3
    offset_free: bool = True
    offset_filter: float = 0.1  # gain of the first-order filter on the disturbance estimate
    true_integrator: str = "fast"
    pinn_dtype: str = "float32"  # dtype of the PINN predictor inside the MPC
    trust_region: float = 0.0
    multistart: str = "on_bounds"  # or "always"; on_bounds: other starts only when the warm
    # solution touches an input bound or fails
    peer_elements: int = 2  # model=casadi: Radau finite elements per sampling step
    peer_degree: int = 3  # model=casadi: collocation points per element


@dataclass
class ClosedLoopConfig:
    steps: int = 130
    setpoint_steps: list[int] = field(default_factory=lambda: [0])  # first step of each segment
    setpoint_values: list[float] = field(default_factory=lambda: [0.265])
    tracked: int = 0
    x0: list[float] | None = None
    u_prev: list[float] | None = None


@dataclass
class AppConfig:
    system: str = "cstr"
    seed: int = 0
    out_dir: str = "."
    model: str = "pinn"
    model_dir: str = "models/${system}"
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)


def _fail(key: str, value: Any, why: str) -> None:
    raise ValueError(f"config {key}={value!r}: {why}")


def validate_train(cfg: Any) -> None:
    """Reject meaningless training settings (``cfg`` is an AppConfig-shaped DictConfig)."""
    t = cfg.train
    if t.precision not in ("float32", "float64"):
        _fail("train.precision", t.precision, "must be float32 or float64")
    for key in ("net.width", "net.depth", "sampling.points", "adam.batch", "chunk",
                "checkpoint_every", "ntk.every", "ntk.points", "lbfgs.points", "lbfgs.memory"):
        v = OmegaConf.select(t, key)
        if v <= 0:
            _fail(f"train.{key}", v, "must be > 0")
    for key in ("adam.steps", "lbfgs.steps", "adam.warmup", "sampling.resample_every"):
        v = OmegaConf.select(t, key)
        if v < 0:
            _fail(f"train.{key}", v, "must be >= 0")
    if t.adam.steps + t.lbfgs.steps == 0:
        _fail("train.adam.steps", t.adam.steps, "adam.steps + lbfgs.steps must be > 0")
    if t.adam.batch > t.sampling.points:
        _fail("train.adam.batch", t.adam.batch, f"exceeds sampling.points={t.sampling.points}")
    for key in ("sampling.t0_fraction", "sampling.operating_fraction",
                "sampling.operating_level_fraction", "sampling.operating_jump_fraction"):
        v = OmegaConf.select(t, key)
        if not 0.0 <= v <= 1.0:
            _fail(f"train.{key}", v, "must be in [0, 1]")
    if not (t.adam.lr > 0 and t.adam.lr_final > 0):
        _fail("train.adam.lr", t.adam.lr, "lr and lr_final must be > 0")
    if t.dae_residual not in ("reduced", "coupled"):
        _fail("train.dae_residual", t.dae_residual, "must be 'reduced' or 'coupled'")
    if t.ntk.weighting not in ("ntk", "fixed"):
        _fail("train.ntk.weighting", t.ntk.weighting, "must be 'ntk' or 'fixed'")
    if not 0.0 <= t.ntk.decay < 1.0:
        _fail("train.ntk.decay", t.ntk.decay, "must be in [0, 1)")
    if t.net.activation not in ("tanh", "sin", "gelu", "swish"):
        _fail("train.net.activation", t.net.activation, "must be tanh, sin, gelu or swish")
    if t.sampling.operating_jitter < 0 or t.sampling.operating_u_spread < 0:
        _fail("train.sampling.operating_jitter", t.sampling.operating_jitter, "must be >= 0")
    if t.fine_tune and t.init_from is None:
        _fail("train.init_from", None, "preset=finetune needs train.init_from=<model directory>")
    if t.init_from is not None and not os.path.isfile(os.path.join(str(t.init_from), "model.json")):
        _fail("train.init_from", t.init_from, "is not a model directory (no model.json)")


def structured(overrides: dict | None = None) -> DictConfig:
    """An AppConfig DictConfig (defaults), merged with ``overrides`` (type-checked)."""
    base = OmegaConf.structured(AppConfig)
    if overrides:
        base = OmegaConf.merge(base, overrides)
    return base


def model_name(cfg: Any) -> str:
    """``cfg.model`` normalised: a command-line ``model=true`` arrives as the YAML boolean."""
    return str(cfg.model).lower()


def validate_closed_loop(cfg: Any) -> None:
    """Reject meaningless MPC / closed-loop settings before any work starts."""
    from pinn_jax import mpc, systems

    m, cl = cfg.mpc, cfg.closed_loop
    sys = systems.get(cfg.system)
    mpc.settings_from_config(sys, m)  # P, M, weights, solver, tolerances, starts
    if m.pinn_dtype not in ("float32", "float64"):
        _fail("mpc.pinn_dtype", m.pinn_dtype, "must be float32 or float64")
    if m.true_integrator not in ("accurate", "fast"):
        _fail("mpc.true_integrator", m.true_integrator, "must be 'accurate' or 'fast'")
    if cl.steps < 1:
        _fail("closed_loop.steps", cl.steps, "must be > 0")
    if model_name(cfg) not in ("pinn", "true", "casadi"):
        _fail("model", cfg.model, "must be 'pinn', 'true' or 'casadi'")
    if int(m.peer_elements) < 1 or int(m.peer_degree) < 1:
        _fail("mpc.peer_elements/peer_degree", [m.peer_elements, m.peer_degree], "must be >= 1")
    if len(cl.setpoint_steps) != len(cl.setpoint_values) or not cl.setpoint_steps:
        _fail("closed_loop.setpoint_steps", list(cl.setpoint_steps),
              f"needs one entry per setpoint value {list(cl.setpoint_values)}")
    if not 0 <= cl.tracked < sys.nx:
        _fail("closed_loop.tracked", cl.tracked, f"must index a state (0..{sys.nx - 1})")
    lo, hi = sys.x_lo[cl.tracked], sys.x_hi[cl.tracked]
    for v in cl.setpoint_values:
        if not lo <= v <= hi:
            _fail("closed_loop.setpoint_values", list(cl.setpoint_values),
                  f"{v} lies outside the bounds [{lo}, {hi}] of {sys.state_names[cl.tracked]}")


CONF_DIR = os.path.join(os.path.dirname(__file__), "..", "conf")


def register() -> None:
    """Register the schema with Hydra's ConfigStore as ``app_schema`` (idempotent)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="app_schema", node=AppConfig)


def compose(config_name: str, overrides: list[str] | None = None) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides, outside a Hydra app (for
    scripts and tests).  Interpolations of ``hydra:`` nodes are left unresolved."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    register()
    with initialize_config_dir(version_base="1.3", config_dir=os.path.abspath(CONF_DIR)):
        return _compose(config_name, overrides=list(overrides or []))
