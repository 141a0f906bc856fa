"""Hydra entry point: gradient-based MPC tuning, ``python -m pinn_jax.tune``.

    python -m pinn_jax.tune case=cstr model=pinn tune.params=[beta,offset_filter] tune.steps=20
    python -m pinn_jax.tune --config-dir examples/fourtank case=fourtank tune.params=[alpha,beta]

Optimises the tunables (``tune.params``: ``alpha``, ``beta``, ``offset_filter``) with Adam on
the exact gradient of the mean closed-loop cost over ``tune.train.n`` training scenarios
(``scenarios.make_closed_loop_cost``: the batched loop of ``python -m pinn_jax.scenarios``
differentiated through the MPC's solution map and the plant).  The closed-loop cost of a
scenario is its ISE (the tracked states against their setpoints) plus ``tune.move_weight`` *
sum((du / du_max)^2).

The tuned values are then checked on ``tune.heldout.n`` held-out scenarios (other seeds), in
the deployed batched loop (``scenarios.run_batch``: ``mpc.pinn_dtype``, its fallbacks), for
the tuned model and, with ``model=pinn``, for the true-model MPC with the same values.
Writes ``tune.json``, ``tune.npz`` and ``fig_tune.png`` into Hydra's run directory.  A bad
config exits with code 2 naming the key, and leaves no run directory behind.
"""

from __future__ import annotations

import json
import os
from typing import Any, NamedTuple

import hydra
import jax.numpy as jnp
import numpy as np
from omegaconf import DictConfig

from pinn_jax import closed_loop, scenarios, tune
from pinn_jax.cli import config, setup
from pinn_jax.cli import scenarios as cli_scenarios
from pinn_jax.cli.runs import or_exit

config.register()


class Prepared(NamedTuple):
    """What ``prepare`` builds: the experiment, the differentiated controller, the deployed
    controllers by name, the training and held-out scenarios, the tunable names."""

    exp: setup.Experiment
    grad_ctrl: closed_loop.Controller
    deployed: dict[str, closed_loop.Controller]
    train: scenarios.ScenarioSet
    heldout: scenarios.ScenarioSet
    names: tuple[str, ...]


def prepare(cfg: Any) -> Prepared:
    """Validate ``cfg`` and build the experiment, the differentiated and the deployed
    controllers, and the training and held-out scenarios; raises ``ValueError`` /
    ``ImportError`` before any file is written."""
    exp = setup.experiment(cfg, tune=True)
    kind = exp.model
    t = exp.tune
    if kind == "pinn":
        dtype = jnp.float64 if t.grad_dtype == "float64" else jnp.float32
        m = setup.load_model(exp, dtype=dtype)
        grad_ctrl = setup.guarded(exp, closed_loop.pinn_controller(m), m)
        deployed = {"pinn": setup.controller(exp, "pinn"), "true": setup.controller(exp, "true")}
    else:
        grad_ctrl = setup.controller(exp, "true")
        deployed = {"true": grad_ctrl}
    steady = cli_scenarios.steady_map(exp) if exp.scenarios.randomize else None
    train = cli_scenarios.scenario_set(exp, int(t.train.n), int(t.train.seed), steady)
    heldout = cli_scenarios.scenario_set(exp, int(t.heldout.n), int(t.heldout.seed), steady)
    return Prepared(exp, grad_ctrl, deployed, train, heldout, tuple(t.params))


def evaluate(exp: setup.Experiment, ctrl: closed_loop.Controller, settings,
             scen: scenarios.ScenarioSet, plant, move_weight: float, capacity: int | None,
             progress: bool) -> dict[str, Any]:
    """The held-out closed loops of ``ctrl`` under ``settings`` (``scenarios.run_batch``):
    mean cost, ISE, move cost, violations, fallbacks (the names of ``summary.json``; the old
    names of ``scenarios.DEPRECATED`` beside them, deprecated) and the records."""
    res = scenarios.run_batch(exp.system, ctrl, settings, scen, tracked=exp.tracked,
                              plant=plant, capacity=capacity, progress=progress)
    s, rec = res["summary"], res["records"]
    ise = np.asarray(s["ise"])
    moves = np.asarray(s["move_cost"])
    cost = ise + move_weight * moves
    figures = {k: s[k] for k in ("max_bound_violation", "max_move_violation",
                                 "state_violation_max", "fallbacks", "not_converged")}
    return {"cost_mean": float(np.mean(cost)), "cost": cost.tolist(),
            "ise_mean": float(np.mean(ise)), "move_cost_mean": float(np.mean(moves)),
            **scenarios.with_deprecated_names({**figures, "iterations": s["iterations"]}),
            "wall_s": s["wall_s"], "records": rec}


def heldout(prep: Prepared, values: dict[str, Any], plant, move_weight: float,
            capacity: int | None, progress: bool
            ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Each deployed controller on the held-out scenarios before and after tuning (the tuned
    ``values``): the figures of ``evaluate`` and the relative change of the mean cost; and
    the records (``x_plant``, ``u``, ``fallback``, ``converged``) by ``<name>_<when>_<key>``."""
    exp = prep.exp
    before_s, after_s = exp.settings, tune.apply(exp.settings, values)
    held: dict[str, Any] = {}
    recs: dict[str, np.ndarray] = {}
    for name, c in prep.deployed.items():
        held[name] = {}
        for when, st in (("before", before_s), ("after", after_s)):
            r = evaluate(exp, c, st, prep.heldout, plant, move_weight, capacity, progress)
            for k, v in r.pop("records").items():
                if k in ("x_plant", "u", "fallback", "converged"):
                    recs[f"{name}_{when}_{k}"] = v
            held[name][when] = r
        b, a = held[name]["before"]["cost_mean"], held[name]["after"]["cost_mean"]
        held[name]["change"] = (a - b) / b if b else float("nan")
    return held, recs


def overrides(values: dict[str, Any]) -> list[str]:
    """Hydra overrides that set ``values`` for ``python -m pinn_jax.mpc`` and the others."""
    out = []
    for n, v in values.items():
        a = np.asarray(v, np.float64)
        txt = repr(float(a)) if a.ndim == 0 else "[" + ",".join(repr(float(x)) for x in a) + "]"
        out.append(f"mpc.{n}={txt}")
    return out


def finish(prep: Prepared, out_dir: str, progress: bool = True) -> dict[str, Any]:
    """Tune, evaluate on the held-out scenarios, write ``tune.json``, ``tune.npz`` and
    ``fig_tune.png``; returns the summary."""
    from pinn_jax.io import write_json, write_npz

    exp = prep.exp
    system, t = exp.system, exp.tune
    sc = exp.scenarios
    capacity = None if sc.capacity is None else int(sc.capacity)
    plant = cli_scenarios.plant_integrator(exp)
    mw = float(t.move_weight)
    ctrl = prep.grad_ctrl
    cost_fn = scenarios.make_closed_loop_cost(system, ctrl.predictor, exp.settings, exp.tracked,
                                              plant, ctrl.domain_fn, mw, capacity, ctrl.guard)
    tr = prep.train
    args = tuple(jnp.asarray(a) for a in (tr.x0, tr.u_prev, tr.setpoint, tr.noise))
    pp = {k: jnp.asarray(v, jnp.float64) for k, v in tr.params.items()}
    init = tune.initial_values(exp.settings, prep.names)

    def cost(values):
        return cost_fn(values, *args, pp)

    opt = tune.optimise(cost, init, steps=int(t.steps), lr=float(t.lr), progress=progress,
                        desc=f"tune {system.name} [{ctrl.name}]")
    tuned = opt["tuned"]
    held, recs = heldout(prep, tuned, plant, mw, capacity, progress)
    costs = [h["cost"] for h in opt["history"]]
    summary = {
        "case": system.name, "model": exp.model, "predictor": ctrl.name,
        "params": list(prep.names),
        "initial": {k: np.asarray(v).tolist() for k, v in init.items()},
        "tuned": tuned, "tuned_overrides": overrides(tuned),
        "best_iterate": opt["best"], "stopped": opt["stopped"],
        "train_cost": costs, "train_grad_norm": [h["grad_norm"] for h in opt["history"]],
        "train_values": [h["values"] for h in opt["history"]],
        "train_change": (min(costs) - costs[0]) / costs[0] if costs[0] else float("nan"),
        "train": {"n": tr.n, "seeds": tr.seeds.tolist()},
        "heldout": {"n": prep.heldout.n, "seeds": prep.heldout.seeds.tolist(), **held},
        "cost": f"ISE + {mw:g} * sum((du / du_max)^2), mean over scenarios",
        "steps": exp.steps, "plant": str(sc.plant), "randomize": bool(sc.randomize),
        "grad_dtype": str(t.grad_dtype), "compile_s": opt["compile_s"],
        "grad_s_median": float(np.median(opt["step_s"])), "tune_s": float(np.sum(opt["step_s"])),
        **exp.provenance,
    }
    write_npz(os.path.join(out_dir, "tune.npz"),
              dict(heldout_setpoint=prep.heldout.setpoint, train_cost=np.asarray(costs), **recs))
    write_json(os.path.join(out_dir, "tune.json"), summary)
    if exp.figures:
        from pinn_jax import plots

        plots.tune_figure(system, summary, recs, prep.heldout.setpoint, exp.tracked,
                          os.path.join(out_dir, "fig_tune.png"))
    return summary


@config.guard_config_dir
@hydra.main(version_base="1.3", config_path=config.CONF_DIR, config_name="tune")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    prep = or_exit(prepare, cfg, run_dir=out_dir)
    s = finish(prep, out_dir)
    brief = {"case": s["case"], "model": s["model"], "initial": s["initial"],
             "tuned": s["tuned"], "train_cost": [s["train_cost"][0], min(s["train_cost"])],
             "heldout_cost": {k: [v["before"]["cost_mean"], v["after"]["cost_mean"]]
                              for k, v in s["heldout"].items() if isinstance(v, dict)
                              and "before" in v},
             "stopped": s["stopped"], "out_dir": out_dir}
    print(json.dumps(brief, indent=1))


__all__ = ["evaluate", "finish", "heldout", "main", "overrides", "prepare"]
