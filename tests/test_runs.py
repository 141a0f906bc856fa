"""Rejected runs leave no Hydra run directory behind, and never remove the user's folders."""

import os

from pinn_jax.cli.runs import discard_run_dir


def test_discard_removes_the_run_dir_and_its_new_parents_below_the_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "outputs" / "2026-12-16" / "12-00-00"
    (run / ".hydra").mkdir(parents=True)
    (run / "mpc.log").write_text("")
    discard_run_dir(str(run), started=0.0)
    assert not (tmp_path / "outputs").exists()
    assert tmp_path.is_dir()  # the working directory stays


def test_discard_keeps_the_cwd_and_folders_outside_it(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    (mine / "bad" / ".hydra").mkdir(parents=True)
    monkeypatch.chdir(mine)
    discard_run_dir(str(mine / "bad"), started=0.0)
    assert not (mine / "bad").exists() and mine.is_dir()
    other = tmp_path / "elsewhere" / "empty"
    (other / "run" / ".hydra").mkdir(parents=True)
    discard_run_dir(str(other / "run"), started=0.0)
    assert not (other / "run").exists() and other.is_dir()
    # earlier results in the run directory are kept
    keep = mine / "keep"
    (keep / ".hydra").mkdir(parents=True)
    (keep / "summary.json").write_text("{}")
    discard_run_dir(str(keep), started=0.0)
    assert (keep / "summary.json").is_file() and not (keep / ".hydra").exists()
    assert os.getcwd() == str(mine)
