import importlib
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import evaluate, model, nets, training
from tests.helpers import tiny_settings

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    out = {}
    for name in ("cstr", "electrochem"):
        system = pj.systems.get(name)
        res = training.train(system, tiny_settings(name, **{"adam.steps": 10}), seed=0,
                             progress=False)
        d = str(tmp_path_factory.mktemp(name) / "model")
        model.save_model(d, system, res.net, res.params, res.scaling, config_yaml="a: 1\n",
                     metrics={"x": 1})
        out[name] = (d, res)
    return out


def test_save_load_roundtrip(saved):
    d, res = saved["cstr"]
    assert sorted(os.listdir(d)) == ["config.yaml", "metrics.json", "model.json", "params.msgpack"]
    m = pj.load_pinn(d)
    assert m.system is CSTR and m.dtype == jnp.float64
    direct = model.from_training(res, CSTR)
    x, u = jnp.asarray(CSTR.x_nominal), jnp.asarray(CSTR.u_nominal)
    np.testing.assert_allclose(m.predict(x, u, 0.6), direct.predict(x, u, 0.6), rtol=1e-12)
    m32 = pj.load_pinn(d, dtype=jnp.float32)
    assert m32.predict(x, u, 0.6).dtype == jnp.float32


def test_predict_broadcasts_and_rollout_chains(saved):
    m = pj.load_pinn(saved["electrochem"][0])
    x0 = jnp.asarray(DAE.x_nominal)
    us = jnp.full((5, 1), 300.0)
    out = m.predict(jnp.tile(x0, (3, 1)), jnp.array([300.0]), jnp.array([0.0, 250.0, 500.0]))
    assert out.shape == (3, 2)
    assert float(out[0, 0]) == DAE.x_nominal[0]  # hard initial condition
    xs = m.rollout(x0, us)
    assert xs.shape == (5, 2)
    x = x0
    for k in range(5):
        x = m.step(x, us[k])
        np.testing.assert_allclose(xs[k], x, rtol=1e-12)
    # batched rollouts
    assert m.rollout(jnp.tile(x0, (4, 1)), jnp.tile(us, (4, 1, 1))).shape == (4, 5, 2)
    # jit, vmap and grad
    g = jax.grad(lambda u: jnp.sum(m.rollout(x0, jnp.tile(u, (5, 1)))[:, 0]))(jnp.array([300.0]))
    assert np.all(np.isfinite(g))
    assert jax.jit(m.step)(x0, us[0]).shape == (2,)


def test_predict_and_rollout_shape_errors(saved):
    m = pj.load_pinn(saved["cstr"][0])
    with pytest.raises(ValueError, match=r"x0 must have shape \(\.\.\., 2\), got \(3,\)"):
        m.predict(jnp.zeros(3), jnp.zeros(2), 0.6)
    with pytest.raises(ValueError, match=r"u must have shape"):
        m.predict(jnp.zeros(2), jnp.zeros(1), 0.6)
    with pytest.raises(ValueError, match="do not broadcast"):
        m.predict(jnp.zeros((3, 2)), jnp.zeros((4, 2)), 0.6)
    with pytest.raises(ValueError, match=r"t must be finite and >= 0"):
        m.predict(jnp.zeros(2), jnp.zeros(2), -1.0)
    with pytest.raises(ValueError, match=r"us must have shape \(\.\.\., N, 2\)"):
        m.rollout(jnp.zeros(2), jnp.zeros(2))


def test_domain_checks(saved):
    m = pj.load_pinn(saved["cstr"][0])
    x, u = jnp.asarray(CSTR.x_nominal), jnp.asarray(CSTR.u_nominal)
    assert bool(m.in_domain(x, u))
    assert not bool(m.in_domain(x, jnp.array([19.2, 1.0])))
    assert float(m.domain_excess(x, jnp.array([19.2, 1.0]))) == pytest.approx(0.2)
    assert not bool(m.in_domain(jnp.array([0.3, 460.0]), u))


def test_load_errors(saved, tmp_path):
    with pytest.raises(model.ModelFileError, match="does not exist"):
        pj.load_pinn(str(tmp_path / "nothing"))
    d, res = saved["cstr"]
    with pytest.raises(model.ModelFileError, match="trained for system 'cstr', not 'electrochem'"):
        pj.load_pinn(d, system="electrochem")
    with pytest.raises(model.ModelFileError, match="width=8, expected 64"):
        pj.load_pinn(d, net={"width": 64})
    # partial directory
    part = tmp_path / "partial"
    part.mkdir()
    (part / "model.json").write_text(open(os.path.join(d, "model.json")).read())
    with pytest.raises(model.ModelFileError, match=r"incomplete: missing \['params.msgpack'\]"):
        pj.load_pinn(str(part))
    # corrupt files
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "model.json").write_text("{not json")
    (bad / "params.msgpack").write_bytes(b"\x00\x01")
    with pytest.raises(model.ModelFileError, match="model.json .* is corrupt"):
        pj.load_pinn(str(bad))
    (bad / "model.json").write_text(open(os.path.join(d, "model.json")).read())
    with pytest.raises(model.ModelFileError, match="params.msgpack .* corrupt"):
        pj.load_pinn(str(bad))
    # parameters of another network shape
    other = training.train(CSTR, tiny_settings(**{"adam.steps": 10, "net.width": 6}), seed=0,
                           progress=False)
    mixed = tmp_path / "mixed"
    model.save_model(str(mixed), CSTR, other.net, other.params, other.scaling)
    meta = json.loads((mixed / "model.json").read_text())
    meta["net"]["width"] = 8
    (mixed / "model.json").write_text(json.dumps(meta))
    with pytest.raises(model.ModelFileError, match=r"has shape \(.*6.*\), the network in model.json"):
        pj.load_pinn(str(mixed))


def test_save_is_atomic_on_failure(saved, tmp_path, monkeypatch):
    d, res = saved["cstr"]
    target = tmp_path / "model"
    model.save_model(str(target), CSTR, res.net, res.params, res.scaling, metrics={"run": 1})

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(model, "write_json", boom)
    with pytest.raises(OSError, match="disk full"):
        model.save_model(str(target), CSTR, res.net, res.params, res.scaling, metrics={"run": 2})
    # the previous model is intact and no temporary directory is left behind
    assert json.loads((target / "metrics.json").read_text()) == {"run": 1}
    assert pj.load_pinn(str(target)).system is CSTR
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []


def test_evaluate_cli_reports_a_bad_model_directory(tmp_path, capsys):
    from pinn_jax.cli import evaluate as evaluate_cli

    out = tmp_path / "eval"
    assert evaluate_cli.main([str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nowhere" in err and "does not exist" in err
    assert not out.exists()


def _user_plant_model(tmp_path, spec="tests.userplant:make", name="lags"):
    """An untrained model directory of the test plant whose model.json records ``spec``."""
    system = pj.systems.get("tests.userplant:make")
    sc = nets.make_scaling(system)
    net = nets.make_module(system.n_diff, system.n_alg, "plain", 4, 1, "tanh", jnp.float64)
    d = str(tmp_path / "user")
    model.save_model(d, system, net, nets.init_module(net, sc, jax.random.PRNGKey(0)), sc)
    path = os.path.join(d, "model.json")
    meta = json.loads(open(path).read())
    meta.update(system=name, system_spec=spec)
    open(path, "w").write(json.dumps(meta))
    return d, system


@pytest.fixture
def watched(monkeypatch):
    """Records every module import through importlib and every os.abort call."""
    seen = {"imports": [], "aborts": 0}
    real = importlib.import_module

    def import_module(name, *a, **k):
        seen["imports"].append(name)
        return real(name, *a, **k)

    def abort():
        seen["aborts"] += 1

    monkeypatch.setattr(importlib, "import_module", import_module)
    monkeypatch.setattr(os, "abort", abort)
    return seen


def test_a_model_naming_an_import_path_is_refused_without_an_opt_in(tmp_path, watched):
    d, system = _user_plant_model(tmp_path, spec="os:abort")
    watched["imports"].clear()
    with pytest.raises(model.ModelFileError, match=r"import path 'os:abort'.*system=.*"
                                                   r"trust_system_spec=True"):
        pj.load_pinn(d)
    assert watched == {"imports": [], "aborts": 0}
    # the caller's own system loads it, and still imports nothing the file names
    assert pj.load_pinn(d, system=system).system is system
    assert watched == {"imports": [], "aborts": 0}
    # a registered name in model.json is resolved by name, never by the recorded import path
    d_cstr, _ = _user_plant_model(tmp_path / "c", spec="os:abort", name="cstr")
    assert pj.load_pinn(d_cstr).system is CSTR
    assert watched["aborts"] == 0 and "os" not in watched["imports"]


def test_trust_system_spec_imports_the_recorded_path(tmp_path, watched):
    d, system = _user_plant_model(tmp_path)
    with pytest.raises(model.ModelFileError, match="import path 'tests.userplant:make'"):
        pj.load_pinn(d)
    assert pj.load_pinn(d, trust_system_spec=True).system is system
    assert pj.load_pinn(d, system="tests.userplant:make").system is system
    evil, _ = _user_plant_model(tmp_path / "e", spec="os:abort")
    with pytest.raises(model.ModelFileError, match="returned NoneType, not a pinn_jax System"):
        pj.load_pinn(evil, trust_system_spec=True)
    assert watched["aborts"] == 1  # trusted, the recorded function did run


def test_a_relative_models_path_falls_back_to_the_shipped_model(tmp_path, monkeypatch, saved):
    monkeypatch.chdir(tmp_path)
    if "cstr" not in model.shipped_models():
        pytest.skip("no shipped cstr model")
    assert model.find_model_dir("models/cstr") == os.path.join(model.SHIPPED_DIR, "cstr")
    with pytest.raises(model.ModelFileError, match="'models/nothing' does not exist, and "
                                                   "'nothing' is not a shipped model"):
        model.find_model_dir("models/nothing")
    with pytest.raises(model.ModelFileError,
                       match=r"'elsewhere/cstr' does not exist; tried .*elsewhere/cstr$"):
        model.find_model_dir("elsewhere/cstr")
    # a local directory of that name comes first
    local = tmp_path / "models" / "cstr"
    shutil.copytree(saved["cstr"][0], local)
    assert model.find_model_dir("models/cstr") == str(local)
    assert pj.load_pinn("models/cstr").path == str(local)


def test_error_units_name_the_scale_of_each_case():
    assert evaluate.error_units(DAE) == "absolute (y1 -, y2 V)"
    assert evaluate.error_units(CSTR).startswith("divided by error_scale CA 0.2645")


def test_in_blocks_pads_the_last_block_to_one_shape_and_drops_the_padding():
    shapes = []

    def fn(a, b):
        shapes.append((a.shape, b.shape))
        return a * 2.0 + b[:, :1]

    a = np.arange(23 * 2, dtype=np.float64).reshape(23, 2)
    b = np.arange(23 * 3, dtype=np.float64).reshape(23, 3)
    out = evaluate.in_blocks(fn, a, b, size=8)
    np.testing.assert_array_equal(out, a * 2.0 + b[:, :1])
    assert shapes == [((8, 2), (8, 3))] * 3  # 23 rows: blocks of 8, 8 and 7 padded to 8
    shapes.clear()
    np.testing.assert_array_equal(evaluate.in_blocks(fn, a[:5], b[:5], size=8), fn(a[:5], b[:5]))
    assert shapes[0] == ((5, 2), (5, 3))  # one short block: no padding
