"""The ``scenarios`` and ``tune`` sections as typed settings (the batched closed loop of
``python -m pinn_jax.scenarios`` and its tuning, ``python -m pinn_jax.tune``), checked where
they are built."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pinn_jax import mpc, tune
from pinn_jax.cli.config._checks import fail, model_name, plain
from pinn_jax.systems.base import System


@dataclass(frozen=True)
class ScenarioSettings:
    """``n`` closed loops (``chunk`` per jitted call, None: all; ``capacity`` per multi-start
    block, None: chunk // 8); ``randomize`` false: scenario i is the closed loop of seed + i;
    true: ``segments`` setpoint segments drawn from a steady-state map of ``steady_samples``
    inputs, plant parameters uniform in nominal * [1 - s, 1 + s] for ``param_spread``
    {name: s}; ``plant``: the plant integrator (checked | accurate | fast | rk4), ``checked``
    with ``plant_substeps`` RK4 steps; ``plant_check`` visited steps of a plant other than
    the accurate one are checked against it, to ``plant_tol`` relative per step."""

    n: int = 16
    randomize: bool = False
    chunk: int | None = None
    segments: int = 3
    steady_samples: int = 256
    param_spread: dict[str, float] = field(default_factory=dict)
    plant: str = "checked"
    capacity: int | None = None
    plant_substeps: int = 64
    plant_check: int = 64
    plant_tol: float = 1e-6


@dataclass(frozen=True)
class TuneSet:
    """``n`` closed loops: seeds ``seed .. seed + n - 1`` (randomize=false) or the draw's seed."""

    n: int = 16
    seed: int = 0


@dataclass(frozen=True)
class TuneSettings:
    """Adam on the closed-loop cost (ISE + ``move_weight`` * sum((du / du_max)^2)) over the
    tunables ``params``: ``steps`` steps of rate ``lr`` in the unconstrained coordinates, the
    PINN in ``grad_dtype``; tuned on ``train``, checked on ``heldout``."""

    params: tuple[str, ...] = ("beta", "offset_filter")
    steps: int = 20
    lr: float = 0.1
    move_weight: float = 0.0
    grad_dtype: str = "float64"
    train: TuneSet = field(default_factory=TuneSet)
    heldout: TuneSet = field(default_factory=lambda: TuneSet(seed=1000))


def _spread(sc: Any, system: System) -> dict[str, float]:
    spread = plain(sc.param_spread) or {}
    if not isinstance(spread, dict):
        fail("scenarios.param_spread", spread, "must be a mapping {parameter: spread}")
    bad = sorted(set(spread) - set(system.params))
    if bad:
        fail("scenarios.param_spread", spread, f"{bad} are not parameters of {system.name!r} "
             f"({', '.join(sorted(system.params))})")
    for k, v in spread.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) < 1.0:
            fail(f"scenarios.param_spread.{k}", v, "must be in [0, 1) (a relative spread)")
    return {str(k): float(v) for k, v in spread.items()}


def scenario_settings(cfg: Any, system: System) -> ScenarioSettings:
    """The ``scenarios`` section of ``cfg`` as ``ScenarioSettings``; a meaningless value, or a
    closed loop the batched loop cannot run (model=casadi, an estimator), raises
    ``ValueError`` naming the key."""
    sc = cfg.scenarios
    if int(sc.n) < 1:
        fail("scenarios.n", sc.n, "must be >= 1")
    if sc.chunk is not None and not 1 <= int(sc.chunk) <= int(sc.n):
        fail("scenarios.chunk", sc.chunk, f"must be in [1, scenarios.n={sc.n}]")
    if sc.capacity is not None and int(sc.capacity) < 1:
        fail("scenarios.capacity", sc.capacity, "must be >= 1")
    if int(sc.segments) < 1 or int(sc.segments) > int(cfg.closed_loop.steps):
        fail("scenarios.segments", sc.segments, f"must be in [1, closed_loop.steps="
             f"{cfg.closed_loop.steps}]")
    if int(sc.steady_samples) < 2:
        fail("scenarios.steady_samples", sc.steady_samples, "must be >= 2")
    if sc.plant not in ("checked", "accurate", "fast", "rk4"):
        fail("scenarios.plant", sc.plant, "must be 'checked', 'accurate', 'fast' or 'rk4'")
    if int(sc.plant_substeps) < 1:
        fail("scenarios.plant_substeps", sc.plant_substeps, "must be >= 1")
    if int(sc.plant_check) < 0:
        fail("scenarios.plant_check", sc.plant_check, "must be >= 0 (0: no check)")
    if not float(sc.plant_tol) > 0.0:
        fail("scenarios.plant_tol", sc.plant_tol, "must be > 0")
    spread = _spread(sc, system)
    if model_name(cfg) in ("casadi", "casadi_pinn"):
        fail("model", cfg.model, "the batched loop runs JAX predictors only: pinn or true")
    if cfg.estimator.kind != "none" or cfg.closed_loop.measured is not None:
        fail("estimator.kind", cfg.estimator.kind, "the batched loop measures every state "
             "(closed_loop.measured=null, estimator.kind=none)")
    return ScenarioSettings(
        n=int(sc.n), randomize=bool(sc.randomize),
        chunk=None if sc.chunk is None else int(sc.chunk), segments=int(sc.segments),
        steady_samples=int(sc.steady_samples), param_spread=spread, plant=str(sc.plant),
        capacity=None if sc.capacity is None else int(sc.capacity),
        plant_substeps=int(sc.plant_substeps), plant_check=int(sc.plant_check),
        plant_tol=float(sc.plant_tol))


def _check_disjoint(tr: TuneSet, ho: TuneSet, randomize: bool) -> None:
    if randomize:
        if tr.seed == ho.seed:
            fail("tune.heldout.seed", ho.seed, f"equals tune.train.seed={tr.seed}: with "
                 "scenarios.randomize=true the held-out draws would be the training draws")
        return
    common = sorted(set(range(tr.seed, tr.seed + tr.n)) & set(range(ho.seed, ho.seed + ho.n)))
    if common:
        fail("tune.heldout.seed", ho.seed, f"the held-out seeds {ho.seed}..{ho.seed + ho.n - 1} "
             f"overlap the training seeds {tr.seed}..{tr.seed + tr.n - 1} (first common seed "
             f"{common[0]})")


def tune_settings(cfg: Any, settings: mpc.MPCSettings, scenarios: ScenarioSettings
                  ) -> TuneSettings:
    """The ``tune`` section of ``cfg`` as ``TuneSettings``, checked against the MPC
    ``settings`` (the tunables) and the batched loop's ``scenarios``."""
    t = cfg.tune
    tune.initial_values(settings, list(t.params))  # unknown, repeated, untunable names
    if int(t.steps) < 1:
        fail("tune.steps", t.steps, "must be >= 1")
    if not float(t.lr) > 0.0:
        fail("tune.lr", t.lr, "must be > 0")
    if not float(t.move_weight) >= 0.0:
        fail("tune.move_weight", t.move_weight, "must be >= 0")
    if t.grad_dtype not in ("float32", "float64"):
        fail("tune.grad_dtype", t.grad_dtype, "must be 'float32' or 'float64'")
    for key in ("train", "heldout"):
        if int(t[key].n) < 1:
            fail(f"tune.{key}.n", t[key].n, "must be >= 1")
    tr, ho = (TuneSet(int(t[k].n), int(t[k].seed)) for k in ("train", "heldout"))
    _check_disjoint(tr, ho, scenarios.randomize)
    if scenarios.plant == "accurate":
        fail("scenarios.plant", scenarios.plant, "the differentiated closed loop needs a "
             "fixed-step plant: rk4 (mpc.rk4_substeps) or fast")
    if cfg.mpc.mode != "converged":
        fail("mpc.mode", cfg.mpc.mode, "the solution map's derivative is that of a minimiser: "
             "tune with mpc.mode=converged")
    return TuneSettings(params=tuple(str(p) for p in t.params), steps=int(t.steps),
                        lr=float(t.lr), move_weight=float(t.move_weight),
                        grad_dtype=str(t.grad_dtype), train=tr, heldout=ho)
