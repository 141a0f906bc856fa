"""Closed loops over several noise seeds: PINN-MPC against true-model MPC, each with the shipped
settings and with offset-free correction switched the other way, and (when CasADi is installed)
the CasADi + IPOPT peer, same plant and seeds.
``python scripts/seeds.py --cases cstr electrochem --seeds 0 1 2 3 4`` writes
``results/seeds/seeds.json`` and ``results/seeds/seeds.md``."""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pinn_jax import closed_loop
from pinn_jax.cli import setup
from pinn_jax.io import write_json, write_text


def reached(rec: dict, tracked: list[int], steps: list[int], tol: np.ndarray) -> list[bool]:
    """Whether every tracked state came within ``tol`` (per tracked state) of its setpoint
    before each segment ended (one entry per segment)."""
    x = rec["x_plant"][1:, tracked]
    sp = rec["setpoint"].reshape(x.shape)
    out = []
    for i, s0 in enumerate(steps):
        s1 = steps[i + 1] if i + 1 < len(steps) else len(x)
        out.append(bool(np.all(np.any(np.abs(x[s0:s1] - sp[s0:s1]) <= tol, axis=0))))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["cstr", "electrochem"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", default="results/seeds")
    ap.add_argument("--models", default="models", help="directory holding <case>/ model dirs")
    ap.add_argument("--config-dir", default="examples/fourtank",
                    help="a directory with more case/<name>.yaml files")
    ap.add_argument("--tol", type=float, default=None,
                    help="setpoint reached when within tol (default: 3 noise std of each "
                    "tracked state)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    rows, results = [], {}
    for case in args.cases:
        exp = setup.experiment(setup.compose_case(case, config_dir=args.config_dir))
        system, st = exp.system, exp.settings
        sps = list(exp.setpoint_steps)
        tr = list(exp.tracked)
        tol = (np.full(len(tr), args.tol) if args.tol is not None
               else 3.0 * np.asarray(system.noise_std)[tr])
        model = setup.load_model(exp, os.path.join(args.models, case))
        ctrls = setup.comparison_runs(exp, model)
        alt = closed_loop.other_offset_mode(st)[0]
        results[case] = {"tracked": [system.state_names[i] for i in tr],
                         "reached_tolerance": tol.tolist()}
        for label, ctrl, s in ctrls:
            for seed in args.seeds:
                r = exp.run(ctrl, s, seed=seed, progress=False)
                sm = r["summary"]
                hit = reached(r["records"], tr, sps, tol)
                results[case].setdefault(label, {})[seed] = dict(sm, reached=hit)
                rows.append((case, label, seed, sm["ise"], sm["solve_time_ms"]["median"],
                             sm["max_bound_violation"], sm["max_move_violation"],
                             sm["solver_failures"], all(hit)))
                print(rows[-1], flush=True)
        results[case]["offset_free"] = bool(st.offset_free)
        pairs = [("pinn", "true"), (f"pinn-{alt}", f"true-{alt}")]
        if "casadi-ipopt" in results[case]:
            pairs.append(("pinn", "casadi-ipopt"))
        if "casadi-ipopt-pinn" in results[case]:
            pairs.append(("casadi-ipopt-pinn", "casadi-ipopt"))
        for label, ref in pairs:
            ratios = [results[case][label][s]["ise"] / results[case][ref][s]["ise"]
                      for s in args.seeds]
            results[case][f"ise_ratio_{label}_vs_{ref}"] = ratios
        results[case]["speedup_median_pinn_vs_true"] = [
            results[case]["true"][s]["solve_time_ms"]["median"]
            / results[case]["pinn"][s]["solve_time_ms"]["median"] for s in args.seeds]
        if "casadi-ipopt" in results[case]:
            results[case]["speedup_median_pinn_vs_casadi-ipopt"] = [
                results[case]["casadi-ipopt"][s]["solve_time_ms"]["median"]
                / results[case]["pinn"][s]["solve_time_ms"]["median"] for s in args.seeds]
        if "casadi-ipopt-pinn" in results[case]:
            results[case]["speedup_median_casadi-ipopt-pinn_vs_casadi-ipopt"] = [
                results[case]["casadi-ipopt"][s]["solve_time_ms"]["median"]
                / results[case]["casadi-ipopt-pinn"][s]["solve_time_ms"]["median"]
                for s in args.seeds]
    results["wall_time_s"] = time.perf_counter() - t0
    write_json(os.path.join(args.out, "seeds.json"), results)
    lines = ["| case | MPC on | seed | ISE (all tracked) | median ms | bound viol. | move viol. | failures | "
             "all setpoints reached |", "|" + "---|" * 9]
    lines += [f"| {c} | {lab} | {sd} | {ise:.5g} | {ms:.3g} | {b:.1e} | {m:.1e} | {f} | {ok} |"
              for c, lab, sd, ise, ms, b, m, f, ok in rows]
    for case in args.cases:
        for k, v in results[case].items():
            if k.startswith(("ise_ratio", "speedup")):
                lines.append(f"\n{case} {k}: " + ", ".join(f"{x:.4f}" for x in v))
    write_text(os.path.join(args.out, "seeds.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    from pinn_jax.runtime import configure_or_exit

    configure_or_exit()  # the entry points' settings: one XLA thread, synchronous dispatch
    raise SystemExit(main())
