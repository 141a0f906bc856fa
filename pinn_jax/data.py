"""Measured plant data: trajectories read from CSV or from a closed-loop record, checked
against a ``System``, and cut into the transitions the data term of training fits.

A CSV file holds one trajectory on the sampling grid: a header naming ``t``, every input of
the system and some (at least one) of its states, then one row per sample.  Row k holds the
time t_k (in ``system.time_unit``), the input applied over [t_k, t_k + dt) and the states
measured at t_k; states left out of the header are not measured.  An empty input cell is
allowed only on the last row (the input after the last sample is not needed); an empty state
cell is a missing measurement.  ``closed_loop.npz`` (written by ``pinn_jax.closed_loop.save``)
is read the same way from its ``t``, ``u`` and ``x_measured`` records.

Every check names the file, the column and the row (rows counted from 1 after the header) and
raises ``DataError`` (a ``ValueError``): unknown or missing columns, a time that does not
increase or lies off the grid t_0 + k dt, a non-finite value, a value outside the system's
physical range (``System.physical_state_range`` / ``physical_input_range``).
"""

from __future__ import annotations

import csv
import io
import math
import os
from typing import NamedTuple

import numpy as np

from pinn_jax.io import write_text
from pinn_jax.systems.base import System

GRID_TOL = 1e-6
"""Largest distance of a time from the sampling grid, as a fraction of ``dt``."""


class DataError(ValueError):
    """Measured data that cannot be used; the message names the file, column and row."""


class Trajectory(NamedTuple):
    """One measured trajectory: ``t`` (N,) times, ``u`` (N, nu) inputs (NaN: unknown, last row
    only), ``x`` (N, nx) states (NaN: not measured), ``measured`` the indices of the measured
    states, ``source`` the file it came from."""

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    measured: tuple[int, ...]
    source: str


class Transitions(NamedTuple):
    """Windows of ``horizon`` steps cut from trajectories: ``x0`` (M, n_diff) measured start
    states, ``u`` (M, H, nu) the inputs applied, ``y`` (M, H, nx) the states measured after each
    step (NaN: not measured), ``mask`` (M, H, nx) whether each is and ``sources`` the files
    they came from."""

    x0: np.ndarray
    u: np.ndarray
    y: np.ndarray
    mask: np.ndarray
    sources: tuple[str, ...] = ()

    @property
    def measured(self) -> tuple[int, ...]:
        """The indices of the states measured somewhere in the windows."""
        return tuple(int(i) for i in np.flatnonzero(self.mask.any(axis=(0, 1))))


def _fail(path: str, column: str | None, row: int | None, why: str) -> DataError:
    where = "".join([f", column {column!r}" if column is not None else "",
                     f", row {row}" if row is not None else ""])
    return DataError(f"data file {path!r}{where}: {why}")


def check(path: str, system: System, t: np.ndarray, u: np.ndarray, x: np.ndarray,
          measured: tuple[int, ...]) -> None:
    """The checks every trajectory passes (time grid, finiteness, physical range), on arrays
    ``t`` (N,), ``u`` (N, nu), ``x`` (N, nx) that ``path`` holds or is about to hold."""
    if t.shape[0] < 2:
        raise _fail(path, "t", None, f"needs at least 2 rows, got {t.shape[0]}")
    for r in range(t.shape[0]):
        if not math.isfinite(t[r]):
            raise _fail(path, "t", r + 1, f"time {t[r]} is not finite")
    dt = float(system.dt)
    steps = (t - t[0]) / dt
    for r in range(1, t.shape[0]):
        if not t[r] > t[r - 1]:
            raise _fail(path, "t", r + 1, f"time {t[r]} does not increase (previous {t[r - 1]})")
        if abs(steps[r] - round(steps[r])) > GRID_TOL:
            raise _fail(path, "t", r + 1, f"time {t[r]} is not on the sampling grid "
                        f"t0 + k dt (t0={t[0]}, dt={dt} {system.time_unit})")
    u_lo, u_hi = system.physical_input_range
    last = u.shape[0] - 1
    for j, name in enumerate(system.input_names):
        _check_column(path, name, u[:, j], (u_lo[j], u_hi[j]), system.input_units[j],
                      "physical input range", lambda r: r == last)
    x_lo, x_hi = system.physical_state_range
    for i in measured:
        _check_column(path, system.state_names[i], x[:, i], (x_lo[i], x_hi[i]),
                      system.state_units[i], "physical range", lambda r: True)


def _check_column(path: str, name: str, values: np.ndarray, bounds: tuple[float, float],
                  unit: str, what: str, missing_ok) -> None:
    """Every value of column ``name`` finite and within ``bounds`` (the ``what`` in ``unit``);
    a NaN (an empty cell) only in the rows where ``missing_ok(row)``."""
    lo, hi = bounds
    for r, v in enumerate(values):
        if math.isnan(v) and missing_ok(r):
            continue
        if not math.isfinite(v):
            raise _fail(path, name, r + 1, f"value {v} is not finite")
        if not lo <= v <= hi:
            raise _fail(path, name, r + 1, f"value {v} is outside the {what} "
                        f"[{lo:.6g}, {hi:.6g}] {unit}")


def _parse_float(path: str, column: str, row: int, cell: str, blank_ok: bool) -> float:
    cell = cell.strip()
    if cell == "":
        if blank_ok:
            return math.nan
        raise _fail(path, column, row, "empty cell")
    try:
        return float(cell)
    except ValueError:
        raise _fail(path, column, row, f"{cell!r} is not a number") from None


def _header(path: str, system: System, header: list[str]) -> tuple[list[int], tuple[int, ...]]:
    """Column positions of t, the inputs and the measured states, and the measured state
    indices, from the header."""
    names = [h.strip() for h in header]
    known = {"t", *system.input_names, *system.state_names}
    for name in names:
        if name not in known:
            raise _fail(path, name, None, f"unknown column; the columns are t, the inputs "
                        f"{list(system.input_names)} and any of the states "
                        f"{list(system.state_names)}")
        if names.count(name) > 1:
            raise _fail(path, name, None, "column appears twice")
    for name in ("t", *system.input_names):
        if name not in names:
            raise _fail(path, name, None, "missing column")
    measured = tuple(i for i, s in enumerate(system.state_names) if s in names)
    if not measured:
        raise _fail(path, None, None, f"no state column: name at least one of "
                    f"{list(system.state_names)}")
    cols = ("t", *system.input_names, *(system.state_names[i] for i in measured))
    return [names.index(n) for n in cols], measured


def read_csv(path: str, system: System) -> Trajectory:
    """The trajectory in the CSV file ``path`` (see the module docstring), checked."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise _fail(path, None, None, "empty file (no header)")
    pos, measured = _header(path, system, rows[0])
    width, body = len(rows[0]), rows[1:]
    n, nu = len(body), system.nu
    t, u = np.empty(n), np.full((n, nu), np.nan)
    x = np.full((n, system.nx), np.nan)
    for r, row in enumerate(body):
        if len(row) != width:
            raise _fail(path, None, r + 1, f"has {len(row)} cells, the header {width}")
        t[r] = _parse_float(path, "t", r + 1, row[pos[0]], False)
        for j in range(nu):
            u[r, j] = _parse_float(path, system.input_names[j], r + 1, row[pos[1 + j]],
                                   r == n - 1)
        for k, i in enumerate(measured):
            x[r, i] = _parse_float(path, system.state_names[i], r + 1, row[pos[1 + nu + k]],
                                   True)
    check(path, system, t, u, x, measured)
    return Trajectory(t, u, x, measured, os.path.abspath(path))


def read_npz(path: str, system: System) -> Trajectory:
    """The measured trajectory of a ``closed_loop.npz`` record, checked."""
    try:
        with np.load(path) as rec:
            missing = [k for k in ("t", "u", "x_measured") if k not in rec]
            if missing:
                raise _fail(path, missing[0], None, "missing record (a closed_loop.npz holds t, "
                            "u and x_measured)")
            t, u, xm = (np.asarray(rec[k], np.float64) for k in ("t", "u", "x_measured"))
    except (OSError, ValueError) as err:
        if isinstance(err, DataError):
            raise
        raise _fail(path, None, None, f"not a readable .npz file ({err})") from err
    if xm.ndim != 2 or xm.shape[1] != system.nx or u.shape != (xm.shape[0], system.nu):
        raise _fail(path, "x_measured", None, f"shapes x_measured {xm.shape}, u {u.shape} do not "
                    f"fit system {system.name!r} ({system.nx} states, {system.nu} inputs)")
    measured = tuple(int(i) for i in np.flatnonzero(~np.all(np.isnan(xm), axis=0)))
    if not measured:
        raise _fail(path, "x_measured", None, "no state was measured")
    traj = Trajectory(t[: xm.shape[0]], u, xm, measured, os.path.abspath(path))
    check(path, system, *traj[:3], measured)
    return traj


def read(path: str, system: System) -> Trajectory:
    """The trajectory in ``path``: a ``.csv`` file or a ``closed_loop.npz`` record."""
    if not os.path.isfile(path):
        raise _fail(path, None, None, "no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".csv":
        return read_csv(path, system)
    if ext == ".npz":
        return read_npz(path, system)
    raise _fail(path, None, None, f"unknown format {ext!r}: give a .csv file or a "
                "closed_loop.npz")


def csv_text(system: System, t: np.ndarray, u: np.ndarray, x: np.ndarray,
             measured: tuple[int, ...] | None = None) -> str:
    """The CSV text of a trajectory: ``t`` (N,), ``u`` (N, nu) (NaN: empty cell), ``x`` (N, nx)
    and the ``measured`` state indices (default: all), full float64 precision."""
    measured = tuple(range(system.nx)) if measured is None else tuple(measured)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", *system.input_names, *(system.state_names[i] for i in measured)])
    cell = lambda v: "" if math.isnan(v) else repr(float(v))  # noqa: E731
    for r in range(len(t)):
        w.writerow([cell(t[r]), *(cell(v) for v in u[r]), *(cell(x[r, i]) for i in measured)])
    return buf.getvalue()


def write_csv(path: str, system: System, t: np.ndarray, u: np.ndarray, x: np.ndarray,
              measured: tuple[int, ...] | None = None) -> None:
    """Write a trajectory as CSV (``csv_text``) to ``path`` atomically, after ``check``: data
    that ``read`` would refuse raises ``DataError`` and nothing is written."""
    t, u, x = (np.asarray(a, np.float64) for a in (t, u, x))
    measured = tuple(range(system.nx)) if measured is None else tuple(measured)
    check(path, system, t, u, x, measured)
    write_text(path, csv_text(system, t, u, x, measured))


def closed_loop_csv(system: System, records: dict[str, np.ndarray]) -> str:
    """The CSV text of a closed loop's measured records (``t``, ``u``, ``x_measured``)."""
    xm = np.asarray(records["x_measured"], np.float64)
    measured = tuple(int(i) for i in np.flatnonzero(~np.all(np.isnan(xm), axis=0)))
    return csv_text(system, np.asarray(records["t"])[: xm.shape[0]], records["u"], xm, measured)


def transitions(trajectories: list[Trajectory], system: System, horizon: int = 1) -> Transitions:
    """Every window of ``horizon`` consecutive grid steps in ``trajectories`` whose start state
    has every differential state measured and whose inputs are known.  Raises ``DataError``
    naming the file when a trajectory has no such window (for example when a differential state
    is never measured: the network needs the whole start state)."""
    if int(horizon) < 1:
        raise DataError(f"data horizon must be >= 1, got {horizon}")
    nd, h = system.n_diff, int(horizon)
    x0, us, ys = [], [], []
    for tr in trajectories:
        k = np.rint((tr.t - tr.t[0]) / system.dt).astype(int)
        found = 0
        for s in range(len(k) - h):
            if k[s + h] - k[s] != h or np.any(np.isnan(tr.x[s, :nd])) \
                    or np.any(np.isnan(tr.u[s:s + h])):
                continue
            x0.append(tr.x[s, :nd])
            us.append(tr.u[s:s + h])
            ys.append(tr.x[s + 1:s + 1 + h])
            found += 1
        if found == 0:
            missing = [system.state_names[i] for i in range(nd) if i not in tr.measured]
            why = (f"the differential states {missing} are not measured" if missing else
                   f"no {h} consecutive grid steps with a fully measured start")
            raise DataError(f"data file {tr.source!r}: no usable window of {h} step(s): {why}")
    y = np.stack(ys)
    return Transitions(np.stack(x0), np.stack(us), y, ~np.isnan(y),
                       tuple(tr.source for tr in trajectories))


def load(paths: list[str], system: System, horizon: int = 1) -> Transitions:
    """``transitions`` of the files ``paths`` (``read`` each)."""
    if not paths:
        raise DataError("no data files given")
    return transitions([read(p, system) for p in paths], system, horizon)


__all__ = ["GRID_TOL", "DataError", "Trajectory", "Transitions", "check", "closed_loop_csv",
           "csv_text",
           "load", "read", "read_csv", "read_npz", "transitions", "write_csv"]
