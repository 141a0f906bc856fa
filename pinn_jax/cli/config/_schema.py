"""The config schema: structured dataclasses that OmegaConf fills from the YAML files of the
packaged ``pinn_jax/conf/`` (and a user's ``--config-dir``); unknown keys and wrong types are
rejected when the config is composed."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf

from pinn_jax import training

# The train section's defaults are those of the typed settings (pinn_jax.training): one place.
_NET, _SAMPLING, _ADAM = training.NetSettings, training.SamplingSettings, training.AdamSettings
_LBFGS, _GN, _VAL = training.LBFGSSettings, training.GaussNewtonSettings, training.ValidationSettings
_LOC = training.LocalSettings
_NTK, _TRAIN = training.NTKSettings, training.TrainSettings


@dataclass
class NetConfig:
    # null: by the plant's size (pinn_jax.training.size_defaults)
    width: int | None = None
    depth: int | None = None
    activation: str = _NET.activation
    out_scale: list[float] | None = None  # S per state; None: the state ranges
    # "plain" or "exponential" (ODE only; see pinn_jax.nets); null: by the plant's size
    ansatz: str | None = None


@dataclass
class SamplingConfig:
    points: int = _SAMPLING.points  # collocation pool size
    t0_fraction: float = _SAMPLING.t0_fraction  # share of pool points at t = 0
    # share near states met in operation; null: by the plant's size (0.7 up to 8 states, else 1)
    operating_fraction: float | None = None
    operating_trajectories: int = _SAMPLING.operating_trajectories
    operating_steps: int = _SAMPLING.operating_steps
    operating_hold: int = _SAMPLING.operating_hold  # steps between input moves
    operating_level_fraction: float | None = None  # under random levels; null: by the plant's size
    operating_level_hold: int = _SAMPLING.operating_level_hold  # steps each level is held
    operating_jitter: float | None = None  # Gaussian, fraction of each range; null: by the plant's size
    operating_u_spread: float = _SAMPLING.operating_u_spread  # inputs within this many moves
    operating_jump_fraction: float = _SAMPLING.operating_jump_fraction  # inputs uniform in bounds
    resample_every: int = _SAMPLING.resample_every  # Adam steps between pools; 0: one pool
    # the integrator of the bank's trajectories (rtol 1e-6): a solver of reference.ADAPTIVE
    bank_solver: str = _SAMPLING.bank_solver


@dataclass
class AdamConfig:
    steps: int = _ADAM.steps
    batch: int = _ADAM.batch
    lr: float = _ADAM.lr
    lr_final: float = _ADAM.lr_final
    warmup: int = _ADAM.warmup


@dataclass
class LBFGSConfig:
    steps: int = _LBFGS.steps
    points: int = _LBFGS.points
    memory: int = _LBFGS.memory


@dataclass
class GaussNewtonConfig:
    steps: int = _GN.steps  # damped Gauss-Newton iterations (stage gauss_newton)
    points: int = _GN.points  # collocation points per pool
    resample_every: int = _GN.resample_every  # iterations between pools
    damping: float = _GN.damping  # initial damping, relative to the mean diagonal of J^T J
    line_search: int = _GN.line_search  # step sizes 1, 1/2, ..., 2^(1 - line_search)
    max_params: int = _GN.max_params  # the largest network whose J^T J is formed (host, xla)
    rar_candidates: int = _GN.rar_candidates  # > 0: pools chosen by residual (RAR-D)
    self_loop_fraction: float = _GN.self_loop_fraction  # share at states the network visits
    self_loop_steps: int = _GN.self_loop_steps  # length of those self-loop rollouts
    gram: str = _GN.gram  # float64 | float32 (preconditioner of cg_steps float64 CG steps)
    cg_steps: int = _GN.cg_steps
    # where the Gram matrix and its Cholesky solve run: host (numpy/scipy) | xla | matrix_free |
    # auto (host on a CPU backend, else xla); null: by the plant's size (auto up to 8 states,
    # else matrix_free)
    linalg: str | None = None
    # auto picks matrix_free (conjugate gradients on Jacobian-vector products, J never formed)
    # for a network above max_params or a pool Jacobian above max_jacobian_mb MiB
    max_jacobian_mb: float = _GN.max_jacobian_mb
    matrix_free_steps: int = _GN.matrix_free_steps  # matrix_free: CG iterations at most
    matrix_free_tol: float = _GN.matrix_free_tol  # matrix_free: CG relative residual
    # loss weight of the pool's points uniform over the box, relative to those near the
    # operating bank (a weighted mean); 1: all equal
    box_weight: float = _GN.box_weight
    # > 0: Cauchy weights 1 / (1 + (e / (c median e))^2) of each point's residual norm e,
    # recomputed with every pool (iteratively reweighted least squares); 0: off
    robust_scale: float = _GN.robust_scale
    # the damping: /3 after a full step, x short_growth after a step size <= short_step, x10
    # after a rejected one
    short_step: float = _GN.short_step
    short_growth: float = _GN.short_growth


@dataclass
class ValidationConfig:
    samples: int = _VAL.samples  # held-out one-step samples near operation
    seed: int = _VAL.seed
    adam_every: int = _VAL.adam_every  # Adam steps between validation errors
    lbfgs_every: int = _VAL.lbfgs_every  # L-BFGS rounds between validation errors
    gauss_newton_every: int = _VAL.gauss_newton_every  # Gauss-Newton iterations between them
    record: bool = _VAL.record  # record the validation error without a target


@dataclass
class NTKConfig:
    weighting: str = _NTK.weighting  # "ntk" or "fixed" (all weights 1)
    every: int = _NTK.every
    points: int = _NTK.points
    decay: float = _NTK.decay


@dataclass
class LocalConfig:
    # a second network for the operating region, blended in by a window (nets.Windowed)
    enabled: bool = _LOC.enabled
    width: int = _LOC.width
    depth: int = _LOC.depth
    gauss_newton_steps: int = _LOC.gauss_newton_steps  # the local run's Gauss-Newton iterations
    operating_fraction: float = _LOC.operating_fraction  # its pool's share near the bank
    operating_level_fraction: float = _LOC.operating_level_fraction  # of its bank: random levels
    robust_scale: float = _LOC.robust_scale  # its Gauss-Newton residual weights (0: off)
    centres: int = _LOC.centres  # bank points the window measures its distance to
    # window 1 within radius[0], 0 beyond radius[1] (in units of the pool's spread)
    radius: list[float] = field(default_factory=lambda: list(_LOC.radius))


@dataclass
class TrainConfig:
    precision: str = _TRAIN.precision
    stiffness_weighting: bool = _TRAIN.stiffness_weighting
    stiffness_state: str = _TRAIN.stiffness_state  # J of the weighting at "start" or "prediction"
    dae_residual: str = _TRAIN.dae_residual  # "reduced" (f with the exact z) or "coupled"
    chunk: int = _TRAIN.chunk  # steps per jitted call (progress and NaN checks between chunks)
    checkpoint_every: int = _TRAIN.checkpoint_every
    resume: bool = _TRAIN.resume
    init_from: str | None = None  # a model directory whose parameters start the training
    fine_tune: bool = False  # a fine-tuning recipe (preset=finetune): init_from is required
    # data parallelism: 1 (one device), a count n (the first n of jax.devices()) or "all"; the
    # collocation points (adam.batch, sampling.points, ntk.points, lbfgs.points) are split
    # evenly over the devices, so each must be divisible by their count
    devices: Any = _TRAIN.devices
    # the stages in order: adam, lbfgs, gauss_newton
    stages: list[str] = field(default_factory=lambda: list(_TRAIN.stages))
    time_budget_s: float | None = None  # stop the run at this wall time (s)
    target_error: float | None = None  # stop once the validation error is at most this
    net: NetConfig = field(default_factory=NetConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    adam: AdamConfig = field(default_factory=AdamConfig)
    lbfgs: LBFGSConfig = field(default_factory=LBFGSConfig)
    gauss_newton: GaussNewtonConfig = field(default_factory=GaussNewtonConfig)
    ntk: NTKConfig = field(default_factory=NTKConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    local: LocalConfig = field(default_factory=LocalConfig)
    # plant data (pinn_jax.data): CSV files or closed_loop.npz records whose transitions a data
    # term fits, over data_horizon steps of the network's own rollout, each state's residual
    # divided by its noise std (data_noise, one per state; null: the system's noise_std)
    data: list[str] = field(default_factory=list)
    data_horizon: int = _TRAIN.data_horizon
    data_collocation: float = _TRAIN.data_collocation  # share of the operating bank at the data
    data_noise: list[float] | None = None
    # names of System.params learned with the network (needs data), optional {name: [lo, hi]}
    learn_params: list[str] = field(default_factory=list)
    param_bounds: dict[str, Any] | None = None
    # refine the joint estimates by least squares on the data term with the equations
    refine_params: bool = _TRAIN.refine_params
    # retrain: the joint run is calibration_stages only, then the recipe's stages train the
    # network afresh on the calibrated equations; polish: the joint run is the recipe's stages,
    # then polish_steps Gauss-Newton iterations on the calibrated equations
    calibration: str = _TRAIN.calibration
    calibration_stages: list[str] = field(default_factory=lambda: list(_TRAIN.calibration_stages))
    # calibration=polish: Gauss-Newton iterations of the network alone on the calibrated
    # equations after the joint run (0: none)
    polish_steps: int = _TRAIN.polish_steps
    polish_share: float = _TRAIN.polish_share  # its pools: this share of gauss_newton.points


@dataclass
class PlantConfig:
    # the plant's parameters where they differ from the model's (a mismatched plant): the
    # closed loop (pinn_jax.mpc) and the data generator (pinn_jax.simulate) run on them
    params: dict[str, float] = field(default_factory=dict)


@dataclass
class SecurityConfig:
    # Basic256Sha256 with certificates (python -m pinn_jax.serve certs --out DIR makes a pair)
    mode: str = "SignAndEncrypt"  # or Sign
    certificate: str | None = None  # this end's certificate (null: no security)
    private_key: str | None = None
    server_certificate: str | None = None  # serve: the server's (null: from its endpoint)
    users_file: str | None = None  # plant_server: user:pbkdf2 hash lines
    user: str | None = None  # serve: the session's user
    password_file: str | None = None  # serve: its password, first line of this file
    password_env: str | None = None  # ... or this environment variable


@dataclass
class OpcuaConfig:
    # the plant network (pinn_jax.plant_server, pinn_jax.serve; extra "opcua")
    endpoint: str = "opc.tcp://127.0.0.1:4840/pinn_jax/"
    deterministic: bool = False  # the plant advances one sample per controller cycle
    time_factor: float = 1.0  # plant time per wall time (real time: 1)
    staleness_s: float | None = None  # plant seconds a measurement may lag; null: 1.5 dt
    reject_limit: int = 3  # cycles in a row with a rejected measurement before holding
    cycles: int = 0  # controller cycles to run (0: until stopped)
    deadline_s: float | None = None  # wall s a solve may take (null: half the cycle; 0: none)
    # real time: the measurements by subscription (false: a read request each cycle), the
    # states at this publishing interval (wall ms; 0: the server's fastest)
    subscribe: bool = True
    publishing_ms: float = 10.0
    loops: int = 1  # plants on the server / control loops in the service (tags {case}_{i}.*)
    duration_s: float = 0.0  # plant_server in real time: wall seconds to serve (0: forever)
    historian: str | None = "historian.db"  # SQLite file of the cycles (null: none)
    tags: dict[str, Any] = field(default_factory=dict)  # node ids replacing the defaults
    allow_insecure: bool = False  # an unsecured connection (no certificate) must be allowed
    security: SecurityConfig = field(default_factory=SecurityConfig)


@dataclass
class SimulateConfig:
    steps: int = 200  # samples in the file
    inputs: str = "walk"  # walk: a random walk within the move limits | closed_loop: the MPC of model
    hold: int = 3  # walk: a move every hold steps
    noise: bool = True  # walk: the system's measurement noise on the states (closed_loop: always)
    measured: list[int] | None = None  # state indices written (null: every state)
    out: str = "plant_data.csv"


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
    # "levels": uniform in the bounds; "walk": moves from the last; null: by the plant's size
    # (levels up to 8 states; walk above: uniform levels drive a large plant out of its box)
    rollout_inputs: str | None = None
    rollout_walk_moves: float = 2.0  # walk: each level change up to this many max moves
    extrapolation_steps: int = 90
    figures: bool = True


@dataclass
class GuardConfig:
    enabled: bool = True  # check each PINN plan's error bound; above tolerance, solve on fallback
    tolerance: Any = 0.01  # largest bound, fraction of each state's range (one, or one per state)
    steps: int = 0  # horizon steps checked (0: all P)
    fallback: str = "accurate"  # error-controlled true model: accurate (Dopri8) | stiff (Kvaerno5)
    hysteresis: int = 3  # samples under tolerance after a trigger before the PINN is used again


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
    jacobian: str = "auto"  # the predictor's derivative: auto | forward | reverse
    rk4_substeps: int = 10  # true_integrator=rk4: explicit RK4 steps per sampling step
    guard: GuardConfig = field(default_factory=GuardConfig)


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
    plant: str = "checked"  # plant integrator: checked | accurate | fast | rk4 (mpc.rk4_substeps)
    capacity: int | None = None  # scenarios per multi-start block (None: chunk // 8)
    plant_substeps: int = 64  # plant=checked: RK4 steps per sampling step
    plant_check: int = 64  # visited steps checked against the accurate integrator (0: none)
    plant_tol: float = 1.0e-6  # largest relative deviation per step the check accepts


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
    # model=true | casadi: the physics with the parameters calibrated in model_dir's model.json
    calibrated: bool = False
    plant: PlantConfig = field(default_factory=PlantConfig)
    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    scenarios: ScenariosConfig = field(default_factory=ScenariosConfig)
    tune: TuneConfig = field(default_factory=TuneConfig)
    opcua: OpcuaConfig = field(default_factory=OpcuaConfig)


def structured(overrides: dict | None = None) -> DictConfig:
    """An AppConfig DictConfig (defaults), merged with ``overrides`` (type-checked)."""
    base = OmegaConf.structured(AppConfig)
    if overrides:
        base = OmegaConf.merge(base, overrides)
    return base
