"""Hydra run directories: leave nothing behind when a run is rejected before it starts."""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Callable
from typing import Any

PROCESS_START = time.time()
"""When the CLI layer was imported: before Hydra creates a run directory."""


def discard_run_dir(run_dir: str, started: float = PROCESS_START) -> None:
    """Remove what Hydra wrote into ``run_dir`` since ``started`` (a ``time.time()``): its
    ``.hydra/`` record and job log; then ``run_dir`` itself when that leaves it empty (a
    directory that held earlier results keeps them), and its empty parents below the working
    directory (Hydra's date/time folders)."""
    if not os.path.isdir(run_dir):
        return
    hydra_dir = os.path.join(run_dir, ".hydra")
    if os.path.isdir(hydra_dir) and os.path.getmtime(hydra_dir) >= started:
        shutil.rmtree(hydra_dir, ignore_errors=True)
    for name in os.listdir(run_dir):
        path = os.path.join(run_dir, name)
        if name.endswith(".log") and os.path.isfile(path) and os.path.getmtime(path) >= started:
            os.unlink(path)
    try:
        os.rmdir(run_dir)
    except OSError:
        pass
    # Hydra's default date/time folders under the working directory, when now empty; never
    # the working directory itself or a folder outside it (it may be the user's own)
    cwd = os.path.abspath(os.getcwd())
    parent = os.path.dirname(os.path.abspath(run_dir))
    for _ in range(3):
        if os.path.commonpath([cwd, parent]) != cwd or parent == cwd:
            break
        try:
            os.rmdir(parent)
        except OSError:
            break
        parent = os.path.dirname(parent)


def or_exit(fn: Callable[..., Any], *args: Any, run_dir: str) -> Any:
    """``fn(*args)``; on a ``ValueError`` or ``ImportError`` (a rejected config, a model file,
    a missing extra) the run directory discarded (``discard_run_dir``), the error printed and
    exit code 2."""
    try:
        return fn(*args)
    except (ValueError, ImportError) as err:  # ModelFileError is a ValueError
        discard_run_dir(run_dir)
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from err
