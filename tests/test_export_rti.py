"""The real-time-iteration MPC step in CasADi and generated C: its moves equal
``mpc.mode=rti``'s on recorded closed-loop states and on problems that fire the multi-start,
the batched node Jacobians equal JAX's (ODE and DAE), and unsupported settings are refused."""

import json
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import closed_loop, export, mpc
from pinn_jax.cli import setup

casadi = pytest.importorskip("casadi")


@pytest.fixture(scope="module")
def case():
    exp = setup.experiment(setup.compose_case("cstr"))
    model = setup.load_model(exp, dtype=jnp.float64)
    s = exp.settings._replace(mode="rti", P=8, M=3)
    return exp, model, s


@pytest.fixture(scope="module")
def recorded(case):
    """(problem, StepOutput) of every step of a 24-step rti closed loop on the PINN (float64)."""
    exp, model, s = case
    base = closed_loop.pinn_controller(model)
    make, calls = export.recording(lambda st: mpc.make_step(base.predictor, st, base.domain_fn))
    exp.run(base._replace(make_step=make), s, seed=0, steps=24, progress=False)
    return calls


@pytest.fixture(scope="module")
def functions(case):
    _, model, s = case
    return export.rti_functions(model, s)


@pytest.fixture(scope="module")
def far(case):
    """(problem, StepOutput) after large setpoint changes (the warm plan at an input bound)."""
    exp, model, s = case
    step = mpc.make_step(model.step, s)
    x, up = jnp.asarray(exp.x0), jnp.asarray(exp.u_prev)
    out = []
    for ca_ref in (0.05, 0.2, 0.45, 0.6):
        ref, dist = jnp.asarray([ca_ref, 0.0]), jnp.zeros(2)
        first = step(x, up, ref, dist, jnp.tile(up, (s.M, 1)), None)
        prob = {"x": np.asarray(x), "u_prev": np.asarray(up), "x_ref": np.asarray(ref),
                "dist": np.asarray(dist), "U_warm": np.asarray(mpc.shift_plan(first.plan)),
                "X_warm": np.asarray(mpc.shift_plan(first.x_pred))}
        out.append((prob, step(*[jnp.asarray(prob[k]) for k in export.PROBLEM_FIELDS])))
    return out


def _call(fn, prob):
    return [np.asarray(v).ravel() for v in fn(*[np.ravel(prob[k]) for k in export.PROBLEM_FIELDS])]


def test_rti_step_equals_jax_on_recorded_states(recorded, functions):
    assert len(recorded) >= 20
    for prob, ref in recorded:
        u, plan, xs, value, iters = _call(functions["rti_step"], prob)
        assert np.max(np.abs(u - np.asarray(ref.u))) <= 1e-9
        assert np.max(np.abs(plan - np.asarray(ref.plan).ravel())) <= 1e-9
        assert int(iters[0]) == int(ref.iters)
        np.testing.assert_allclose(value[0], float(ref.value), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(xs, np.asarray(ref.x_pred).ravel(), rtol=1e-10)


def test_rti_step_equals_jax_where_the_multistart_fires(case, far, functions):
    exp, model, s = case
    single = mpc.make_step(model.step, s._replace(polish=1))
    fired = 0
    for prob, ref in far:
        alone = single(*[jnp.asarray(prob[k]) for k in export.PROBLEM_FIELDS])
        fired += int(ref.iters) > int(alone.iters)
        u, plan, _, _, iters = _call(functions["rti_step"], prob)
        assert np.max(np.abs(u - np.asarray(ref.u))) <= 1e-9
        assert np.max(np.abs(plan - np.asarray(ref.plan).ravel())) <= 1e-9
        assert int(iters[0]) == int(ref.iters)
    assert fired >= 1  # the other starts ran on at least one of these problems


def test_one_iteration_moves_as_the_jax_linearisation(case, recorded, functions):
    exp, model, s = case
    prob, _ = recorded[3]
    x, up = jnp.asarray(prob["x"]), jnp.asarray(prob["u_prev"])
    d = mpc.inputs_to_decision(jnp.asarray(prob["U_warm"]), up, jnp.asarray(s.u_lo),
                               jnp.asarray(s.u_hi), jnp.asarray(s.du_max))
    nodes = mpc.step_starts(x, jnp.asarray(prob["X_warm"]))
    lin = mpc.linearise(model.step, d, x, up, nodes, s)
    res = mpc.plan_residual(s, None, mpc.Problem(x, up, jnp.asarray(prob["x_ref"]),
                                                  jnp.asarray(prob["dist"])))
    r, jac = mpc.residual_jacobian(res, lin)
    d_ref = np.clip(np.asarray(d).ravel() + np.asarray(mpc.gn_step(
        d.ravel(), r, jac, jnp.asarray(s.rti_damping))), -1.0, 1.0)
    d_new, xs, moved = functions["rti_iteration"](
        np.asarray(d).ravel(), np.asarray(nodes).ravel(), prob["x"], prob["u_prev"],
        prob["x_ref"], prob["dist"])
    np.testing.assert_allclose(np.asarray(d_new).ravel(), d_ref, rtol=0, atol=1e-11)
    assert float(moved) == pytest.approx(np.max(np.abs(d_ref - np.asarray(d).ravel())), abs=1e-11)


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_batched_node_jacobians_equal_jax(name):
    model = pj.load_pinn(f"models/{name}")
    s, P = model.system, 5
    rng = np.random.default_rng(3)
    X = rng.uniform(s.x_lo, s.x_hi, (P, s.nx))
    U = rng.uniform(s.u_lo, s.u_hi, (P, s.nu))
    F, A, B = (np.asarray(a) for a in mpc.node_jacobians(model.step, jnp.asarray(X),
                                                          jnp.asarray(U)))
    got_F, got_J = export.node_jacobians(model, P)(X.T, U.T)
    got_J = np.asarray(got_J).reshape(s.nx, s.nx + s.nu, P, order="F").transpose(2, 0, 1)
    scale = np.abs(F).max(axis=0) + 1.0
    assert np.max(np.abs(np.asarray(got_F).T - F) / scale) <= 1e-12
    np.testing.assert_allclose(got_J[:, :, : s.nx], A, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(got_J[:, :, s.nx:], B, rtol=1e-9, atol=1e-10)


def test_generated_c_replays_recorded_states_as_jax(far, recorded, functions, tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    probs = [p for p, _ in recorded + far]
    refs = [o for _, o in recorded + far]
    res = export.replay_c(functions, probs, repeats=2, cc=cc, workdir=str(tmp_path))
    assert (tmp_path / "rti.c").is_file() and (tmp_path / "rti_harness.c").is_file()
    for i, ref in enumerate(refs):
        assert np.max(np.abs(res["u"][i] - np.asarray(ref.u))) <= 1e-9
        assert int(res["iterations"][i]) == int(ref.iters)
    assert res["seconds"].shape == (len(probs),) and np.all(res["seconds"] > 0)


@pytest.mark.parametrize("change, key", [({"trust_region": 1.0}, "mpc.trust_region=1.0"),
                                         ({"polish": 5}, "mpc.polish=5")])
def test_unsupported_settings_are_refused_by_name(case, change, key):
    _, model, s = case
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        export.rti_functions(model, s._replace(**change))


def test_cli_writes_the_rti_step_and_refuses_an_unknown_case(tmp_path, capsys):
    from pinn_jax.cli import export as cli_export

    out = tmp_path / "rti"
    assert cli_export.main(["models/cstr", "--format", "rti", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["model.json", "rti.c", "rti.h",
                                                      "rti_harness.c"]
    meta = json.loads((out / "model.json").read_text())
    assert meta["mpc_settings"]["mode"] == "rti" and set(meta["functions"]) == set(
        export.RTI_FUNCTIONS)
    bad = tmp_path / "bad"
    assert cli_export.main(["models/cstr", "--format", "rti", "--out", str(bad),
                            "--case", "no_such_case"]) == 2
    assert "no_such_case" in capsys.readouterr().err and not bad.exists()
    with pytest.raises(ValueError, match="settings"):
        export.export(pj.load_pinn("models/cstr"), "rti", str(tmp_path / "x"))
