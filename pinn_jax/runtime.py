"""Process settings that must be fixed before JAX starts its CPU backend (public: scripts and
user entry points call ``configure_or_exit()`` first).

An MPC step is a long chain of tiny operations: XLA's multi-threaded CPU kernels only add
synchronisation to it (the electrode's PINN-MPC step took a median 0.78 ms with XLA's default
threads against 0.36 ms single-threaded, on the same machine).  The closed-loop entry points
therefore ask for one compute thread unless the user decides otherwise:

- ``PINN_JAX_THREADS=1`` (the default): ``--xla_cpu_multi_thread_eigen=false
  intra_op_parallelism_threads=1`` is added to ``XLA_FLAGS``, unless ``XLA_FLAGS`` already sets
  ``xla_cpu_multi_thread_eigen`` (the user's flags win);
- ``PINN_JAX_THREADS=auto``: XLA's own defaults (all cores).

The same mode puts numpy's BLAS on one thread (``threadpoolctl``), unless
``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS`` is set: OpenBLAS's idle
worker spins after each call, and numpy's calls in a cycle are on matrices of a few states.
The service's process used 115 ms of CPU per 0.25 s cycle with it, 13 ms on one thread.

JAX's CPU client also hands every computation above a few thousand flops to a worker thread
and lets the caller wait for it (asynchronous dispatch).  A controller waits for each step
anyway, so the hand-off is pure latency: about 0.03 ms per call, measured on one pinned core,
about a seventh of an rti step.  The entry points therefore dispatch synchronously:

- ``PINN_JAX_DISPATCH=sync`` (the default): ``jax_cpu_enable_async_dispatch`` set to False
  before the backend starts, unless ``JAX_CPU_ENABLE_ASYNC_DISPATCH`` is set (the user's
  setting wins);
- ``PINN_JAX_DISPATCH=async``: JAX's default.

Pinning the process to one core (``taskset -c 0``) is left to the user; ``runtime()`` records
what the process ran with.
"""

from __future__ import annotations

import os
import sys
from typing import Any

SINGLE_THREAD_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def configure() -> str:
    """Apply ``PINN_JAX_THREADS`` to ``XLA_FLAGS`` and ``PINN_JAX_DISPATCH`` to JAX's CPU
    dispatch; call before the first JAX computation.  Returns the thread mode ("1" or
    "auto"); any other value of either variable raises ``ValueError``."""
    mode = os.environ.get("PINN_JAX_THREADS", "1").strip().lower()
    if mode not in ("1", "auto"):
        raise ValueError(f"PINN_JAX_THREADS={mode!r}: must be '1' or 'auto'")
    dispatch = os.environ.get("PINN_JAX_DISPATCH", "sync").strip().lower()
    if dispatch not in ("sync", "async"):
        raise ValueError(f"PINN_JAX_DISPATCH={dispatch!r}: must be 'sync' or 'async'")
    flags = os.environ.get("XLA_FLAGS", "")
    if mode == "1" and "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_FLAGS}".strip()
    if mode == "1" and not any(v in os.environ for v in BLAS_THREAD_VARS):
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")
    if dispatch == "sync" and "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ:
        import jax

        jax.config.update("jax_cpu_enable_async_dispatch", False)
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
    """The thread and dispatch settings and the CPU affinity this process runs with."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count()
    return {"XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
            "PINN_JAX_THREADS": os.environ.get("PINN_JAX_THREADS", "1"),
            "cpu_async_dispatch": _async_dispatch(),
            "cpu_affinity_cores": cores, "blas_threads": _blas_threads()}


def _async_dispatch() -> bool | None:
    """JAX's ``jax_cpu_enable_async_dispatch`` as this process set it (None: JAX not imported)."""
    jax = sys.modules.get("jax")
    return None if jax is None else bool(jax.config.values["jax_cpu_enable_async_dispatch"])


def _blas_threads() -> int | None:
    """The most threads numpy's BLAS libraries run with now (None: none loaded)."""
    from threadpoolctl import threadpool_info

    counts = [i["num_threads"] for i in threadpool_info() if i.get("user_api") == "blas"]
    return max(counts) if counts else None
