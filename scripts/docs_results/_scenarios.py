"""The batched closed loops page: throughput (``batch`` / ``batch_rti`` of
``results/benchmark.json``) and the reliability study (``results/scenarios_<case>/study.json``)."""

from __future__ import annotations

from ._format import CASES, RESULTS, exists, load, machine, num, page, ratio, span, table

MODES = ("nominal-offsetfree", "nominal-plain", "mismatch-offsetfree", "mismatch-plain")


def _study(case: str) -> str:
    return f"{RESULTS}/scenarios_{case}/study.json"


def _throughput_rows(bench: dict) -> list[list[str]]:
    rows = []
    for case, r in bench["cases"].items():
        if not r.get("batch"):
            continue
        b, rti = r["batch"], r.get("batch_rti")
        kinds = [("PINN-MPC converged", b.get("pinn")), ("true-model MPC converged", b.get("true")),
                 ("PINN-MPC rti", rti)]
        for label, row in kinds:
            if not row:
                continue
            for plant in ("accurate", "rk4"):
                cells = [f"N={n}: {num(row[f'{plant}_plant_N{n}']['speedup_vs_sequential'], 2)}x"
                         f" ({num(row[f'{plant}_plant_N{n}']['steps_per_s'], 3)} steps/s)"
                         for n in b["sizes"] if f"{plant}_plant_N{n}" in row]
                base = row.get(f"sequential_{plant}_plant_steps_per_s",
                               row["sequential_steps_per_s"])
                plant_name = "accurate" if plant == "accurate" else f"RK4 x{b['rk4_plant_substeps']}"
                rows.append([case, f"{label}, {plant_name} plant", num(base, 3), " / ".join(cells)])
    return rows


def _summary_row(case: str, s: dict) -> list[str]:
    t, c = s["totals"], s["comparison"]["nominal-offsetfree"]
    return [case, f"{t['steps_total']:,}".replace(",", " "),
            f"{num(t['bound_violation_max'], 2)} / {num(t['move_violation_max'], 2)}",
            str(t["fallbacks_total"]), f"{t['not_converged_pinn']} / {t['not_converged_true']}",
            " / ".join(num(c["ise_pinn"][k]) for k in ("median", "p95", "max")),
            " / ".join(num(c["ise_true"][k]) for k in ("median", "p95", "max")),
            f"{ratio(c['ratio']['median'])} / {ratio(c['ratio']['p95'])}",
            f"{num(100 * c['share_within_10pct'], 3)} %"]


def _other_row(case: str, s: dict) -> list[str]:
    cells = []
    for mode in MODES[1:]:
        c = s["comparison"][mode]
        cells.append(f"{ratio(c['ratio']['median'])} / {ratio(c['ratio']['p95'])}, "
                     f"{num(100 * c['share_within_10pct'], 3)} %")
    eff = s["offset_free_effect"]
    for model in ("pinn", "true"):
        e = eff[f"{model}-mismatch"]
        cells.append(f"{num(e['ise_median_offsetfree'])} / {num(e['ise_median_plain'])}")
    return [case, *cells]


def _total(run: dict, name: str) -> int:
    """A run's total of a per-scenario count (``name_total``, or the sum of ``name``)."""
    total = run.get(f"{name}_total")
    return int(total) if total is not None else int(sum(run[name]))


def _run_rows(case: str, s: dict) -> list[list[str]]:
    rows = []
    for name, r in s["runs"].items():
        rows.append([case, name, f"`{r['predictor']}`", num(r["wall_s"], 3),
                     num(r["compile_s"], 2), num(r["steps_per_s"], 3),
                     str(_total(r, "not_converged")),
                     str(r.get("not_converged_at_input_bound", ""))])
    return rows


def _notes(studies: dict) -> str:
    out = []
    steps = sum(s["totals"]["steps_total"] for s in studies.values())
    bound = max(s["totals"]["bound_violation_max"] for s in studies.values())
    move = max(s["totals"]["move_violation_max"] for s in studies.values())
    falls = sum(s["totals"]["fallbacks_total"] for s in studies.values())
    out.append(f"- {steps:,} closed-loop steps in all: largest input-bound violation "
               f"{num(bound, 2)}, largest move violation {num(move, 2)}, {falls} fallbacks."
               .replace(",", " ", 1))
    share = [s["comparison"]["nominal-offsetfree"]["share_within_10pct"] for s in studies.values()]
    out.append("- With the shipped settings the PINN-MPC is within 10 % of the true-model MPC in "
               f"{span([100 * v for v in share], lambda v: num(v, 3))} % of the scenarios.")
    if "cstr" in studies:
        c = studies["cstr"]["comparison"]["nominal-offsetfree"]["ratio_per_scenario"]
        high = sorted((v for v in c if v > 1.5), reverse=True)
        eff = studies["cstr"]["offset_free_effect"]
        cut = [eff[f"{m}-mismatch"]["ise_median_plain"] / eff[f"{m}-mismatch"]["ise_median_offsetfree"]
               for m in ("pinn", "true")]
        out.append(f"- CSTR outliers above 1.5: {len(high)} of {len(c)} "
                   f"({', '.join(ratio(v, 2) for v in high)}). With two inputs and one tracked "
                   "output the steady states of a CA setpoint form a line; the two MPCs can "
                   "settle at different input pairs, and at the PINN's its one-step error, "
                   "removed by the offset-free filter over some 20 steps, leaves a slow offset.")
        runs = studies["cstr"]["runs"]
        nc = [(_total(runs[f"{m}-mismatch-offsetfree"], "not_converged"),
               runs[f"{m}-mismatch-offsetfree"]["not_converged_at_input_bound"]) for m in ("pinn", "true")]
        out.append(f"- CSTR mismatch: offset-free correction cuts the median ISE "
                   f"{span(cut, lambda v: num(v, 2))}x for both models, but the non-converged "
                   f"steps rise (PINN {nc[0][0]}, true {nc[1][0]}; "
                   f"{num(100 * nc[0][1] / max(nc[0][0], 1), 2)} % and "
                   f"{num(100 * nc[1][1] / max(nc[1][0], 1), 2)} % of them with an input at its "
                   "bound): some setpoints drawn from the nominal plant's map need more coolant "
                   "than the bound allows on the perturbed plant. The solve stops at its "
                   "iteration cap with a better objective than the shifted plan, so no fallback.")
    return "\n".join(out)


def render() -> str:
    studies = {c: load(_study(c)) for c in CASES if exists(_study(c))}
    bench = load(f"{RESULTS}/benchmark.json")
    first = next(iter(studies.values()))
    return page(
        "Batched closed loops",
        "## Throughput\n\n`batch` / `batch_rti` rows of `results/benchmark.json` ([speed]"
        "(speed.md) for its machine): closed-loop steps per second of N scenarios in one "
        "jitted program (20 steps of the shipped schedule) against the same loops run one at "
        "a time (sequential, steps/s). The plant is the accurate adaptive integrator or "
        "explicit RK4 at four times the sub-steps that meet 1e-4 over a horizon; rti rows "
        "compare against sequential runs on the same plant.\n\n"
        + table(["case", "controller, plant", "sequential steps/s", "batched: speed-up (steps/s)"],
                _throughput_rows(bench)),
        "The adaptive plant integrator steps in lockstep under `vmap` and caps a batch: use "
        "`scenarios.plant=rk4` (or `fast`) for throughput. The true-model MPC batches poorly: "
        "its Kvaerno5 predictor's Newton iterations run in lockstep too.",
        "## Reliability\n\n"
        f"`make scenarios` (`scripts/scenarios_study.py`, `results/scenarios_<case>/study.json`, "
        f"`study.md` with the worst scenarios): per case {first['n']} randomized scenarios (seed "
        f"{first['seed']}: a start and {first['segments']} setpoints from the steady-state map, "
        "fresh noise), eight batched runs on the same draws: PINN-MPC and true-model MPC, on the "
        "nominal plant and with plant-parameter mismatch (uniform per scenario, the model stays "
        "nominal), each with `mpc.offset_free=true` (shipped) and `false`. Converged mode, "
        "shipped MPC settings, accurate plant integrator. Mismatch: "
        + "; ".join(f"{c} " + ", ".join(f"`{k}` +-{num(100 * v, 2)} %" for k, v in s["mismatch"].items())
                    for c, s in studies.items()) + ". True-model MPC: "
        + "; ".join(f"{c}: {s.get('true_integrator_note') or s['true_integrator']}"
                    for c, s in studies.items()) + ".",
        "Shipped settings (nominal plant, offset-free); steps, violations, fallbacks and "
        "non-converged steps over all eight runs of the case:\n\n"
        + table(["case", "closed-loop steps", "largest bound / move violation", "fallbacks",
                 "not converged, PINN / true", "ISE median / p95 / max, PINN",
                 "ISE median / p95 / max, true", "PINN / true ISE per scenario, median / p95",
                 "scenarios within 10 %"], [_summary_row(c, s) for c, s in studies.items()]),
        "The other runs, PINN / true ISE per scenario (median / p95, share within 10 %), and the "
        "median ISE under mismatch with offset-free correction on / off:\n\n"
        + table(["case", "nominal, plain", "mismatch, offset-free", "mismatch, plain",
                 "mismatch ISE median, PINN: on / off", "true: on / off"],
                [_other_row(c, s) for c, s in studies.items()]),
        _notes(studies),
        "## Runs\n\n" + table(["case", "run", "predictor", "wall s", "compile s", "steps/s",
                               "not converged", "of them at an input bound"],
                              [row for c, s in studies.items() for row in _run_rows(c, s)]),
        "Study wall time: " + "; ".join(f"{c} {num(s['wall_s_total'] / 60, 2)} min"
                                        for c, s in studies.items()) + ". "
        + " ".join(machine(s, f"`{_study(c)}`") for c, s in studies.items()),
    )
