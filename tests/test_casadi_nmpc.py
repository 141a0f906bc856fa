"""The CasADi + IPOPT peer NMPC (optional dependency group ``peers``)."""

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, mpc
from pinn_jax.cli import config
from pinn_jax.cli import mpc as cli_mpc
from pinn_jax.cli.setup import mpc_settings

casadi = pytest.importorskip("casadi")
from pinn_jax import casadi_nmpc  # noqa: E402

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def _settings(system, **kw):
    cfg = config.compose("mpc", [f"case={system.name}"])
    return mpc_settings(system, cfg.mpc)._replace(**kw)


@pytest.mark.parametrize("system", [CSTR, DAE], ids=lambda s: s.name)
def test_casadi_model_matches_jax_model(system):
    f, g = casadi_nmpc.model_functions(system)
    p = {k: jnp.float64(v) for k, v in system.params.items()}
    rng = np.random.default_rng(1)
    for _ in range(25):
        x = rng.uniform(system.x_lo, system.x_hi)
        u = rng.uniform(system.u_lo, system.u_hi)
        xd, z = x[: system.n_diff], x[system.n_diff:]
        want = np.asarray(system.f(jnp.asarray(xd), jnp.asarray(z), jnp.asarray(u), p))
        got = np.asarray(f(xd, z, u)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-300)
        if system.is_dae:
            want_g = np.asarray(system.g(jnp.asarray(xd), jnp.asarray(z), jnp.asarray(u), p))
            np.testing.assert_allclose(np.asarray(g(xd, z, u)).ravel(), want_g, rtol=1e-10,
                                       atol=1e-12)
        else:
            assert g is None


@pytest.mark.parametrize("system,ref_value", [(CSTR, 0.30), (DAE, 0.30)], ids=["cstr", "dae"])
def test_peer_step_is_feasible_and_predicts_like_the_reference(system, ref_value):
    s = _settings(system)
    step = casadi_nmpc.make_step(system, s)
    x0, u_prev = closed_loop.initial_state(system, None, None)
    x_ref = x0.copy()
    x_ref[0] = ref_value
    out = step(x0, u_prev, x_ref, np.zeros(system.nx), np.tile(u_prev, (s.M, 1)))
    assert bool(out.converged)
    assert out.plan.shape == (s.M, system.nu) and out.x_pred.shape == (s.P, system.nx)
    b, m = mpc.feasibility(out.u, u_prev, system)
    assert b == 0.0 and m == 0.0
    # the collocation prediction of the returned plan agrees with the accurate integration,
    # and the peer's J is the objective of eq. 7 for that plan
    acc = lambda x, u: pj.reference.simulate(system, x, u, system.dt)  # noqa: E731
    Up = mpc.horizon_inputs(jnp.asarray(out.plan), s.P)
    xs = np.asarray(mpc.predict_horizon(acc, jnp.asarray(x0), Up))
    np.testing.assert_allclose(out.x_pred, xs, rtol=1e-3)
    du = np.diff(np.concatenate([u_prev[None], out.plan]), axis=0)
    J = float(np.sum(np.asarray(s.alpha) * (x_ref - xs) ** 2) + np.sum(np.asarray(s.beta) * du**2))
    assert abs(float(out.value) - J) <= 1e-2 * J
    # the move toward the setpoint is made: the input is not simply held
    assert np.max(np.abs(out.u - u_prev)) > 1e-3


@pytest.mark.parametrize("system,ref_value", [(CSTR, 0.30), (DAE, 0.30)], ids=["cstr", "dae"])
def test_ipopt_on_the_pinn_predicts_with_the_pinn_and_solves_like_the_pinn_mpc(system,
                                                                               ref_value):
    model = pj.load_pinn(f"models/{system.name}")
    s = _settings(system)
    step = casadi_nmpc.make_step(system, s, model=model)
    x0, u_prev = closed_loop.initial_state(system, None, None)
    x_ref = x0.copy()
    x_ref[0] = ref_value
    out = step(x0, u_prev, x_ref, np.zeros(system.nx), np.tile(u_prev, (s.M, 1)))
    assert bool(out.converged) and out.x_pred.shape == (s.P, system.nx)
    b, m = mpc.feasibility(out.u, u_prev, system)
    assert b == 0.0 and m == 0.0
    # the NLP's states are the PINN's own rollout of the returned plan (to IPOPT's tolerance)
    Up = mpc.horizon_inputs(jnp.asarray(out.plan), s.P)
    xs = np.asarray(mpc.predict_horizon(model.step, jnp.asarray(x0), Up))
    scale = system.x_hi - system.x_lo
    assert np.max(np.abs(out.x_pred - xs) / scale) <= 1e-6
    # and the plan is as good as pinn_jax's own PINN-MPC finds on the same PINN
    own = mpc.make_step(model.step, s)(jnp.asarray(x0), jnp.asarray(u_prev),
                                               jnp.asarray(x_ref), jnp.zeros(system.nx),
                                               jnp.tile(jnp.asarray(u_prev), (s.M, 1)))
    assert float(out.value) <= float(own.value) * (1 + 1e-3) + 1e-12


def test_peer_warm_start_and_reset():
    s = _settings(CSTR)
    step = casadi_nmpc.make_step(CSTR, s)
    x0, u_prev = closed_loop.initial_state(CSTR, None, None)
    x_ref = x0.copy()
    x_ref[0] = 0.30
    plan = np.tile(u_prev, (s.M, 1))
    first = step(x0, u_prev, x_ref, np.zeros(2), plan)
    x1 = np.asarray(pj.reference.simulate(CSTR, x0, first.u, CSTR.dt))
    warm = step(x1, first.u, x_ref, np.zeros(2), plan)  # from the stored solution, shifted
    step.reset()
    cold = step(x1, first.u, x_ref, np.zeros(2), plan)  # from the hold plan
    # measured: 4 IPOPT iterations warm against 9 cold, to the same solution
    assert int(warm.iters) <= int(cold.iters) - 3
    np.testing.assert_allclose(warm.u, cold.u, rtol=1e-6)
    step.reset()
    again = step(x0, u_prev, x_ref, np.zeros(2), plan)
    assert int(again.iters) == int(first.iters)
    np.testing.assert_array_equal(again.u, first.u)


def test_peer_closed_loop_runs_through_the_cli_config(tmp_path):
    cfg = config.compose("mpc", ["case=cstr", "model=casadi", "closed_loop.steps=6",
                                 "eval.figures=false"])
    res = cli_mpc.run_from_config(cfg, str(tmp_path), progress=False)
    s = res["summary"]
    assert s["predictor"].startswith("casadi")
    assert s["max_bound_violation"] == 0.0 and s["max_move_violation"] <= 1e-12
    assert s["fallbacks"] == 0 and s["iterations"]["median"] > 0
    assert (tmp_path / "summary.json").exists() and (tmp_path / "closed_loop.npz").exists()


def test_peer_bad_input_and_missing_dependency(monkeypatch):
    s = _settings(CSTR)
    with pytest.raises(ValueError, match="elements=0"):
        casadi_nmpc.make_step(CSTR, s, elements=0)
    import dataclasses

    bad = dataclasses.replace(CSTR, name="sorted", f=lambda x, z, u, p: jnp.sort(x * u))
    with pytest.raises(pj.symbolic.UnsupportedOperation, match="sort"):
        casadi_nmpc.model_functions(bad)
    why = casadi_nmpc.unavailable_reason(bad)
    assert "'sorted' cannot be expressed in CasADi" in why and "sort" in why and "\n" not in why
    assert casadi_nmpc.unavailable_reason(CSTR) is None
    with pytest.raises(pj.symbolic.UnsupportedOperation, match="sort"):
        closed_loop.casadi_controller(bad)
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "casadi":
            raise ImportError("No module named 'casadi'")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    assert not casadi_nmpc.available()
    with pytest.raises(ImportError, match=r"pip install -e \.\[peers\]"):
        casadi_nmpc.make_step(CSTR, s)
    with pytest.raises(ImportError, match="peers"):
        closed_loop.casadi_controller(CSTR)


def test_peer_meets_state_limits_and_survives_an_unsatisfiable_one():
    x0, u_prev = closed_loop.initial_state(CSTR, None, None)
    x_ref = np.array([0.22, 0.0])  # the unconstrained optimum runs above 404 K
    lim = dict(x_max=(np.inf, 400.0), x_scale=tuple(CSTR.x_hi - CSTR.x_lo))
    free = casadi_nmpc.make_step(CSTR, _settings(CSTR))(x0, u_prev, x_ref, np.zeros(2),
                                                       np.tile(u_prev, (6, 1)))
    assert float(np.max(free.x_pred[:, 1])) > 401.0
    out = casadi_nmpc.make_step(CSTR, _settings(CSTR, **lim))(x0, u_prev, x_ref, np.zeros(2),
                                                             np.tile(u_prev, (6, 1)))
    assert bool(out.converged)
    assert float(np.max(out.x_pred[:, 1])) <= 400.0 + 1e-5
    assert float(out.state_excess) <= 1e-5
    bad = casadi_nmpc.make_step(CSTR, _settings(CSTR, x_max=(np.inf, 300.0),
                                                x_scale=lim["x_scale"]))
    o = bad(x0, u_prev, x_ref, np.zeros(2), np.tile(u_prev, (6, 1)))
    assert bool(o.converged) and np.all(np.isfinite(o.plan))
    assert float(o.state_excess) > 50.0
    b, m = mpc.feasibility(o.u, u_prev, CSTR)
    assert b == 0.0 and m == 0.0
