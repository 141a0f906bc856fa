"""Process settings that must be fixed before JAX starts its CPU backend.

An MPC step is a long chain of tiny operations: XLA's multi-threaded CPU kernels only add
synchronisation to it (the electrode's PINN-MPC step took a median 0.78 ms with XLA's default
threads against 0.36 ms single-threaded, on the same machine).  The closed-loop entry points
therefore ask for one compute thread unless the user decides otherwise:

- ``PINN_JAX_THREADS=1`` (the default): ``--xla_cpu_multi_thread_eigen=false
  intra_op_parallelism_threads=1`` is added to ``XLA_FLAGS``, unless ``XLA_FLAGS`` already sets
  ``xla_cpu_multi_thread_eigen`` (the user's flags win);
- ``PINN_JAX_THREADS=auto``: XLA's own defaults (all cores).

Pinning the process to one core (``taskset -c 0``) is left to the user; ``runtime()`` records
what the process ran with.
"""

from __future__ import annotations

import os
import sys
from typing import Any

SINGLE_THREAD_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def configure() -> str:
    """Apply ``PINN_JAX_THREADS`` to ``XLA_FLAGS``; call before the first JAX computation.
    Returns the mode ("1" or "auto"); any other value raises ``ValueError``."""
    mode = os.environ.get("PINN_JAX_THREADS", "1").strip().lower()
    if mode not in ("1", "auto"):
        raise ValueError(f"PINN_JAX_THREADS={mode!r}: must be '1' or 'auto'")
    flags = os.environ.get("XLA_FLAGS", "")
    if mode == "1" and "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_FLAGS}".strip()
    return mode


def configure_or_exit() -> str:
    """``configure()`` for an entry point: a bad ``PINN_JAX_THREADS`` prints one line naming
    the value and exits with code 2."""
    try:
        return configure()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from err


def runtime() -> dict[str, Any]:
    """The thread settings and CPU affinity this process runs with."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count()
    return {"XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
            "PINN_JAX_THREADS": os.environ.get("PINN_JAX_THREADS", "1"),
            "cpu_affinity_cores": cores}
