"""Accuracy of a PINN against the reference integration, on four sets:

(a) ``box``: one step (t = dt) from random states and inputs over the whole table-S3 box;
(b) ``near``: one step from states visited in operation (random piecewise-constant inputs from
    the nominal point, each input moved every few steps by up to its max move), the next input
    any admissible move from the last one;
(c) ``rollout``: recursive 90-step self-loop predictions from the nominal point under random
    input levels inside the bounds, error = max over the steps;
(d) ``extrapolation``: the paper's Fig. 3 case, inputs held beyond the trained bounds.

Errors: CSTR |pred - true| / |nominal value| per state; DAE absolute (y1 as a fraction, y2 in V).
CLI: ``python -m pinn_jax.evaluate models/cstr [--out DIR]``.
"""

from __future__ import annotations

import argparse
import os
import sys as _sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pinn_jax import reference
from pinn_jax.model import ModelFileError, PINNModel, load_pinn, write_json
from pinn_jax.systems.base import System
from pinn_jax.training import random_input_sequences, random_level_sequences

Array = Any


def error_scale(sys: System) -> np.ndarray:
    """Divisor of the absolute error per state: |nominal| for the CSTR, 1 for the DAE."""
    return np.abs(sys.x_nominal) if not sys.is_dae else np.ones(sys.nx)


def _stats(err: np.ndarray, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    return {n: {"median": float(np.median(err[:, i])), "p95": float(np.percentile(err[:, i], 95)),
                "max": float(np.max(err[:, i])), "mean": float(np.mean(err[:, i]))}
            for i, n in enumerate(names)}


def _batched(fn, *arrays, size: int = 256):
    n = arrays[0].shape[0]
    outs = [np.asarray(fn(*(a[i:i + size] for a in arrays))) for i in range(0, n, size)]
    return np.concatenate(outs, axis=0)


def true_step_fn(sys: System):
    """jit(vmap) of the reference one step (t = dt)."""
    return jax.jit(jax.vmap(lambda x, u: reference.simulate(sys, x, u, sys.dt)))


def box_set(sys: System, key: Array, n: int) -> tuple[np.ndarray, np.ndarray]:
    kx, ku = jax.random.split(key)
    x = np.asarray(jax.random.uniform(kx, (n, sys.nx), jnp.float64, sys.x_lo, sys.x_hi))
    u = np.asarray(jax.random.uniform(ku, (n, sys.nu), jnp.float64, sys.u_lo, sys.u_hi))
    if sys.is_dae:
        x = np.asarray(jax.vmap(lambda a, b: reference.consistent(sys, a, b))(x, u))
    return x, u


def near_set(sys: System, key: Array, n_traj: int, steps: int, n: int, hold: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """(n, nx) states visited in operation and (n, nu) next inputs (an admissible move away)."""
    k_seq, k_pick, k_move = jax.random.split(key, 3)
    us = random_input_sequences(sys, k_seq, n_traj, steps, hold)
    x0 = reference.consistent(sys, sys.x_nominal, sys.u_nominal)
    xs = jax.jit(jax.vmap(lambda u: reference.rollout(sys, x0, u)))(us)
    xs, us = np.asarray(xs).reshape(-1, sys.nx), np.asarray(us).reshape(-1, sys.nu)
    idx = np.asarray(jax.random.choice(k_pick, xs.shape[0], (min(n, xs.shape[0]),), replace=False))
    move = np.asarray(jax.random.uniform(k_move, (idx.size, sys.nu), jnp.float64, -1.0, 1.0))
    u_next = np.clip(us[idx] + move * sys.du_max, sys.u_lo, sys.u_hi)
    return xs[idx], u_next


def rollout_inputs(sys: System, key: Array, n: int, steps: int, hold: int) -> np.ndarray:
    """(n, steps, nu) random input levels uniform in the bounds, each held ``hold`` steps; the
    first level is the nominal input."""
    us = np.array(random_level_sequences(sys, key, n, steps, hold))
    us[:, :hold] = sys.u_nominal
    return us


def extrapolation_inputs(sys: System, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The Fig. 3-style sequence: inputs inside, then beyond, then back inside the trained
    bounds; returns (steps, nu) inputs and a (steps,) mask of steps whose input is outside."""
    lo, hi, nom = sys.u_lo, sys.u_hi, sys.u_nominal
    seg = max(steps // 6, 1)
    rng_u = hi - lo
    levels = [nom, nom + 0.4 * (hi - nom), hi + 0.25 * rng_u, nom, lo - 0.25 * rng_u,
              nom - 0.4 * (nom - lo)]
    us = np.concatenate([np.tile(lv, (seg, 1)) for lv in levels])
    us = np.concatenate([us, np.tile(nom, (steps - us.shape[0], 1))])[:steps]
    outside = np.any((us < lo) | (us > hi), axis=1)
    return us, outside


def evaluate(model: PINNModel, cfg: Any) -> dict[str, Any]:
    """All four accuracy sets for ``model`` with the ``eval`` config section ``cfg``; returns a
    JSON-able dict (errors per state: median, p95, max, mean) plus raw arrays under "_arrays"."""
    sys = model.system
    scale = error_scale(sys)
    names = sys.state_names
    key = jax.random.PRNGKey(int(cfg.seed))
    k_box, k_near, k_roll = jax.random.split(key, 3)
    true_step = true_step_fn(sys)
    pinn_step = jax.jit(lambda x, u: model.step(x, u))
    out: dict[str, Any] = {"error_units": "relative to |nominal|" if not sys.is_dae
                           else "absolute (y1 fraction, y2 V)"}
    arrays: dict[str, np.ndarray] = {}

    x, u = box_set(sys, k_box, int(cfg.box_samples))
    err = np.abs(_batched(pinn_step, x, u) - _batched(true_step, x, u)) / scale
    out["box"] = _stats(err, names)

    x, u = near_set(sys, k_near, int(cfg.near_trajectories), int(cfg.near_steps),
                    int(cfg.near_samples), int(cfg.near_hold))
    err = np.abs(_batched(pinn_step, x, u) - _batched(true_step, x, u)) / scale
    out["near"] = _stats(err, names)

    us = rollout_inputs(sys, k_roll, int(cfg.rollouts), int(cfg.rollout_steps),
                        int(cfg.rollout_hold))
    x0 = np.asarray(reference.consistent(sys, sys.x_nominal, sys.u_nominal))
    true_roll = np.asarray(jax.jit(jax.vmap(lambda v: reference.rollout(sys, x0, v)))(us))
    pinn_roll = np.asarray(jax.jit(jax.vmap(lambda v: model.rollout(x0, v)))(us))
    err = np.max(np.abs(pinn_roll - true_roll) / scale, axis=1)
    out["rollout"] = _stats(err, names)
    arrays.update(rollout_us=us, rollout_true=true_roll, rollout_pinn=pinn_roll)

    us, outside = extrapolation_inputs(sys, int(cfg.extrapolation_steps))
    true_ex = np.asarray(reference.rollout(sys, x0, us))
    pinn_ex = np.asarray(model.rollout(x0, us))
    err = np.abs(pinn_ex - true_ex) / scale
    out["extrapolation"] = {
        "inside": _stats(err[~outside], names) if np.any(~outside) else None,
        "outside": _stats(err[outside], names) if np.any(outside) else None,
        "steps_outside": int(outside.sum()),
    }
    arrays.update(extrap_us=us, extrap_outside=outside, extrap_true=true_ex, extrap_pinn=pinn_ex)
    out["_arrays"] = arrays
    return out


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The result without its raw arrays (for JSON)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def main(argv: list[str] | None = None) -> int:
    from pinn_jax.config import EvalConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model_dir")
    ap.add_argument("--out", default=None, help="directory for eval.json and figures "
                    "(default: the model directory)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--seed", type=int, default=EvalConfig.seed)
    args = ap.parse_args(argv)
    try:
        model = load_pinn(args.model_dir)
    except ModelFileError as err:
        print(f"error: {err}", file=_sys.stderr)
        return 2
    cfg = EvalConfig(seed=args.seed)
    res = evaluate(model, cfg)
    out = args.out or args.model_dir
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "eval.json"), public(res))
    if not args.no_figures:
        from pinn_jax import plots

        plots.model_figures(model, res, out)
    print(format_table(public(res), model.system))
    return 0


def format_table(res: dict[str, Any], sys: System) -> str:
    """Markdown table of the accuracy figures."""
    lines = ["| set | state | median | p95 | max |", "|---|---|---|---|---|"]
    for s in ("box", "near", "rollout"):
        for n in sys.state_names:
            r = res[s][n]
            lines.append(f"| {s} | {n} | {r['median']:.3g} | {r['p95']:.3g} | {r['max']:.3g} |")
    ex = res["extrapolation"]
    for part in ("inside", "outside"):
        if ex[part]:
            for n in sys.state_names:
                r = ex[part][n]
                lines.append(f"| extrapolation ({part}) | {n} | {r['median']:.3g} | {r['p95']:.3g}"
                             f" | {r['max']:.3g} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
