"""Data-parallel training (``train.devices``): two host devices reproduce the one-device run,
and bad values are rejected before any work starts.

XLA fixes its host device count when JAX starts, and this test process runs on one device
(``conftest.py``), so the two-device run is a subprocess under
``XLA_FLAGS=--xla_force_host_platform_device_count=2``.
"""

import json
import os
import subprocess
import sys

import jax
import pytest

from pinn_jax import training
from pinn_jax.cli import config
from tests.helpers import tiny_cfg

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# a tiny network: 300 Adam steps (NTK weights at 0, 100, 200; pool resampled every 100), then
# 3 L-BFGS iterations.  More float32 L-BFGS iterations are not comparable: the zoom line search
# stalls after a few (tiny float32 loss differences), at a step that rounding decides
CHILD = r"""
import json, sys, time
import jax
import numpy as np
import pinn_jax as pj
from pinn_jax import training
from tests.helpers import tiny_settings

assert jax.device_count() == 2, jax.devices()
out = {}
for dev in (1, "all"):
    settings = tiny_settings("cstr", devices=dev, chunk=50, **{
        "adam.steps": 300, "adam.batch": 64, "ntk.every": 100, "ntk.points": 16,
        "sampling.resample_every": 100, "lbfgs.steps": 3, "lbfgs.points": 128})
    t = time.perf_counter()
    res = training.train(pj.systems.get("cstr"), settings, seed=0, progress=False)
    leaf = jax.tree_util.tree_leaves(res.params)[0]
    out[str(dev)] = {"adam": res.history["adam"]["loss"], "lbfgs": res.history["lbfgs"]["loss"],
                     "weights": res.info["final_weights"], "info": res.info["data_parallel"],
                     "params_devices": len(leaf.devices()), "time_s": time.perf_counter() - t}
print("RESULT " + json.dumps(out))
"""


def _rel(a, b):
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.abs(a)))


@pytest.mark.slow  # two training runs in a process with two host devices
def test_two_host_devices_reproduce_the_one_device_run():
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT,
               XLA_FLAGS="--xla_force_host_platform_device_count=2")
    p = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(x for x in p.stdout.splitlines() if x.startswith("RESULT "))
    out = json.loads(line.removeprefix("RESULT "))
    one, two = out["1"], out["all"]
    assert one["info"]["devices"] == 1 and two["info"]["devices"] == 2
    assert two["info"]["kind"] == "cpu" and two["info"]["batch_per_device"] == 32
    assert one["params_devices"] == two["params_devices"] == 1  # the model lives on one device
    assert len(one["adam"]) == len(two["adam"]) == 6 and len(two["lbfgs"]) == 1
    assert _rel(one["adam"], two["adam"]) < 1e-4
    assert _rel(one["lbfgs"], two["lbfgs"]) < 1e-4
    assert _rel(list(one["weights"].values()), list(two["weights"].values())) < 1e-4
    print(f"adam max rel {_rel(one['adam'], two['adam']):.2e}, lbfgs max rel "
          f"{_rel(one['lbfgs'], two['lbfgs']):.2e}, time {one['time_s']:.1f} s / "
          f"{two['time_s']:.1f} s")


@pytest.mark.parametrize("value, match", [
    (0, r"config train.devices=0: must be 1, a positive int or 'all'"),
    (-2, r"config train.devices=-2: must be"),
    ("many", r"config train.devices='many': must be"),
    (True, r"config train.devices=True: must be"),
    (2.5, r"config train.devices=2.5: must be"),
    (2, r"config train.devices=2: only 1 device\(s\) available"),
])
def test_bad_devices_values_are_rejected(value, match):
    with pytest.raises(ValueError, match=match):
        config.validate_train(tiny_cfg("cstr", devices=value))
    with pytest.raises(ValueError, match=match):  # the library checks too
        training.data_devices(training.TrainSettings(devices=value))


def test_one_device_and_all_are_accepted():
    for value in (1, "all"):
        config.validate_train(tiny_cfg("cstr", devices=value))
    assert training.data_devices(training.TrainSettings(devices="all")) == jax.devices()
    assert config.compose("train", ["case=cstr"]).train.devices == 1


@pytest.mark.parametrize("override, key", [
    ({"adam.batch": 63}, "train.adam.batch=63"),
    ({"sampling.points": 255}, "train.sampling.points=255"),
    ({"ntk.points": 15}, "train.ntk.points=15"),
    ({"lbfgs.steps": 2, "lbfgs.points": 127}, "train.lbfgs.points=127"),
])
def test_sizes_not_divisible_by_the_device_count_are_rejected(monkeypatch, override, key):
    cpu = jax.devices()[0]
    monkeypatch.setattr(jax, "devices", lambda *a: [cpu, cpu])  # two devices, for the count
    with pytest.raises(ValueError, match=rf"config {key}: must be divisible by the device "
                                         r"count 2 of train.devices='all'"):
        config.validate_train(tiny_cfg("cstr", devices="all", **override))
    config.validate_train(tiny_cfg("cstr", devices="all"))  # 64, 256, 16, 128: all even
    # unused sizes need not divide: fixed NTK weights, no L-BFGS
    config.validate_train(tiny_cfg("cstr", devices=2, **{"ntk.weighting": "fixed",
                                                         "ntk.points": 15, "lbfgs.points": 127}))


@pytest.mark.parametrize("value, key", [
    ("4", "config train.devices=4: only 1 device(s) available"),
    ("many", "config train.devices='many': must be 1, a positive int or 'all'"),
])
def test_train_cli_rejects_bad_devices_with_exit_2_and_no_run_dir(tmp_path, value, key):
    run_dir = tmp_path / "run"
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT,
               XLA_FLAGS="--xla_force_host_platform_device_count=1")
    p = subprocess.run([sys.executable, "-m", "pinn_jax.train", "case=cstr",
                        f"train.devices={value}", f"hydra.run.dir={run_dir}"], cwd=str(tmp_path),
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr[-2000:]
    assert key in p.stderr
    assert not run_dir.exists()
