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
