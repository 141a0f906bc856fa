"""State limits and the real-time-iteration mode over several noise seeds.

For each case, on the same noisy plant and seeds:

- modes: PINN-MPC solved to convergence (``mpc.mode=converged``) against one damped
  Gauss-Newton step per sample (``mpc.mode=rti``): ISE and time per step;
- limits (cases with a ``limits/<case>.yaml``): PINN-MPC, true-model MPC and the CasADi + IPOPT
  peer with the limits only reported (``mpc.state_penalty=0``) and enforced, with the plant's
  largest excess over the limits, the steps beyond limit + 3 noise std, and input bound / move
  violations;
- an unsatisfiable limit (CSTR, T <= 300 K): the run completes, reports the violation, and
  every applied input is finite and feasible.

``python scripts/mpc_study.py`` (``make study``) writes ``results/mpc_study/study.json`` and
``results/mpc_study/study.md``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pinn_jax.cli import setup
from pinn_jax.io import write_json, write_text

KEYS = ("ise", "solve_time_ms", "fallbacks", "not_converged", "max_bound_violation",
        "max_move_violation", "state_violation_max", "state_violation_steps",
        "predicted_state_violation_max", "predicted_state_violation_steps", "state_limits")


def run(exp: setup.Experiment, kind: str, model, seed: int) -> dict:
    r = exp.run(setup.controller(exp, kind, model if kind == "pinn" else None), seed=seed,
                progress=False)
    s = {k: r["summary"][k] for k in KEYS}
    system = exp.system
    excess = r["records"]["state_excess"]  # (steps, nx), state units
    s["steps_beyond_limit_plus_3std"] = int(np.sum(np.any(
        excess > 3.0 * np.asarray(system.noise_std)[None, :], axis=1)))
    u = r["records"]["u"]
    s["inputs_finite"] = bool(np.all(np.isfinite(u)))
    return s


def study_case(case: str, seeds: list[int], models: str, config_dir: str | None,
               peer: bool) -> dict:
    out: dict = {"modes": {}, "limits": {}}
    compose = lambda over: setup.compose_case(case, over, config_dir=config_dir)  # noqa: E731
    exp = setup.experiment(compose([]))
    model = setup.load_model(exp, os.path.join(models, case))
    for mode in ("converged", "rti"):
        e = setup.experiment(compose([f"mpc.mode={mode}"]))
        out["modes"][mode] = {sd: run(e, "pinn", model, sd) for sd in seeds}
        print(case, mode, [round(v["ise"], 6) for v in out["modes"][mode].values()], flush=True)
    conv, rti = out["modes"]["converged"], out["modes"]["rti"]
    out["modes"]["ise_ratio_rti_vs_converged"] = [rti[s]["ise"] / conv[s]["ise"] for s in seeds]
    out["modes"]["ise_ratio_rti_vs_converged_mean_over_seeds"] = (
        sum(rti[s]["ise"] for s in seeds) / sum(conv[s]["ise"] for s in seeds))
    for mode, rows in (("converged", conv), ("rti", rti)):
        out["modes"][f"median_ms_{mode}"] = [rows[s]["solve_time_ms"]["median"] for s in seeds]
    if setup.has_limits(case, config_dir):
        kinds = ["pinn", "true"] + (["casadi"] if peer and setup.peer_unavailable(exp) is None
                                    else [])
        for enforced in (False, True):
            over = [f"limits={case}"] + ([] if enforced else ["mpc.state_penalty=0"])
            e = setup.experiment(compose(over))
            for kind in kinds:
                key = f"{kind}-{'enforced' if enforced else 'reported'}"
                out["limits"][key] = {sd: run(e, kind, model, sd) for sd in seeds}
                v = out["limits"][key]
                print(case, key, "ISE", [round(x["ise"], 6) for x in v.values()],
                      "excess", [round(x["state_violation_max"], 4) for x in v.values()],
                      flush=True)
        lim = out["limits"]
        for ref in [k for k in kinds if k != "pinn"]:
            out["limits"][f"ise_ratio_pinn_vs_{ref}_enforced"] = [
                lim["pinn-enforced"][s]["ise"] / lim[f"{ref}-enforced"][s]["ise"] for s in seeds]
    if case == "cstr":
        e = setup.experiment(compose(["mpc.x_max=[null,300.0]"]))
        out["unsatisfiable_T300"] = {sd: run(e, "pinn", model, sd) for sd in seeds[:1]}
    return out


def table(results: dict, seeds: list[int]) -> str:
    lines = ["| case | run | ISE per seed | max plant excess | steps > limit + 3 std | bound / "
             "move viol. | median ms |", "|" + "---|" * 7]
    for case, res in results.items():
        if not isinstance(res, dict) or "modes" not in res:
            continue
        groups = [(f"pinn-{m}", res["modes"][m]) for m in ("converged", "rti")]
        groups += [(k, v) for k, v in res["limits"].items() if not k.startswith("ise_ratio")]
        groups += [("pinn, T <= 300 K", v) for v in [res.get("unsatisfiable_T300")] if v]
        for name, rows in groups:
            r = [rows[s] for s in seeds if s in rows]
            ises = ", ".join(f"{x['ise']:.4g}" for x in r)
            lines.append(
                f"| {case} | {name} | {ises} | "
                f"{max(x['state_violation_max'] for x in r):.3g} | "
                f"{sum(x['steps_beyond_limit_plus_3std'] for x in r)} | "
                f"{max(x['max_bound_violation'] for x in r):.1e} / "
                f"{max(x['max_move_violation'] for x in r):.1e} | "
                f"{np.median([x['solve_time_ms']['median'] for x in r]):.3g} |")
        m = res["modes"]
        lines.append(f"\n{case}: ISE rti / converged per seed "
                     f"{', '.join(f'{v:.3f}' for v in m['ise_ratio_rti_vs_converged'])}; over "
                     f"all seeds {m['ise_ratio_rti_vs_converged_mean_over_seeds']:.3f}\n")
        for k, v in res["limits"].items():
            if k.startswith("ise_ratio"):
                lines.append(f"{case}: {k} {', '.join(f'{x:.3f}' for x in v)}\n")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["cstr", "electrochem", "fourtank"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", default="results/mpc_study")
    ap.add_argument("--models", default="models")
    ap.add_argument("--config-dir", default="examples/fourtank")
    ap.add_argument("--no-peer", action="store_true", help="skip the CasADi + IPOPT rows")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    results = {case: study_case(case, args.seeds, args.models, args.config_dir,
                                not args.no_peer) for case in args.cases}
    results["seeds"] = args.seeds
    results["wall_time_s"] = time.perf_counter() - t0
    results["versions"] = setup.versions()
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "study.json"), results)
    md = table(results, args.seeds)
    write_text(os.path.join(args.out, "study.md"), md + "\n")
    print(md)
    print(f"({results['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    from pinn_jax.runtime import configure_or_exit

    configure_or_exit()  # the entry points' settings: one XLA thread, synchronous dispatch
    raise SystemExit(main())
