"""Plant-model mismatch: what plant data buys a PINN on a plant that does not match its model.

For each case the plant's parameters are off (``MISMATCH``: the CSTR's k0 +15 % and heat
transfer coefficient a -10 %, the four-tank's outlet areas a1 +10 % and a2 -10 %).  The data:
200 noisy samples (the system's table-S3 noise) of the shipped MPC with the nominal PINN on that
plant, offset-free, noise seed 0 (``data/closed_loop.csv``).  The models, every one but the
nominal on the default recipe (``pinn_jax.training.TrainSettings``, the same network):

- ``nominal``: the shipped PINN, trained on the nominal equations;
- ``data_driven``: the network trained on the data alone (no physics): Levenberg-Marquardt on
  the one-step data residuals, stopped at the best error on a fifth of the windows held out;
- ``data_driven_adamw``: the same, regularised: full-batch AdamW with weight decay, stopped
  the same way (the stronger of the two data-driven networks is the baseline);
- ``hybrid``: physics + data, the mismatched parameters learned (``train.data``,
  ``train.learn_params``), from a random start: the joint Adam stage, the refined estimates,
  then the recipe on the calibrated equations (``train.calibration=retrain``);
- ``adapted`` (four-tank): the shipped model fine-tuned on the same data and parameters with a
  short recipe (``train.init_from``);
- ``true_eq``: the reference, physics only, on the mismatched plant's true equations.

Measured on the mismatched plant (true states from the accurate integrator):

- one-step and 90-step rollout errors (|error| / range, the worst state): *inside* the data's
  region (windows of a held-out closed loop of the same MPC, noise seed 1, 300 steps) and
  *outside* it (rollouts from the nominal point under other input levels: the case's evaluation
  inputs);
- the same errors of the calibrated equations themselves (``calibrated``: the reference
  integrator with the hybrid's estimates, the floor of any model with those parameters);
- the parameter estimates with their standard errors;
- closed loops (noise seed 1, the case's schedule) with offset-free correction off and on: ISE
  of MPC on each model, on the calibrated physics (``calibrated``) and on the true mismatched
  model (``true_plant``, the reference);
- training times of ``hybrid`` and ``true_eq``, one after the other in one process.

``python scripts/mismatch_study.py --cases cstr fourtank`` writes ``results/mismatch/<case>/``
(models, data, ``<case>.json``, a figure); ``--seeds 0 1 2 3 4`` then trains the hybrid and the
true-equations PINN with each seed on that data (``<case>/seeds.json``, ``seed_study``);
``python scripts/docs_results`` turns the records into ``docs/results/mismatch.md``;
``make mismatch`` runs the two cases on two cores, then that (``make mismatch-seeds`` the seed
study).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from omegaconf import OmegaConf

from pinn_jax import closed_loop, data, model, reference, training
from pinn_jax.cli import config, setup
from pinn_jax.io import write_json
from pinn_jax.nets import apply_pinn, make_scaling

FOURTANK = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "examples", "fourtank")
CASES: dict[str, dict[str, Any]] = {
    "cstr": {"config_dir": None, "mismatch": {"k0": 1.15, "a": 0.90}},
    "fourtank": {"config_dir": FOURTANK, "mismatch": {"a1": 1.10, "a2": 0.90}},
}
DATA_STEPS, HELD_OUT_STEPS, ROLLOUT_STEPS, WINDOW_EVERY = 200, 300, 90, 15
ADAPT = OmegaConf.to_container(OmegaConf.load(os.path.join(
    config.CONF_DIR, "preset", "adapt.yaml")).train)
"""The short recipe of ``preset=adapt`` (its ``train`` section)."""
QUICK = {"adam": {"steps": 60, "warmup": 10}, "gauss_newton": {"steps": 3, "points": 256},
         "sampling": {"points": 2048}, "ntk": {"every": 30}}
"""--quick: a smoke run of the whole study in minutes (figures meaningless)."""


def _cfg(case: str, name: str, overrides: list[str]) -> Any:
    return setup.compose_case(case, overrides, name, CASES[case]["config_dir"])


def mismatched(case: str, system: Any) -> dict[str, float]:
    """The mismatched plant's parameter values."""
    return {k: float(system.params[k]) * f for k, f in CASES[case]["mismatch"].items()}


def recipe(case: str, extra: dict[str, Any], quick: bool = False) -> training.TrainSettings:
    """The default recipe (every train key at the schema's default, whatever the case file
    sets), with ``extra`` merged in (and ``QUICK`` for a smoke run)."""
    cfg = _cfg(case, "train", [])
    cfg.train = OmegaConf.merge(OmegaConf.structured(config.TrainConfig), extra,
                                QUICK if quick else {})
    return config.train_settings(cfg)


def _save(out: str, system: Any, res: Any, info: dict[str, Any]) -> None:
    model.save_model(out, system, res.net, res.params, res.scaling,
                     metrics={**res.info, **info}, calibration=res.info.get("calibration"))


def _train(system: Any, settings: training.TrainSettings, out: str, tr: Any = None,
           init: Any = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    res = training.train(system, settings, progress=False, data=tr, init=init)
    seconds = time.perf_counter() - t0
    _save(out, system, res, {"train_time_s": seconds})
    return {"train_time_s": seconds, "calibration": res.info.get("calibration")}


def _data_problem(system: Any, tr: Any, seed: int) -> dict[str, Any]:
    """The data-driven fit's parts: the default network, its flat start ``theta`` and
    ``unravel``, ``rows(theta, idx)`` (the noise-scaled one-step data residuals of the windows
    ``idx``) and the windows ``fit`` and ``val`` (a held-out fifth)."""
    scaling = make_scaling(system, None, "plain")
    net = training.make_net(system, training.TrainSettings().net, jnp.float64)
    theta, unravel = jax.flatten_util.ravel_pytree(
        training.init_params(net, scaling, jax.random.PRNGKey(seed)))
    perm = np.random.default_rng(seed).permutation(tr.x0.shape[0])
    n_val = tr.x0.shape[0] // 5
    inv = 1.0 / np.asarray(system.noise_std)

    def rows(th, idx):
        x, u, y, m = tr.x0[idx], tr.u[idx, 0], np.nan_to_num(tr.y[idx, 0]), tr.mask[idx, 0]
        X = apply_pinn(net, unravel(th), scaling, jnp.asarray(x), jnp.asarray(u),
                       jnp.full((len(idx),), system.dt), system)
        return ((X - y) * inv * m).reshape(-1)

    return {"net": net, "scaling": scaling, "theta": theta, "unravel": unravel, "rows": rows,
            "fit": perm[n_val:], "val": perm[:n_val]}


def _save_fit(out: str, system: Any, p: dict[str, Any], theta: Any, info: dict[str, Any]
              ) -> dict[str, Any]:
    model.save_model(out, system, p["net"], p["unravel"](theta), p["scaling"], metrics=info)
    return {k: info[k] for k in ("train_time_s", "best_iteration")}


def data_driven(system: Any, tr: Any, out: str, seed: int = 0, iters: int = 400
                ) -> dict[str, Any]:
    """The default network on the data alone: Levenberg-Marquardt on the one-step data
    residuals (noise-scaled), the iterate with the best error on a held-out fifth of the
    windows kept."""
    p = _data_problem(system, tr, seed)
    rows, theta = p["rows"], p["theta"]
    r_fit = jax.jit(lambda th: rows(th, p["fit"]))
    j_fit = jax.jit(jax.jacrev(lambda th: rows(th, p["fit"])))
    r_val = jax.jit(lambda th: rows(th, p["val"]))
    lam, best = 1e-3, (np.inf, theta, 0)
    t0 = time.perf_counter()
    for i in range(iters):
        r, J = r_fit(theta), j_fit(theta)
        trial = theta - training.gauss_newton_direction(J, r, jnp.asarray(lam))
        ok = float(jnp.sum(r_fit(trial) ** 2)) < float(jnp.sum(r**2))
        theta = trial if ok else theta
        lam = float(np.clip(lam / 3 if ok else lam * 10, 1e-9, 1e6))
        v = float(jnp.sum(r_val(theta) ** 2))
        if v < best[0]:
            best = (v, theta, i + 1)
    return _save_fit(out, system, p, best[1], {
        "train_time_s": time.perf_counter() - t0, "best_iteration": best[2],
        "validation_sse": best[0], "iterations": iters, "method": "levenberg_marquardt"})


def data_driven_adamw(system: Any, tr: Any, out: str, seed: int = 0, steps: int = 20000,
                      every: int = 250, lr: float = 1e-3, weight_decay: float = 1e-4
                      ) -> dict[str, Any]:
    """The default network on the data alone, regularised: full-batch AdamW (weight decay
    ``weight_decay``, cosine decay of ``lr`` to 1 % over ``steps``) on the mean squared
    one-step data residuals, the iterate with the best error on the held-out fifth (checked
    every ``every`` steps) kept."""
    p = _data_problem(system, tr, seed)
    rows = p["rows"]
    opt = optax.adamw(optax.cosine_decay_schedule(lr, steps, 0.01), weight_decay=weight_decay)

    @jax.jit
    def chunk(carry):
        def one(c, _):
            th, st = c
            g = jax.grad(lambda t: jnp.mean(rows(t, p["fit"]) ** 2))(th)
            upd, st = opt.update(g, st, th)
            return (optax.apply_updates(th, upd), st), None

        carry, _ = jax.lax.scan(one, carry, None, length=every)
        return carry, jnp.sum(rows(carry[0], p["val"]) ** 2)

    carry, best = (p["theta"], opt.init(p["theta"])), (np.inf, p["theta"], 0)
    t0 = time.perf_counter()
    for i in range(steps // every):
        carry, v = chunk(carry)
        if float(v) < best[0]:
            best = (float(v), carry[0], (i + 1) * every)
    return _save_fit(out, system, p, best[1], {
        "train_time_s": time.perf_counter() - t0, "best_iteration": best[2],
        "validation_sse": best[0], "iterations": steps, "method": "adamw",
        "weight_decay": weight_decay})


def _errors(pred: np.ndarray, true: np.ndarray, scale: np.ndarray) -> dict[str, float]:
    """Worst state's mean and 95th percentile of |pred - true| / scale (in %)."""
    e = np.abs(pred - true) / scale
    e = np.where(np.isfinite(e), e, np.inf)
    axes = tuple(range(e.ndim - 1))
    return {"mean_pct": 100 * float(np.max(np.mean(e, axis=axes))),
            "p95_pct": 100 * float(np.max(np.percentile(e, 95, axis=axes)))}


def eval_sets(case: str, system: Any, plant: Any, held_out: dict[str, np.ndarray],
              seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """The evaluation sets on the plant: ``inside`` (windows of the held-out closed loop) and
    ``outside`` (rollouts from the nominal point under the case's evaluation inputs)."""
    x_cl, u_cl = held_out["x_plant"], held_out["u"]
    starts = np.arange(0, u_cl.shape[0] - ROLLOUT_STEPS + 1, WINDOW_EVERY)
    inside = {"x0": x_cl[starts], "us": np.stack([u_cl[s:s + ROLLOUT_STEPS] for s in starts]),
              "true": np.stack([x_cl[s + 1:s + 1 + ROLLOUT_STEPS] for s in starts]),
              "x1": x_cl[:-1], "u1": u_cl, "y1": x_cl[1:]}
    ev = config.eval_settings(_cfg(case, "mpc", []))
    key = jax.random.PRNGKey(seed)
    if ev.rollout_inputs == "walk":
        us = training.random_input_sequences(system, key, 16, ROLLOUT_STEPS, 10,
                                             du_scale=float(ev.rollout_walk_moves))
    else:
        us = training.random_level_sequences(system, key, 16, ROLLOUT_STEPS, 10)
    us = np.asarray(us)
    x0 = reference.consistent(plant, plant.x_nominal, plant.u_nominal)
    true = np.stack([np.asarray(reference.rollout(plant, x0, u)) for u in us])
    x_prev = np.concatenate([np.broadcast_to(np.asarray(x0), (16, 1, system.nx)), true[:, :-1]],
                            axis=1)
    outside = {"x0": np.broadcast_to(np.asarray(x0), (16, system.nx)), "us": us, "true": true,
               "x1": x_prev.reshape(-1, system.nx), "u1": us.reshape(-1, system.nu),
               "y1": true.reshape(-1, system.nx)}
    return {"inside": inside, "outside": outside}


def accuracy(m: Any, sets: dict[str, dict[str, np.ndarray]], scale: np.ndarray
             ) -> dict[str, Any]:
    """One-step and rollout errors of the model ``m`` on each set."""
    out = {}
    for name, s in sets.items():
        one = np.asarray(jax.jit(jax.vmap(m.step))(jnp.asarray(s["x1"]), jnp.asarray(s["u1"])))
        roll = np.asarray(jax.jit(m.rollout)(jnp.asarray(s["x0"]), jnp.asarray(s["us"])))
        out[name] = {"one_step": _errors(one, s["y1"], scale),
                     "rollout": _errors(roll, s["true"], scale)}
    return out


class Physics:
    """The equations of ``system`` as a predictor (``step``, batched ``rollout``) on the
    reference integrator: what a model with these parameters can reach at best."""

    def __init__(self, system: Any):
        self.system = system

    def step(self, x: Any, u: Any) -> Any:
        return reference.rollout(self.system, x, u[None])[0]

    def rollout(self, x0: Any, us: Any) -> Any:
        return jax.vmap(lambda x, u: reference.rollout(self.system, x, u))(x0, us)


def closed_loops(exp: Any, models: dict[str, Any], plant: Any, calibrated: Any, seed: int = 1,
                 steps: int | None = None) -> dict[str, dict[str, Any]]:
    """ISE (and fallbacks) of MPC on each model, on the calibrated physics and on the true
    mismatched model, on the mismatched plant, offset-free off and on."""
    ctrls = {name: closed_loop.pinn_controller(m) for name, m in models.items()}
    ctrls["calibrated"] = closed_loop.true_controller(calibrated, exp.true_integrator,
                                                      exp.rk4_substeps)
    ctrls["true_plant"] = closed_loop.true_controller(plant, exp.true_integrator,
                                                      exp.rk4_substeps)
    out: dict[str, dict[str, Any]] = {}
    for name, ctrl in ctrls.items():
        out[name] = {}
        for mode, on in (("offset_free_off", False), ("offset_free_on", True)):
            res = exp.run(ctrl, exp.settings._replace(offset_free=on), seed=seed, steps=steps,
                          progress=False)
            sm = res["summary"]
            out[name][mode] = {"ise": float(sm["ise"]), "fallbacks": int(sm["fallbacks"])}
    for mode in ("offset_free_off", "offset_free_on"):
        ref = out["true_plant"][mode]["ise"]
        for name in out:
            out[name][mode]["ise_vs_true_plant"] = out[name][mode]["ise"] / ref
    return out


def _data(exp: Any, out_dir: str) -> tuple[str, Any]:
    """The data set: the shipped MPC with the nominal PINN on the plant, 200 steps, seed 0."""
    m = setup.load_model(exp)
    res = exp.run(closed_loop.pinn_controller(m), seed=0, steps=DATA_STEPS, progress=False)
    d = os.path.join(out_dir, "data")
    os.makedirs(d, exist_ok=True)
    closed_loop.save(res, d, system=exp.system)
    return os.path.join(d, "closed_loop.csv"), m


def _models(case: str, exp: Any, plant: Any, csv: str, out_dir: str, quick: bool
            ) -> dict[str, dict[str, Any]]:
    """Train the study's models into ``out_dir/models``; their training records."""
    system, names = exp.system, list(CASES[case]["mismatch"])
    tr = data.load([csv], system)
    md = os.path.join(out_dir, "models")
    rec = {"data_driven": data_driven(system, tr, os.path.join(md, "data_driven"),
                                      iters=10 if quick else 400),
           "data_driven_adamw": data_driven_adamw(system, tr,
                                                  os.path.join(md, "data_driven_adamw"),
                                                  steps=500 if quick else 20000)}
    hybrid = recipe(case, {"data": [csv], "learn_params": names}, quick)
    rec["hybrid"] = _train(system, hybrid, os.path.join(md, "hybrid"), tr)
    rec["true_eq"] = _train(plant, recipe(case, {}, quick), os.path.join(md, "true_eq"))
    if case == "fourtank":
        base = setup.load_model(exp, dtype=jnp.float64)
        rec["adapted"] = _train(system, recipe(case, {**ADAPT, "data": [csv],
                                                      "learn_params": names}, quick),
                                os.path.join(md, "adapted"), tr, init=base.params)
    return rec


def _experiments(case: str) -> tuple[dict[str, float], Any, Any]:
    """The mismatched plant's parameter values, the study's experiment on that plant
    (``HELD_OUT_STEPS`` steps) and the case's own schedule on it."""
    truth = mismatched(case, config.system(_cfg(case, "mpc", [])))
    on_plant = [f"plant.params.{k}={v!r}" for k, v in truth.items()]
    return (truth, config.experiment(_cfg(case, "mpc", on_plant), steps=HELD_OUT_STEPS),
            config.experiment(_cfg(case, "mpc", on_plant)))


def _held_out_sets(case: str, exp: Any, nominal: Any
                   ) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray]:
    """The evaluation sets (``eval_sets`` on a held-out closed loop of the nominal PINN-MPC on
    the mismatched plant, noise seed 1) and the error scale."""
    held = exp.run(closed_loop.pinn_controller(nominal), seed=1, steps=HELD_OUT_STEPS,
                   progress=False)["records"]
    return (eval_sets(case, exp.system, exp.plant_system, held),
            np.asarray(exp.system.accuracy_scale))


def run_case(case: str, out_root: str, quick: bool = False) -> dict[str, Any]:
    """The whole study of one case; writes ``out_root/<case>/<case>.json``."""
    out_dir = os.path.join(out_root, case)
    truth, exp, schedule = _experiments(case)
    plant = exp.plant_system
    csv, nominal = _data(exp, out_dir)
    rec = _models(case, exp, plant, csv, out_dir, quick)
    md = os.path.join(out_dir, "models")
    loaded = {"nominal": nominal, **{n: model.load_pinn(os.path.join(md, n), system=exp.system,
                                                         dtype=jnp.float32) for n in rec}}
    sets, scale = _held_out_sets(case, exp, nominal)
    acc = {n: accuracy(model.load_pinn(os.path.join(md, n), system=exp.system)
                       if n != "nominal" else setup.load_model(exp, dtype=jnp.float64),
                       sets, scale) for n in loaded}
    cal = rec["hybrid"]["calibration"]
    acc["calibrated"] = accuracy(Physics(training.calibrated(exp.system, cal["params"])), sets,
                                 scale)
    in_loop = ("nominal", "hybrid", "true_eq") + (("adapted",) if "adapted" in rec else ())
    loops = closed_loops(schedule, {n: loaded[n] for n in in_loop}, plant,
                         training.calibrated(exp.system, cal["params"]),
                         steps=20 if quick else None)
    result = {"case": case, "truth": truth, "nominal_params": {k: float(exp.system.params[k])
                                                              for k in truth},
              "estimates": {n: rec[n]["calibration"] for n in rec if rec[n].get("calibration")},
              "train_time_s": {n: rec[n]["train_time_s"] for n in rec},
              "hybrid_over_true_eq_time": rec["hybrid"]["train_time_s"]
              / rec["true_eq"]["train_time_s"],
              "accuracy": acc, "closed_loop": loops, "data": os.path.relpath(csv, out_root),
              "versions": setup.versions(), "devices": [str(d) for d in jax.devices()]}
    write_json(os.path.join(out_dir, f"{case}.json"), result)
    figure(exp.system, loaded, sets["outside"], os.path.join(out_dir, f"fig_rollout_{case}.png"))
    return result


def seed_study(case: str, out_root: str, seeds: list[int], quick: bool = False
               ) -> dict[str, Any]:
    """The hybrid and the true-equations PINN trained with each of ``seeds`` on the study's
    data (``out_root/<case>/data/closed_loop.csv``, written by ``run_case``): estimates,
    rollout errors, training times and closed loops (offset-free off) side by side per seed;
    writes ``out_root/<case>/seeds.json``."""
    out_dir = os.path.join(out_root, case)
    csv = os.path.join(out_dir, "data", "closed_loop.csv")
    truth, exp, schedule = _experiments(case)
    plant, system = exp.plant_system, exp.system
    tr = data.load([csv], system)
    sets, scale = _held_out_sets(case, exp, setup.load_model(exp))
    off = schedule.settings._replace(offset_free=False)
    steps = 20 if quick else None

    def ise(ctrl: Any) -> float:
        return float(schedule.run(ctrl, off, seed=1, steps=steps, progress=False)
                     ["summary"]["ise"])

    ref = ise(closed_loop.true_controller(plant, schedule.true_integrator,
                                          schedule.rk4_substeps))
    hybrid = recipe(case, {"data": [csv], "learn_params": list(truth)}, quick)
    rows = []
    for seed in seeds:
        row: dict[str, Any] = {"seed": seed}
        for name, sys_, st, d in (("hybrid", system, hybrid, tr),
                                  ("true_eq", plant, recipe(case, {}, quick), None)):
            t0 = time.perf_counter()
            res = training.train(sys_, st, seed=seed, progress=False, data=d)
            seconds = time.perf_counter() - t0
            cal = res.info.get("calibration")
            fitted = system if cal is None else training.calibrated(system, cal["params"])
            m64 = model.from_training(res, fitted)
            row[name] = {"train_time_s": seconds, "accuracy": accuracy(m64, sets, scale),
                         "ise_vs_true_plant": ise(closed_loop.pinn_controller(
                             model.from_training(res, fitted, jnp.float32))) / ref}
            if cal is not None:
                row[name]["params"] = cal["params"]
                row[name]["std_errors"] = cal["std_errors"]
        row["hybrid_over_true_eq_time"] = (row["hybrid"]["train_time_s"]
                                           / row["true_eq"]["train_time_s"])
        row["rollout_ratio"] = {
            where: row["hybrid"]["accuracy"][where]["rollout"]["mean_pct"]
            / row["true_eq"]["accuracy"][where]["rollout"]["mean_pct"]
            for where in ("inside", "outside")}
        rows.append(row)
        print(json.dumps({"seed": seed, "time": row["hybrid_over_true_eq_time"],
                          "rollout_ratio": row["rollout_ratio"]}), flush=True)
    result = {"case": case, "truth": truth, "data": os.path.relpath(csv, out_root),
              "true_plant_ise": ref, "seeds": rows, "versions": setup.versions(),
              "devices": [str(d) for d in jax.devices()]}
    write_json(os.path.join(out_dir, "seeds.json"), result)
    return result


def figure(system: Any, models: dict[str, Any], outside: dict[str, np.ndarray], path: str
           ) -> None:
    """The first outside rollout of the first state: truth and every model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(1, ROLLOUT_STEPS + 1) * system.dt
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, outside["true"][0, :, 0], "k-", lw=2, label="mismatched plant")
    for name, m in models.items():
        xs = np.asarray(m.rollout(jnp.asarray(outside["x0"][0]), jnp.asarray(outside["us"][0])))
        ax.plot(t, xs[:, 0], "--", label=name)
    ax.set_xlabel(f"t [{system.time_unit}]")
    ax.set_ylabel(f"{system.state_names[0]} [{system.state_units[0]}]")
    ax.set_title(f"{system.name}: a rollout outside the data's region")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--out", default="results/mismatch")
    ap.add_argument("--quick", action="store_true", help="a smoke run in minutes")
    ap.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="instead of the study: the hybrid and true-equations PINNs trained "
                         "with these seeds on the study's data (<out>/<case>/seeds.json)")
    args = ap.parse_args()
    if args.seeds is not None:
        for case in args.cases:
            seed_study(case, args.out, args.seeds, args.quick)
        return
    for case in args.cases:
        res = run_case(case, args.out, args.quick)
        print(json.dumps({k: res[k] for k in ("case", "truth", "estimates",
                                               "hybrid_over_true_eq_time")}, indent=1))


if __name__ == "__main__":
    main()
