"""The PINN outside JAX: CasADi functions, generated C and ONNX agree with the JAX predictor;
the command line refuses bad input with exit code 2 and writes nothing."""

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import export, nets
from pinn_jax.cli import export as cli_export
from pinn_jax.cli import setup
from pinn_jax.symbolic import UnsupportedOperation

casadi = pytest.importorskip("casadi")


def _box(system, n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(system.x_lo, system.x_hi, (n, system.nx))
    u = rng.uniform(system.u_lo, system.u_hi, (n, system.nu))
    return x, u, rng.uniform(0.0, system.dt, n)


@pytest.fixture(scope="module")
def cstr():
    return pj.load_pinn("models/cstr")


@pytest.fixture(scope="module")
def cstr_functions(cstr):
    return export.casadi_functions(cstr)


def test_casadi_step_predict_and_jacobian_match_jax(cstr, cstr_functions):
    s = cstr.system
    x, u, t = _box(s, 500)
    step = np.asarray(jax.vmap(cstr.step)(x, u))
    scale = s.x_hi - s.x_lo
    got = export.evaluate_map(cstr_functions["step"], x, u)
    assert np.max(np.abs(got - step) / scale) <= 1e-12
    pred = np.asarray(jax.vmap(cstr.predict)(x, u, t))
    got = export.evaluate_map(cstr_functions["predict"], x, u, t[:, None])
    assert np.max(np.abs(got - pred) / scale) <= 1e-12
    y, jx, ju = cstr_functions["step_jacobian"](x[0], u[0])
    ref_x, ref_u = jax.jacfwd(cstr.step, argnums=(0, 1))(jnp.asarray(x[0]), jnp.asarray(u[0]))
    np.testing.assert_allclose(np.asarray(jx), np.asarray(ref_x), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ju), np.asarray(ref_u), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(y).ravel(), step[0], rtol=1e-13)


def test_casadi_and_c_exports_reload_and_agree(cstr, tmp_path):
    s = cstr.system
    x, u, _ = _box(s, 300, seed=1)
    ref = np.asarray(jax.vmap(cstr.step)(x, u))
    d = export.export(cstr, "casadi", str(tmp_path / "casadi"))
    meta = json.loads(open(os.path.join(d, "model.json")).read())
    assert meta["state_names"] == list(s.state_names) and meta["dt"] == s.dt
    assert meta["trained_box"]["x_lo"] == list(cstr.scaling.in_lo[: s.n_diff])
    loaded = casadi.Function.load(os.path.join(d, "step.casadi"))
    assert np.max(np.abs(export.evaluate_map(loaded, x, u) - ref)) <= 1e-12 * np.max(np.abs(ref))
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    d = export.export(cstr, "c", str(tmp_path / "c"))
    lib = os.path.join(d, "libstep.so")
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", lib, os.path.join(d, "cstr_pinn.c")],
                   check=True)
    compiled = casadi.external("step", lib)
    assert np.max(np.abs(export.evaluate_map(compiled, x, u) - ref)) <= 1e-12 * np.max(np.abs(ref))
    jac = casadi.external("step_jacobian", lib)
    assert jac.n_out() == 3 and np.asarray(jac(x[0], u[0])[1]).shape == (s.nx, s.nx)


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_onnx_predict_matches_jax_in_both_precisions(name):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    model = pj.load_pinn(f"models/{name}")
    m32 = pj.load_pinn(f"models/{name}", dtype=jnp.float32)
    s = model.system
    x, u, t = _box(s, 2000, seed=2)
    scale = s.x_hi - s.x_lo
    ref = np.asarray(jax.vmap(model.predict)(x, u, t))
    got = export.run_onnx(export.onnx_model(model, "float64"), x, u, t)
    assert np.max(np.abs(got - ref) / scale) <= 1e-12
    # float32: as close to the float64 predictor as JAX's own float32 predictor is
    got = export.run_onnx(export.onnx_model(model), x, u, t)
    own = np.asarray(jax.vmap(m32.predict)(x.astype(np.float32), u.astype(np.float32),
                                           t.astype(np.float32)))
    err, own_err = np.max(np.abs(got - ref) / scale), np.max(np.abs(own - ref) / scale)
    assert err <= 2.0 * own_err + 1e-7, (err, own_err)


def test_traced_sx_graph_agrees_with_the_matrix_graph_on_a_dae():
    model = pj.load_pinn("models/electrochem")
    s = model.system
    x, u, t = _box(s, 200, seed=3)
    sx, mx = (export.casadi_functions(model, graph) for graph in ("sx", "mx"))
    assert sx["predict"].is_a("SXFunction") and mx["predict"].is_a("MXFunction")
    ref = np.asarray(jax.vmap(model.predict)(x, u, t))
    for f in (sx, mx):
        got = export.evaluate_map(f["predict"], x, u, t[:, None])
        assert np.max(np.abs(got - ref) / (s.x_hi - s.x_lo)) <= 1e-12
    with pytest.raises(ValueError, match="graph"):
        export.casadi_functions(model, "xla")


def test_an_operation_without_a_casadi_rule_names_the_primitive(cstr):
    class Sorting:
        system = cstr.system

        def predict(self, x, u, t):
            return jnp.sort(cstr.predict(x, u, t))

    with pytest.raises(UnsupportedOperation, match="sort"):
        export.casadi_functions(Sorting())


def test_onnx_refuses_an_ansatz_it_cannot_express():
    pytest.importorskip("onnx")
    system = pj.systems.get("cstr")
    sc = nets.make_scaling(system, ansatz="exponential")
    net = nets.make_module(2, 0, "exponential", 4, 1, "tanh", jnp.float64)
    m = pj.model.PINNModel(system, net, nets.init_module(net, sc, jax.random.PRNGKey(0)), sc)
    with pytest.raises(ValueError, match="exponential"):
        export.onnx_model(m)


def test_cli_writes_and_refuses_bad_input_without_writing(tmp_path, capsys):
    out = tmp_path / "onnx"
    pytest.importorskip("onnx")
    assert cli_export.main(["models/cstr", "--format", "onnx", "--out", str(out)]) == 0
    before = sorted(os.listdir(out))
    assert before == ["model.json", "predict.onnx"]
    stamp = os.path.getmtime(out / "predict.onnx")
    assert cli_export.main(["models/cstr", "--format", "onnx", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert sorted(os.listdir(out)) == before and os.path.getmtime(out / "predict.onnx") == stamp
    assert cli_export.main([str(tmp_path), "--format", "casadi", "--out",
                            str(tmp_path / "x")]) == 2
    assert "model directory" in capsys.readouterr().err and not (tmp_path / "x").exists()
    with pytest.raises(SystemExit) as exc:
        cli_export.main(["models/cstr", "--format", "xml", "--out", str(tmp_path / "y")])
    assert exc.value.code == 2 and not (tmp_path / "y").exists()
    r = subprocess.run([sys.executable, "-m", "pinn_jax.export", "--help"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and "--format" in r.stdout


def test_a_user_plant_exports_in_every_format(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), "examples", "fourtank"))
    import fourtank

    model = pj.load_pinn("models/fourtank", system=fourtank.make())
    s = model.system
    x, u, t = _box(s, 400, seed=4)
    ref = np.asarray(jax.vmap(model.predict)(x, u, t))
    formats = [f for f in export.FORMATS if f != "onnx" or _has("onnx", "onnxruntime")]
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    settings = setup.experiment(setup.compose_case(
        "fourtank", config_dir=os.path.join(here, "examples", "fourtank"))).settings
    for fmt in formats:
        d = export.export(model, fmt, str(tmp_path / fmt), settings=settings)
        meta = json.loads(open(os.path.join(d, "model.json")).read())
        assert meta["system_spec"] == "fourtank:make" and meta["input_names"] == ["v1", "v2"]
    f = casadi.Function.load(str(tmp_path / "casadi" / "predict.casadi"))
    assert np.max(np.abs(export.evaluate_map(f, x, u, t[:, None]) - ref)) <= 1e-12 * 20.0
    if "onnx" in formats:
        import onnx

        got = export.run_onnx(onnx.load(str(tmp_path / "onnx" / "predict.onnx")), x, u, t)
        assert np.max(np.abs(got - ref)) <= 1e-4


def _has(*names):
    import importlib.util

    return all(importlib.util.find_spec(n) is not None for n in names)
