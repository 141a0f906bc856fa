"""Structured configuration (Hydra/OmegaConf dataclasses) and its validation.

One schema serves every entry point (``pinn_jax.train``, ``pinn_jax.mpc``, the scripts); the
YAML files in the packaged ``pinn_jax/conf/`` fill it in, a ``case`` file per system (a user's
own ``case/NAME.yaml`` joins through Hydra's ``--config-dir DIR``).  OmegaConf rejects unknown
keys and wrong types when the config is composed; ``validate_train`` / ``validate_closed_loop``
reject values that are well typed but meaningless, naming the key and the value, before any
work starts.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pinn_jax import mpc, systems
from pinn_jax.systems.base import System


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
    # data parallelism: 1 (one device), a count n (the first n of jax.devices()) or "all"; the
    # collocation points (adam.batch, sampling.points, ntk.points, lbfgs.points) are split
    # evenly over the devices, so each must be divisible by their count
    devices: Any = 1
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
    rollout_inputs: str = "levels"  # "levels": uniform in the bounds; "walk": moves from the last
    rollout_walk_moves: float = 2.0  # walk: each level change up to this many max moves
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
    x_min: list[float | None] | None = None  # state limits, one entry per state (None: none)
    x_max: list[float | None] | None = None
    state_penalty: float = 1.0e4  # exact-penalty weight of the state limits (0: reported only)
    state_penalty_width: float = 1.0e-3  # quadratic part of the penalty, fraction of the range
    mode: str = "converged"  # or "rti": rti_iterations Gauss-Newton steps per sample
    rti_iterations: int = 4  # at most; further steps only while a step moves a decision > rti_tol
    rti_damping: float = 0.1
    rti_tol: float = 0.05
    rk4_substeps: int = 10  # true_integrator=rk4: explicit RK4 steps per sampling step


@dataclass
class ClosedLoopConfig:
    steps: int = 130
    setpoint_steps: list[int] = field(default_factory=lambda: [0])  # first step of each segment
    # one list per tracked state (a flat list for one tracked state), sharing setpoint_steps
    setpoint_values: list[Any] = field(default_factory=lambda: [0.265])
    tracked: Any = field(default_factory=lambda: [0])  # state indices (an int: one state)
    x0: list[float] | None = None
    u_prev: list[float] | None = None
    measured: Any = None  # measured state indices; None: every state (needs no estimator)


@dataclass
class EstimatorConfig:
    kind: str = "none"  # none | ekf | mhe (required when closed_loop.measured is partial)
    q: list[float] | None = None  # process-noise std per step, per differential state; None: 1e-3 range
    q_dist: list[float] | None = None  # disturbance random-walk std per measured state; None: 1e-2 noise
    r: list[float] | None = None  # measurement-noise std per measured state; None: system noise_std
    p0: list[float] | None = None  # initial std per differential state; None: 10 noise std
    p0_dist: list[float] | None = None  # initial std per disturbance; None: 1 noise std
    window: int = 10  # mhe: samples in the window
    maxiter: int = 20  # mhe: Gauss-Newton iterations per update, at most
    tol: float = 1.0e-5  # mhe: on the projected gradient and the step (states scaled to [-1, 1])


@dataclass
class ScenariosConfig:
    n: int = 16  # closed loops in the batch
    randomize: bool = False  # false: scenario i is the closed loop of seed + i
    chunk: int | None = None  # scenarios per jitted call (None: all n)
    segments: int = 3  # randomize: setpoint segments per schedule
    steady_samples: int = 256  # randomize: input samples of the steady-state map
    param_spread: Any = None  # {name: s}: plant parameter uniform in nominal * [1 - s, 1 + s]
    plant: str = "accurate"  # plant integrator: accurate | fast | rk4 (mpc.rk4_substeps)
    capacity: int | None = None  # scenarios per multi-start block (None: chunk // 8)


@dataclass
class TuneSetConfig:
    n: int = 16  # closed loops
    seed: int = 0  # randomize=false: seeds seed .. seed + n - 1; true: the draw's seed


@dataclass
class TuneConfig:
    params: list[str] = field(default_factory=lambda: ["beta", "offset_filter"])
    steps: int = 20  # Adam steps
    lr: float = 0.1  # Adam learning rate in the unconstrained coordinates (log / logit)
    move_weight: float = 0.0  # closed-loop cost: ISE + move_weight * sum((du / du_max)^2)
    grad_dtype: str = "float64"  # PINN dtype inside the differentiated closed loop
    train: TuneSetConfig = field(default_factory=TuneSetConfig)
    heldout: TuneSetConfig = field(default_factory=lambda: TuneSetConfig(seed=1000))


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
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    scenarios: ScenariosConfig = field(default_factory=ScenariosConfig)
    tune: TuneConfig = field(default_factory=TuneConfig)


def _limits(m: Any, key: str, nx: int, fill: float) -> tuple[float, ...]:
    raw = _plain(m[key])
    if raw is None:
        return ()
    if not isinstance(raw, list) or len(raw) != nx:
        _fail(f"mpc.{key}", raw, f"needs one entry per state ({nx}), null for no limit")
    return tuple(fill if v is None else float(v) for v in raw)


def mpc_settings(sys: System, m: Any) -> mpc.MPCSettings:
    """``MPCSettings`` from the ``mpc`` config section, validated against the system."""
    x_min = _limits(m, "x_min", sys.nx, -np.inf)
    x_max = _limits(m, "x_max", sys.nx, np.inf)
    bounded = bool(x_min or x_max)
    s = mpc.MPCSettings(
        P=int(m.P), M=int(m.M), alpha=tuple(float(a) for a in m.alpha),
        beta=tuple(float(b) for b in m.beta), u_lo=tuple(sys.u_lo.tolist()),
        u_hi=tuple(sys.u_hi.tolist()), du_max=tuple(sys.du_max.tolist()), solver=str(m.solver),
        maxiter=int(m.maxiter), tol=float(m.tol), starts=int(m.starts), polish=int(m.polish),
        offset_free=bool(m.offset_free), trust_region=float(m.trust_region),
        multistart=str(m.multistart), offset_filter=float(m.offset_filter),
        x_min=x_min, x_max=x_max,
        x_scale=tuple((sys.x_hi - sys.x_lo).tolist()) if bounded else (),
        state_penalty=float(m.state_penalty), state_penalty_width=float(m.state_penalty_width),
        mode=str(m.mode), rti_iterations=int(m.rti_iterations),
        rti_damping=float(m.rti_damping), rti_tol=float(m.rti_tol))
    mpc.validate(s, sys)
    return s


def _fail(key: str, value: Any, why: str) -> None:
    raise ValueError(f"config {key}={value!r}: {why}")


def validate_train(cfg: Any) -> None:
    """Reject meaningless training settings (``cfg`` is an AppConfig-shaped DictConfig)."""
    system(cfg)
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
    ev = cfg.eval
    if ev.rollout_inputs not in ("levels", "walk"):
        _fail("eval.rollout_inputs", ev.rollout_inputs, "must be 'levels' or 'walk'")
    if not ev.rollout_walk_moves > 0:
        _fail("eval.rollout_walk_moves", ev.rollout_walk_moves, "must be > 0")
    for key in ("box_samples", "near_trajectories", "near_steps", "near_samples", "near_hold",
                "rollouts", "rollout_steps", "rollout_hold", "extrapolation_steps"):
        if int(ev[key]) < 1:
            _fail(f"eval.{key}", ev[key], "must be >= 1")
    if isinstance(t.devices, bool) or t.devices != 1:  # resolved against jax.devices()
        from pinn_jax import training

        training.data_devices(t)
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


def system(cfg: Any) -> System:
    """The system of ``cfg.system`` (a registered name or ``module:function``); a bad spec
    raises ``ValueError`` naming the key and the value."""
    try:
        return systems.get(cfg.system)
    except ValueError as err:
        why = str(err).removeprefix(f"system {cfg.system!r}: ")
        raise ValueError(f"config system={cfg.system!r}: {why}") from err


def tracked(cfg: Any, sys: System) -> tuple[int, ...]:
    """``closed_loop.tracked`` as a tuple of distinct state indices (an int is one state)."""
    raw = cfg.closed_loop.tracked
    items = [raw] if isinstance(raw, int) else list(raw) if OmegaConf.is_list(raw) or isinstance(
        raw, (list, tuple)) else None
    if not items or not all(isinstance(i, int) and not isinstance(i, bool) for i in items):
        _fail("closed_loop.tracked", _plain(raw), "must be a state index or a list of them")
    if any(not 0 <= i < sys.nx for i in items) or len(set(items)) != len(items):
        _fail("closed_loop.tracked", items, f"needs distinct state indices in 0..{sys.nx - 1} "
              f"({', '.join(f'{i}: {n}' for i, n in enumerate(sys.state_names))})")
    return tuple(items)


def setpoint_table(cfg: Any, sys: System) -> np.ndarray:
    """``closed_loop.setpoint_values`` as (n_tracked, n_segments) floats, validated against
    ``setpoint_steps``, ``tracked`` and the state bounds."""
    cl = cfg.closed_loop
    tr = tracked(cfg, sys)
    raw = _plain(cl.setpoint_values)
    steps = _plain(cl.setpoint_steps)
    nested = bool(raw) and all(isinstance(v, (list, tuple)) for v in raw)
    if not raw or (not nested and any(isinstance(v, (list, tuple)) for v in raw)):
        _fail("closed_loop.setpoint_values", raw, "must be a list of numbers (one tracked state) "
              "or one such list per tracked state")
    rows = raw if nested else [raw]
    if len(rows) != len(tr):
        _fail("closed_loop.setpoint_values", raw, f"needs one list per tracked state: "
              f"closed_loop.tracked={list(tr)} has {len(tr)}, setpoint_values {len(rows)}")
    for row in rows:
        if len(row) != len(steps):
            _fail("closed_loop.setpoint_values", raw, f"each list needs one value per segment of "
                  f"closed_loop.setpoint_steps={steps}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            _fail("closed_loop.setpoint_values", raw, "values must be numbers")
    if not steps or steps[0] != 0 or steps != sorted(set(steps)):
        _fail("closed_loop.setpoint_steps", steps, "must start at 0 and increase")
    table = np.asarray(rows, np.float64)
    for i, row in zip(tr, table, strict=True):
        lo, hi = sys.x_lo[i], sys.x_hi[i]
        for v in row:
            if not lo <= v <= hi:
                _fail("closed_loop.setpoint_values", raw, f"{v} lies outside the bounds "
                      f"[{lo}, {hi}] of {sys.state_names[i]}")
    return table


def measured(cfg: Any, sys: System) -> tuple[int, ...]:
    """``closed_loop.measured`` as a tuple of distinct state indices (None: every state)."""
    raw = _plain(cfg.closed_loop.measured)
    if raw is None:
        return tuple(range(sys.nx))
    items = [raw] if isinstance(raw, int) and not isinstance(raw, bool) else raw
    if (not isinstance(items, list) or not items
            or not all(isinstance(i, int) and not isinstance(i, bool) for i in items)):
        _fail("closed_loop.measured", raw, "must be a state index or a list of them (null: all)")
    from pinn_jax import estimation

    return estimation.check_measured(items, sys)


def estimator_settings(cfg: Any, sys: System) -> Any:
    """``EstimatorSettings`` of the ``estimator`` section (None for ``kind=none``), validated;
    a partial ``closed_loop.measured`` with ``kind=none`` is an error."""
    from pinn_jax import estimation

    e = cfg.estimator
    meas = measured(cfg, sys)
    kind = str(e.kind)
    if kind not in ("none", *estimation.KINDS):
        _fail("estimator.kind", kind, f"must be one of none, {', '.join(estimation.KINDS)}")
    if kind == "none":
        if len(meas) < sys.nx:
            _fail("estimator.kind", kind, f"closed_loop.measured={list(meas)} leaves states "
                  f"{[sys.state_names[i] for i in range(sys.nx) if i not in meas]} unmeasured: "
                  "set estimator.kind=ekf or mhe")
        return None
    given = {k: [float(v) for v in _plain(e[k])] for k in ("q", "q_dist", "r", "p0", "p0_dist")
             if e[k] is not None}
    for k, v in given.items():
        if not all(np.isfinite(x) and x > 0 for x in v):
            _fail(f"estimator.{k}", v, "every entry must be finite and > 0 (a std)")
    es = estimation.default_settings(sys, kind, meas, bool(cfg.mpc.offset_free),
                                     window=int(e.window), maxiter=int(e.maxiter),
                                     tol=float(e.tol), **given)
    estimation.validate(es, sys)
    return es


def _plain(v: Any) -> Any:
    return OmegaConf.to_container(v) if OmegaConf.is_config(v) else v


def validate_closed_loop(cfg: Any) -> None:
    """Reject meaningless MPC / closed-loop settings before any work starts."""
    m, cl = cfg.mpc, cfg.closed_loop
    sys = system(cfg)
    settings = mpc_settings(sys, m)  # P, M, weights, solver, tolerances, starts
    if m.pinn_dtype not in ("float32", "float64"):
        _fail("mpc.pinn_dtype", m.pinn_dtype, "must be float32 or float64")
    if m.true_integrator not in ("accurate", "fast", "rk4"):
        _fail("mpc.true_integrator", m.true_integrator, "must be 'accurate', 'fast' or 'rk4'")
    if int(m.rk4_substeps) < 1:
        _fail("mpc.rk4_substeps", m.rk4_substeps, "must be >= 1")
    if cl.steps < 1:
        _fail("closed_loop.steps", cl.steps, "must be > 0")
    if model_name(cfg) not in ("pinn", "true", "casadi"):
        _fail("model", cfg.model, "must be 'pinn', 'true' or 'casadi'")
    if int(m.peer_elements) < 1 or int(m.peer_degree) < 1:
        _fail("mpc.peer_elements/peer_degree", [m.peer_elements, m.peer_degree], "must be >= 1")
    tr = tracked(cfg, sys)
    setpoint_table(cfg, sys)
    estimator_settings(cfg, sys)
    untracked = [i for i, a in enumerate(settings.alpha) if a > 0 and i not in tr]
    if untracked:
        _fail("mpc.alpha", list(settings.alpha), f"weights state(s) "
              f"{[sys.state_names[i] for i in untracked]} that closed_loop.tracked={list(tr)} does "
              "not track (they would be driven to a setpoint of 0); set their weight to 0 or "
              "track them")


def validate_scenarios(cfg: Any) -> None:
    """Reject meaningless ``scenarios`` settings (the closed loop's are checked too)."""
    validate_closed_loop(cfg)
    sc = cfg.scenarios
    sys = system(cfg)
    if int(sc.n) < 1:
        _fail("scenarios.n", sc.n, "must be >= 1")
    if sc.chunk is not None and not 1 <= int(sc.chunk) <= int(sc.n):
        _fail("scenarios.chunk", sc.chunk, f"must be in [1, scenarios.n={sc.n}]")
    if sc.capacity is not None and int(sc.capacity) < 1:
        _fail("scenarios.capacity", sc.capacity, "must be >= 1")
    if int(sc.segments) < 1 or int(sc.segments) > int(cfg.closed_loop.steps):
        _fail("scenarios.segments", sc.segments, f"must be in [1, closed_loop.steps="
              f"{cfg.closed_loop.steps}]")
    if int(sc.steady_samples) < 2:
        _fail("scenarios.steady_samples", sc.steady_samples, "must be >= 2")
    if sc.plant not in ("accurate", "fast", "rk4"):
        _fail("scenarios.plant", sc.plant, "must be 'accurate', 'fast' or 'rk4'")
    spread = _plain(sc.param_spread) or {}
    if not isinstance(spread, dict):
        _fail("scenarios.param_spread", spread, "must be a mapping {parameter: spread}")
    bad = sorted(set(spread) - set(sys.params))
    if bad:
        _fail("scenarios.param_spread", spread, f"{bad} are not parameters of {sys.name!r} "
              f"({', '.join(sorted(sys.params))})")
    for k, v in spread.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) < 1.0:
            _fail(f"scenarios.param_spread.{k}", v, "must be in [0, 1) (a relative spread)")
    if model_name(cfg) == "casadi":
        _fail("model", cfg.model, "the batched loop runs JAX predictors only: pinn or true")
    if cfg.estimator.kind != "none" or cfg.closed_loop.measured is not None:
        _fail("estimator.kind", cfg.estimator.kind, "the batched loop measures every state "
              "(closed_loop.measured=null, estimator.kind=none)")


def validate_tune(cfg: Any) -> None:
    """Reject meaningless ``tune`` settings (the batched loop's are checked too)."""
    from pinn_jax import tune

    validate_scenarios(cfg)
    t, sc = cfg.tune, cfg.scenarios
    sys = system(cfg)
    settings = mpc_settings(sys, cfg.mpc)
    tune.initial_values(settings, list(t.params))  # unknown, repeated, untunable names
    if int(t.steps) < 1:
        _fail("tune.steps", t.steps, "must be >= 1")
    if not float(t.lr) > 0.0:
        _fail("tune.lr", t.lr, "must be > 0")
    if not float(t.move_weight) >= 0.0:
        _fail("tune.move_weight", t.move_weight, "must be >= 0")
    if t.grad_dtype not in ("float32", "float64"):
        _fail("tune.grad_dtype", t.grad_dtype, "must be 'float32' or 'float64'")
    for key in ("train", "heldout"):
        if int(t[key].n) < 1:
            _fail(f"tune.{key}.n", t[key].n, "must be >= 1")
    tr, ho = t.train, t.heldout
    if sc.randomize:
        if int(tr.seed) == int(ho.seed):
            _fail("tune.heldout.seed", ho.seed, f"equals tune.train.seed={tr.seed}: with "
                  "scenarios.randomize=true the held-out draws would be the training draws")
    else:
        a = set(range(int(tr.seed), int(tr.seed) + int(tr.n)))
        b = set(range(int(ho.seed), int(ho.seed) + int(ho.n)))
        common = sorted(a & b)
        if common:
            _fail("tune.heldout.seed", ho.seed, f"the held-out seeds {int(ho.seed)}.."
                  f"{int(ho.seed) + int(ho.n) - 1} overlap the training seeds {int(tr.seed)}.."
                  f"{int(tr.seed) + int(tr.n) - 1} (first common seed {common[0]})")
    if sc.plant == "accurate":
        _fail("scenarios.plant", sc.plant, "the differentiated closed loop needs a fixed-step "
              "plant: rk4 (mpc.rk4_substeps) or fast")
    if cfg.mpc.mode != "converged":
        _fail("mpc.mode", cfg.mpc.mode, "the solution map's derivative is that of a minimiser: "
              "tune with mpc.mode=converged")


CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")
"""The packaged Hydra configs (``pinn_jax/conf``), by absolute path."""


@dataclass
class _RayConf:
    init: dict[str, Any] = field(default_factory=lambda: {"address": None})  # ray.init(**init)
    remote: dict[str, Any] = field(default_factory=dict)  # ray.remote(**remote) per job


@dataclass
class RayLauncherFallback:
    """``hydra/launcher=ray`` where hydra-ray-launcher is not installed: a copy of the plugin's
    own ``RayLauncherConf`` (1.2.2), so that the option composes (tests, ``--cfg hydra``); a
    ``-m`` run with it stops at once with Hydra's ``Unknown plugin class``.  Where the plugin
    is installed its own entry is used instead: nothing is registered then (a YAML file of the
    same name in ``conf/`` would shadow it and be validated against it with a deprecation
    warning)."""

    _target_: str = "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    ray: _RayConf = field(default_factory=_RayConf)


def register() -> None:
    """Register the schema with Hydra's ConfigStore as ``app_schema`` (idempotent), and
    ``hydra/launcher/ray`` where the Ray launcher plugin is absent (``RayLauncherFallback``)."""
    import importlib.util

    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="app_schema", node=AppConfig)
    try:
        ray_plugin = importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
    except ModuleNotFoundError:  # no hydra_plugins namespace at all (no plugin installed)
        ray_plugin = False
    if not ray_plugin:
        cs.store(group="hydra/launcher", name="ray", node=RayLauncherFallback, provider="pinn_jax")


def compose(config_name: str, overrides: list[str] | None = None,
            config_dir: str | None = None) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides, outside a Hydra app (for
    scripts and tests); ``config_dir`` adds a user's config directory (holding
    ``case/NAME.yaml``), as ``--config-dir`` does on the command line.  Interpolations of
    ``hydra:`` nodes are left unresolved."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    register()
    extra = list(overrides or [])
    if config_dir is not None:
        if not os.path.isdir(config_dir):
            raise ValueError(f"config directory {config_dir!r} does not exist")
        extra.append(f"hydra.searchpath=[file://{os.path.abspath(config_dir)}]")
    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        return _compose(config_name, overrides=extra)
