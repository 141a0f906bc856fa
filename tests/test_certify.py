"""Error bounds from the physics residual (pinn_jax.certify) and their calibration."""

from __future__ import annotations

import json
import os
import shutil
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import certify
from pinn_jax.model import ModelFileError, record_bound


def _linear_system(a: float = 2.0) -> pj.System:
    return pj.System(name="decay", state_names=("x",), state_units=("-",), input_names=("u",),
                     input_units=("-",), n_diff=1, f=lambda x, z, u, p: -p["a"] * x + u,
                     g=None, params={"a": a}, x_lo=(-1.0,), x_hi=(1.0,), u_lo=(-1.0,),
                     u_hi=(1.0,), du_max=(0.5,), dt=0.5, t_max=0.5, x_nominal=(0.0,),
                     u_nominal=(0.0,), noise_std=(0.0,))


def _fake_model(system: pj.System, eps: float):
    """The exact solution of dx/dt = -a x + u plus the error eps * t (residual eps + a eps t > 0)."""
    a = system.params["a"]

    def predict(x0, u, t):
        t = jnp.asarray(t)
        xe = x0 * jnp.exp(-a * t)[..., None] + (u / a) * (1 - jnp.exp(-a * t))[..., None]
        return xe + eps * t[..., None]

    def step(x, u):
        return predict(x, u, system.dt)

    def rollout(x0, us):
        def body(x, u):
            xn = step(x, u)
            return xn, xn
        return jax.lax.scan(body, x0, us)[1]

    return types.SimpleNamespace(system=system, predict=predict, step=step, rollout=rollout)


def test_linearised_bound_is_exact_for_a_sign_definite_residual_on_a_linear_plant():
    system = _linear_system()
    eps = 1e-3
    model = _fake_model(system, eps)
    b = certify.local_bound(model, jnp.array([0.3]), jnp.array([0.2]), 0.5,
                            certify.BoundSettings(points=64))
    np.testing.assert_allclose(np.asarray(b), [eps * 0.5], rtol=1e-3)
    # the comparison system is the same on a scalar plant
    bc = certify.local_bound(model, jnp.array([0.3]), jnp.array([0.2]), 0.5,
                             certify.BoundSettings(points=64, method="comparison"))
    np.testing.assert_allclose(np.asarray(bc), np.asarray(b), rtol=1e-4)


def test_horizon_bound_carries_the_error_by_the_plant_transition():
    system = _linear_system()
    eps = 1e-3
    model = _fake_model(system, eps)
    us = jnp.full((5, 1), 0.1)
    B = np.asarray(certify.horizon_bound(model, jnp.array([0.0]), us,
                                         certify.BoundSettings(points=64)))
    # the true rollout error: e_{n+1} = exp(-a dt) e_n + eps dt
    e, want = 0.0, []
    for _ in range(5):
        e = np.exp(-2.0 * 0.5) * e + eps * 0.5
        want.append(e)
    np.testing.assert_allclose(B[:, 0], want, rtol=1e-3)


def test_expm_matches_scipy():
    A = jnp.array([[-30.0, 5.0], [40.0, -2.0]]) * 0.1
    np.testing.assert_allclose(np.asarray(certify.expm(A)),
                               np.asarray(jax.scipy.linalg.expm(A)), rtol=1e-9, atol=1e-12)


def test_conformal_factor_and_scores():
    s = np.arange(1, 100, dtype=float)  # 99 scores
    assert certify.conformal_factor(s, 0.1) == 90.0  # ceil(100 * 0.9) = 90th smallest
    assert certify.conformal_factor(s[:5], 0.01) == float("inf")
    sc = certify.scores(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([[2.0, 0.0], [1.0, 0.0]]))
    assert sc[0] == 0.5 and np.isinf(sc[1])


def test_validate_names_the_bad_setting():
    with pytest.raises(ValueError, match="points"):
        certify.validate(certify.BoundSettings(points=0))
    with pytest.raises(ValueError, match="method"):
        certify.validate(certify.BoundSettings(method="magic"))
    with pytest.raises(ValueError, match="factor"):
        certify.validate(certify.BoundSettings(factor=-1.0))


@pytest.mark.parametrize("case", ["cstr", pytest.param("electrochem", marks=pytest.mark.slow)])
def test_shipped_model_bounds_cover_the_true_error_near_operation(case):
    model = pj.load_pinn(f"models/{case}")
    s = model.system
    x0, u0 = np.asarray(s.x_nominal), np.asarray(s.u_nominal)
    u1 = np.clip(u0 + 0.5 * s.du_max, s.u_lo, s.u_hi)
    b = np.asarray(model.error_bound(x0, u1, s.dt))
    assert b.shape == (s.nx,) and np.all(b > 0)
    err = np.abs(np.asarray(model.step(x0, u1)) - np.asarray(pj.reference.simulate(s, x0, u1, s.dt)))
    assert np.all(err <= b)
    assert np.asarray(model.error_bound(np.tile(x0, (3, 1)), u1, s.dt)).shape == (3, s.nx)
    us = np.tile(u1, (6, 1))
    B = np.asarray(model.rollout_bound(x0, us))
    assert B.shape == (6, s.nx)
    true = np.asarray(pj.reference.rollout(s, x0, us))
    assert np.all(np.abs(np.asarray(model.rollout(x0, us)) - true) <= B)
    raw = np.asarray(model.error_bound(x0, u1, s.dt, calibrated=False))
    np.testing.assert_allclose(b[: s.n_diff], model.bound_settings.factor * raw[: s.n_diff])


def test_record_bound_round_trips_and_rejects_a_bad_factor(tmp_path):
    src = pj.model.find_model_dir("models/cstr")
    dst = tmp_path / "cstr"
    shutil.copytree(src, dst)
    rec = certify.record(2.5, 0.01, {"box": {"n": 10, "factor": 2.5}}, 7,
                         certify.BoundSettings(points=4))
    record_bound(str(dst), rec)
    m = pj.load_pinn(str(dst))
    assert m.bound_settings == certify.BoundSettings(4, "linearised", 2.5)
    before = (dst / "model.json").read_text()
    with pytest.raises(ModelFileError, match="factor"):
        record_bound(str(dst), {"factor": float("nan")})
    assert (dst / "model.json").read_text() == before
    assert json.loads(before)["bound"]["seed"] == 7
    assert os.path.exists(dst / "params.msgpack")


def test_a_corrupt_bound_record_fails_at_load_and_a_negative_time_is_refused(tmp_path):
    dst = tmp_path / "cstr"
    shutil.copytree(pj.model.find_model_dir("models/cstr"), dst)
    meta = json.loads((dst / "model.json").read_text())
    meta["bound"]["method"] = "guess"
    (dst / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="method='guess'"):
        pj.load_pinn(str(dst))
    model = pj.load_pinn("models/cstr")
    with pytest.raises(ValueError, match="t must be finite and >= 0"):
        model.error_bound(model.system.x_nominal, model.system.u_nominal, -0.1)
