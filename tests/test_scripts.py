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
