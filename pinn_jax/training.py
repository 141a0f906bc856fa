"""PINN training: collocation sampling, jitted Adam steps with NTK weights, then L-BFGS.

``train(sys, cfg)`` runs the whole schedule and returns a ``TrainResult``; the Hydra entry point
(``pinn_jax.train``) wraps it with configuration and model files.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from pinn_jax import ntk, reference
from pinn_jax._types import Array
from pinn_jax.io import write_bytes
from pinn_jax.nets import Scaling, init_module, make_module, make_scaling
from pinn_jax.residuals import Batch, loss_terms, residuals, term_names, total_loss
from pinn_jax.systems.base import System


class TrainingDiverged(RuntimeError):
    """A non-finite loss or weight appeared; the message names the step and the term."""


class TrainState(NamedTuple):
    params: Any
    opt_state: Any
    weights: dict[str, Array]
    key: Array
    step: Array


class TrainResult(NamedTuple):
    params: Any
    net: nn.Module
    scaling: Scaling
    history: dict[str, list]
    info: dict[str, Any]


def make_net(sys: System, net_cfg: Any, dtype: Any) -> nn.Module:
    """The network for ``sys`` from the ``train.net`` config."""
    return make_module(sys.n_diff, sys.n_alg, str(net_cfg.ansatz), int(net_cfg.width),
                       int(net_cfg.depth), str(net_cfg.activation), dtype)


def init_params(net: nn.Module, scaling: Scaling, key: Array) -> Any:
    return init_module(net, scaling, key)


# ----------------------------------------------------------------------------- data parallelism

DATA_AXIS = "data"
"""The mesh axis the collocation points are split over (``train.devices`` > 1)."""


def resolve_devices(spec: Any) -> list[Any]:
    """The devices of ``train.devices``: 1 (the default device), a count n (the first n of
    ``jax.devices()``) or ``"all"``; anything else, or more devices than there are, raises
    ``ValueError`` naming the key, the value and the available count."""
    if isinstance(spec, str) and spec.strip().lower() == "all":
        return list(jax.devices())
    if isinstance(spec, bool) or not isinstance(spec, (int, np.integer)) or spec < 1:
        raise ValueError(f"config train.devices={spec!r}: must be 1, a positive int or 'all'")
    avail = jax.devices()
    if spec > len(avail):
        raise ValueError(
            f"config train.devices={spec!r}: only {len(avail)} device(s) available "
            f"({avail[0].platform}, {avail[0].device_kind}); use train.devices=all or a count "
            f"<= {len(avail)} (on CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N "
            "makes N host devices)")
    return list(avail[: int(spec)])


def data_devices(cfg: Any) -> list[Any]:
    """The devices of ``cfg.devices`` (the ``train`` section; absent: 1) for data-parallel
    training, after checking that every collocation axis splits evenly over them: a size not
    divisible by the device count raises ``ValueError`` naming its key."""
    spec = getattr(cfg, "devices", 1)
    devices = resolve_devices(spec)
    n = len(devices)
    if n > 1:
        sizes = {"train.adam.batch": int(cfg.adam.batch),
                 "train.sampling.points": int(cfg.sampling.points)}
        if cfg.ntk.weighting == "ntk":
            sizes["train.ntk.points"] = min(int(cfg.ntk.points), int(cfg.sampling.points))
        if int(cfg.lbfgs.steps) > 0:
            sizes["train.lbfgs.points"] = int(cfg.lbfgs.points)
        for key, v in sizes.items():
            if v % n:
                raise ValueError(
                    f"config {key}={v}: must be divisible by the device count {n} of "
                    f"train.devices={spec!r} (the collocation points are split evenly over the "
                    "devices)")
    return devices


# ----------------------------------------------------------------------------- sampling


def operating_bank(sys: System, key: Array, n_traj: int, n_steps: int, hold: int,
                   level_fraction: float = 0.0, level_hold: int = 10
                   ) -> tuple[np.ndarray, np.ndarray]:
    """States and inputs visited in operation: ``n_traj`` trajectories of ``n_steps`` steps from
    the nominal point under random piecewise-constant inputs: a share ``1 - level_fraction``
    moves each input every ``hold`` steps by up to its max move (within bounds), the rest holds
    random levels anywhere in the bounds for ``level_hold`` steps each.  Returns x (n, n_diff)
    and u (n, nu), the state at the start of each step and the input applied over it.  No labels
    are taken from them: they only place collocation points where the plant operates.  Each
    step's end state is clipped to the box (``box_walk``); a failed or non-finite integration
    raises ``ValueError`` naming the system, the state and the input."""
    n_lev = int(round(level_fraction * n_traj))
    if n_lev == 0:
        us = random_input_sequences(sys, key, n_traj, n_steps, hold)
    else:
        k_walk, k_lev = jax.random.split(key)
        us = jnp.concatenate([random_input_sequences(sys, k_walk, n_traj - n_lev, n_steps, hold),
                              random_level_sequences(sys, k_lev, n_lev, n_steps, level_hold)])
    loose = reference.Integrator(rtol=1e-6, atol=1e-9, max_steps=2000, throw=False)
    x0 = reference.consistent(sys, sys.x_nominal, sys.u_nominal)
    starts = np.asarray(jax.jit(jax.vmap(lambda u: box_walk(sys, x0, u, loose)))(us))
    us = np.asarray(us)
    bad = ~np.all(np.isfinite(starts), axis=-1)
    if np.any(bad):
        i, k = np.argwhere(bad)[0]
        x_bad = starts[i, k - 1] if k > 0 else np.asarray(x0)
        raise ValueError(
            f"operating bank of system {sys.name!r}: the integration failed or left the finite "
            f"numbers in trajectory {i}, step {k - 1}, from the state "
            f"{dict(zip(sys.state_names, x_bad.tolist(), strict=True))} under the input "
            f"{dict(zip(sys.input_names, us[i, k - 1].tolist(), strict=True))}")
    x = np.asarray(starts[..., : sys.n_diff]).reshape(-1, sys.n_diff)
    u = us.reshape(-1, sys.nu)
    return x, u


def box_walk(sys: System, x0: Array, us: Array, integrator: Any) -> Array:
    """(N, nx) states at the start of each of N steps under ``us`` (N, nu) from ``x0``, each
    step's end state clipped to the box (``simulate`` re-solves a DAE's algebraic states), so
    that a walk stays where the model and the PINN are defined.  After a failed or non-finite
    step the walk is NaN (and integrates the nominal point, cheaply, to its end)."""
    lo, hi = jnp.asarray(sys.x_lo), jnp.asarray(sys.x_hi)
    x_nom, u_nom = jnp.asarray(x0, jnp.float64), jnp.asarray(sys.u_nominal, jnp.float64)

    def body(carry, u):
        x, ok = carry
        xn = reference.simulate(sys, jnp.where(ok, x, x_nom), jnp.where(ok, u, u_nom), sys.dt,
                                integrator=integrator)
        ok_n = ok & jnp.all(jnp.isfinite(xn))
        return (jnp.where(ok_n, jnp.clip(xn, lo, hi), jnp.nan), ok_n), jnp.where(ok, x, jnp.nan)

    _, starts = jax.lax.scan(body, (x_nom, jnp.asarray(True)), jnp.asarray(us, jnp.float64))
    return starts


def random_input_sequences(sys: System, key: Array, n: int, steps: int, hold: int,
                           u0: Array | None = None, du_scale: float = 1.0) -> Array:
    """(n, steps, nu) piecewise-constant inputs from ``u0`` (default nominal): every ``hold``
    steps each input moves by a uniform amount in [-du_scale du_max, du_scale du_max], clipped
    to the bounds."""
    u0 = jnp.asarray(sys.u_nominal if u0 is None else u0, jnp.float64)
    n_moves = -(-steps // hold)
    moves = jax.random.uniform(key, (n, n_moves, sys.nu), jnp.float64, -1.0, 1.0)
    moves = moves * (du_scale * jnp.asarray(sys.du_max))
    lo, hi = jnp.asarray(sys.u_lo), jnp.asarray(sys.u_hi)

    def body(u, m):
        u = jnp.clip(u + m, lo, hi)
        return u, u

    _, seq = jax.lax.scan(body, jnp.broadcast_to(u0, (n, sys.nu)), jnp.swapaxes(moves, 0, 1))
    seq = jnp.swapaxes(seq, 0, 1)
    return jnp.repeat(seq, hold, axis=1)[:, :steps]


def random_level_sequences(sys: System, key: Array, n: int, steps: int, hold: int) -> Array:
    """(n, steps, nu) input levels uniform in the bounds, each held ``hold`` steps."""
    n_lev = -(-steps // hold)
    lev = jax.random.uniform(key, (n, n_lev, sys.nu), jnp.float64, jnp.asarray(sys.u_lo),
                             jnp.asarray(sys.u_hi))
    return jnp.repeat(lev, hold, axis=1)[:, :steps]


def sample_pool(key: Array, sys: System, scaling: Scaling, n: int, sampling: Any,
                bank: tuple[Array, Array] | None, dtype: Any) -> Batch:
    """``n`` collocation points: a share uniform over the table-S3 box, a share near the
    operating bank (jittered states; inputs within ``operating_u_spread`` max moves of the
    bank's, or, for a share ``operating_jump_fraction``, uniform in the bounds: the jumps of
    input levels), t uniform in [0, t_max] with a share at t = 0."""
    k_box_x, k_box_u, k_t, k_t0, k_idx, k_jit, k_du, k_mix = jax.random.split(key, 8)
    nd = sys.n_diff
    x_lo, x_hi = jnp.asarray(sys.x_lo[:nd]), jnp.asarray(sys.x_hi[:nd])
    u_lo, u_hi = jnp.asarray(sys.u_lo), jnp.asarray(sys.u_hi)
    x = jax.random.uniform(k_box_x, (n, nd), jnp.float64, x_lo, x_hi)
    u = jax.random.uniform(k_box_u, (n, sys.nu), jnp.float64, u_lo, u_hi)
    frac = float(sampling.operating_fraction)
    if bank is not None and frac > 0:
        bx, bu = jnp.asarray(bank[0]), jnp.asarray(bank[1])
        idx = jax.random.randint(k_idx, (n,), 0, bx.shape[0])
        jitter = jax.random.normal(k_jit, (n, nd)) * float(sampling.operating_jitter) * (x_hi - x_lo)
        ox = jnp.clip(bx[idx] + jitter, x_lo, x_hi)
        du = jax.random.uniform(k_du, (n, sys.nu), jnp.float64, -1.0, 1.0)
        ou = jnp.clip(bu[idx] + du * float(sampling.operating_u_spread) * jnp.asarray(sys.du_max),
                      u_lo, u_hi)
        jump = float(sampling.operating_jump_fraction)
        if jump > 0:
            k_jump = jax.random.fold_in(key, 1)  # not in the split: pools without jumps keep their draws
            ou = jnp.where((jax.random.uniform(k_jump, (n,)) < jump)[:, None], u, ou)
        use = (jax.random.uniform(k_mix, (n,)) < frac)[:, None]
        x = jnp.where(use, ox, x)
        u = jnp.where(use, ou, u)
    t = jax.random.uniform(k_t, (n,), jnp.float64, 0.0, scaling.t_max)
    t = jnp.where(jax.random.uniform(k_t0, (n,)) < float(sampling.t0_fraction), 0.0, t)
    return Batch(x.astype(dtype), u.astype(dtype), t.astype(dtype))


# ----------------------------------------------------------------------------- optimisation


def adam_schedule(adam: Any) -> Callable[[Array], Array]:
    steps = max(int(adam.steps), 1)
    warm = min(int(adam.warmup), steps - 1) if steps > 1 else 0
    return optax.warmup_cosine_decay_schedule(
        init_value=float(adam.lr) * 0.01, peak_value=float(adam.lr), warmup_steps=warm,
        decay_steps=steps, end_value=float(adam.lr_final))


def _first_bad(history_chunk: dict[str, np.ndarray], start_step: int) -> tuple[int, str] | None:
    """(step, name) of the first non-finite entry, naming a loss term rather than the total."""
    names = [k for k in history_chunk if k != "loss"] + ["loss"]
    for i in range(len(history_chunk["loss"])):
        for k in names:
            if not np.all(np.isfinite(history_chunk[k][i])):
                return start_step + i + 1, k
    return None


def save_checkpoint(path: str, state: TrainState) -> None:
    """Write the train state atomically (temporary file, then rename)."""
    write_bytes(path, flax.serialization.to_bytes(state))


def load_checkpoint(path: str, template: TrainState) -> TrainState:
    with open(path, "rb") as fh:
        return flax.serialization.from_bytes(template, fh.read())


def train(sys: System, cfg: Any, *, seed: int = 0, checkpoint_path: str | None = None,
          progress: bool = True,
          callback: Callable[[int, dict[str, list]], None] | None = None,
          init: Any | None = None) -> TrainResult:
    """Train a PINN for ``sys`` with the ``train`` section ``cfg`` of the config.

    Adam (warm-up + cosine schedule) on minibatches drawn with replacement from a collocation
    pool, NTK weights updated every ``ntk.every`` steps, then ``lbfgs.steps`` L-BFGS iterations
    with frozen weights on a freshly drawn pool.  A non-finite loss or weight raises
    ``TrainingDiverged`` naming the step and the term; the last checkpoint (if any) stays as it
    was.  With ``cfg.resume`` and an existing ``checkpoint_path`` training continues from the
    checkpoint and reproduces the uninterrupted run.  ``callback(step, adam_history)`` runs after
    every chunk.  ``init`` (parameters of the same network, e.g. a trained model's) replaces the
    random initialisation: a fine-tuning run with its own schedule, pools and NTK weights.

    ``cfg.devices`` (1, a count or ``"all"``) > 1 trains data-parallel: the collocation pools
    and batches are split along their point axis over a 1-D mesh of the devices (axis
    ``DATA_AXIS``), parameters, optimizer state and NTK weights are replicated, and the same
    jitted steps run under GSPMD.  The batch stays global (same draws, same means), so the run
    follows the one-device run up to float rounding; the parameters returned live on the first
    device.
    """
    devices = data_devices(cfg)
    mesh = Mesh(np.asarray(devices), (DATA_AXIS,)) if len(devices) > 1 else None
    if mesh is None:
        data_sharding = None
        shard = replicate = lambda tree: tree  # noqa: E731
    else:
        data_sharding = NamedSharding(mesh, PartitionSpec(DATA_AXIS))
        replicated = NamedSharding(mesh, PartitionSpec())
        shard = lambda tree: jax.device_put(tree, data_sharding)  # noqa: E731
        replicate = lambda tree: jax.device_put(tree, replicated)  # noqa: E731
    dtype = jnp.float32 if cfg.precision == "float32" else jnp.float64
    scaling = make_scaling(sys, cfg.net.out_scale, str(cfg.net.ansatz))
    net = make_net(sys, cfg.net, dtype)
    stiff = bool(cfg.stiffness_weighting)
    dae_res = str(cfg.dae_residual)
    names = term_names(sys)
    key = jax.random.PRNGKey(seed)
    k_init, k_bank, k_pool, k_run = jax.random.split(key, 4)
    params = init_params(net, scaling, k_init)
    if init is not None:
        want = jax.tree_util.tree_structure(params)
        if jax.tree_util.tree_structure(init) != want or any(
                a.shape != b.shape for a, b in zip(jax.tree_util.tree_leaves(init),
                                                   jax.tree_util.tree_leaves(params), strict=True)):
            raise ValueError("train: init parameters do not match the configured network "
                             f"({cfg.net.depth} x {cfg.net.width})")
        params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), init)
    n_params = sum(int(np.prod(p.shape)) for p in jax.tree_util.tree_leaves(params))

    sampling = cfg.sampling
    bank = None
    t_bank = time.perf_counter()
    if float(sampling.operating_fraction) > 0:
        bank = operating_bank(sys, k_bank, int(sampling.operating_trajectories),
                              int(sampling.operating_steps), int(sampling.operating_hold),
                              float(sampling.operating_level_fraction),
                              int(sampling.operating_level_hold))
    t_bank = time.perf_counter() - t_bank
    n_pool = int(sampling.points)
    pool_fn = jax.jit(lambda k: sample_pool(k, sys, scaling, n_pool, sampling, bank, dtype))

    schedule = adam_schedule(cfg.adam)
    optimizer = optax.adam(schedule)
    weights = {k: jnp.asarray(1.0, dtype) for k in names}
    state = TrainState(params, optimizer.init(params), weights, k_run, jnp.asarray(0))
    if cfg.resume and checkpoint_path and os.path.exists(checkpoint_path):
        state = load_checkpoint(checkpoint_path, state)
    state = replicate(state)

    batch_size = int(cfg.adam.batch)

    def loss_fn(params, batch, weights):
        terms = loss_terms(net, params, scaling, sys, batch, stiff, dae_res)
        return total_loss(terms, weights), terms

    def adam_step(carry, _):
        st, pool = carry
        key, k_b = jax.random.split(st.key)
        # with replacement: a draw without replacement shuffles the whole pool, which cost
        # about twice the gradient step itself (12 800 points, batch 1024, one core)
        idx = jax.random.randint(k_b, (batch_size,), 0, n_pool)
        batch = jax.tree_util.tree_map(lambda a: a[idx], pool)
        if data_sharding is not None:  # each device takes its share of the global batch
            batch = jax.lax.with_sharding_constraint(batch, data_sharding)
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            st.params, batch, st.weights)
        updates, opt_state = optimizer.update(grads, st.opt_state, st.params)
        params = optax.apply_updates(st.params, updates)
        st = TrainState(params, opt_state, st.weights, key, st.step + 1)
        return (st, pool), {"loss": loss, **terms}

    @functools.partial(jax.jit, static_argnums=2)
    def adam_chunk(st, pool, n):
        (st, _), hist = jax.lax.scan(adam_step, (st, pool), None, length=n)
        return st, hist

    res_fn = lambda p, b: residuals(net, p, scaling, sys, b, stiff, dae_res)  # noqa: E731
    n_ntk = min(int(cfg.ntk.points), n_pool)
    traces_fn = jax.jit(lambda p, b: ntk.ntk_traces(res_fn, p, b))

    history: dict[str, list] = {"step": [], "loss": [], "lr": [], "time_s": [],
                                **{k: [] for k in names}}
    weight_history: dict[str, list] = {"step": [], **{k: [] for k in names}}
    trace_history: dict[str, list] = {"step": [], **{k: [] for k in names}}

    def record_weights(step, w, tr=None):
        weight_history["step"].append(int(step))
        for k in names:
            weight_history[k].append(float(w[k]))
        if tr is not None:
            trace_history["step"].append(int(step))
            for k in names:
                trace_history[k].append(float(tr[k]))

    n_adam = int(cfg.adam.steps)
    chunk = int(cfg.chunk)
    start = int(state.step)
    step = start
    resample = int(sampling.resample_every)
    pool = shard(pool_fn(jax.random.fold_in(k_pool,
                                            (step // resample) * resample if resample else 0)))
    t0 = time.perf_counter()
    bar = tqdm(total=n_adam, initial=min(start, n_adam), desc=f"adam {sys.name}",
               disable=not progress, mininterval=2.0, dynamic_ncols=True)
    record_weights(step, state.weights)
    while step < n_adam:
        if cfg.ntk.weighting == "ntk" and step % int(cfg.ntk.every) == 0:
            sub = shard(jax.tree_util.tree_map(lambda a: a[:n_ntk], pool))
            tr = traces_fn(state.params, sub)
            new_w = ntk.weights_from_traces(tr)
            bad = [k for k in names if not np.isfinite(float(new_w[k]))]
            if bad:
                raise TrainingDiverged(f"step {step}: NTK weight of term {bad[0]!r} is not finite")
            w = new_w if step == 0 else ntk.ema_update(state.weights, new_w, float(cfg.ntk.decay))
            w = {k: jnp.asarray(v, dtype) for k, v in w.items()}
            state = state._replace(weights=replicate(w))
            record_weights(step, w, tr)
        # chunks end on NTK, resample and checkpoint boundaries
        bounds = [n_adam, (step // chunk + 1) * chunk]
        if cfg.ntk.weighting == "ntk":
            bounds.append((step // int(cfg.ntk.every) + 1) * int(cfg.ntk.every))
        if resample > 0:
            bounds.append((step // resample + 1) * resample)
        if checkpoint_path:
            every = int(cfg.checkpoint_every)
            bounds.append((step // every + 1) * every)
        chunk_len = min(bounds) - step
        state_new, hist = adam_chunk(state, pool, chunk_len)
        hist = {k: np.asarray(v) for k, v in hist.items()}
        bad = _first_bad(hist, step)
        if bad is not None:
            raise TrainingDiverged(
                f"step {bad[0]}: loss term {bad[1]!r} is not finite; training stopped (is the "
                f"model of system {sys.name!r} finite, with finite derivatives, for every state "
                "the network may predict, inside the box and around it?)"
                + (f", last good checkpoint kept at {checkpoint_path}" if checkpoint_path else ""))
        state = state_new
        step = int(state.step)
        lr = float(schedule(step))
        history["step"].append(step)
        history["loss"].append(float(hist["loss"].mean()))
        history["lr"].append(lr)
        history["time_s"].append(time.perf_counter() - t0)
        for k in names:
            history[k].append(float(hist[k].mean()))
        bar.update(chunk_len)
        bar.set_postfix_str(
            f"loss {history['loss'][-1]:.2e} "
            + " ".join(f"{k}={history[k][-1]:.1e}(w{float(state.weights[k]):.2g})" for k in names))
        if resample > 0 and step % resample == 0 and step < n_adam:
            pool = shard(pool_fn(jax.random.fold_in(k_pool, step)))
        if checkpoint_path and step % int(cfg.checkpoint_every) == 0:
            save_checkpoint(checkpoint_path, state)
        if callback is not None:
            callback(step, history)
    bar.close()
    t_adam = time.perf_counter() - t0

    params = state.params
    t1 = time.perf_counter()
    lbfgs_hist: dict[str, list] = {"iter": [], "loss": []}
    n_lbfgs = int(cfg.lbfgs.steps)
    if n_lbfgs > 0:
        params, lbfgs_hist = _lbfgs(net, scaling, sys, cfg, params, state.weights,
                                    (stiff, dae_res),
                                    jax.random.fold_in(k_pool, 10**9), bank, dtype, progress,
                                    shard=shard)
    t_lbfgs = time.perf_counter() - t1
    if mesh is not None:  # the model is used on one device (evaluation, MPC)
        params = jax.device_put(params, devices[0])
    info = {
        "n_params": n_params,
        "dtype": cfg.precision,
        "adam_time_s": t_adam,
        "lbfgs_time_s": t_lbfgs,
        "bank_time_s": t_bank,
        "adam_steps_per_s": (n_adam - start) / t_adam if t_adam > 0 else math.nan,
        "final_weights": {k: float(state.weights[k]) for k in names},
        "data_parallel": {"devices": len(devices), "kind": devices[0].device_kind,
                          "platform": devices[0].platform,
                          "batch_per_device": batch_size // len(devices)},
    }
    hist_all = {"adam": history, "ntk_weights": weight_history, "ntk_traces": trace_history,
                "lbfgs": lbfgs_hist}
    return TrainResult(params, net, scaling, hist_all, info)


def _lbfgs(net, scaling, sys, cfg, params, weights, residual_opts, key, bank, dtype, progress,
           shard=lambda tree: tree):
    """L-BFGS (optax, zoom line search) with frozen weights; a fresh pool every round, placed
    by ``shard`` (data-parallel training: split over the devices; params and weights arrive
    replicated)."""
    n_pts = int(cfg.lbfgs.points)
    total = int(cfg.lbfgs.steps)
    rounds = max(1, math.ceil(total / 500))
    per_round = math.ceil(total / rounds)
    sampling = cfg.sampling
    opt = optax.lbfgs(memory_size=int(cfg.lbfgs.memory))
    hist: dict[str, list] = {"iter": [], "loss": []}

    def make_value(batch):
        return lambda p: total_loss(loss_terms(net, p, scaling, sys, batch, *residual_opts),
                                    weights)

    @jax.jit
    def run_round(params, batch):
        value_fn = make_value(batch)
        vg = optax.value_and_grad_from_state(value_fn)

        def body(carry, _):
            p, s = carry
            value, grad = vg(p, state=s)
            updates, s = opt.update(grad, s, p, value=value, grad=grad, value_fn=value_fn)
            p_new = optax.apply_updates(p, updates)
            ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(x))
                                    for x in jax.tree_util.tree_leaves(p_new)]))
            p_new = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), p_new, p)
            return (p_new, s), value

        (p, _), values = jax.lax.scan(body, (params, opt.init(params)), None, length=per_round)
        return p, values

    bar = tqdm(total=rounds * per_round, desc=f"lbfgs {sys.name}", disable=not progress,
               mininterval=2.0, dynamic_ncols=True)
    it = 0
    for r in range(rounds):
        batch = shard(sample_pool(jax.random.fold_in(key, r), sys, scaling, n_pts, sampling, bank,
                                  dtype))
        params, values = run_round(params, batch)
        values = np.asarray(values)
        if not np.all(np.isfinite(values)):
            bad = int(np.argmax(~np.isfinite(values)))
            raise TrainingDiverged(f"L-BFGS iteration {it + bad + 1}: loss is not finite")
        it += per_round
        hist["iter"].append(it)
        hist["loss"].append(float(values[-1]))
        bar.update(per_round)
        bar.set_postfix_str(f"loss {values[-1]:.2e}")
    bar.close()
    return params, hist
