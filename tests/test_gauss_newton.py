import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import training
from pinn_jax.cli import config
from tests.helpers import tiny_cfg, tiny_settings

CSTR = pj.systems.get("cstr")


def test_direction_solves_the_damped_normal_equations_in_both_spaces():
    rng = np.random.default_rng(0)
    for m, n in ((30, 12), (12, 30)):  # parameter space, then sample space
        J, r = rng.standard_normal((m, n)), rng.standard_normal(m)
        lam = 0.1
        mu = lam * np.sum(J**2) / n
        want = np.linalg.solve(J.T @ J + mu * np.eye(n), J.T @ r)
        got = np.asarray(training.gauss_newton_direction(jnp.asarray(J), jnp.asarray(r), lam))
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_float32_gram_preconditions_a_float64_solve_to_the_float64_step():
    rng = np.random.default_rng(1)
    for m, n in ((300, 40), (40, 300)):  # parameter space, then sample space
        # columns scaled over five decades: a Gram matrix whose float32 factor alone is poor
        J = rng.standard_normal((m, n)) * np.logspace(0, -5, n)
        r = rng.standard_normal(m)
        want = np.asarray(training.gauss_newton_direction(jnp.asarray(J), jnp.asarray(r), 1e-6))
        got = np.asarray(training.gauss_newton_direction(jnp.asarray(J), jnp.asarray(r), 1e-6,
                                                         jnp.float32, 16))
        host = training.host_direction(J, r, 1e-6, np.float32, 16)  # the same on the host
        one = np.asarray(training.gauss_newton_direction(jnp.asarray(J), jnp.asarray(r), 1e-6,
                                                         jnp.float32, 0))
        assert got.dtype == host.dtype == np.float64
        err0 = np.linalg.norm(one - want) / np.linalg.norm(want)
        for v in (got, host):
            err = np.linalg.norm(v - want) / np.linalg.norm(want)
            assert err < 1e-8 and err < 1e-3 * err0, (err, err0)


def test_the_stage_with_a_float32_gram_trains_and_its_keys_are_checked():
    base = {"adam.steps": 20, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 4, "gauss_newton.points": 64, "gauss_newton.gram": "float32"}
    h = training.train(CSTR, tiny_settings(**base), seed=0, progress=False).history
    assert h["gauss_newton"]["iter"] == [1, 2, 3, 4]
    assert h["gauss_newton"]["loss"][-1] < h["gauss_newton"]["loss"][0]
    for key, bad in (("gauss_newton.gram", "float16"), ("gauss_newton.cg_steps", -1)):
        with pytest.raises(ValueError, match=f"train.{key}={bad!r}"):
            config.validate_train(tiny_cfg(**{key: bad}))


def test_gauss_newton_stage_lowers_the_loss_far_below_adam_alone():
    base = {"adam.steps": 40, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 15, "gauss_newton.points": 64}
    res = training.train(CSTR, tiny_settings(**base), seed=0, progress=False)
    h = res.history["gauss_newton"]
    assert h["iter"] == list(range(1, 16)) and h["nonfinite_steps"] == 0
    # the stage's loss on its pools: 15 iterations cut the loss of the Adam parameters tenfold
    adam_only = training.train(CSTR, tiny_settings(**{**base, "stages": ["adam"]}), seed=0,
                               progress=False)
    assert adam_only.history["gauss_newton"]["iter"] == []
    assert h["loss"][-1] < 0.1 * h["loss"][0], h["loss"]
    assert res.info["gauss_newton_time_s"] > 0 and res.info["stages"] == ["adam", "gauss_newton"]
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(res.params),
                                                      jax.tree_util.tree_leaves(adam_only.params),
                                                      strict=True)]
    assert all(moved)


def test_a_nonfinite_trial_is_never_taken():
    """r(theta) = sqrt(theta) + 3 from theta = 1: the Gauss-Newton step (8) overshoots into
    theta < 0, where r is NaN; the line search takes the largest finite trial (1/8 of it), and
    with the full step as the only trial nothing is taken."""
    from pinn_jax.residuals import Batch

    def point_res(theta, x, u, t):
        return jnp.sqrt(theta[:1]) + 3.0

    b = Batch(jnp.zeros((1, 1)), jnp.zeros((1, 1)), jnp.zeros(1))
    theta, lam = jnp.ones(1), jnp.asarray(1e-12)
    out = training.gauss_newton_iteration(point_res, 6)(theta, b, lam)
    assert bool(out.nonfinite) and float(out.eta) == 0.125
    np.testing.assert_allclose(float(out.loss), 16.0)
    np.testing.assert_allclose(float(out.loss_new), 9.0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(theta + out.delta), [0.0], atol=1e-9)
    only_full = training.gauss_newton_iteration(point_res, 1)(theta, b, lam)
    assert bool(only_full.nonfinite) and not np.isfinite(float(only_full.loss_new))


def test_time_budget_and_target_error_stop_the_run():
    budget = tiny_settings(**{"adam.steps": 100_000, "time_budget_s": 1.0,
                              "validation.adam_every": 20, "validation.samples": 16})
    res = training.train(CSTR, budget, seed=0, progress=False)
    stop = res.info["stopped"]
    assert stop["reason"] == "time_budget_s" and stop["stage"] == "adam"
    assert 0 < stop["step"] < 100_000 and stop["time_s"] >= 1.0
    assert res.history["adam"]["step"][-1] == stop["step"]
    # the budget also skips the stages after the one it stopped
    later = dataclasses.replace(budget, stages=("adam", "gauss_newton"),
                                gauss_newton=dataclasses.replace(budget.gauss_newton, steps=5))
    assert training.train(CSTR, later, seed=0, progress=False).history["gauss_newton"]["iter"] == []
    target = tiny_settings(**{"adam.steps": 400, "target_error": 1e3,
                              "validation.adam_every": 20, "validation.samples": 16})
    res = training.train(CSTR, target, seed=0, progress=False)
    v = res.history["validation"]
    assert res.info["stopped"]["reason"] == "target_error" and v["step"] == [20]
    assert res.history["adam"]["step"][-1] == 20
    # the validation error: the worst state's median one-step error against the reference
    # integrator on a held-out set (another seed than the evaluation's)
    x, u, true = training.validation_set(CSTR, 16, target.validation.seed)
    pred = np.asarray(pj.model.from_training(res, CSTR, jnp.float32).step(x, u))
    want = np.max(np.median(np.abs(pred - true) / CSTR.accuracy_scale, axis=0))
    np.testing.assert_allclose(v["error"][0], want, rtol=1e-5)
    assert target.validation.seed != config.eval_settings(tiny_cfg()).seed


@pytest.mark.parametrize("key, value, words", [
    ("stages", ["adam", "sgd"], "unknown stage 'sgd'"),
    ("stages", ["adam", "adam"], "at most once"),
    ("time_budget_s", 0, "must be a finite number > 0"),
    ("time_budget_s", -5.0, "must be a finite number > 0"),
    ("target_error", 0.0, "must be a finite number > 0"),
    ("gauss_newton.points", 0, "must be > 0"),
])
def test_bad_stage_budget_or_target_is_rejected(key, value, words):
    with pytest.raises(ValueError, match=f"train.{key}") as err:
        config.train_run(tiny_cfg(**{key: value}))
    assert words in str(err.value)


def test_a_network_too_large_for_an_explicit_gram_is_rejected_or_goes_matrix_free():
    over = {"stages": ["adam", "gauss_newton"], "gauss_newton.steps": 5,
            "gauss_newton.max_params": 50}
    with pytest.raises(ValueError, match="train.gauss_newton.max_params=50.*138 parameters"):
        config.train_run(tiny_cfg(**over, **{"gauss_newton.linalg": "host"}))
    gs = config.train_run(tiny_cfg(**over)).train.gauss_newton  # auto: accepted
    assert training.resolved_linalg(gs, 138, 1.0) == "matrix_free"
    assert training.resolved_linalg(gs, 40, 2e3) == "matrix_free"  # Jacobian over 1 GiB
    assert training.resolved_linalg(gs, 40, 1.0) in ("host", "xla")
    for key, bad in (("gauss_newton.linalg", "cholesky"), ("gauss_newton.matrix_free_steps", 0),
                     ("gauss_newton.matrix_free_tol", -1.0),
                     ("gauss_newton.max_jacobian_mb", float("nan"))):
        with pytest.raises(ValueError, match=f"train.{key}="):
            config.validate_train(tiny_cfg(**{key: bad}))


def test_matrix_free_cg_solves_the_damped_system_and_hutchinson_is_exact_when_diagonal():
    rng = np.random.default_rng(3)
    J, r = rng.standard_normal((60, 20)), rng.standard_normal(60)
    mu = 0.05 * np.sum(J**2) / 20
    want = np.linalg.solve(J.T @ J + mu * np.eye(20), J.T @ r)
    Jj = jnp.asarray(J)
    got = training.damped_cg(lambda v: Jj.T @ (Jj @ v) + mu * v, Jj.T @ jnp.asarray(r), 50, 1e-12)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-8, atol=1e-10)
    part = training.damped_cg(lambda v: Jj.T @ (Jj @ v) + mu * v, Jj.T @ jnp.asarray(r), 3, 0.0)
    assert float(jnp.asarray(r) @ (Jj @ part)) > 0  # a truncated step still descends
    Q = np.linalg.qr(rng.standard_normal((60, 20)))[0] * np.logspace(0, 2, 20)  # J^T J diagonal
    est = training.frobenius_sq(lambda v: jnp.asarray(Q) @ v, 20, jnp.float64)
    np.testing.assert_allclose(float(est), np.sum(Q**2), rtol=1e-10)


def test_the_matrix_free_stage_trains_like_the_explicit_one():
    base = {"adam.steps": 20, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 8, "gauss_newton.points": 32}
    h = {la: training.train(CSTR, tiny_settings(**base, **{"gauss_newton.linalg": la}), seed=0,
                            progress=False).history["gauss_newton"]
         for la in ("host", "matrix_free")}
    assert h["matrix_free"]["linalg"] == "matrix_free" and h["host"]["linalg"] == "host"
    first, mf, ex = h["host"]["loss"][0], h["matrix_free"]["loss"][-1], h["host"]["loss"][-1]
    assert mf < 0.1 * first and mf < 10 * ex, (first, mf, ex)


def test_train_cli_rejects_an_unknown_stage_with_exit_2_and_writes_nothing(tmp_path):
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    run_dir, out = tmp_path / "run", tmp_path / "model"
    p = subprocess.run([sys.executable, "-m", "pinn_jax.train", "case=cstr",
                        "train.stages=[adam,newton]", f"out_dir={out}",
                        f"hydra.run.dir={run_dir}"], cwd=root,
                       env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2, p.stderr[-2000:]
    assert "train.stages" in p.stderr and "unknown stage 'newton'" in p.stderr
    assert not run_dir.exists() and not out.exists()


def test_residual_pool_moves_collocation_to_large_residuals():
    """Candidates with x > 0.9 have a residual 30x the others': RAR-D (p ~ e / mean(e) + 1)
    picks them at about (1 + 30 / m) / (1 + 1 / m) times their share, m the mean."""
    from pinn_jax.residuals import Batch

    def point_res(theta, x, u, t):
        return jnp.where(x[:1] > 0.9, 30.0, 1.0) * theta[:1]

    def draw(key):
        x = jax.random.uniform(key, (4000, 1))
        return Batch(x, jnp.zeros((4000, 1)), jnp.zeros(4000))

    chosen = training.residual_pool(point_res, draw, 400)(jax.random.PRNGKey(0), jnp.ones(1))
    share = float(np.mean(np.asarray(chosen.x[:, 0]) > 0.9))
    e_mean = 0.9 * 1.0 + 0.1 * 900.0  # the mean squared residual of the candidates
    want = 0.1 * (900 / e_mean + 1) / 2  # their probability mass, without replacement ~
    assert share > 0.3 and abs(share - want) < 0.1, (share, want)
    assert np.unique(np.asarray(chosen.x[:, 0])).size == 400  # no point twice


def test_the_gauss_newton_stage_runs_on_residual_chosen_pools():
    settings = tiny_settings(**{"adam.steps": 20, "precision": "float64",
                                "stages": ["adam", "gauss_newton"], "gauss_newton.steps": 4,
                                "gauss_newton.points": 32, "gauss_newton.rar_candidates": 128,
                                "gauss_newton.resample_every": 2})
    h = training.train(CSTR, settings, seed=0, progress=False).history["gauss_newton"]
    assert h["iter"] == [1, 2, 3, 4] and np.isfinite(h["loss"][-1]) and h["loss"][-1] < h["loss"][0]
    with pytest.raises(ValueError, match="train.gauss_newton.rar_candidates=16"):
        config.train_run(tiny_cfg(**{"gauss_newton.rar_candidates": 16,
                                     "gauss_newton.points": 32}))


def test_self_loop_points_follow_the_network_and_join_the_pool():
    from jax.flatten_util import ravel_pytree

    from pinn_jax import nets

    sc = nets.make_scaling(CSTR)
    net = training.make_net(CSTR, training.NetSettings(width=8, depth=2), jnp.float64)
    params = training.init_params(net, sc, jax.random.PRNGKey(0))
    theta, unravel = ravel_pytree(params)
    draw = training.self_loop_points(net, sc, CSTR, unravel, 40, 10, 3, jnp.float64)
    # a network that predicts no change stays at the nominal state: every point is there
    still = draw(jax.random.PRNGKey(1), jnp.zeros_like(theta))
    assert still.x.shape == (40, 2) and still.u.shape == (40, 2) and still.t.shape == (40,)
    np.testing.assert_allclose(still.x, np.broadcast_to(CSTR.x_nominal, (40, 2)))
    assert np.all((still.u >= CSTR.u_lo) & (still.u <= CSTR.u_hi))
    assert np.all((still.t >= 0) & (still.t <= CSTR.t_max))
    # a trained-looking (random) network moves away from it, and stays in the box
    moving = draw(jax.random.PRNGKey(1), theta)
    assert np.max(np.abs(np.asarray(moving.x) - CSTR.x_nominal)) > 1e-3
    assert np.all((moving.x >= CSTR.x_lo) & (moving.x <= CSTR.x_hi))
    base = {"adam.steps": 20, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 3, "gauss_newton.points": 64,
            "gauss_newton.self_loop_fraction": 0.5, "gauss_newton.self_loop_steps": 8}
    res = training.train(CSTR, tiny_settings(**base), seed=0, progress=False)
    assert res.history["gauss_newton"]["iter"] == [1, 2, 3]
    assert all(np.all(np.isfinite(a)) for a in jax.tree_util.tree_leaves(res.params))
    with pytest.raises(ValueError, match="self_loop_fraction=1.0"):
        config.validate_train(tiny_cfg(**{"gauss_newton.self_loop_fraction": 1.0}))


def test_extra_rows_join_the_residual_and_its_jacobian():
    """The data rows of an objective: the iteration's loss is the sum of squares of the point
    residuals (over sqrt(B)) and the extra rows, and its step solves the stacked system."""
    rng = np.random.default_rng(1)
    A, c = jnp.asarray(rng.standard_normal((2, 3))), jnp.asarray(rng.standard_normal(4))
    point = lambda th, x, u, t: jnp.stack([th @ jnp.ones(3) * x[0] - u[0], t * th[0]])  # noqa: E731
    extra = lambda th: jnp.concatenate([A @ th, c[:1] * th[1]])  # noqa: E731
    b = pj.residuals.Batch(jnp.ones((4, 1)), jnp.asarray(rng.standard_normal((4, 1))),
                           jnp.linspace(0.1, 1.0, 4))
    theta = jnp.asarray(rng.standard_normal(3))
    out = training.gauss_newton_iteration(point, 1, extra)(theta, b, jnp.asarray(1e-3))
    r_pts = jax.vmap(point, in_axes=(None, 0, 0, 0))(theta, b.x, b.u, b.t).reshape(-1) / 2.0
    want = float(jnp.sum(r_pts**2) + jnp.sum(extra(theta) ** 2))
    np.testing.assert_allclose(float(out.loss), want, rtol=1e-12)
    assert float(out.loss_new) < float(out.loss)


def test_host_direction_is_the_jitted_direction_and_nan_where_it_cannot_be_formed():
    rng = np.random.default_rng(3)
    for m, n in ((40, 15), (15, 40)):  # parameter space, then sample space
        J, r = rng.standard_normal((m, n)), rng.standard_normal(m)
        want = np.asarray(training.gauss_newton_direction(jnp.asarray(J), jnp.asarray(r), 1e-4))
        np.testing.assert_allclose(training.host_direction(J, r, 1e-4), want, rtol=1e-10,
                                   atol=1e-12)
    J[0, 0] = np.nan
    assert np.all(np.isnan(training.host_direction(J, r, 1e-4)))


def test_host_and_xla_linear_algebra_give_the_same_stage():
    base = {"adam.steps": 20, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 5, "gauss_newton.points": 64}
    runs = [training.train(CSTR, tiny_settings(**base, **{"gauss_newton.linalg": mode}), seed=0,
                           progress=False).history["gauss_newton"] for mode in ("host", "xla")]
    np.testing.assert_allclose(runs[0]["loss"], runs[1]["loss"], rtol=1e-9)
    assert runs[0]["damping"] == runs[1]["damping"]
    assert training.resolved_linalg(training.TrainSettings().gauss_newton) == (
        "host" if jax.default_backend() == "cpu" else "xla")
    with pytest.raises(ValueError,
                       match="train.gauss_newton.linalg='gpu'.*must be auto, host, xla or matrix_free"):
        config.validate_train(tiny_cfg(**{"gauss_newton.linalg": "gpu"}))


def test_point_weights_give_the_weighted_mean_loss_and_its_gauss_newton_step():
    """r_i(theta) = theta - c_i: with weights w the loss is sum w_i (theta - c_i)^2 / sum w, and
    one undamped Gauss-Newton step lands on the weighted mean of the c_i."""
    from pinn_jax.residuals import Batch

    c = jnp.asarray([0.0, 1.0, 4.0])
    w = jnp.asarray([1.0, 1.0, 0.5])

    def point_res(theta, x, u, t):
        return theta[:1] - x[:1]

    b = Batch(c[:, None], jnp.zeros((3, 1)), jnp.zeros(3))
    theta, lam = jnp.asarray([10.0]), jnp.asarray(1e-12)
    for linalg in ("xla", "host"):
        out = training.gauss_newton_iteration(point_res, 1, linalg=linalg)(theta, b, lam, w)
        np.testing.assert_allclose(float(out.loss), float(jnp.sum(w * (10.0 - c) ** 2) / 2.5))
        np.testing.assert_allclose(np.asarray(theta + out.delta), [3.0 / 2.5], rtol=1e-9)
        plain = training.gauss_newton_iteration(point_res, 1, linalg=linalg)(theta, b, lam)
        np.testing.assert_allclose(np.asarray(theta + plain.delta), [5.0 / 3.0], rtol=1e-9)


def test_box_weight_weighs_the_box_points_of_the_pool_and_is_checked():
    sampling = dataclasses.replace(tiny_settings().sampling, operating_fraction=0.5)
    bank = (np.tile(CSTR.x_nominal, (8, 1)), np.tile(CSTR.u_nominal, (8, 1)))
    sc = pj.nets.make_scaling(CSTR)
    b, near = training.sample_pool(jax.random.PRNGKey(0), CSTR, sc, 400, sampling, bank,
                                   jnp.float64, regions=True)
    plain = training.sample_pool(jax.random.PRNGKey(0), CSTR, sc, 400, sampling, bank, jnp.float64)
    assert all(np.array_equal(p, q) for p, q in zip(b, plain, strict=True))
    frac = float(sampling.operating_fraction)
    assert abs(float(np.mean(near)) - frac) < 0.1
    # near points sit within a few jitters of the bank state, box points anywhere
    d = np.abs(np.asarray(b.x) - CSTR.x_nominal) / (CSTR.x_hi - CSTR.x_lo)
    assert np.all(d[np.asarray(near)] < 0.2) and np.max(d[~np.asarray(near)]) > 0.3
    base = {"adam.steps": 20, "precision": "float64", "stages": ["adam", "gauss_newton"],
            "gauss_newton.steps": 3, "gauss_newton.points": 64}
    h = [training.train(CSTR, tiny_settings(**base, **{"gauss_newton.box_weight": bw}), seed=0,
                        progress=False).history["gauss_newton"]["loss"] for bw in (1.0, 0.01)]
    assert h[0] != h[1] and np.all(np.isfinite(h[1]))
    for bad, why in ((0.0, "must be a finite number > 0"), (float("nan"), "must be a finite")):
        with pytest.raises(ValueError, match=f"train.gauss_newton.box_weight={bad!r}.*{why}"):
            config.validate_train(tiny_cfg(**{"gauss_newton.box_weight": bad}))
    robust = training.train(CSTR, tiny_settings(**base, **{"gauss_newton.robust_scale": 1.0}),
                            seed=0, progress=False).history["gauss_newton"]["loss"]
    assert robust != h[0] and np.all(np.isfinite(robust))
    with pytest.raises(ValueError, match="train.gauss_newton.robust_scale=-1.0"):
        config.validate_train(tiny_cfg(**{"gauss_newton.robust_scale": -1.0}))
    with pytest.raises(ValueError, match="rar_candidates"):
        config.validate_train(tiny_cfg(**{"gauss_newton.box_weight": 0.5,
                                          "gauss_newton.rar_candidates": 4096}))


def test_the_damping_rule_follows_the_step_size_and_its_keys_are_checked():
    assert training.next_damping(1e-3, True, 1.0) == pytest.approx(1e-3 / 3.0)
    assert training.next_damping(1e-3, False, 0.0) == pytest.approx(1e-2)
    # the default grows the damping by 3 after a step of 1/8 or less; 1/4 and 1/2 keep it
    assert training.next_damping(1e-3, True, 0.25) == 1e-3
    assert training.next_damping(1e-3, True, 0.125) == pytest.approx(3e-3)
    assert training.next_damping(1e-3, True, 0.25, 0.25, 2.0) == pytest.approx(2e-3)
    assert training.next_damping(1e-3, True, 0.5, 0.25, 2.0) == 1e-3
    for key, bad, why in (("gauss_newton.short_step", 1.0, "must be in \\(0, 1\\)"),
                          ("gauss_newton.short_step", 0.0, "must be in \\(0, 1\\)"),
                          ("gauss_newton.short_growth", 0.5, "must be a finite number >= 1"),
                          ("sampling.bank_solver", "rk4", "must be an adaptive solver")):
        with pytest.raises(ValueError, match=f"train.{key}={bad!r}.*{why}"):
            config.validate_train(tiny_cfg(**{key: bad}))


def test_the_bank_integrates_with_the_solver_it_is_given():
    key = jax.random.PRNGKey(0)
    x5, u5 = training.operating_bank(CSTR, key, 2, 6, 2)
    x8, u8 = training.operating_bank(CSTR, key, 2, 6, 2, solver="dopri8")
    np.testing.assert_array_equal(u5, u8)
    scale = CSTR.x_hi - CSTR.x_lo
    assert np.max(np.abs(x5 - x8) / scale) < 1e-5 and not np.array_equal(x5, x8)
