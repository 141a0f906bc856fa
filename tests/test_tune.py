"""Gradient-based tuning (pinn_jax.tune, python -m pinn_jax.tune): the feasible
parametrisation, the Adam loop, the config checks and the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from pinn_jax import mpc, tune

ROOT = os.path.join(os.path.dirname(__file__), "..")
MODEL_DIR = os.path.join(ROOT, "pinn_jax", "models", "cstr")


def _settings(**kw):
    return mpc.MPCSettings(P=5, M=2, alpha=(1e4, 0.0), beta=(1.0, 2.0), u_lo=(0.0, 0.0),
                           u_hi=(1.0, 1.0), du_max=(0.1, 0.1), offset_free=True,
                           offset_filter=0.1, **kw)


def test_the_parametrisation_keeps_the_tunables_feasible_and_zeros_at_zero():
    init = tune.initial_values(_settings(), ["alpha", "beta", "offset_filter"])
    z = tune.encode(init)
    back = tune.decode(z, init)
    for k in init:
        np.testing.assert_allclose(np.asarray(back[k]), init[k], rtol=1e-12)
    # any coordinates give feasible values: positive weights, a gain in (0, 1), zeros kept
    far = {k: v + 40.0 * (-1) ** i for i, (k, v) in enumerate(z.items())}
    v = tune.decode(far, init)
    assert float(v["alpha"][1]) == 0.0 and float(v["alpha"][0]) > 0.0
    assert np.all(np.asarray(v["beta"]) > 0.0)
    assert 0.0 < float(v["offset_filter"]) <= 1.0
    s = tune.apply(_settings(), {"beta": [0.5, 0.25], "offset_filter": 0.3})
    assert s.beta == (0.5, 0.25) and s.offset_filter == 0.3 and s.alpha == (1e4, 0.0)


@pytest.mark.parametrize("names, match", [
    (["gamma"], "unknown tunable"),
    (["beta", "beta"], "named twice"),
    ([], "at least one"),
])
def test_bad_tunable_names_are_rejected(names, match):
    with pytest.raises(ValueError, match=match):
        tune.initial_values(_settings(), names)


def test_offset_filter_needs_offset_free_and_an_open_gain():
    with pytest.raises(ValueError, match="offset_free"):
        tune.initial_values(_settings()._replace(offset_free=False), ["offset_filter"])
    with pytest.raises(ValueError, match="offset_filter=1.0"):
        tune.initial_values(_settings()._replace(offset_filter=1.0), ["offset_filter"])


def test_adam_finds_the_minimum_of_a_known_cost_and_keeps_the_best_iterate():
    # cost minimal at beta = (0.5, 4.0) and a gain of 0.3, in the feasible coordinates
    init = tune.initial_values(_settings(), ["beta", "offset_filter"])

    def cost(v):
        return (jnp.sum(jnp.log(v["beta"] / jnp.array([0.5, 4.0])) ** 2)
                + (v["offset_filter"] - 0.3) ** 2)

    out = tune.optimise(cost, init, steps=300, lr=0.05, progress=False)
    costs = [h["cost"] for h in out["history"]]
    assert len(costs) == 301 and out["stopped"] is None
    assert costs[out["best"]] == min(costs) and min(costs) < 1e-6 < costs[0]
    np.testing.assert_allclose(out["tuned"]["beta"], [0.5, 4.0], rtol=1e-3)
    assert out["tuned"]["offset_filter"] == pytest.approx(0.3, abs=1e-3)
    assert out["compile_s"] > 0 and len(out["step_s"]) == 301


def test_a_non_finite_cost_stops_the_run_and_is_never_chosen():
    init = tune.initial_values(_settings(), ["beta"])

    def cost(v):  # finite for beta[0] > 0.9, NaN once the steps push it below
        b = v["beta"][0]
        return jnp.where(b > 0.9, (b - 0.5) ** 2, jnp.nan)

    out = tune.optimise(cost, init, steps=50, lr=0.05, progress=False)
    assert out["stopped"] is not None and "non-finite" in out["stopped"]
    assert np.isfinite(out["history"][out["best"]]["cost"])
    assert out["tuned"]["beta"][0] > 0.9


@pytest.mark.parametrize("steps, lr, match", [(0, 0.1, "tune.steps=0"), (3, 0.0, "tune.lr")])
def test_optimise_rejects_bad_steps_and_rates(steps, lr, match):
    with pytest.raises(ValueError, match=match):
        tune.optimise(lambda v: jnp.sum(v["beta"]), {"beta": np.ones(2)}, steps=steps, lr=lr,
                   progress=False)


@pytest.mark.parametrize("override, key", [
    ("tune.params=[beta,gamma]", "tune.params"),
    ("tune.steps=0", "tune.steps"),
    ("tune.steps=-3", "tune.steps"),
    ("tune.heldout.seed=10", "tune.heldout.seed"),
    ("tune.lr=-1", "tune.lr"),
    ("tune.train.n=0", "tune.train.n"),
    ("scenarios.plant=accurate", "scenarios.plant"),
    ("mpc.mode=rti", "mpc.mode"),
    ("tune.grad_dtype=float16", "tune.grad_dtype"),
])
def test_config_rejects_bad_tuning_input(override, key):
    from pinn_jax.cli import config

    cfg = config.compose("tune", ["case=cstr", override])
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        config.validate_tune(cfg)


def test_randomized_heldout_draws_must_differ_from_the_training_draws():
    from pinn_jax.cli import config

    cfg = config.compose("tune", ["case=cstr", "scenarios.randomize=true", "tune.heldout.seed=0"])
    with pytest.raises(ValueError, match=r"tune\.heldout\.seed"):
        config.validate_tune(cfg)
    config.validate_tune(config.compose("tune", ["case=cstr", "scenarios.randomize=true"]))


@pytest.mark.parametrize("override, key", [
    ("tune.params=[gamma]", "tune.params"),
    ("tune.steps=0", "tune.steps"),
    ("tune.heldout.seed=15", "tune.heldout.seed"),
])
def test_the_cli_exits_2_naming_the_key_and_leaves_no_run_dir(tmp_path, override, key):
    run = tmp_path / "bad"
    out = subprocess.run([sys.executable, "-m", "pinn_jax.tune", "case=cstr", override,
                          f"hydra.run.dir={run}"], cwd=ROOT, capture_output=True, text=True,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    assert key in out.stderr and not run.exists()


@pytest.mark.slow
def test_the_cli_tunes_and_reports_the_heldout_closed_loops(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "pinn_jax.tune", "case=cstr",
                          f"model_dir={MODEL_DIR}", "closed_loop.steps=12", "mpc.P=6", "mpc.M=2",
                          "tune.steps=2", "tune.train.n=2", "tune.heldout.n=2",
                          "tune.heldout.seed=2", f"hydra.run.dir={out}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=900,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert res.returncode == 0, res.stderr[-3000:]
    s = json.loads((out / "tune.json").read_text())
    assert s["params"] == ["beta", "offset_filter"] and len(s["train_cost"]) == 3
    assert s["initial"]["beta"] == [1.0, 1.0] and s["train"]["seeds"] == [0, 1]
    assert s["heldout"]["seeds"] == [2, 3]
    assert s["train_cost"][s["best_iterate"]] == min(s["train_cost"])
    for m in ("pinn", "true"):
        for when in ("before", "after"):
            h = s["heldout"][m][when]
            assert np.isfinite(h["cost_mean"]) and h["max_bound_violation"] <= 1e-9
            assert h["max_move_violation"] <= 1e-9
    # the tuned values reproduce in the mpc CLI's override syntax
    assert any(o.startswith("mpc.beta=[") for o in s["tuned_overrides"])
    assert (out / "fig_tune.png").stat().st_size > 10_000
    assert "pinn_after_u" in np.load(out / "tune.npz").files
