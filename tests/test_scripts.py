import importlib.util
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _script(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "scripts", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow  # every controller of the demo compiled
def test_demo_runs_shipped_settings_and_the_other_offset_mode(tmp_path):
    demo = _script("demo")
    out = tmp_path / "demo"
    assert demo.main(["--cases", "electrochem", "--steps", "2", "--out", str(out),
                      "--no-progress"]) == 0
    res = json.loads((out / "demo.json").read_text())
    labels = [r["label"] for r in res["electrochem"]]
    assert labels[:4] == ["pinn", "pinn-plain", "true", "true-plain"]
    assert all(r["steps"] == 2 for r in res["electrochem"])
    by = {r["label"]: r for r in res["electrochem"]}
    assert by["pinn"]["mpc"]["offset_free"] and not by["pinn-plain"]["mpc"]["offset_free"]
    c = res["electrochem_comparison"]
    assert c["offset_free"] and c["other_mode"] == "plain"
    assert c["ise_ratio_pinn_vs_true"] == by["pinn"]["ise"] / by["true"]["ise"]
    assert (c["ise_ratio_other_mode_pinn_vs_true"]
            == by["pinn-plain"]["ise"] / by["true-plain"]["ise"])
    table = (out / "summary.md").read_text().splitlines()
    assert len(table) == 2 + len(labels)
    for name in ("fig_closed_loop_electrochem.png", "fig_solve_time_electrochem.png"):
        assert (out / name).stat().st_size > 0


def test_demo_reports_a_missing_model_directory(tmp_path, capsys):
    demo = _script("demo")
    assert demo.main(["--cases", "cstr", "--models", str(tmp_path / "none"), "--out",
                      str(tmp_path / "o"), "--no-progress"]) == 2
    assert "make train" in capsys.readouterr().err


@pytest.mark.slow
def test_stress_study_writes_its_record_and_table(tmp_path):
    import subprocess
    import sys

    script = os.path.join(ROOT, "scripts", "stress_study.py")
    out = tmp_path / "stress"
    p = subprocess.run([sys.executable, script, "--cases", "cstr",
                        "--starts", "1", "--steps", "2", "--random-n", "0", "--sections", "starts",
                        "coverage", "--out", str(out)],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    rec = json.loads((out / "stress.json").read_text())
    case = rec["cases"]["cstr"]
    assert set(case["starts"][0]) == {"x0", "unguarded", "guarded", "true"}
    assert 0.0 <= case["guard_share"] <= 1.0
    assert case["coverage"]["calibrated"] is True
    assert "| cstr |" in (out / "stress.md").read_text()
    bad = subprocess.run([sys.executable, script, "--starts", "0",
                          "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "--starts=0" in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_stress_report_shows_the_limited_and_multistart_runs():
    import sys

    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    from docs_results._stress import report

    batch = {"n": 2, "steps_total": 8, "guard_steps": 1, "guard_share": 0.125,
             "guard_bound_max": 1.5, "predictor_failures": 0, "max_bound_violation": 0.0,
             "max_move_violation": 0.0, "steps_per_s": 10.0}
    ratio = {"median": 1.0, "p95": 1.1, "max": 1.2}
    kinds = {"kinds": {"feed: k x 2": {"unguarded_over_true": ratio, "guarded_over_true": ratio,
                                       "guard_share": 0.0, "predictor_failures": 0,
                                       "max_violation": 0.0}}}
    case = {"randomized": batch,
            "randomized_limits": {**batch, "guard_steps": 0, "guard_share": 0.0,
                                  "limits": {"x_min": [None, 1.0], "x_max": None},
                                  "multistart": "on_bounds"},
            "disturbances": kinds, "disturbances_multistart": {**kinds, "multistart": "always"}}
    text = report({"config": {"starts": 1, "steps": 4, "seed": 0}, "cases": {"tank": case}})
    assert "| tank | none | 2 | 8 | 1 (12.50 %) |" in text
    assert "| tank | min [-, 1.0] | 2 | 8 | 0 (0.00 %) |" in text
    assert "| tank | feed: k x 2 | on_bounds |" in text
    assert "| tank | feed: k x 2 | always |" in text


def test_stress_sections_name_and_note_their_settings():
    from types import SimpleNamespace

    study = _script("stress_study")
    settings = SimpleNamespace(x_min=(-float("inf"), 1.0), x_max=(), multistart="always")
    out = study.named_sections({"scale": {"n": 1}, "coverage": {"n": 2}}, "_limits_multistart",
                               settings)
    assert set(out) == {"scale_limits_multistart", "coverage_limits_multistart"}
    assert out["scale_limits_multistart"] == {
        "n": 1, "limits": {"x_min": [None, 1.0], "x_max": None}, "multistart": "always"}
    plain = study.named_sections({"scale": {"n": 1}}, "", settings)
    assert plain == {"scale": {"n": 1}}
