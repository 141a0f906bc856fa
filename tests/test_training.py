import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import model, training
from tests.helpers import tiny_cfg, tiny_settings

CSTR = pj.systems.get("cstr")
DAE = pj.systems.get("electrochem")


def test_random_input_sequences_respect_bounds_and_moves():
    us = np.asarray(training.random_input_sequences(CSTR, jax.random.PRNGKey(0), 5, 30, 3))
    assert us.shape == (5, 30, 2)
    assert np.all(us >= CSTR.u_lo) and np.all(us <= CSTR.u_hi)
    prev = np.concatenate([np.tile(CSTR.u_nominal, (5, 1, 1)), us[:, :-1]], axis=1)
    assert np.all(np.abs(us - prev) <= CSTR.du_max + 1e-12)
    # held for 3 steps
    np.testing.assert_array_equal(us[:, 0], us[:, 2])


def test_sample_pool_box_operating_and_t0():
    sampling = tiny_settings(**{"sampling.operating_fraction": 0.5,
                                "sampling.t0_fraction": 0.25}).sampling
    from pinn_jax.nets import make_scaling

    sc = make_scaling(CSTR)
    bank = (np.tile(CSTR.x_nominal, (10, 1)), np.tile(CSTR.u_nominal, (10, 1)))
    b = training.sample_pool(jax.random.PRNGKey(0), CSTR, sc, 4000, sampling, bank, jnp.float32)
    x, u, t = (np.asarray(a) for a in (b.x, b.u, b.t))
    assert x.dtype == np.float32 and x.shape == (4000, 2)
    assert np.all(x >= CSTR.x_lo - 1e-4) and np.all(x <= CSTR.x_hi + 1e-4)
    assert np.all(u >= CSTR.u_lo - 1e-4) and np.all(u <= CSTR.u_hi + 1e-4)
    assert 0.2 < np.mean(t == 0) < 0.3
    near = np.all(np.abs(x - CSTR.x_nominal) < 0.1 * (CSTR.x_hi - CSTR.x_lo), axis=1)
    assert 0.45 < near.mean() < 0.6


def test_sample_pool_jump_share_draws_operating_inputs_over_the_bounds():
    from pinn_jax.nets import make_scaling

    sc = make_scaling(CSTR)
    bank = (np.tile(CSTR.x_nominal, (10, 1)), np.tile(CSTR.u_nominal, (10, 1)))
    pools = {}
    for jump in (0.0, 0.5):
        sampling = tiny_settings(**{"sampling.operating_fraction": 1.0,
                                    "sampling.operating_jump_fraction": jump}).sampling
        pools[jump] = [np.asarray(a) for a in training.sample_pool(
            jax.random.PRNGKey(0), CSTR, sc, 4000, sampling, bank, jnp.float64)]
    # without jumps every input lies within operating_u_spread max moves of the bank's
    spread = 1.5 * CSTR.du_max
    close = lambda u: np.all(np.abs(u - CSTR.u_nominal) <= spread + 1e-12, axis=1)  # noqa: E731
    assert close(pools[0.0][1]).all()
    # with a share 0.5 about half are uniform over the bounds (a few land close by chance)
    frac_close = np.mean(close(pools[0.5][1]))
    p_uniform_close = np.prod(np.minimum(2 * spread, CSTR.u_hi - CSTR.u_lo)
                              / (CSTR.u_hi - CSTR.u_lo))
    assert abs(frac_close - (0.5 + 0.5 * p_uniform_close)) < 0.04
    # states, times and the other inputs are the same draws
    np.testing.assert_array_equal(pools[0.0][0], pools[0.5][0])
    np.testing.assert_array_equal(pools[0.0][2], pools[0.5][2])
    kept = np.all(pools[0.5][1] == pools[0.0][1], axis=1)
    assert abs(np.mean(kept) - 0.5) < 0.03


@pytest.mark.parametrize("name", ["cstr", "electrochem"])
def test_tiny_training_reduces_loss_and_records_weights(name, tmp_path):
    settings = tiny_settings(name, **{"adam.steps": 60})
    ckpt = str(tmp_path / "ckpt.msgpack")
    res = training.train(pj.systems.get(name), settings, seed=0, checkpoint_path=ckpt,
                         progress=False)
    h = res.history["adam"]
    assert len(h["loss"]) == 6
    # the weighted total moves when the NTK weights change; each term must fall
    names = pj.residuals.term_names(pj.systems.get(name))
    assert all(h[k][-1] < h[k][0] for k in names), {k: (h[k][0], h[k][-1]) for k in names}
    w = res.history["ntk_weights"]
    assert w["step"] == [0, 0, 20, 40]
    assert all(np.isfinite(v) for k in w if k != "step" for v in w[k])
    assert os.path.exists(ckpt)


def test_lbfgs_stage_lowers_the_loss_and_moves_the_parameters():
    settings = tiny_settings(**{"lbfgs.steps": 20, "adam.steps": 20})
    res = training.train(CSTR, settings, seed=0, progress=False)
    h = res.history["lbfgs"]
    assert h["iter"] == [20]
    # on its pool, 20 iterations from the Adam parameters cut the loss by more than half
    assert np.isfinite(h["loss"][-1]) and h["loss"][-1] < 0.5 * h["start_loss"][0], h
    no_lbfgs = dataclasses.replace(settings, lbfgs=dataclasses.replace(settings.lbfgs, steps=0))
    adam_only = training.train(CSTR, no_lbfgs, seed=0, progress=False)
    assert adam_only.history["lbfgs"]["iter"] == []
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(res.params),
                                                      jax.tree_util.tree_leaves(adam_only.params),
                                                      strict=True)]
    assert all(moved)


def test_train_and_evaluate_saves_the_model_it_evaluated(tmp_path, monkeypatch):
    """The chain train -> evaluate -> model directory, on a tiny network."""
    import json

    from pinn_jax import evaluate
    from pinn_jax.cli import config, train

    seen = []
    real = evaluate.evaluate

    def recorded(m, settings):
        seen.append((m, settings, real(m, settings)))
        return seen[-1][2]

    monkeypatch.setattr(evaluate, "evaluate", recorded)
    cfg = tiny_cfg("cstr", **{"adam.steps": 20})
    out = tmp_path / "model"
    metrics = train.train_and_evaluate(cfg, str(out), progress=False)
    acc = metrics["accuracy"]
    assert set(acc) >= {"box", "near", "rollout", "extrapolation"}
    for part in ("box", "near", "rollout"):
        for s in acc[part].values():
            assert 0.0 < s["median"] <= s["max"] and np.isfinite(s["max"])
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["accuracy"] == json.loads(json.dumps(acc))
    assert saved["history"]["adam"]["step"][-1] == 20
    assert not (out / "checkpoint.msgpack").exists()
    # one evaluation, with the config's settings, of the very parameters that were saved
    [(evaluated, settings, result)] = seen
    assert settings == config.eval_settings(cfg) and evaluate.public(result) == acc
    loaded = model.load_pinn(str(out), dtype=jnp.float32)
    for a, b in zip(jax.tree_util.tree_leaves(evaluated.params),
                    jax.tree_util.tree_leaves(loaded.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a, np.float32), np.asarray(b))


def test_training_is_reproducible():
    settings = tiny_settings(**{"adam.steps": 20})
    a = training.train(CSTR, settings, seed=4, progress=False).params
    b = training.train(CSTR, settings, seed=4, progress=False).params
    c = training.train(CSTR, settings, seed=5, progress=False).params
    la, lb, lc = (jax.tree_util.tree_leaves(p) for p in (a, b, c))
    assert all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(la, lc, strict=True))


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path):
    settings = tiny_settings(**{"adam.steps": 40, "checkpoint_every": 20})
    full = training.train(CSTR, settings, seed=0, progress=False)
    ckpt = str(tmp_path / "ckpt.msgpack")

    def interrupt(step, history):
        if step == 30:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        training.train(CSTR, settings, seed=0, checkpoint_path=ckpt, progress=False,
                       callback=interrupt)
    settings_resume = tiny_settings(**{"adam.steps": 40, "checkpoint_every": 20, "resume": True})
    resumed = training.train(CSTR, settings_resume, seed=0, checkpoint_path=ckpt,
                             progress=False)
    assert resumed.history["adam"]["step"][0] == 30  # restarted from the step-20 checkpoint
    for a, b in zip(jax.tree_util.tree_leaves(full.params),
                    jax.tree_util.tree_leaves(resumed.params), strict=True):
        np.testing.assert_array_equal(a, b)


def test_nan_in_loss_stops_with_step_and_term(tmp_path, monkeypatch):
    settings = tiny_settings(**{"adam.steps": 40, "adam.lr": 1e30, "adam.warmup": 0})
    ckpt = str(tmp_path / "ckpt.msgpack")
    with pytest.raises(training.TrainingDiverged, match=r"step \d+: .*'(loss|res_CA|res_T)'"):
        training.train(CSTR, settings, seed=0, checkpoint_path=ckpt, progress=False)


def test_from_training_predictor():
    settings = tiny_settings(**{"adam.steps": 10})
    res = training.train(DAE, settings, seed=0, progress=False)
    m = model.from_training(res, DAE)
    out = m.predict(jnp.asarray(DAE.x_nominal), jnp.asarray(DAE.u_nominal), 0.0)
    assert out.dtype == jnp.float64 and float(out[0]) == DAE.x_nominal[0]


@pytest.mark.slow  # two training runs
def test_fine_tuning_starts_from_a_saved_model(tmp_path):
    import json

    from pinn_jax.cli import config, train

    base_dir, tuned_dir = str(tmp_path / "base"), str(tmp_path / "tuned")
    train.train_and_evaluate(tiny_cfg("cstr", **{"adam.steps": 30}), base_dir, progress=False)
    base = model.load_pinn(base_dir, dtype=jnp.float32)
    # one Adam step at a tiny learning rate: the parameters stay next to the base model's
    tuned_cfg = tiny_cfg("cstr", **{"adam.steps": 1, "adam.warmup": 0, "adam.lr": 1e-9,
                                    "adam.lr_final": 1e-9, "init_from": base_dir})
    metrics = train.train_and_evaluate(tuned_cfg, tuned_dir, progress=False)
    tuned = model.load_pinn(tuned_dir, dtype=jnp.float32)
    for a, b in zip(jax.tree_util.tree_leaves(base.params), jax.tree_util.tree_leaves(tuned.params),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    assert metrics["init_from"]["path"] == os.path.abspath(base_dir)
    with open(os.path.join(tuned_dir, "metrics.json")) as fh:
        assert json.load(fh)["init_from"]["accuracy"]["box"]["CA"]["median"] > 0
    # a fresh start from the same config differs from the base model
    fresh = training.train(CSTR, tiny_settings("cstr", **{"adam.steps": 1}), seed=5,
                           progress=False)
    assert not np.allclose(np.asarray(jax.tree_util.tree_leaves(fresh.params)[0]),
                           np.asarray(jax.tree_util.tree_leaves(base.params)[0]))
    # another network shape, a missing directory, and the finetune preset without a base
    with pytest.raises(ValueError, match="width"):
        train.train_and_evaluate(tiny_cfg("cstr", **{"net.width": 16, "init_from": base_dir}),
                             str(tmp_path / "bad"), progress=False)
    with pytest.raises(ValueError, match=r"train.init_from=.*nowhere.*not a model directory"):
        config.validate_train(tiny_cfg("cstr", init_from=str(tmp_path / "nowhere")))
    ft = config.compose("train", ["case=cstr", "preset=finetune"])
    with pytest.raises(ValueError, match="preset=finetune needs train.init_from"):
        config.validate_train(ft)
    assert not os.path.exists(str(tmp_path / "bad"))  # nothing written for a bad base
    with pytest.raises(ValueError, match="do not match the configured network"):
        training.train(CSTR, tiny_settings("cstr", **{"net.width": 16}), progress=False,
                       init=base.params)
