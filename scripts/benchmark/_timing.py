"""Timers: pipelined throughput (``timeit``) and one-call latency (``latency``), and the
machine and runtime settings a measurement was taken with."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import jax
import numpy as np

from pinn_jax.runtime import runtime


def timeit(fn, *args, repeats: int = 7, min_time: float = 0.05) -> dict[str, float]:
    """Compile, then time ``fn(*args)``: each repeat loops until ``min_time`` (s) has passed.
    Returns milliseconds per call (median, min, max, IQR over the repeats) and the compile
    time in seconds."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    per_call = []
    for _ in range(repeats):
        n, t_start = 0, time.perf_counter()
        while True:
            jax.block_until_ready(fn(*args))
            n += 1
            el = time.perf_counter() - t_start
            if el >= min_time:
                break
        per_call.append(el / n)
    a = np.asarray(per_call) * 1e3
    return {"median_ms": float(np.median(a)), "min_ms": float(a.min()), "max_ms": float(a.max()),
            "iqr_ms": float(np.subtract(*np.percentile(a, [75, 25]))), "compile_s": compile_s,
            "repeats": repeats}


def latency(fn, *args, n: int = 2000) -> float:
    """Median ms of one call waited for on its own (a controller's view: no pipelining)."""
    jax.block_until_ready(fn(*args))
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts[i] = time.perf_counter() - t0
    return 1e3 * float(np.median(ts))


def cpu_affinity() -> list[int] | str:
    """The cores this process may run on ("unknown" off Linux)."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "unknown"


def machine() -> dict[str, Any]:
    """The header of ``benchmark.json``: float policy, platform, devices, XLA flags, JAX
    version, runtime settings and CPU affinity."""
    return {
        "float": "float64 (reference, true-model MPC, PINN rows of prediction/gradient/scaling) "
                 "unless a row says float32; the PINN-MPC rows use mpc.pinn_dtype",
        "platform": platform.platform(), "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__,
        "runtime": runtime(), "cpu_affinity": cpu_affinity(), "cases": {}}


def updated() -> dict[str, Any]:
    """What an ``--only`` rerun of a section records beside it."""
    return {"xla_flags": os.environ.get("XLA_FLAGS", ""), "runtime": runtime(),
            "cpu_affinity": cpu_affinity()}
