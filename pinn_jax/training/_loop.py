"""``train``: the whole schedule (its stages: Adam with NTK weights, L-BFGS, Gauss-Newton) for
one system."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from pinn_jax._types import Array
from pinn_jax.data import Transitions
from pinn_jax.nets import Scaling, init_module, make_module, make_scaling
from pinn_jax.residuals import term_names
from pinn_jax.systems.base import System
from pinn_jax.training._adam import adam_schedule, chunk_end, first_bad, make_chunk, make_traces, ntk_update
from pinn_jax.training._calibrate import calibrated, calibration_record, check_learnable
from pinn_jax.training._gauss_newton import empty_history, gauss_newton
from pinn_jax.training._lbfgs import lbfgs
from pinn_jax.training._local import combine, local_run_settings, split_init
from pinn_jax.training._objective import Objective, make_objective, trainable
from pinn_jax.training._parallel import Placement, data_devices, placement
from pinn_jax.training._sampling import operating_bank, prepared, sample_pool
from pinn_jax.training._settings import NetSettings, TrainSettings, dtype_of
from pinn_jax.training._state import (
    TrainingDiverged,
    TrainResult,
    TrainState,
    load_checkpoint,
    save_checkpoint,
)
from pinn_jax.training._steer import Steer

_log = logging.getLogger(__name__)

LOCAL_WITH_DATA = ("plant data or learned parameters: a local network is trained on the "
                   "equations only, so the run trains one network")
"""``info["local"]["skipped"]`` of a run with ``local.enabled`` and plant data."""


def make_net(system: System, net: NetSettings, dtype: Any) -> nn.Module:
    """The network for ``system`` from the ``net`` settings."""
    return make_module(system.n_diff, system.n_alg, str(net.ansatz), int(net.width),
                       int(net.depth), str(net.activation), dtype)


def init_params(net: nn.Module, scaling: Scaling, key: Array) -> Any:
    """Random initial parameters of ``net``."""
    return init_module(net, scaling, key)


def n_params(system: System, settings: TrainSettings) -> int:
    """The number of parameters of the network ``settings.net`` builds for ``system``."""
    scaling = make_scaling(system, settings.net.out_scale, str(settings.net.ansatz))
    shapes = jax.eval_shape(lambda: init_params(make_net(system, settings.net, jnp.float32),
                                                scaling, jax.random.PRNGKey(0)))
    return sum(int(np.prod(a.shape)) for a in jax.tree_util.tree_leaves(shapes))


def _start_params(net: nn.Module, scaling: Scaling, key: Array, init: Any, settings: TrainSettings,
                  dtype: Any) -> Any:
    """The random initialisation, or ``init`` cast to ``dtype`` after checking its shapes."""
    params = init_params(net, scaling, key)
    if init is None:
        return params
    want = jax.tree_util.tree_structure(params)
    if jax.tree_util.tree_structure(init) != want or any(
            a.shape != b.shape for a, b in zip(jax.tree_util.tree_leaves(init),
                                               jax.tree_util.tree_leaves(params), strict=True)):
        raise ValueError("train: init parameters do not match the configured network "
                         f"({settings.net.depth} x {settings.net.width})")
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), init)


class _Run(NamedTuple):
    """What the Adam loop works with (built once per ``train`` call)."""

    system: System
    settings: TrainSettings
    names: list[str]
    dtype: Any
    place: Placement
    pool_fn: Callable[[Array], Any]
    k_pool: Array
    n_pool: int
    chunk_fn: Callable[..., Any]
    traces_fn: Callable[..., Any]
    schedule: Callable[[Array], Array]
    checkpoint_path: str | None
    objective: Objective


def _histories(names: list[str]) -> dict[str, dict[str, list]]:
    return {"adam": {"step": [], "loss": [], "lr": [], "time_s": [], **{k: [] for k in names}},
            "ntk_weights": {"step": [], **{k: [] for k in names}},
            "ntk_traces": {"step": [], **{k: [] for k in names}}}


def _record_weights(hists: dict[str, dict[str, list]], names: list[str], step: int,
                    w: dict[str, Array], tr: dict[str, Array] | None = None) -> None:
    hists["ntk_weights"]["step"].append(int(step))
    for k in names:
        hists["ntk_weights"][k].append(float(w[k]))
    if tr is not None:
        hists["ntk_traces"]["step"].append(int(step))
        for k in names:
            hists["ntk_traces"][k].append(float(tr[k]))


def _record_chunk(history: dict[str, list], names: list[str], step: int, hist: dict[str, Any],
                  lr: float, elapsed: float) -> None:
    history["step"].append(step)
    history["loss"].append(float(hist["loss"].mean()))
    history["lr"].append(lr)
    history["time_s"].append(elapsed)
    for k in names:
        history[k].append(float(hist[k].mean()))


def _diverged(bad: tuple[int, str], system: System, checkpoint_path: str | None
              ) -> TrainingDiverged:
    return TrainingDiverged(
        f"step {bad[0]}: loss term {bad[1]!r} is not finite; training stopped (is the "
        f"model of system {system.name!r} finite, with finite derivatives, for every state "
        "the network may predict, inside the box and around it?)"
        + (f", last good checkpoint kept at {checkpoint_path}" if checkpoint_path else ""))


def _adam_loop(run: _Run, state: TrainState, hists: dict[str, dict[str, list]], progress: bool,
               callback: Callable[[int, dict[str, list]], None] | None,
               steer: Steer | None = None) -> TrainState:
    """Adam from ``state.step`` to ``settings.adam.steps`` in chunks, recording into ``hists``;
    ``steer`` (if any) is asked after every chunk and may end the stage early."""
    settings, names, place = run.settings, run.names, run.place
    history = hists["adam"]
    n_adam, start = int(settings.adam.steps), int(state.step)
    step = start
    resample = int(settings.sampling.resample_every)
    n_ntk = min(int(settings.ntk.points), run.n_pool)
    pool = place.shard(run.pool_fn(jax.random.fold_in(
        run.k_pool, (step // resample) * resample if resample else 0)))
    t0 = time.perf_counter()
    bar = tqdm(total=n_adam, initial=min(start, n_adam), desc=f"adam {run.system.name}",
               disable=not progress, mininterval=2.0, dynamic_ncols=True)
    _record_weights(hists, names, step, state.weights)
    while step < n_adam:
        if settings.ntk.weighting == "ntk" and step % int(settings.ntk.every) == 0:
            sub = place.shard(jax.tree_util.tree_map(lambda a: a[:n_ntk], pool))
            tr = run.traces_fn(state.params, sub)
            w = ntk_update(state, tr, step, settings.ntk.decay, run.dtype, names)
            state = state._replace(weights=place.replicate(w))
            _record_weights(hists, names, step, w, tr)
        chunk_len = chunk_end(step, settings, bool(run.checkpoint_path)) - step
        state_new, hist = run.chunk_fn(state, pool, chunk_len)
        hist = {k: np.asarray(v) for k, v in hist.items()}
        bad = first_bad(hist, step)
        if bad is not None:
            raise _diverged(bad, run.system, run.checkpoint_path)
        state = state_new
        step = int(state.step)
        _record_chunk(history, names, step, hist, float(run.schedule(step)),
                      time.perf_counter() - t0)
        bar.update(chunk_len)
        stop = None if steer is None else steer("adam", step, state.params, history["loss"][-1])
        bar.set_postfix_str(
            f"loss {history['loss'][-1]:.2e} "
            + " ".join(f"{k}={history[k][-1]:.1e}(w{float(state.weights[k]):.2g})" for k in names)
            + ("" if steer is None else steer.postfix()))
        if resample > 0 and step % resample == 0 and step < n_adam:
            pool = place.shard(run.pool_fn(jax.random.fold_in(run.k_pool, step)))
        if run.checkpoint_path and step % int(settings.checkpoint_every) == 0:
            save_checkpoint(run.checkpoint_path, state)
        if callback is not None:
            callback(step, history)
        if stop is not None:
            break
    bar.close()
    return state


def _bank(system: System, settings: TrainSettings, key: Array) -> tuple[Any, float]:
    """The operating bank (None without operating points) and the seconds it took."""
    s = settings.sampling
    t = time.perf_counter()
    bank = None
    if float(s.operating_fraction) > 0:
        bank = operating_bank(system, key, int(s.operating_trajectories), int(s.operating_steps),
                              int(s.operating_hold), float(s.operating_level_fraction),
                              int(s.operating_level_hold), str(s.bank_solver))
    return bank, time.perf_counter() - t


def _with_data(bank: Any, data: Transitions | None, share: float) -> Any:
    """``bank`` with the data's start states and inputs appended as a share ``share`` of it
    (``bank`` itself without data, without a bank or at share 0)."""
    if bank is None or data is None or share <= 0:
        return bank
    reps = math.ceil(share / (1.0 - share) * bank[0].shape[0] / data.x0.shape[0])
    return (np.concatenate([bank[0], np.tile(data.x0, (reps, 1))]),
            np.concatenate([bank[1], np.tile(data.u[:, 0], (reps, 1))]))


def _info(settings: TrainSettings, params: Any, state: TrainState, names: list[str],
          devices: list[Any], times: dict[str, float], adam_steps: int) -> dict[str, Any]:
    t_adam = times["adam_time_s"]
    return {
        "n_params": sum(int(np.prod(p.shape)) for p in jax.tree_util.tree_leaves(params)),
        "dtype": settings.precision,
        **times,
        "adam_steps_per_s": adam_steps / t_adam if t_adam > 0 else math.nan,
        "final_weights": {k: float(state.weights[k]) for k in names},
        "data_parallel": {"devices": len(devices), "kind": devices[0].device_kind,
                          "platform": devices[0].platform,
                          "batch_per_device": int(settings.adam.batch) // len(devices)},
    }


def _calibration(system: System, settings: TrainSettings, learned: dict[str, Array],
                 data: Transitions, polish: Callable[[dict, Any], tuple[Any, dict]],
                 params: Any) -> tuple[Any, dict[str, Any]]:
    """The calibration record of the learned values (estimates, standard errors, seconds) and
    the network's parameters, after ``polish(estimates, params)`` when the settings ask."""
    t0 = time.perf_counter()
    record = calibration_record(system, settings, {k: float(v) for k, v in learned.items()},
                                data, list(settings.data))
    record["time_s"] = time.perf_counter() - t0
    if settings.refine_params and int(settings.polish_steps) > 0:
        params, record["polish"] = polish(record["params"], params)
    return params, record


def _steer(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
           objective: Objective) -> Steer | None:
    """The run's ``Steer`` when a budget, a target or the validation record asks for one."""
    if settings.time_budget_s is None and settings.target_error is None \
            and not settings.validation.record:
        return None
    return Steer(net, scaling, system, settings, net_params=objective.net_params)


def _polish(net: nn.Module, scaling: Scaling, system: System, settings: TrainSettings,
            params: Any, weights: dict[str, Array], bank: Any, key: Array, dtype: Any,
            values: dict[str, float], progress: bool) -> tuple[Any, dict[str, Any]]:
    """``settings.polish_steps`` Gauss-Newton iterations of the network alone on the equations
    with the parameters fixed at ``values`` (the refined estimates), on pools of the operating
    bank ``bank`` (without the data's share): the network follows the calibrated equations
    beyond the data's region too.  Returns the parameters and a record of the stage."""
    t0 = time.perf_counter()
    cal = calibrated(system, values)
    gn = settings.gauss_newton
    points = max(1, round(float(settings.polish_share) * int(gn.points)))
    st = dataclasses.replace(settings, learn_params=(), data=(), gauss_newton=dataclasses.replace(
        gn, steps=int(settings.polish_steps), points=points, self_loop_fraction=0.0))
    names = term_names(system)
    params, hist = gauss_newton(net, scaling, cal, st, params, {k: weights[k] for k in names},
                                key, bank, dtype, progress)
    return params, {"steps": len(hist["iter"]), "points": points, "loss_start": hist["loss"][0],
                    "loss_end": hist["loss"][-1], "time_s": time.perf_counter() - t0}


def _run_stages(run: _Run, net: nn.Module, scaling: Scaling, state: TrainState, bank: Any,
                hists: dict[str, Any], progress: bool, callback: Callable | None,
                steer: Steer | None) -> tuple[TrainState, Any, dict[str, float]]:
    """Run ``settings.stages`` in order from ``state`` (until ``steer`` stops the run); the
    final Adam state, the parameters and the seconds per stage (``<stage>_time_s``)."""
    settings, system, dtype = run.settings, run.system, run.dtype
    params = state.params
    times = {f"{name}_time_s": 0.0 for name in ("adam", "lbfgs", "gauss_newton")}
    hists["lbfgs"] = {"iter": [], "loss": [], "start_loss": []}
    hists["gauss_newton"] = empty_history()
    key = jax.random.fold_in(run.k_pool, 10**9)
    for i, stage in enumerate(settings.stages):
        if steer is not None and steer.stopped is not None:
            break
        t0 = time.perf_counter()
        if stage == "adam":
            state = _adam_loop(run, state._replace(params=params), hists, progress, callback,
                               steer)
            params = state.params
        elif stage == "lbfgs" and int(settings.lbfgs.steps) > 0:
            params, hists["lbfgs"] = lbfgs(net, scaling, system, settings, params,
                                           state.weights, key, bank, dtype, progress,
                                           shard=run.place.shard, stop=steer,
                                           objective=run.objective)
        elif stage == "gauss_newton" and int(settings.gauss_newton.steps) > 0:
            params, hists["gauss_newton"] = gauss_newton(
                net, scaling, system, settings, params, state.weights,
                jax.random.fold_in(key, i + 1), bank, dtype, progress, stop=steer,
                objective=run.objective)
        times[f"{stage}_time_s"] += time.perf_counter() - t0
    return state, params, times


def train(system: System, settings: TrainSettings, *, seed: int = 0,
          checkpoint_path: str | None = None, progress: bool = True,
          callback: Callable[[int, dict[str, list]], None] | None = None,
          init: Any | None = None, data: Transitions | None = None) -> TrainResult:
    """Train a PINN for ``system`` with the recipe ``settings``.

    With ``settings.local.enabled`` two runs of the recipe: the global network, then the
    local one on its own pool (``local_run_settings``, with the time the first left of
    ``time_budget_s``), blended by the operating window (``pinn_jax.nets.Windowed``,
    ``combine``); ``info["local"]`` and ``history["local"]`` hold the second run's record.
    When the budget stops the local run, the result is the global network alone
    (``info["local"]["skipped"]`` says so).  ``init`` may then be a windowed model's
    parameters (both networks start from theirs) or a single network's (the global one starts
    from it).  A local network is trained on the equations only: a run with ``data`` trains
    one network (a warning, ``info["local"]["skipped"]``) unless its parameters are learned
    with ``calibration="retrain"``, whose network is trained on the calibrated equations, the
    local one included.  Otherwise one run, as follows.

    The ``settings.stages`` in order: ``adam`` (warm-up + cosine schedule) on minibatches drawn
    with replacement from a collocation pool, NTK weights updated every ``ntk.every`` steps;
    ``lbfgs``: ``lbfgs.steps`` L-BFGS iterations with frozen weights on a freshly drawn pool;
    ``gauss_newton``: ``gauss_newton.steps`` damped Gauss-Newton iterations with frozen weights
    (``pinn_jax.training.gauss_newton``).  ``time_budget_s`` and ``target_error`` end the run
    early (``info["stopped"]`` says where and why; ``history["validation"]`` holds the
    validation error over time when it is computed).  A non-finite loss or weight raises
    ``TrainingDiverged`` naming the step and the term; the last checkpoint (if any) stays as it
    was.  With ``settings.resume`` and an existing ``checkpoint_path`` training continues from
    the checkpoint and reproduces the uninterrupted run.  ``callback(step, adam_history)`` runs
    after every chunk.  ``init`` (parameters of the same network, e.g. a trained model's)
    replaces the random initialisation: a fine-tuning run with its own schedule, pools and NTK
    weights.

    ``data`` (``pinn_jax.data.Transitions``, e.g. ``pinn_jax.data.load``): plant data fitted by
    a data term per measured state beside the residuals, with ``settings.learn_params``
    learned jointly (``make_objective``); ``info["calibration"]`` then holds the
    estimates and their standard errors.  With ``calibration="retrain"`` the joint run is
    ``calibration_stages`` only and the network returned is that of the recipe on the
    calibrated equations (``_train_calibrated``).  Without data the run is the physics-only
    one.

    ``settings.devices`` (1, a count or ``"all"``) > 1 trains data-parallel: the collocation
    pools and batches are split along their point axis over a 1-D mesh of the devices (axis
    ``DATA_AXIS``), parameters, optimizer state and NTK weights are replicated, and the same
    jitted steps run under GSPMD.  The batch stays global (same draws, same means), so the run
    follows the one-device run up to float rounding; the parameters returned live on the first
    device.
    """
    if settings.learn_params and data is not None and settings.calibration == "retrain":
        return _train_calibrated(system, settings, seed, checkpoint_path, progress, callback,
                                 init, data)
    if settings.local.enabled and data is None and not settings.learn_params:
        return _train_windowed(system, settings, seed, checkpoint_path, progress, callback,
                               init)
    res = _train_one(system, settings, seed, checkpoint_path, progress, callback, init, data)
    if not settings.local.enabled:
        return res
    _log.warning("train.local.enabled: no local network for a run with plant data or learned "
                 "parameters (a local network is trained on the equations only)")
    return res._replace(info={**res.info, "local": {"skipped": LOCAL_WITH_DATA}})


def _run_keys(seed: int) -> tuple[Array, Array, Array, Array]:
    """A run's keys from its seed: initialisation, operating bank, pools, Adam."""
    k_init, k_bank, k_pool, k_run = jax.random.split(jax.random.PRNGKey(seed), 4)
    return k_init, k_bank, k_pool, k_run


def _budget_left(settings: TrainSettings, t0: float) -> float | None:
    """What ``settings.time_budget_s`` leaves after the time since ``t0`` (at least 1 ms;
    None: no budget)."""
    budget = settings.time_budget_s
    return None if budget is None else max(float(budget) - (time.perf_counter() - t0), 1e-3)


def _train_one(system: System, settings: TrainSettings, seed: int, checkpoint_path: str | None,
               progress: bool, callback: Callable | None, init: Any | None,
               data: Transitions | None, bank: tuple[Any, float] | None = None) -> TrainResult:
    """One training run of ``train`` (one network); ``bank``: the run's operating bank and its
    seconds when already computed (``_bank`` with the run's key)."""
    place = placement(data_devices(settings))
    dtype = dtype_of(settings)
    scaling = make_scaling(system, settings.net.out_scale, str(settings.net.ansatz))
    net = make_net(system, settings.net, dtype)
    check_learnable(system, settings, data is not None)
    objective = make_objective(net, scaling, system, settings, data, dtype)
    names = list(objective.names)
    k_init, k_bank, k_pool, k_run = _run_keys(seed)
    params = trainable(_start_params(net, scaling, k_init, init, settings, dtype), system,
                       settings, dtype)
    plain_bank, t_bank = _bank(system, settings, k_bank) if bank is None else bank
    bank = _with_data(plain_bank, data, float(settings.data_collocation))
    n_pool = int(settings.sampling.points)
    pool_fn = jax.jit(lambda k: prepared(
        system, scaling, sample_pool(k, system, scaling, n_pool, settings.sampling, bank, dtype),
        settings))
    schedule = adam_schedule(settings.adam)
    optimizer = optax.adam(schedule)
    weights = {k: jnp.asarray(1.0, dtype) for k in names}
    state = TrainState(params, optimizer.init(params), weights, k_run, jnp.asarray(0))
    if settings.resume and checkpoint_path and os.path.exists(checkpoint_path):
        state = load_checkpoint(checkpoint_path, state)
    state = place.replicate(state)
    run = _Run(system, settings, names, dtype, place, pool_fn, k_pool, n_pool,
               make_chunk(net, scaling, system, settings, optimizer, n_pool, place.data_sharding,
                          objective),
               make_traces(net, scaling, system, settings, objective), schedule, checkpoint_path,
               objective)
    hists = _histories(names)
    start = int(state.step)
    steer = _steer(net, scaling, system, settings, objective)
    state, params, times = _run_stages(run, net, scaling, state, bank, hists, progress, callback,
                                       steer)
    if place.mesh is not None:  # the model is used on one device (evaluation, MPC)
        params = jax.device_put(params, place.devices[0])
    times["bank_time_s"] = t_bank
    learned = objective.physical(params)
    params = objective.net_params(params)
    info = _info(settings, params, state, names, place.devices, times,
                 int(state.step) - start)
    if learned:
        params, info["calibration"] = _calibration(
            system, settings, learned, data, lambda v, p: _polish(
                net, scaling, system, settings, p, state.weights, plain_bank,
                jax.random.fold_in(k_pool, 2 * 10**9), dtype, v, progress), params)
    info["stages"] = list(settings.stages)
    info["stopped"] = None if steer is None else steer.stopped
    hists["validation"] = {} if steer is None else steer.history
    return TrainResult(params, net, scaling, hists, info)


def _train_windowed(system: System, settings: TrainSettings, seed: int,
                    checkpoint_path: str | None, progress: bool, callback: Callable | None,
                    init: Any | None) -> TrainResult:
    """The global run, the local run and their blend (``train`` with a local network)."""
    t0 = time.perf_counter()
    init_g, init_l = split_init(init)
    plain = dataclasses.replace(settings, local=dataclasses.replace(settings.local,
                                                                    enabled=False))
    glob = _train_one(system, plain, seed, checkpoint_path, progress, callback, init_g, None)
    loc_settings = local_run_settings(settings, _budget_left(settings, t0))
    bank = _bank(system, loc_settings, _run_keys(seed)[1])
    loc = _train_one(system, loc_settings, seed,
                     None if checkpoint_path is None else f"{checkpoint_path}.local", progress,
                     None, init_l, None, bank)
    stopped = loc.info.get("stopped")
    if stopped is not None and stopped.get("reason") == "time_budget_s":
        # a local network cut short would be blended in where the global one is good
        info = dict(glob.info)
        info["local"] = {"skipped": "time_budget_s reached before the local run ended",
                         "stopped": stopped}
        return glob._replace(info=info)
    return combine(system, settings, glob, loc, bank[0])


def _train_calibrated(system: System, settings: TrainSettings, seed: int,
                      checkpoint_path: str | None, progress: bool, callback: Callable | None,
                      init: Any | None, data: Transitions) -> TrainResult:
    """``train`` with learned parameters and ``calibration="retrain"``: the joint run of
    ``calibration_stages`` (network and parameters on the data and the equations, no local
    network, no polish; from the global network of a windowed ``init``), its estimates
    refined, then the recipe (``settings`` without the data, local network included) on the
    calibrated equations from ``init`` with the same seed.
    ``info["calibration"]["joint"]`` records the joint run, ``history["joint"]`` its
    histories; a time budget is shared, the joint run first."""
    t0 = time.perf_counter()
    joint = dataclasses.replace(settings, stages=tuple(settings.calibration_stages),
                                target_error=None, polish_steps=0,
                                local=dataclasses.replace(settings.local, enabled=False))
    first = _train_one(system, joint, seed, None if checkpoint_path is None
                       else f"{checkpoint_path}.joint", progress, None, split_init(init)[0],
                       data)
    cal = dict(first.info["calibration"])
    cal["joint"] = {"stages": list(joint.stages), "time_s": time.perf_counter() - t0,
                    "final_weights": first.info["final_weights"],
                    "stopped": first.info["stopped"]}
    physics = dataclasses.replace(settings, data=(), learn_params=(), param_bounds=None,
                                  time_budget_s=_budget_left(settings, t0))
    res = train(calibrated(system, cal["params"]), physics, seed=seed,
                checkpoint_path=checkpoint_path, progress=progress, callback=callback, init=init)
    return res._replace(info={**res.info, "calibration": cal},
                        history={**res.history, "joint": first.history})
