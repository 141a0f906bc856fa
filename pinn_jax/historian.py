"""The historian: every cycle of a controller service appended to an SQLite database (WAL
journal) in one transaction, and its export to the CSV that ``pinn_jax.data`` reads.

A row holds the cycle ``k``, the plant time ``t`` (in ``system.time_unit``) and the wall time,
the raw measurements with their status codes and rejection reasons, the estimate, the
setpoints, the move, the solve time, the mode, the guard's flag and bound, the alarms and the
controller's state (``closed_loop.LoopState``, for a restart).  A committed row survives a
``kill -9`` of the writer: SQLite's WAL keeps every committed transaction, so at most the
cycle in flight is lost.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
from collections.abc import Mapping
from typing import Any

import numpy as np

from pinn_jax.systems.base import System

COLUMNS = ("k", "t", "wall_time", "mode", "x_raw", "status", "rejected", "x_estimate",
           "setpoint", "u", "solve_ms", "guard", "guard_bound", "alarms", "state")
"""The columns of the ``cycles`` table, in order; array-valued ones are JSON lists."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cycles (
    k INTEGER PRIMARY KEY, t REAL NOT NULL, wall_time REAL NOT NULL, mode TEXT NOT NULL,
    x_raw TEXT NOT NULL, status TEXT NOT NULL, rejected TEXT NOT NULL, x_estimate TEXT NOT NULL,
    setpoint TEXT NOT NULL, u TEXT NOT NULL, solve_ms REAL NOT NULL, guard INTEGER NOT NULL,
    guard_bound REAL, alarms TEXT NOT NULL, state TEXT);
"""


def _json(v: Any) -> str:
    """JSON of arrays and scalars; NaN and inf as null (a missing value)."""
    def clean(a: Any) -> Any:
        if isinstance(a, np.ndarray):
            return clean(a.tolist())
        if isinstance(a, (list, tuple)):
            return [clean(b) for b in a]
        if isinstance(a, dict):
            return {k: clean(b) for k, b in a.items()}
        if isinstance(a, (float, np.floating)):
            return float(a) if math.isfinite(a) else None
        if isinstance(a, np.integer):
            return int(a)
        if isinstance(a, np.bool_):
            return bool(a)
        return a

    return json.dumps(clean(v), separators=(",", ":"))


def _floats(s: str) -> np.ndarray:
    return np.asarray([np.nan if v is None else v for v in json.loads(s)], np.float64)


class Historian:
    """An open historian database: ``append(row)`` commits one cycle, ``rows()`` reads them
    back, ``last()`` the newest.  ``meta`` (system name, names, dt) is written on creation
    and checked on reopening (``ValueError`` naming the mismatch)."""

    def __init__(self, path: str, meta: Mapping[str, Any]) -> None:
        self.path = path
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise ValueError(f"historian {path!r}: directory {parent!r} does not exist")
        self.db = sqlite3.connect(path, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(_SCHEMA)
        old = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        new = {k: _json(v) for k, v in meta.items()}
        if old and old != new:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            self.db.close()
            raise ValueError(f"historian {path!r} belongs to another plant or layout: {diff} "
                             "differ; use a new file")
        if not old:
            with self.db:
                self.db.execute("BEGIN")
                self.db.executemany("INSERT INTO meta VALUES (?, ?)", new.items())

    def append(self, row: Mapping[str, Any]) -> None:
        """Commit one cycle (``COLUMNS``; arrays as arrays) in one transaction."""
        vals = [row[c] if c in ("k", "mode") else _json(row[c]) if c in (
            "x_raw", "status", "rejected", "x_estimate", "setpoint", "u", "alarms", "state")
            else (None if row[c] is None or not math.isfinite(float(row[c])) else float(row[c]))
            for c in COLUMNS]
        vals[COLUMNS.index("guard")] = int(bool(row["guard"]))
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute(f"INSERT INTO cycles VALUES ({', '.join('?' * len(COLUMNS))})",
                            vals)

    def rows(self) -> list[dict[str, Any]]:
        """Every committed cycle, oldest first, with arrays decoded."""
        cur = self.db.execute(f"SELECT {', '.join(COLUMNS)} FROM cycles ORDER BY k")
        return [_decode(r) for r in cur.fetchall()]

    def last(self) -> dict[str, Any] | None:
        """The newest committed cycle, or None."""
        r = self.db.execute(f"SELECT {', '.join(COLUMNS)} FROM cycles ORDER BY k DESC "
                            "LIMIT 1").fetchone()
        return None if r is None else _decode(r)

    def close(self) -> None:
        self.db.close()


def _decode(r: tuple) -> dict[str, Any]:
    d = dict(zip(COLUMNS, r, strict=True))
    for c in ("x_raw", "x_estimate", "setpoint", "u"):
        d[c] = _floats(d[c])
    for c in ("status", "rejected", "alarms"):
        d[c] = json.loads(d[c])
    d["state"] = None if d["state"] is None else json.loads(d["state"])
    d["guard"] = bool(d["guard"])
    return d


def meta_of(system: System) -> dict[str, Any]:
    """The ``meta`` a historian of ``system`` records."""
    return {"system": system.name, "states": list(system.state_names),
            "inputs": list(system.input_names), "dt": float(system.dt),
            "time_unit": system.time_unit}


def system_of(path: str) -> str:
    """The system name a historian file records (``ValueError`` when it is not one)."""
    if not os.path.isfile(path):
        raise ValueError(f"historian {path!r}: no such file")
    h = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        row = h.execute("SELECT value FROM meta WHERE key = 'system'").fetchone()
    except sqlite3.DatabaseError as err:
        raise ValueError(f"historian {path!r}: not a historian database ({err})") from err
    finally:
        h.close()
    if row is None:
        raise ValueError(f"historian {path!r}: records no system")
    return str(json.loads(row[0]))


def export_csv(path: str, system: System) -> str:
    """The CSV text (``pinn_jax.data`` format: t, the inputs, the states) of the historian at
    ``path``: each cycle's time, the move applied over it and the raw measurements it
    accepted (a rejected one is an empty cell)."""
    from pinn_jax import data

    if not os.path.isfile(path):
        raise ValueError(f"historian {path!r}: no such file")
    h = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        meta = dict(h.execute("SELECT key, value FROM meta").fetchall())
        rows = [_decode(r) for r in h.execute(
            f"SELECT {', '.join(COLUMNS)} FROM cycles ORDER BY k").fetchall()]
    finally:
        h.close()
    if meta.get("system") != json.dumps(system.name):
        raise ValueError(f"historian {path!r} records system {meta.get('system')}, not "
                         f"{system.name!r}")
    if not rows:
        raise ValueError(f"historian {path!r}: no cycles recorded")
    x = np.stack([np.where(np.asarray(r["rejected"]) == 0, r["x_raw"], np.nan) for r in rows])
    u = np.stack([r["u"] for r in rows])
    t = np.asarray([r["t"] for r in rows])
    measured = tuple(int(i) for i in np.flatnonzero(~np.all(np.isnan(x), axis=0)))
    return data.csv_text(system, t, u, x, measured)
