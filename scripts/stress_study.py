"""The guarded PINN-MPC away from operation: closed loops from starts spread across each state
box, and randomized batched closed loops with the guard on (``make stress`` ->
``results/stress/``).

For each case (the CSTR, the electrode, the four-tank):

- ``starts``: ``--starts`` start states drawn uniformly over the inner 90 % of the box of the
  differential states (seed ``--seed``; a DAE's algebraic states made consistent), the case's
  setpoint schedule over ``--steps`` steps.  Each start runs three controllers on the
  accurate plant with the same noise: the PINN-MPC without the guard, the guarded PINN-MPC
  (``mpc.guard`` of the case, on by default) and the MPC on the true model with the
  error-controlled integrator (``mpc.true_integrator=accurate``, adaptive Dopri8).  Reported:
  the ISE ratios against the true-model MPC (median, p95, max), the share of steps on the
  fallback, predictor failures, bound and move violations and the median time per step.
- ``randomized``: ``--random-n`` scenarios from the steady-state map (``scenarios.randomized``:
  a steady start, three reachable setpoints, fresh noise) of the case's schedule length, run
  batched with the guard on: the share of steps on the fallback, the largest bound over
  tolerance, predictor failures and violations.
- ``disturbances``: from the case's start and schedule, ``--disturbance-seeds`` noise seeds
  of each step of ``DISTURBANCES`` (a plant parameter stepped at mid-run through the
  scenario's parameters, the model nominal) and of setpoints at the edge of the reachable
  steady states, run batched under the three controllers: the ISE ratios per kind, the
  guard's share of steps, failures and violations.
- ``tolerance``: the randomized set under the true-model MPC and under the PINN-MPC guarded
  at each of ``--tolerances``: the ISE ratios and the share of steps on the fallback, the
  trade-off that sets ``mpc.guard.tolerance``.
- ``coverage``: the shipped model's bound coverage and tightness on the evaluation sets
  (``pinn_jax.evaluate``), raw and calibrated.
- ``scale``: ``--scale-steps`` randomized guarded closed-loop steps (default 10^6; seed
  ``--seed`` + 1, ``--scale-chunk`` scenarios at a time): the trigger rate and violations
  of nominal operation at scale.

``--sections`` runs some of them and merges them into the record of the same config.
``--limits`` runs them with the case's state limits (``limits=CASE``, for the cases that have
a limits file: the four-tank's minimum levels, the CSTR's temperature limit) enforced by the
MPC's state penalty, each recorded as ``<section>_limits`` beside the run without them;
``--multistart always`` runs them with the other starts of the MPC solved every step on every
controller (``mpc.multistart=always``), recorded as ``<section>_multistart``.

    python scripts/stress_study.py [--cases cstr electrochem fourtank] [--starts 8]
    python scripts/stress_study.py --table-only      # rebuild stress.md from stress.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import numpy as np

import pinn_jax as pj
from pinn_jax import closed_loop, evaluate, reference, scenarios
from pinn_jax.cli import setup
from pinn_jax.cli.evaluate import recorded_settings
from pinn_jax.cli.provenance import versions
from pinn_jax.io import write_json, write_text

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # scripts/: docs_results
from docs_results._stress import CONTROLLERS, report  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASES = ("cstr", "electrochem", "fourtank")
SECTIONS = ("starts", "randomized", "disturbances", "tolerance", "coverage", "scale")
CONFIG_DIRS = {"fourtank": os.path.join(ROOT, "examples", "fourtank")}


def experiment(case: str, steps: int, limits: bool = False, multistart: str | None = None
               ) -> Any:
    """The case's closed-loop experiment over ``steps`` steps, the true model on the
    error-controlled integrator; with ``limits`` the case's state limits (``limits=CASE``),
    with ``multistart`` that ``mpc.multistart``."""
    over = [f"closed_loop.steps={steps}", "eval.figures=false", "mpc.true_integrator=accurate"]
    over += [f"limits={case}"] if limits else []
    over += [f"mpc.multistart={multistart}"] if multistart else []
    cfg = setup.compose_case(case, over, config_dir=CONFIG_DIRS.get(case))
    return setup.experiment(cfg)


def start_states(system: pj.System, n: int, seed: int) -> np.ndarray:
    """(n, nx) starts uniform over the inner 90 % of the differential states' box, the
    algebraic states consistent with the nominal input."""
    rng = np.random.default_rng(seed)
    lo, hi = system.x_lo, system.x_hi
    pad = 0.05 * (hi - lo)
    x = rng.uniform(lo + pad, hi - pad, (n, system.nx))
    return np.stack([np.asarray(reference.consistent(system, xi, system.u_nominal)) for xi in x])


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("ise", "guard_steps", "guard_bound_max", "predictor_failures", "fallbacks",
            "max_bound_violation", "max_move_violation")
    return {**{k: summary[k] for k in keys}, "solve_ms_median": summary["solve_time_ms"]["median"]}


def run_starts(exp: Any, model: Any, xs0: np.ndarray) -> list[dict[str, Any]]:
    """Every start under the three controllers: one row per start."""
    ctrls = {"unguarded": closed_loop.pinn_controller(model),
             "guarded": setup.controller(exp, "pinn", model),
             "true": setup.controller(exp, "true")}
    rows = []
    for i, x0 in enumerate(xs0):
        part = exp._replace(x0=x0)
        row = {"x0": x0.tolist()}
        for name, ctrl in ctrls.items():
            row[name] = _row(part.run(ctrl, progress=False)["summary"])
        rows.append(row)
        print(f"  start {i}: x0={np.round(x0, 4).tolist()} ISE "
              + " ".join(f"{n}={row[n]['ise']:.4g}" for n in CONTROLLERS)
              + f" guard steps {row['guarded']['guard_steps']}", flush=True)
    return rows


def ratios(rows: list[dict[str, Any]], name: str) -> dict[str, float]:
    return _stats(np.array([row[name]["ise"] / row["true"]["ise"] for row in rows]))


def randomized_set(exp: Any, n: int, seed: int) -> scenarios.ScenarioSet:
    """``n`` randomized scenarios of the case's schedule length from its steady-state map
    (``scenarios.randomized``: a steady start, three reachable setpoints, fresh noise)."""
    steady = scenarios.steady_state_map(exp.system, 200, seed)
    return scenarios.randomized(exp.system, n=n, steps=exp.steps, tracked=exp.tracked,
                                segments=3, seed=seed, steady=steady)


def randomized(exp: Any, model: Any, n: int, seed: int, chunk: int = 64) -> dict[str, Any]:
    """``n`` randomized batched closed loops with the guard on, ``chunk`` at a time."""
    system = exp.system
    sc = randomized_set(exp, n, seed)
    res = scenarios.run_batch(system, setup.controller(exp, "pinn", model), exp.settings, sc,
                              tracked=exp.tracked, chunk=min(n, chunk), progress=False)
    s = res["summary"]
    total = int(s["steps_total"])
    return {"n": n, "steps_total": total, "guard_steps": int(s["guard_steps"]),
            "guard_share": s["guard_steps"] / total, "guard_bound_max": s["guard_bound_max"],
            "predictor_failures": s["predictor_failures"], "fallbacks": s["fallbacks"],
            "max_bound_violation": s["max_bound_violation"],
            "max_move_violation": s["max_move_violation"], "wall_s": s["wall_s"],
            "steps_per_s": s["steps_per_s"], "compile_s": s["compile_time_s"],
            "plant": s["plant_integrator"]}


DISTURBANCES = {
    "cstr": (("feed", "CA0", 1.10), ("parameter", "a", 0.80)),
    "electrochem": (("parameter", "i01", 0.70), ("side reaction", "i02", 2.0)),
    "fourtank": (("feed", "k1", 0.90), ("parameter", "gamma1", 0.6 / 0.7)),
}
"""Per case, the steps in a plant parameter at mid-run: (kind, parameter, factor on its
nominal value).  CSTR: the feed concentration CA0 +10 %, the heat-transfer coefficient a
-20 % (fouling); electrode: the exchange current i01 -30 % and i02 x 2 (ageing); four-tank:
pump 1's gain k1 -10 % (the feed) and valve 1's split gamma1 0.7 -> 0.6."""


def edge_setpoints(exp: Any, seed: int) -> np.ndarray:
    """(2, n_tracked) setpoints at the edge of the reachable steady states: the steady states
    of the map (``scenarios.steady_state_map``) at the 2nd and 98th percentile of the mean
    of the tracked states scaled to their ranges."""
    system = exp.system
    _, X = scenarios.steady_state_map(system, 200, seed)
    tr = list(exp.tracked)
    z = np.mean((X[:, tr] - system.x_lo[tr]) / (system.x_hi[tr] - system.x_lo[tr]), axis=1)
    pick = [int(np.argmin(np.abs(z - np.percentile(z, q)))) for q in (2, 98)]
    return X[pick][:, tr]


def disturbance_set(exp: Any, seeds: int, edge: np.ndarray
                    ) -> tuple[scenarios.ScenarioSet, list[str]]:
    """The disturbance scenarios from the case's start and schedule, ``seeds`` noise seeds
    each: every step of ``DISTURBANCES`` (the parameter stepped at mid-run), and setpoints at
    the edge ``edge`` (2, n_tracked) (``edge_setpoints``: the low edge for the first half,
    the high edge after); the scenario set (parameters (N, steps)) and each scenario's kind."""
    system, steps = exp.system, exp.steps
    half = steps // 2
    kinds, sps, params = [], [], {k: [] for _, k, _ in DISTURBANCES[system.name]}
    for kind, name, factor in (*DISTURBANCES[system.name], ("edge setpoints", None, 1.0)):
        for _ in range(seeds):
            kinds.append(kind if name is None else f"{kind}: {name} x {factor:.3g}")
            sps.append(exp.setpoint if name is not None else
                       np.concatenate([np.repeat(edge[:1], half, 0),
                                       np.repeat(edge[1:], steps - half, 0)]))
            for k in params:
                v = np.full(steps, float(system.params[k]))
                if k == name:
                    v[half:] *= factor
                params[k].append(v)
    n = len(kinds)
    noise_seeds = np.tile(np.arange(seeds), n // seeds)
    sc = scenarios.ScenarioSet(
        np.tile(exp.x0, (n, 1)), np.tile(exp.u_prev, (n, 1)), np.stack(sps),
        np.stack([scenarios.noise_of_seed(system, int(s), steps) for s in noise_seeds]),
        {k: np.stack(v) for k, v in params.items()}, noise_seeds)
    return sc, kinds


def disturbance_study(exp: Any, model: Any, seeds: int, seed: int = 0) -> dict[str, Any]:
    """The disturbance scenarios under the three controllers, batched on the accurate plant:
    per kind the ISE ratios against the true-model MPC, the guard's share of steps,
    predictor failures and violations."""
    edge = edge_setpoints(exp, seed)
    sc, kinds = disturbance_set(exp, seeds, edge)
    ctrls = {"unguarded": closed_loop.pinn_controller(model),
             "guarded": setup.controller(exp, "pinn", model),
             "true": setup.controller(exp, "true")}
    runs = {name: scenarios.run_batch(exp.system, c, exp.settings, sc, tracked=exp.tracked,
                                      progress=False) for name, c in ctrls.items()}
    ise = {n: np.asarray(r["summary"]["ise"]) for n, r in runs.items()}
    active = runs["guarded"]["records"]["guard_active"]
    out: dict[str, Any] = {"setpoint_edges": edge.tolist(),
                           "kinds": {}, "wall_s": {n: r["summary"]["wall_s"]
                                                   for n, r in runs.items()}}
    for kind in dict.fromkeys(kinds):
        idx = [i for i, k in enumerate(kinds) if k == kind]
        out["kinds"][kind] = {
            **{f"{n}_over_true": _stats(ise[n][idx] / ise["true"][idx])
               for n in ("unguarded", "guarded")},
            "guard_share": float(np.mean(active[idx])),
            "predictor_failures": int(np.sum(
                runs["guarded"]["records"]["predictor_failed"][idx])),
            "max_violation": max(max(r["summary"][f"max_{v}_violation_per_scenario"][i]
                                     for i in idx for v in ("bound", "move"))
                                 for r in runs.values())}
    return out


def tolerance_study(exp: Any, model: Any, n: int, seed: int, tolerances: list[float]
                    ) -> dict[str, Any]:
    """The randomized set of ``randomized`` (``n`` scenarios, ``seed``) under the true-model
    MPC and under the PINN-MPC guarded at each tolerance: per tolerance the ISE ratios
    against the true-model MPC per scenario and the share of steps on the fallback."""
    system = exp.system
    sc = randomized_set(exp, n, seed)

    def run(ctrl):
        return scenarios.run_batch(system, ctrl, exp.settings, sc, tracked=exp.tracked,
                                   chunk=min(n, 64), progress=False)["summary"]

    true = np.asarray(run(setup.controller(exp, "true"))["ise"])
    plain = closed_loop.pinn_controller(model)
    out: dict[str, Any] = {"n": n, "steps_total": n * exp.steps, "tolerances": {},
                           "unguarded_over_true": _stats(np.asarray(run(plain)["ise"]) / true)}
    for tol in tolerances:
        g = exp.guard._replace(tolerance=(float(tol),))
        s = run(plain._replace(guard=closed_loop.make_guard(model, exp.settings, g)))
        out["tolerances"][repr(float(tol))] = {
            "guarded_over_true": _stats(np.asarray(s["ise"]) / true),
            "guard_share": s["guard_steps"] / (n * exp.steps), "guard_steps": s["guard_steps"],
            "max_violation": max(s["max_bound_violation"], s["max_move_violation"]),
            "predictor_failures": s["predictor_failures"]}
    return out


def _stats(r: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(r)), "p95": float(np.percentile(r, 95)),
            "max": float(np.max(r))}


def study_case(case: str, args: argparse.Namespace) -> dict[str, Any]:
    """The sections ``args.sections`` of one case (under ``args.limits`` each named
    ``<section>_limits``, nothing for a case without a limits file; under
    ``args.multistart`` ``<section>_multistart``)."""
    limits = bool(args.limits)
    if limits and not setup.has_limits(case, CONFIG_DIRS.get(case)):
        print(f"  {case}: no limits file, skipped under --limits", flush=True)
        return {}
    exp = experiment(case, args.steps, limits, args.multistart)
    model = setup.load_model(exp)
    out: dict[str, Any] = {}
    if "starts" in args.sections:
        t0 = time.perf_counter()
        rows = run_starts(exp, model, start_states(exp.system, args.starts, args.seed))
        steps = sum(r["guarded"]["guard_steps"] for r in rows)
        out.update({"steps": exp.steps, "starts": rows, "guard": dict(exp.guard._asdict()),
                    "ise_ratio": {n: ratios(rows, n) for n in ("unguarded", "guarded")},
                    "guard_share": steps / (len(rows) * exp.steps),
                    "solve_ms_median": {n: float(np.median([r[n]["solve_ms_median"]
                                                            for r in rows]))
                                        for n in CONTROLLERS},
                    "starts_wall_s": time.perf_counter() - t0})
    if "randomized" in args.sections and args.random_n > 0:
        out["randomized"] = randomized(exp, model, args.random_n, args.seed)
    if "scale" in args.sections and args.scale_steps > 0:
        n = -(-args.scale_steps // exp.steps)
        out["scale"] = randomized(exp, model, n, args.seed + 1, chunk=args.scale_chunk)
    if "disturbances" in args.sections:
        out["disturbances"] = disturbance_study(exp, model, args.disturbance_seeds)
    if "tolerance" in args.sections and args.random_n > 0:
        out["tolerance"] = tolerance_study(exp, model, args.random_n, args.seed,
                                           args.tolerances)
    if "coverage" in args.sections:
        full = pj.load_pinn(model.path, system=exp.system)  # float64, as evaluate reads it
        out["coverage"] = evaluate.evaluate(
            full, recorded_settings(full.path, evaluate.EvalSettings.seed))["bound"]
    return named_sections(out, "_limits" * limits + "_multistart" * bool(args.multistart),
                          exp.settings)


def named_sections(out: dict[str, Any], suffix: str, settings: Any) -> dict[str, Any]:
    """The section records ``out`` with each key given ``suffix``; with a suffix, each section
    that is a dict notes the state limits it ran under (``limits``: the lower and upper
    limits, None for none) and ``mpc.multistart`` (from the MPC ``settings``)."""
    if not suffix:
        return dict(out)
    limits = ({"x_min": _listed(settings.x_min), "x_max": _listed(settings.x_max)}
              if len(settings.x_min) or len(settings.x_max) else None)
    notes = {"limits": limits, "multistart": settings.multistart}
    return {k + suffix: {**v, **notes} if isinstance(v, dict) else v for k, v in out.items()}


def _listed(a: tuple[float, ...]) -> list[float | None] | None:
    """A limit tuple as JSON: None for none, an infinite entry (no limit) as None."""
    return [float(v) if np.isfinite(v) else None for v in a] if len(a) else None


def _merged(path: str, config: dict[str, Any], cases: dict[str, Any]) -> dict[str, Any]:
    """The record at ``path`` with the sections of ``cases`` replaced (the other sections and
    cases kept when they were run with the same ``config``; a record of another config is
    replaced whole)."""
    import json

    old = {}
    if os.path.isfile(path):
        with open(path) as fh:
            old = json.load(fh)
    kept = old.get("cases", {}) if old.get("config") == config else {}
    order = [c for c in CASES if c in kept or c in cases]
    merged = {c: {**kept.get(c, {}), **cases.get(c, {})} for c in order}
    return {"config": config, "versions": versions(), "cases": {c: merged[c] for c in order}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--random-n", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=SECTIONS)
    ap.add_argument("--scale-steps", type=int, default=1_000_000,
                    help="section scale: randomized guarded closed-loop steps per case")
    ap.add_argument("--scale-chunk", type=int, default=256)
    ap.add_argument("--tolerances", nargs="+", type=float, default=[0.005, 0.01, 0.02, 0.03],
                    help="section tolerance: the guard tolerances tried on the randomized set")
    ap.add_argument("--disturbance-seeds", type=int, default=4,
                    help="section disturbances: noise seeds per disturbance")
    ap.add_argument("--limits", action="store_true",
                    help="run the sections with the case's state limits (limits=CASE), "
                    "recorded as <section>_limits")
    ap.add_argument("--multistart", choices=("on_bounds", "always"), default=None,
                    help="run the sections with this mpc.multistart on every controller, "
                    "recorded as <section>_multistart")
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "stress"))
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args(argv)
    path = os.path.join(args.out, "stress.json")
    if args.table_only:
        import json

        with open(path) as fh:
            write_text(os.path.join(args.out, "stress.md"), report(json.load(fh)))
        return 0
    if (args.starts < 1 or args.steps < 1 or args.random_n < 0 or args.scale_steps < 0
            or args.scale_chunk < 1 or args.disturbance_seeds < 1):
        print(f"error: --starts={args.starts}, --steps={args.steps}, --scale-chunk="
              f"{args.scale_chunk} and --disturbance-seeds={args.disturbance_seeds} must be "
              f">= 1, --random-n={args.random_n} and --scale-steps={args.scale_steps} >= 0",
              file=sys.stderr)
        return 2
    config = {"starts": args.starts, "steps": args.steps, "random_n": args.random_n,
              "seed": args.seed}
    cases = {}
    for case in args.cases:
        print(f"{case}:", flush=True)
        cases[case] = study_case(case, args)
    record = _merged(path, config, cases)
    write_json(path, record)
    write_text(os.path.join(args.out, "stress.md"), report(record))
    print(report(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
