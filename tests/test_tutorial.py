"""docs/your_own_plant.md runs as written: its plant file and case file are extracted, the plant
agrees with examples/fourtank, and (slow) its train and closed-loop commands work."""

import os
import re
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import pinn_jax as pj

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, "docs", "your_own_plant.md")


def _blocks(lang: str) -> list[str]:
    text = open(DOC).read()
    return re.findall(rf"```{lang}\n(.*?)```", text, re.S)


def _write_plant(folder) -> None:
    py = next(b for b in _blocks("python") if b.startswith("# myplant/fourtank.py"))
    yml = next(b for b in _blocks("yaml") if "# myplant/case/fourtank.yaml" in b)
    (folder / "case").mkdir(parents=True, exist_ok=True)
    (folder / "tutorial_fourtank.py").write_text(py)
    (folder / "case" / "fourtank.yaml").write_text(
        yml.replace("system: fourtank:make", "system: tutorial_fourtank:make"))


def test_tutorial_plant_is_the_shipped_example(tmp_path, monkeypatch):
    _write_plant(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(os.path.join(ROOT, "examples", "fourtank"))
    mine, shipped = pj.systems.get("tutorial_fourtank:make"), pj.systems.get("fourtank:make")
    for f in ("x_lo", "x_hi", "u_lo", "u_hi", "du_max", "noise_std", "u_nominal"):
        np.testing.assert_array_equal(getattr(mine, f), getattr(shipped, f))
    np.testing.assert_allclose(mine.x_nominal, shipped.x_nominal, atol=1e-3)
    assert (mine.dt, mine.t_max, mine.state_names) == (shipped.dt, shipped.t_max,
                                                      shipped.state_names)
    rng = np.random.default_rng(0)
    p = {k: jnp.float64(v) for k, v in shipped.params.items()}
    for _ in range(20):
        x = jnp.asarray(rng.uniform(-1.0, 25.0, 4))
        u = jnp.asarray(rng.uniform(0.0, 6.0, 2))
        np.testing.assert_allclose(np.asarray(mine.f(x, None, u, p)),
                                   np.asarray(shipped.f(x, None, u, p)), rtol=1e-14)
    # the nominal point is stationary, and the tutorial's derivative is finite at an empty tank
    x_nom = jnp.asarray(shipped.x_nominal)
    assert np.max(np.abs(np.asarray(shipped.f(x_nom, None, jnp.asarray(shipped.u_nominal), p)))) < 1e-12
    import jax

    jac = jax.jacfwd(lambda x: mine.f(x, None, jnp.array([3.0, 3.0]), p))(jnp.array([-0.1, 0.0, 5.0, 1.0]))
    assert np.all(np.isfinite(np.asarray(jac)))


@pytest.mark.slow
def test_tutorial_commands_run(tmp_path):
    _write_plant(tmp_path)
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}:{ROOT}", JAX_PLATFORMS="cpu")

    def run(*args):
        p = subprocess.run([sys.executable, "-m", *args], cwd=str(tmp_path), env=env,
                           capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, p.stderr[-3000:]
        return p

    run("pinn_jax.train", "--config-dir", ".", "case=fourtank", "out_dir=models/fourtank",
        "train.adam.steps=300", "train.sampling.points=2048", "train.adam.batch=256",
        "eval.rollouts=4", "eval.box_samples=64", "eval.near_samples=64", "eval.figures=false")
    assert (tmp_path / "models" / "fourtank" / "model.json").exists()
    run("pinn_jax.mpc", "--config-dir", ".", "case=fourtank", "model=pinn",
        "closed_loop.steps=3", "hydra.run.dir=runs/pinn")
    assert (tmp_path / "runs" / "pinn" / "summary.json").exists()
    run("pinn_jax.mpc", "--config-dir", ".", "case=fourtank", "model=pinn",
        "closed_loop.measured=[0,1]", "estimator.kind=ekf", "closed_loop.steps=3",
        "hydra.run.dir=runs/ekf")
    assert (tmp_path / "runs" / "ekf" / "fig_estimation.png").exists()
