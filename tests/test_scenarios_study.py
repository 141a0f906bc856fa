"""scripts/scenarios_study.py: the reliability study (PINN- against true-model MPC over
randomized batched closed loops)."""

import importlib.util
import json
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _script():
    spec = importlib.util.spec_from_file_location(
        "scenarios_study", os.path.join(ROOT, "scripts", "scenarios_study.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


RUN_KEYS = {"steps_total", "wall_s", "compile_s", "steps_per_s", "bound_violation_max",
            "move_violation_max", "fallbacks_total", "not_converged_total", "ise",
            "offset_free", "param_spread", "params_drawn"}


def _check_study(res, mod):
    names = [r[0] for r in mod.run_names()]
    assert len(names) == 8 and set(res["runs"]) == set(names)
    for name, r in res["runs"].items():
        assert RUN_KEYS <= set(r), name
        assert r["offset_free"] == name.endswith("offsetfree")
        assert len(r["ise"]) == res["n"]
        assert r["bound_violation_max"] <= 1e-9 and r["move_violation_max"] <= 1e-9
    assert set(res["comparison"]) == {f"{p}-{o}" for p in mod.PLANTS for o, _ in mod.OFFSETS}
    for c in res["comparison"].values():
        assert {"ise_pinn", "ise_true", "ratio", "share_within_10pct", "worst"} <= set(c)
        assert {"median", "p95", "max"} <= set(c["ise_pinn"]) and {"median", "p95"} <= set(
            c["ratio"])
        assert 0.0 <= c["share_within_10pct"] <= 1.0
    assert set(res["offset_free_effect"]) == {f"{m}-{p}" for m in mod.MODELS for p in mod.PLANTS}
    t = res["totals"]
    assert t["steps_total"] == sum(r["steps_total"] for r in res["runs"].values())
    assert t["bound_violation_max"] <= 1e-9 and t["move_violation_max"] <= 1e-9


def _fake_study(mod, n=5):
    """A study.json as study_case writes it, from made-up runs (no closed loop)."""
    rng = np.random.default_rng(0)
    base = rng.uniform(1e-4, 1e-3, n)
    runs = {}
    for name, model, plant, of in mod.run_names():
        ise = base * (1.0 + (0.05 if model == "pinn" else 0.0)) * (3.0 if plant == "mismatch"
                                                                   else 1.0) * (1.0 if of else 1.5)
        spread = {k: (v if plant == "mismatch" else 0.0) for k, v in mod.MISMATCH["cstr"].items()}
        runs[name] = {"predictor": model, "n": n, "steps": 10, "steps_total": 10 * n,
                      "compile_s": 1.0, "wall_s": 2.0, "steps_per_s": 5.0 * n,
                      "bound_violation_max": 0.0, "move_violation_max": 1e-16,
                      "state_violation_max": 0.0, "fallbacks_total": 0, "not_converged_total": 1,
                      "iterations_median": 3.0, "ise": ise.tolist(), "fallbacks": [0] * n,
                      "not_converged": [0] * (n - 1) + [1], "offset_free": of,
                      "param_spread": spread, "domain_excess_per_scenario": [0.0] * n,
                      "disturbance_max_std_per_scenario": [1.0] * n,
                      "steps_at_input_bound": 2, "not_converged_at_input_bound": 1,
                      "params_drawn": {k: [1.0] * n for k in spread}, "run_wall_s": 3.0,
                      "dir": name}
    scen = {"x0": [[0.2, 390.0]] * n, "u0": [[15.0, 1.0]] * n,
            "setpoints": [[[0.25], [0.3], [0.2]]] * n, "segment_starts": [0, 3, 7],
            "tracked": [0], "tracked_names": ["CA"]}
    res = {"case": "cstr", "n": n, "steps": 10, "seed": 0, "quick": True, "segments": 3,
           "steady_samples": 64, "plant": "accurate", "mpc_mode": "converged",
           "true_integrator": "rk4", "rk4_substeps": 16, "mismatch": mod.MISMATCH["cstr"],
           "probe_steps_per_s": mod.PROBE["cstr"], "true_integrator_note": "rk4",
           "ratio_ok": mod.RATIO_OK, "scenarios": scen, "runs": runs}
    res["comparison"] = {f"{p}-{o}": mod.compare(runs[f"pinn-{p}-{o}"], runs[f"true-{p}-{o}"],
                                                 scen) for p in mod.PLANTS for o, _ in mod.OFFSETS}
    res["offset_free_effect"] = {
        f"{m}-{p}": {"ise_median_offsetfree": float(np.median(runs[f"{m}-{p}-offsetfree"]["ise"])),
                     "ise_median_plain": float(np.median(runs[f"{m}-{p}-plain"]["ise"])),
                     "ise_p95_offsetfree": 1.0, "ise_p95_plain": 1.0}
        for m in mod.MODELS for p in mod.PLANTS}
    res["totals"] = mod.totals(runs)
    res["wall_s_total"] = 24.0
    return res


def test_table_only_rebuilds_the_markdown_from_the_json(tmp_path):
    mod = _script()
    res = _fake_study(mod)
    _check_study(res, mod)
    c = res["comparison"]["nominal-offsetfree"]
    assert c["ratio"]["median"] == pytest.approx(1.05) and c["share_within_10pct"] == 1.0
    d = tmp_path / "scenarios_cstr"
    d.mkdir()
    (d / "study.json").write_text(json.dumps(res))
    assert mod.main(["--table-only", "--out", str(tmp_path)]) == 0
    md = (d / "study.md").read_text()
    for name in res["runs"]:
        assert f"| {name} |" in md
    assert "| nominal-offsetfree |" in md and "100 %" in md
    assert "| pinn-mismatch | " in md  # the offset-free effect, mismatch plant


@pytest.mark.slow
def test_quick_study_on_cstr(tmp_path):
    """The whole study on 4 scenarios of 12 steps (about 75 s: eight batched runs, four
    distinct compiled programs)."""
    import jax

    mod = _script()
    cache_dir = jax.config.jax_compilation_cache_dir
    assert mod.main(["--quick", "--cases", "cstr", "--out", str(tmp_path), "--no-progress",
                     "--models", os.path.join(ROOT, "pinn_jax", "models")]) == 0
    assert jax.config.jax_compilation_cache_dir == cache_dir  # the study's cache is gone
    d = tmp_path / "scenarios_cstr"
    res = json.loads((d / "study.json").read_text())
    assert res["case"] == "cstr" and res["quick"] and res["n"] == 4 and res["steps"] == 12
    _check_study(res, mod)
    assert res["totals"]["steps_total"] == 8 * 4 * 12
    assert (d / "study.md").stat().st_size > 0
    for name in res["runs"]:
        assert (d / name / "scenarios.json").is_file()
        assert (d / name / "fig_scenarios.png").stat().st_size > 0
    # the same draws in every run: the mismatch runs share their plant parameters
    p = res["runs"]["pinn-mismatch-offsetfree"]["params_drawn"]
    assert p == res["runs"]["true-mismatch-plain"]["params_drawn"]
    assert all(np.ptp(v) > 0 for v in p.values())
