"""The guarded PINN-MPC: its decision rule, its settings' checks and a closed loop from a start
where the PINN is wrong."""

from __future__ import annotations

import numpy as np
import pytest

from pinn_jax import closed_loop
from pinn_jax.cli import setup


def test_guard_decision_fires_holds_for_the_hysteresis_and_returns():
    h = 2
    calm, used = h + 1, []
    for ratio in [0.5, 3.0, 0.5, 0.5, 0.5, 0.5, np.nan, 0.2]:
        use, calm = closed_loop.guard_decision(np.float64(ratio), np.int64(calm), h)
        used.append(bool(use))
    assert used == [False, True, True, True, False, False, True, True]


@pytest.mark.parametrize("override, key", [
    ("mpc.guard.tolerance=0.0", "mpc.guard.tolerance"),
    ("mpc.guard.tolerance=[0.01,0.02,0.03]", "mpc.guard.tolerance"),
    ("mpc.guard.fallback=rk4", "mpc.guard.fallback"),
    ("mpc.guard.hysteresis=-1", "mpc.guard.hysteresis"),
    ("mpc.guard.steps=21", "mpc.guard.steps"),
])
def test_bad_guard_settings_name_the_key(override, key):
    cfg = setup.compose_case("cstr", [override])
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        setup.experiment(cfg)


def test_guard_settings_from_config():
    exp = setup.experiment(setup.compose_case("cstr", ["mpc.guard.tolerance=[0.02,0.03]"]))
    assert exp.guard == closed_loop.GuardSettings(True, (0.02, 0.03), 0, "accurate", 3)
    np.testing.assert_allclose(closed_loop.guard_tolerance(exp.guard, exp.system),
                               [0.02 * 0.89, 0.03 * 120.0])


def test_mpc_cli_rejects_a_bad_guard_setting_and_writes_nothing(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "pinn_jax.mpc", "case=cstr",
                        "mpc.guard.fallback=euler", f"hydra.run.dir={out}"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert "mpc.guard.fallback='euler'" in p.stderr
    assert not out.exists()


@pytest.mark.slow
def test_guarded_loop_falls_back_where_the_pinn_is_wrong():
    exp = setup.experiment(setup.compose_case(
        "cstr", ["closed_loop.x0=[0.8,420.0]", "closed_loop.steps=8"]))
    res = exp.run(setup.controller(exp, "pinn"), progress=False)
    rec, s = res["records"], res["summary"]
    assert rec["guard_active"][0] and rec["guard_bound"][0] > 1.0
    assert s["guard_steps"] == 1 + exp.guard.hysteresis
    assert s["guard_bound_max"] == pytest.approx(float(np.max(rec["guard_bound"])))
    assert not np.any(rec["guard_active"][exp.guard.hysteresis + 1:])
    assert s["max_bound_violation"] <= 1e-9 and s["max_move_violation"] <= 1e-9
    assert s["guard"]["fallback"] == "accurate"


@pytest.mark.slow
def test_fast_true_model_from_an_igniting_start_runs_to_the_end():
    exp = setup.experiment(setup.compose_case(
        "cstr", ["model=true", "closed_loop.x0=[0.5,445.0]", "closed_loop.steps=3"]))
    res = exp.run(setup.controller(exp, "true"), progress=False)
    assert res["summary"]["predictor_failures"] >= 1
    assert res["summary"]["fallbacks"] >= res["summary"]["predictor_failures"]
    assert np.all(np.isfinite(res["records"]["x_plant"]))


@pytest.mark.slow
def test_the_differentiable_loop_runs_the_guard():
    # from a start where the PINN mispredicts the runaway: the guarded differentiable cost
    # is below the unguarded one, a guard that never fires leaves it bitwise, and its
    # gradient is finite
    import jax
    import jax.numpy as jnp

    from pinn_jax import scenarios

    exp = setup.experiment(setup.compose_case(
        "cstr", ["closed_loop.x0=[0.8,420.0]", "closed_loop.steps=4"]))
    model = setup.load_model(exp)
    plain = closed_loop.pinn_controller(model)
    never = exp.guard._replace(tolerance=(1e9,))
    ctrls = {"plain": plain, "guarded": setup.guarded(exp, plain, model),
             "never": plain._replace(guard=closed_loop.make_guard(model, exp.settings, never))}
    plant = closed_loop.true_integrator("rk4", 4 * exp.rk4_substeps)
    scen = scenarios.from_seeds(exp.system, exp.x0, exp.u_prev, exp.setpoint, [0])
    args = tuple(jnp.asarray(a) for a in (scen.x0, scen.u_prev, scen.setpoint, scen.noise))
    params = {"beta": jnp.asarray(exp.settings.beta)}
    costs = {k: scenarios.make_closed_loop_cost(exp.system, c.predictor, exp.settings,
                                                exp.tracked, plant, c.domain_fn, guard=c.guard)
             for k, c in ctrls.items()}
    v = {k: float(f(params, *args)) for k, f in costs.items()}
    assert v["never"] == v["plain"]
    assert v["guarded"] < 0.5 * v["plain"]
    g = jax.grad(costs["guarded"])(params, *args)
    assert np.all(np.isfinite(np.asarray(g["beta"])))
