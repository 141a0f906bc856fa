"""examples/do_mpc: do-mpc on the exported CSTR PINN runs the project's closed loop and tracks
like pinn_jax's own PINN-MPC on the same schedule, plant and noise."""

import os
import sys

import pytest

pytest.importorskip("do_mpc")
pytest.importorskip("casadi")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow  # two closed loops, one of them in do-mpc
def test_do_mpc_on_the_exported_pinn_tracks_like_the_pinn_mpc(monkeypatch):
    monkeypatch.syspath_prepend(os.path.join(ROOT, "examples", "do_mpc"))
    sys.modules.pop("cstr_pinn", None)
    import cstr_pinn

    out = cstr_pinn.compare(steps=16, seed=0)
    do, own = out["do-mpc"], out["pinn_jax"]
    assert do["not_converged"] == 0 and do["fallbacks"] == 0
    # steps 10-15 follow the setpoint change 0.265 -> 0.30: both controllers must move
    assert own["ise"] > 0 and abs(do["ise"] - own["ise"]) <= 0.05 * own["ise"], out
