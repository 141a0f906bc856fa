"""The checks of one cycle's measurements: status good, timestamp fresh, finite, within the
physical range.  Pure NumPy on what the client read."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pinn_jax.systems.base import System

REASONS = ("ok", "status", "stale", "nan", "range", "missing")
"""Why a measurement was rejected (``ok``: accepted)."""


class Reading(NamedTuple):
    """What was read of the measured states (nx,): ``value`` (NaN where none came), the OPC
    UA ``status`` code (0: good), the ``age_s`` of the source timestamp at the read (inf:
    none)."""

    value: np.ndarray
    status: np.ndarray
    age_s: np.ndarray


def check(system: System, reading: Reading, staleness_s: float) -> np.ndarray:
    """Per state (nx,) the index into ``REASONS`` of why it is rejected (0: accepted): a
    status that is not good, an age above ``staleness_s``, a non-finite value, a value
    outside ``system.physical_state_range``."""
    lo, hi = system.physical_state_range
    v = np.asarray(reading.value, np.float64)
    why = np.zeros(v.shape, np.int64)
    finite = np.isfinite(v)
    why = np.where(finite & ((v < lo) | (v > hi)), REASONS.index("range"), why)
    why = np.where(~finite, REASONS.index("nan"), why)
    why = np.where(np.asarray(reading.age_s) > staleness_s, REASONS.index("stale"), why)
    why = np.where(np.asarray(reading.status) != 0, REASONS.index("status"), why)
    return why


def alarms(system: System, why: np.ndarray) -> list[str]:
    """The alarm texts of the rejected states: ``"CA: stale"``."""
    return [f"{system.state_names[i]}: {REASONS[int(w)]}" for i, w in enumerate(why) if w]
