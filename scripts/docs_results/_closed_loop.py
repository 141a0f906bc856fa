"""The closed-loop page: ``make demo`` (seed 0) and the seed sweeps (seeds 0-4)."""

from __future__ import annotations

from ._format import CASES, RESULTS, exists, get, listing, load, machine, num, page, ratio, span, table, times

DEMO = f"{RESULTS}/demo/demo.json"
LABELS = {"pinn": "PINN", "pinn-plain": "PINN, plain", "true": "true model",
          "true-plain": "true model, plain", "casadi-ipopt": "CasADi + IPOPT peer",
          "casadi-ipopt-pinn": "CasADi + IPOPT on the PINN",
          "pinn-limited": "PINN, state limits", "true-limited": "true model, state limits",
          "casadi-ipopt-limited": "CasADi + IPOPT, state limits"}


def _seeds(case: str) -> dict | None:
    rel = f"{RESULTS}/seeds_{case}/seeds.json"
    return load(rel)[case] if exists(rel) else None


def _settings(row: dict) -> str:
    m = row["mpc"]
    return (f"solver `{m['solver']}`, {m['starts']} starts, {m['polish']} polished "
            f"`{m['multistart']}`, tol {num(m['tol'])}, offset-free "
            f"{'on' if m['offset_free'] else 'off'} with filter {num(m['offset_filter'])}")


def _demo_rows(case: str, rows: list[dict], seeds: dict | None) -> list[list[str]]:
    pinn_ms = next(r for r in rows if r["label"] == "pinn")["solve_time_ms"]["median"]
    out = []
    for r in rows:
        sweep = (seeds or {}).get(r["label"])
        ise_seeds = listing([s["ise"] for s in sweep.values()]) if sweep else ""
        ms_seeds = span([s["solve_time_ms"]["median"] for s in sweep.values()]) if sweep else ""
        ms = r["solve_time_ms"]["median"]
        out.append([case, LABELS.get(r["label"], r["label"]), f"`{r['predictor']}`", num(r["ise"]),
                    ise_seeds, num(ms), ms_seeds,
                    "" if r["label"] == "pinn" else times(ms / pinn_ms)])
    return out


def _faults(demo: dict) -> str:
    rows = [r for c in CASES for r in demo.get(c, [])]
    bound = max(r["max_bound_violation"] for r in rows)
    move = max(r["max_move_violation"] for r in rows)
    fails = sum(get(r, "solver_failures", default=0) for r in rows)
    falls = sum(get(r, "fallbacks", default=0) for r in rows)
    return (f"Over the {len(rows)} demo runs: largest input-bound violation {num(bound)}, largest "
            f"move violation {num(move)} (rounding), {fails} solver failures, {falls} fallbacks.")


def _ratio_rows(case: str, seeds: dict) -> list[list[str]]:
    keys = (("ise_ratio_pinn_vs_true", "PINN / true model"),
            ("ise_ratio_pinn-plain_vs_true-plain", "PINN / true model, both plain"),
            ("ise_ratio_pinn_vs_casadi-ipopt", "PINN / CasADi peer"),
            ("speedup_median_pinn_vs_true", "median time per step, true / PINN"),
            ("speedup_median_pinn_vs_casadi-ipopt", "median time per step, peer / PINN"),
            ("ise_ratio_casadi-ipopt-pinn_vs_casadi-ipopt", "IPOPT on the PINN / on the physics"),
            ("speedup_median_casadi-ipopt-pinn_vs_casadi-ipopt",
             "median time per step, IPOPT on the physics / on the PINN"))
    return [[case, label, listing(seeds[k], (lambda v: ratio(v, 3)) if "ise" in k else times)]
            for k, label in keys if k in seeds]


def _reached_rows(case: str, seeds: dict) -> list[list[str]]:
    out = []
    for label in ("pinn", "pinn-plain", "true", "true-plain", "casadi-ipopt", "casadi-ipopt-pinn"):
        runs = seeds.get(label)
        if runs:
            ok = [s for s, r in runs.items() if all(r.get("reached", []))]
            missed = sorted(set(runs) - set(ok), key=int)
            out.append([case, LABELS[label], f"{len(ok)}/{len(runs)}",
                        ", ".join(missed) if missed else "-"])
    return out


def render() -> str:
    demo = load(DEMO)
    demo_rows, ratio_rows, reached, tol = [], [], [], []
    for case in CASES:
        if case not in demo:
            continue
        seeds = _seeds(case)
        demo_rows += _demo_rows(case, demo[case], seeds)
        if seeds:
            ratio_rows += _ratio_rows(case, seeds)
            reached += _reached_rows(case, seeds)
            tol.append(f"{case} {listing(seeds['reached_tolerance'])}")
    first = demo["cstr"][0] if "cstr" in demo else next(iter(demo.values()))[0]
    return page(
        "Closed loops",
        f"`make demo` (seed 0, `{DEMO}`, `results/demo/summary.md`) and `python scripts/seeds.py` "
        "(seeds 0-4, `results/seeds_<case>/seeds.json`). Shipped MPC defaults, the same for "
        f"every model: {_settings(first)}; the PINN predictor in `mpc.pinn_dtype`, the true "
        "model on the fixed-step Kvaerno5 (`true[fast]`), the peer on Radau collocation. "
        "`plain`: `mpc.offset_free=false`. The ISE is summed over the steps and the tracked "
        "outputs (CSTR: CA; electrode: y1; four-tank: h1 and h2).",
        table(["case", "MPC on", "predictor", "ISE (demo, seed 0)", "ISE, seeds 0-4",
               "median ms per step (demo)", "median ms, seeds 0-4", "time per step / PINN's"],
              demo_rows),
        _faults(demo),
        "The times per step come from different runs (the demo, each seed); they are "
        "latencies of one pinned process and move between runs by more than the ISE does.",
        "## Ratios over seeds 0-4\n\n" + table(["case", "ratio", "seeds 0-4"], ratio_rows),
        "## Setpoints reached\n\n"
        "A setpoint counts as reached when every tracked state comes within 3 noise std of it "
        "before its segment ends (tolerance per tracked state: " + "; ".join(tol) + ").\n\n"
        + table(["case", "MPC on", "seeds with every setpoint reached", "seeds that miss one"],
                reached),
        "## Reading the CSTR ratios\n\n"
        "The CSTR ratios are decided less by model error than by where the inputs sit when the "
        "0.30 -> 0.22 step arrives: with one tracked output, two inputs and no input reference "
        "in eq. 7, CA = 0.30 is held by a one-parameter family of input pairs. Measurement noise "
        "moves the inputs along it, and from a low feed the move limit makes the step to 0.22 "
        "several samples slower than from a high one. Which side each MPC lands on differs "
        "between seeds, and a seed where the PINN-MPC takes the fast side and the true-model "
        "MPC the slow one gives a ratio far below 1. The peer (a local NLP solver, no "
        "multi-start) can be caught at the (12, 0.5) input corner on that step and then settles "
        "above 0.22 (the seeds that miss a setpoint above). The segment-wise ISE and the input "
        "pairs behind this are not in the records.",
        "## Four-tank\n\n"
        "The four-tank ISE comes mostly from the setpoint steps of 2-3 cm: the move limit of "
        "0.5 V per 10 s stretches each over several samples, which no controller can shorten.",
        machine(demo, f"`{DEMO}`") + " The demo's figures: `results/demo/fig_*.png`.",
    )
