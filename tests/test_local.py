"""The operating window: the windowed network, its centres and spread, the local training run,
its model files and its refusals."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import model, nets, training
from pinn_jax.cli import config

CSTR = pj.systems.get("cstr")
LOCAL = {"width": 6, "depth": 2, "centres": 5, "n_window": 4, "radius": (1.0, 2.0)}


def _windowed(seed=0):
    net = nets.make_module(2, 0, "plain", 8, 2, "tanh", jnp.float64, LOCAL)
    sc = nets.make_scaling(CSTR)
    params = nets.init_module(net, sc, jax.random.PRNGKey(seed))
    rng = np.random.default_rng(seed)
    params["window"] = {"centres": jnp.asarray(rng.uniform(-0.5, 0.5, (5, 4))),
                        "spread": jnp.asarray([0.1, 0.1, 0.2, 0.3])}
    return net, sc, params


def test_window_is_one_at_the_centres_zero_far_away_and_smooth_between():
    net, _, params = _windowed()
    c = params["window"]["centres"]
    z_c = jnp.concatenate([c, jnp.zeros((5, 1))], axis=1)
    w = lambda z: net.apply(params, z, method=nets.Windowed.weight)  # noqa: E731
    np.testing.assert_array_equal(w(z_c), 1.0)
    # along a ray from a centre: 1 within r0 spreads, 0 beyond r1, monotone and C1 between
    s = params["window"]["spread"]
    far = jnp.asarray([[5.0, 5.0, 5.0, 5.0, 0.0]])
    assert float(w(far)[0]) == 0.0
    direction = jnp.asarray([1.0, 0.0, 0.0, 0.0])
    r = jnp.linspace(0.0, 3.0, 301)
    z = jnp.concatenate([c[0] + r[:, None] * s * direction, jnp.zeros((301, 1))], axis=1)
    d_other = jnp.min(jnp.sum(((z[:, None, :4] - c[1:]) / s) ** 2, -1), -1)
    wz = np.asarray(w(z))
    alone = np.asarray(d_other) > 4.0  # no other centre within r1
    assert np.all(wz[(np.asarray(r) <= 1.0) & alone] == 1.0)
    assert np.all(wz[(np.asarray(r) >= 2.0) & alone] == 0.0)
    assert np.all(np.diff(wz[alone]) <= 1e-12)
    grad = jax.vmap(jax.grad(lambda zz: w(zz[None])[0]))(z)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_windowed_output_is_the_local_net_inside_the_global_net_outside():
    net, sc, params = _windowed()
    c = params["window"]["centres"]
    z_in = jnp.concatenate([c, jnp.full((5, 1), 0.3)], axis=1)
    z_out = jnp.asarray([[0.99, -0.99, 0.99, -0.99, 0.3]])
    local = nets.ResMLP(6, 2, 2, "tanh", jnp.float64)
    glob = nets.ResMLP(8, 2, 2, "tanh", jnp.float64)
    np.testing.assert_array_equal(
        net.apply(params, z_in), local.apply({"params": params["params"]["local_net"]}, z_in))
    np.testing.assert_array_equal(
        net.apply(params, z_out), glob.apply({"params": params["params"]["global_net"]}, z_out))
    # the hard initial condition holds for the blend
    x = jnp.asarray(CSTR.x_nominal)[None]
    u = jnp.asarray(CSTR.u_nominal)[None]
    np.testing.assert_array_equal(nets.apply_pinn(net, params, sc, x, u, jnp.zeros(1)), x)


def test_window_centres_are_farthest_points_of_the_bank_in_spread_units():
    sc = nets.make_scaling(CSTR)
    rng = np.random.default_rng(1)
    bx = rng.uniform(CSTR.x_lo, CSTR.x_hi, (200, 2))
    bu = rng.uniform(CSTR.u_lo, CSTR.u_hi, (200, 2))
    spread = training.window_spread(CSTR, sc, training.TrainSettings())
    s = training.SamplingSettings()
    np.testing.assert_allclose(spread[:2], 2 * s.operating_jitter * np.ones(2))
    np.testing.assert_allclose(
        spread[2:], 2 * s.operating_u_spread * np.asarray(CSTR.du_max) / (CSTR.u_hi - CSTR.u_lo))
    c = training.window_centres((bx, bu), sc, spread, 20)
    z = 2 * (np.concatenate([bx, bu], 1) - sc.in_lo[:-1]) / (sc.in_hi - sc.in_lo)[:-1] - 1
    assert c.shape == (20, 4)
    np.testing.assert_array_equal(c[0], z[0])
    # every centre is a bank point, each the farthest from those before it
    d = lambda a, b: np.sum(((a - b) / spread) ** 2, axis=-1)  # noqa: E731
    for k in range(1, 20):
        cover = np.min(d(z[:, None], c[None, :k]), axis=1)
        assert np.isclose(np.max(cover), np.min(d(c[k], c[:k])))
    assert training.window_centres((bx[:3], bu[:3]), sc, spread, 20).shape == (3, 4)


def test_local_run_settings():
    st = training.TrainSettings(local=training.LocalSettings(enabled=True, width=7, depth=2,
                                                             robust_scale=1.5,
                                                             gauss_newton_steps=9))
    loc = training.local_run_settings(st, 12.0)
    assert (loc.net.width, loc.net.depth) == (7, 2)
    assert loc.sampling.operating_fraction == st.local.operating_fraction
    assert loc.sampling.operating_level_fraction == st.local.operating_level_fraction
    assert loc.gauss_newton.robust_scale == 1.5 and loc.gauss_newton.steps == 9
    assert loc.gauss_newton.points == st.gauss_newton.points
    assert loc.time_budget_s == 12.0 and not loc.local.enabled
    assert loc.adam == st.adam and loc.stages == st.stages


TINY = training.TrainSettings(
    stages=("adam", "gauss_newton"), adam=training.AdamSettings(steps=20, warmup=5),
    gauss_newton=training.GaussNewtonSettings(steps=2, points=128),
    sampling=training.SamplingSettings(points=512, operating_trajectories=4, operating_steps=10),
    ntk=training.NTKSettings(every=10),
    local=training.LocalSettings(enabled=True, width=6, depth=2, centres=16,
                                 gauss_newton_steps=2))


@pytest.fixture(scope="module")
def windowed_run():
    return training.train(CSTR, TINY, progress=False, seed=3)


def test_windowed_training_saves_and_loads(windowed_run, tmp_path):
    res = windowed_run
    assert isinstance(res.net, nets.Windowed)
    assert res.info["local"]["centres"] == 16 and "gauss_newton_time_s" in res.info["local"]
    assert set(res.history["local"]) >= {"adam", "gauss_newton"}
    assert res.history["local"]["gauss_newton"]["loss"]
    path = str(tmp_path / "m")
    model.save_model(path, CSTR, res.net, res.params, res.scaling)
    m = model.load_pinn(path, system=CSTR)
    assert isinstance(m.net, nets.Windowed) and m.meta["net"]["local"]["centres"] == 16
    assert m.meta["n_params"] == sum(a.size for a in jax.tree_util.tree_leaves(res.params["params"]))
    x = jnp.asarray(np.random.default_rng(0).uniform(CSTR.x_lo, CSTR.x_hi, (8, 2)))
    u = jnp.broadcast_to(jnp.asarray(CSTR.u_nominal), (8, 2))
    np.testing.assert_array_equal(m.step(x, u), model.from_training(res, CSTR).step(x, u))
    # the window is 1 at the states and inputs of the local run's bank
    z = jnp.concatenate([res.params["window"]["centres"], jnp.zeros((16, 1))], axis=1)
    np.testing.assert_array_equal(res.net.apply(res.params, z, method=nets.Windowed.weight), 1.0)


@pytest.mark.slow  # two more training runs
def test_windowed_training_is_its_two_runs(windowed_run):
    res = windowed_run
    plain = dataclasses.replace(TINY, local=dataclasses.replace(TINY.local, enabled=False))
    glob = training.train(CSTR, plain, progress=False, seed=3)
    jax.tree_util.tree_map(np.testing.assert_array_equal, res.params["params"]["global_net"],
                           glob.params["params"])
    loc = training.train(CSTR, training.local_run_settings(TINY), progress=False, seed=3)
    jax.tree_util.tree_map(np.testing.assert_array_equal, res.params["params"]["local_net"],
                           loc.params["params"])


@pytest.mark.parametrize("override,key", [
    ("train.local.width=0", "train.local.width=0"),
    ("train.local.centres=-1", "train.local.centres=-1"),
    ("train.local.gauss_newton_steps=-2", "train.local.gauss_newton_steps=-2"),
    ("train.local.operating_fraction=0", "train.local.operating_fraction=0"),
    ("train.local.operating_fraction=1.5", "train.local.operating_fraction=1.5"),
    ("train.local.robust_scale=-1", "train.local.robust_scale=-1"),
    ("train.local.radius=[3,2]", "train.local.radius"),
    ("train.local.radius=[1]", "train.local.radius"),
    ("train.sampling.operating_jitter=0", "train.sampling.operating_jitter=0"),
])
def test_bad_local_settings_name_the_key(override, key):
    cfg = config.compose("train", ["case=cstr", "train.local.enabled=true", override])
    with pytest.raises(ValueError, match=key.replace("[", r"\[")):
        config.train_settings(cfg)


def test_a_budget_that_stops_the_local_run_leaves_the_global_network():
    st = dataclasses.replace(TINY, time_budget_s=1e-6)
    res = training.train(CSTR, st, progress=False)
    assert isinstance(res.net, nets.ResMLP)
    assert "time_budget_s" in res.info["local"]["skipped"]
    assert res.info["local"]["stopped"]["reason"] == "time_budget_s"


@pytest.mark.slow  # two training runs with calibration
def test_joint_training_trains_one_network_and_says_so(caplog):
    from pinn_jax import data

    rng = np.random.default_rng(0)
    x0 = rng.uniform(CSTR.x_lo, CSTR.x_hi, (6, 2))
    u = np.broadcast_to(CSTR.u_nominal, (6, 1, 2)).copy()
    tr = data.Transitions(x0, u, x0[:, None, :], np.ones((6, 1, 2), bool))
    st = dataclasses.replace(TINY, learn_params=("k0",), refine_params=False, polish_steps=0,
                             calibration="polish")
    res = training.train(CSTR, st, progress=False, data=tr)
    assert isinstance(res.net, nets.ResMLP)
    assert res.info["local"]["skipped"].startswith("plant data")
    assert "no local network" in caplog.text
    # retrained on the calibrated equations, the network has its local part
    res = training.train(CSTR, dataclasses.replace(st, calibration="retrain"), progress=False,
                         data=tr)
    assert isinstance(res.net, nets.Windowed) and "skipped" not in res.info["local"]
    assert set(res.info["calibration"]["params"]) == {"k0"}


def test_exports_carry_the_window_where_it_blends(tmp_path):
    casadi = pytest.importorskip("casadi")
    pytest.importorskip("onnxruntime")
    from pinn_jax import export, mpc

    net, sc, params = _windowed()
    path = str(tmp_path / "w")
    model.save_model(path, CSTR, net, params, sc)
    m = model.load_pinn(path, system=CSTR)
    c, s = np.asarray(params["window"]["centres"]), np.asarray(params["window"]["spread"])
    z = np.stack([c[0], c[1] + 1.5 * s * np.array([1.0, 0, 0, 0]), c[2] + 1.2 * s * np.array(
        [0, 1.0, 0.5, 0]), np.array([0.9, -0.9, 0.9, -0.9])])
    v = sc.in_lo[:-1] + (z + 1.0) * (sc.in_hi - sc.in_lo)[:-1] / 2.0
    X, U = v[:, :2], v[:, 2:]
    t = np.full(4, CSTR.dt)
    w = np.asarray(net.apply(params, nets.network_input(sc, jnp.asarray(X), jnp.asarray(U),
                                                        jnp.asarray(t)), method=nets.Windowed.weight))
    assert w[0] == 1.0 and 0.0 < w[1] < 1.0 and 0.0 < w[2] < 1.0 and w[3] == 0.0
    ref = np.asarray(m.predict(jnp.asarray(X), jnp.asarray(U), jnp.asarray(t)))
    mx = export.casadi_functions(m, graph="mx")["predict"]
    got = np.stack([np.asarray(mx(X[i], U[i], [t[i]])).ravel() for i in range(4)])
    np.testing.assert_allclose(got, ref, rtol=1e-13)
    np.testing.assert_allclose(export.run_onnx(export.onnx_model(m, "float64"), X, U, t), ref,
                               rtol=1e-13)
    F, A, B = (np.asarray(a) for a in mpc.node_jacobians(m.step, jnp.asarray(X), jnp.asarray(U)))
    gF, gJ = export.node_jacobians(m, 4, casadi_module=casadi)(X.T, U.T)
    gJ = np.asarray(gJ).reshape(2, 4, 4, order="F").transpose(2, 0, 1)
    np.testing.assert_allclose(np.asarray(gF).T, F, rtol=1e-13)
    np.testing.assert_allclose(gJ[:, :, :2], A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gJ[:, :, 2:], B, rtol=1e-9, atol=1e-12)
