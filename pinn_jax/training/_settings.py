"""The training settings: frozen dataclasses, one per part of the recipe (``train`` section of
the config; ``pinn_jax.cli.config.train_settings`` builds and checks them from a config)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp


@dataclass(frozen=True)
class NetSettings:
    """The network: ``depth`` hidden layers of ``width`` units; ``out_scale`` S per state
    (None: the state ranges); ``ansatz`` ``"plain"`` or ``"exponential"`` (see ``pinn_jax.nets``)."""

    width: int = 24
    depth: int = 3
    activation: str = "tanh"
    out_scale: tuple[float, ...] | None = None
    ansatz: str = "plain"


@dataclass(frozen=True)
class SamplingSettings:
    """The collocation pool: ``points`` points, a share ``t0_fraction`` at t = 0 and a share
    ``operating_fraction`` near states visited in operation (an operating bank of
    ``operating_trajectories`` trajectories of ``operating_steps`` steps, inputs moved every
    ``operating_hold`` steps, a share ``operating_level_fraction`` under random levels held
    ``operating_level_hold`` steps; states jittered by ``operating_jitter`` of each range,
    inputs within ``operating_u_spread`` max moves, a share ``operating_jump_fraction`` uniform
    in the bounds); a fresh pool every ``resample_every`` Adam steps (0: one pool); the bank's
    trajectories integrated by ``bank_solver`` (a solver of ``reference.ADAPTIVE``) at
    rtol 1e-6, atol 1e-9."""

    points: int = 12800
    t0_fraction: float = 0.0
    operating_fraction: float = 0.7
    operating_trajectories: int = 64
    operating_steps: int = 100
    operating_hold: int = 3
    operating_level_fraction: float = 0.5
    operating_level_hold: int = 10
    operating_jitter: float = 0.02
    operating_u_spread: float = 1.5
    operating_jump_fraction: float = 0.0
    resample_every: int = 1000
    bank_solver: str = "kvaerno5"


@dataclass(frozen=True)
class AdamSettings:
    """Adam: ``steps`` steps on minibatches of ``batch`` points, learning rate warmed up over
    ``warmup`` steps to ``lr`` and decayed (cosine) to ``lr_final``."""

    steps: int = 3000
    batch: int = 1024
    lr: float = 1.0e-3
    lr_final: float = 1.0e-4
    warmup: int = 500


@dataclass(frozen=True)
class LBFGSSettings:
    """L-BFGS after Adam: ``steps`` iterations (0: none) on pools of ``points`` points,
    ``memory`` stored pairs."""

    steps: int = 0
    points: int = 8192
    memory: int = 20


@dataclass(frozen=True)
class GaussNewtonSettings:
    """The Gauss-Newton (Levenberg-Marquardt) stage: ``steps`` iterations on pools of
    ``points`` points, a fresh pool every ``resample_every`` iterations; initial ``damping``
    (relative to the mean diagonal of J^T J) and ``line_search`` step sizes 1, 1/2, ...;
    ``max_params``: the largest network whose J^T J or J J^T is formed explicitly;
    ``rar_candidates`` > 0: each pool is chosen by residual from that many candidate points
    (RAR-D), 0: drawn like the Adam pool; a share ``self_loop_fraction`` of each pool at the
    states the network itself visits in self-loop rollouts of ``self_loop_steps`` steps from
    the nominal point (random input walks and levels); ``gram`` ``"float64"`` (the Gram matrix
    and its Cholesky factor in the network's float64) or ``"float32"`` (formed in float32, its
    damping at least its rounding error, and used as the preconditioner of ``cg_steps``
    conjugate-gradient iterations in float64); ``linalg``: where the Gram matrix and its
    Cholesky solve run, ``"host"`` (numpy/scipy between two jitted parts), ``"xla"`` (inside
    one jitted iteration), ``"matrix_free"`` (no Gram matrix: at most ``matrix_free_steps``
    conjugate-gradient iterations to a relative residual ``matrix_free_tol`` on Jacobian-vector
    products, J never formed) or ``"auto"`` (matrix-free for a
    network above ``max_params`` parameters or a pool Jacobian above ``max_jacobian_mb`` MiB,
    else host on a CPU backend and XLA elsewhere); ``box_weight``: the
    loss weight of the pool's points drawn uniform over the box, relative to those near the
    operating bank (the loss is the weighted mean); ``robust_scale`` c > 0: each pool's points
    also weighted by 1 / (1 + (e / (c median e))^2), e a point's residual norm at the pool's
    draw (iteratively reweighted least squares with Cauchy weights; default 5), 0: off; the
    damping is divided by 3 after a full step, multiplied by ``short_growth`` after a step of
    at most ``short_step`` and by 10 after a rejected one."""

    steps: int = 200
    points: int = 2048
    resample_every: int = 25
    damping: float = 1.0e-3
    line_search: int = 10
    max_params: int = 6000
    rar_candidates: int = 0
    self_loop_fraction: float = 0.0
    self_loop_steps: int = 50
    gram: str = "float64"
    cg_steps: int = 5
    linalg: str = "auto"
    max_jacobian_mb: float = 1024.0
    matrix_free_steps: int = 50
    matrix_free_tol: float = 1.0e-4
    box_weight: float = 1.0
    robust_scale: float = 5.0
    short_step: float = 0.125
    short_growth: float = 3.0


@dataclass(frozen=True)
class ValidationSettings:
    """The held-out validation error against the reference integrator: ``samples`` one-step
    samples near operation drawn with ``seed`` (not the evaluation's), computed every
    ``adam_every`` Adam steps, ``lbfgs_every`` L-BFGS rounds and ``gauss_newton_every``
    Gauss-Newton iterations when ``target_error`` is set or ``record`` is true."""

    samples: int = 256
    seed: int = 7919
    adam_every: int = 5000
    lbfgs_every: int = 1
    gauss_newton_every: int = 10
    record: bool = False


@dataclass(frozen=True)
class NTKSettings:
    """Loss weights: ``weighting`` ``"ntk"`` (from NTK traces on ``points`` pool points every
    ``every`` steps, moving average with ``decay``) or ``"fixed"`` (all 1)."""

    weighting: str = "ntk"
    every: int = 500
    points: int = 256
    decay: float = 0.9


@dataclass(frozen=True)
class LocalSettings:
    """A second network for the operating region (``pinn_jax.nets.Windowed``), trained after
    the global one by the same stages on a pool with a share ``operating_fraction`` near an
    operating bank of input walks (a share ``operating_level_fraction`` of random levels),
    ``gauss_newton_steps`` Gauss-Newton iterations with residual weights ``robust_scale``;
    ``depth`` x ``width`` units.  The window
    is 1 within ``radius[0]`` and 0 beyond ``radius[1]`` of the nearest of ``centres`` bank
    points (farthest-point sampled), distances in units of the pool's spread around the bank
    (``sampling.operating_jitter`` of each state's range, ``sampling.operating_u_spread`` max
    moves of each input)."""

    enabled: bool = False
    width: int = 24
    depth: int = 3
    gauss_newton_steps: int = 200
    operating_fraction: float = 0.98
    operating_level_fraction: float = 0.0
    robust_scale: float = 0.0
    centres: int = 32
    radius: tuple[float, float] = (2.5, 4.0)


@dataclass(frozen=True)
class TrainSettings:
    """The whole training recipe: the ``stages`` in order (``adam``, ``lbfgs``,
    ``gauss_newton``), each with its section.  ``time_budget_s`` stops the run (any stage) once
    its wall time reaches it; ``target_error`` once the validation error (``validation``) is at
    most it; None: no limit.  ``precision`` float32 | float64; ``stiffness_state`` where the
    stiffness weight's Jacobian is taken (``"start"``: x_k, ``"prediction"``: x(t));
    ``dae_residual``
    ``"reduced"`` (f with the exact z) or ``"coupled"`` (f with the net's z); ``chunk`` Adam
    steps per jitted call; a checkpoint every ``checkpoint_every`` steps, ``resume`` from it;
    ``devices`` 1, a count n (the first n of ``jax.devices()``) or ``"all"`` (data-parallel).

    Plant data (``pinn_jax.data``): ``data`` the files whose transitions the data term fits
    (the CLI reads them; ``train`` takes them as ``data=``), ``data_horizon`` steps of the
    network's own rollout per window, ``data_noise`` the measurement noise std per state that
    scales the data residuals (None: ``System.noise_std``); ``learn_params`` the names of
    ``System.params`` learned with the network (positive ones in log space, others relative to
    their nominal value, within ``param_bounds`` {name: (lo, hi)} when given, by a logistic
    map), then (``refine_params``) refined by least squares on the data term with the
    equations from the joint estimates; a share ``data_collocation`` of the operating bank sits
    at the data's start states and inputs, so the residuals hold the network to the equations
    where it meets the data.  ``calibration`` says what follows: ``"retrain"`` (the default)
    runs only ``calibration_stages`` jointly, then trains the network of the recipe's
    ``stages`` afresh on the calibrated equations alone (the physics-only run of the calibrated
    plant, a local network included when ``local.enabled``); ``"polish"`` runs ``stages``
    jointly, then ``polish_steps`` Gauss-Newton iterations of the network alone on the
    calibrated equations (pools of ``polish_share`` times ``gauss_newton.points`` points,
    without the data's share)."""

    precision: str = "float64"
    stiffness_weighting: bool = True
    stiffness_state: str = "start"
    dae_residual: str = "reduced"
    chunk: int = 100
    checkpoint_every: int = 5000
    resume: bool = False
    devices: Any = 1
    stages: tuple[str, ...] = ("adam", "gauss_newton")
    time_budget_s: float | None = None
    target_error: float | None = None
    net: NetSettings = field(default_factory=NetSettings)
    sampling: SamplingSettings = field(default_factory=SamplingSettings)
    adam: AdamSettings = field(default_factory=AdamSettings)
    lbfgs: LBFGSSettings = field(default_factory=LBFGSSettings)
    gauss_newton: GaussNewtonSettings = field(default_factory=GaussNewtonSettings)
    ntk: NTKSettings = field(default_factory=NTKSettings)
    validation: ValidationSettings = field(default_factory=ValidationSettings)
    local: LocalSettings = field(default_factory=LocalSettings)
    data: tuple[str, ...] = ()
    data_horizon: int = 1
    data_collocation: float = 0.85
    data_noise: tuple[float, ...] | None = None
    learn_params: tuple[str, ...] = ()
    param_bounds: Any = None
    refine_params: bool = True
    calibration: str = "retrain"
    calibration_stages: tuple[str, ...] = ("adam",)
    polish_steps: int = 100
    polish_share: float = 0.5


LARGE_PLANT = 8
"""States above which the default recipe takes a large plant's sizes (``size_defaults``)."""


def size_defaults(nx: int, dae: bool = False) -> dict[str, Any]:
    """The recipe's entries that follow the plant's size, by dotted ``train`` key, for a plant
    of ``nx`` states.  Up to ``LARGE_PLANT`` states: the small plants' recipe (the dataclass
    defaults).  Above it the box is empty: uniform points in 20-80 dimensions are state
    profiles no plant reaches, and their residuals are the stiffest of all, so every
    collocation point lies on the operating bank (``operating_fraction`` 1), the bank is made
    of input walks only (held random levels anywhere in the bounds drive a large unit onto its
    box faces) and its states are not jittered (a jitter of each of many states excites the
    fast modes, whose transients then take the network's capacity).  The network keeps the
    small plants' size: on the 82-state column a 72-wide one trained worse (``docs/ablations.md``).
    An ODE (``dae`` False) above it takes the exponential ansatz: the exponential-Euler step of
    the model linearised at the start carries a large unit's many fast modes exactly, and the
    network learns the nonlinear remainder (on the column the prior alone is within 1e-5 of
    each range over one step, 2000x closer than no change).  Its Gauss-Newton stage is
    matrix-free: forming J^T J costs points x states x parameters^2, 7.6 s an iteration at 20
    states, against conjugate gradients on Jacobian-vector products."""
    small = {"net.width": NetSettings.width, "net.depth": NetSettings.depth,
             "net.ansatz": NetSettings.ansatz,
             "sampling.operating_fraction": SamplingSettings.operating_fraction,
             "sampling.operating_level_fraction": SamplingSettings.operating_level_fraction,
             "sampling.operating_jitter": SamplingSettings.operating_jitter,
             "gauss_newton.linalg": GaussNewtonSettings.linalg}
    if nx <= LARGE_PLANT:
        return small
    return {**small, "net.ansatz": NetSettings.ansatz if dae else "exponential",
            "sampling.operating_fraction": 1.0,
            "sampling.operating_level_fraction": 0.0, "sampling.operating_jitter": 0.0,
            "gauss_newton.linalg": "matrix_free"}


def stiffness_mode(settings: TrainSettings) -> bool | str:
    """The residuals' ``stiffness_weighting`` argument: False, or where J is taken
    (``settings.stiffness_state``: ``"start"`` or ``"prediction"``)."""
    return str(settings.stiffness_state) if settings.stiffness_weighting else False


def dtype_of(settings: TrainSettings) -> Any:
    """The network's dtype (``settings.precision``)."""
    return jnp.float32 if settings.precision == "float32" else jnp.float64
