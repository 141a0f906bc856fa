"""pinn_jax.data: the CSV and closed_loop.npz readers, their checks (file, column, row), the
writer and the transitions the data term fits."""

import os

import numpy as np
import pytest

import pinn_jax as pj
from pinn_jax import data
from pinn_jax.io import write_npz

SPEC = "tests.userplant:make"


@pytest.fixture
def lags():
    return pj.systems.get(SPEC)


def _traj(system, n=6):
    t = np.arange(n) * system.dt
    u = np.tile(system.u_nominal, (n, 1)) + 0.01 * np.arange(n)[:, None]
    x = np.tile(system.x_nominal, (n, 1)) + 0.001 * np.arange(n)[:, None]
    return t, u, x


def test_csv_round_trip_with_partial_measurement_and_open_last_input(tmp_path, lags):
    t, u, x = _traj(lags)
    u[-1] = np.nan
    path = str(tmp_path / "d.csv")
    data.write_csv(path, lags, t, u, x, measured=(1,))
    with open(path) as fh:
        assert fh.readline().strip() == "t,q1,q2,y2"
    tr = data.read(path, lags)
    assert tr.measured == (1,) and np.all(np.isnan(tr.x[:, 0]))
    np.testing.assert_array_equal(tr.x[:, 1], x[:, 1])
    np.testing.assert_array_equal(tr.u[:-1], u[:-1])
    assert np.all(np.isnan(tr.u[-1]))


def _write(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return str(path)


GOOD = "t,q1,q2,y1,y2\n0,0.9,0.6,0.5,0.5\n2,0.9,0.6,0.51,0.5\n4,1.0,0.6,0.52,0.5\n"


@pytest.mark.parametrize("edit, column, row, why", [
    (lambda s: s.replace("t,q1,q2,y1,y2", "t,q1,y1,y2"), "q2", None, "missing column"),
    (lambda s: s.replace("y2\n", "y3\n", 1), "y3", None, "unknown column"),
    (lambda s: s.replace("\n4,", "\n2,"), "t", 3, "does not increase"),
    (lambda s: s.replace("\n4,", "\n5,"), "t", 3, "not on the sampling grid"),
    (lambda s: s.replace("2,0.9,0.6,0.51", "2,nan,0.6,0.51"), "q1", 2, "not finite"),
    (lambda s: s.replace("0.52", "9.0"), "y1", 3, "outside the physical range"),
    (lambda s: s.replace("0.52", "abc"), "y1", 3, "is not a number"),
    (lambda s: s.replace("2,0.9,0.6,0.51", "2,,0.6,0.51"), "q1", 2, "empty cell"),
    (lambda s: s.replace("0,0.9,0.6", "0,9.5,0.6"), "q1", 1, "outside the physical input range"),
])
def test_bad_csv_names_the_file_column_and_row(tmp_path, lags, edit, column, row, why):
    path = _write(tmp_path, edit(GOOD))
    with pytest.raises(data.DataError) as exc:
        data.read(path, lags)
    msg = str(exc.value)
    assert path in msg and f"column {column!r}" in msg and why in msg
    if row is not None:
        assert f"row {row}" in msg


def test_write_refuses_bad_data_and_writes_nothing(tmp_path, lags):
    t, u, x = _traj(lags)
    x[2, 0] = np.inf
    path = tmp_path / "d.csv"
    with pytest.raises(data.DataError, match=r"column 'y1', row 3"):
        data.write_csv(str(path), lags, t, u, x)
    assert not path.exists()


def test_closed_loop_npz_and_csv_read_the_same(tmp_path, lags):
    t, u, x = _traj(lags, 5)
    xm = x.copy()
    xm[:, 0] = np.nan  # y1 not measured
    rec = {"t": np.append(t, 5 * lags.dt), "u": u, "x_measured": xm, "x_plant": np.vstack([x, x[-1]])}
    write_npz(str(tmp_path / "closed_loop.npz"), rec)
    a = data.read(str(tmp_path / "closed_loop.npz"), lags)
    (tmp_path / "cl.csv").write_text(data.closed_loop_csv(lags, rec))
    b = data.read(str(tmp_path / "cl.csv"), lags)
    assert a.measured == b.measured == (1,)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x[:, 1], b.x[:, 1])


def test_npz_without_records_and_unknown_suffix_are_refused(tmp_path, lags):
    write_npz(str(tmp_path / "r.npz"), {"u": np.zeros((3, 2))})
    with pytest.raises(data.DataError, match=r"column 't'.*missing record"):
        data.read(str(tmp_path / "r.npz"), lags)
    (tmp_path / "r.txt").write_text("t\n")
    with pytest.raises(data.DataError, match="unknown format"):
        data.read(str(tmp_path / "r.txt"), lags)
    with pytest.raises(data.DataError, match="no such file"):
        data.read(str(tmp_path / "none.csv"), lags)


def test_transitions_skip_gaps_and_need_the_whole_start_state(tmp_path, lags):
    t, u, x = _traj(lags, 6)
    keep = [0, 1, 2, 4, 5]  # a gap between t = 4 and t = 8
    path = str(tmp_path / "g.csv")
    data.write_csv(path, lags, t[keep], u[keep], x[keep])
    tr = data.load([path], lags)
    assert tr.x0.shape == (3, 2) and tr.u.shape == (3, 1, 2) and tr.mask.all()
    np.testing.assert_array_equal(tr.y[:, 0], x[[1, 2, 5]])
    two = data.load([path], lags, horizon=2)
    assert two.x0.shape[0] == 1 and two.u.shape == (1, 2, 2)
    part = str(tmp_path / "p.csv")
    data.write_csv(part, lags, t, u, x, measured=(0,))
    with pytest.raises(data.DataError, match=r"\['y2'\] are not measured"):
        data.load([part], lags)
    assert os.path.exists(part)


def test_closed_loop_save_writes_a_csv_the_reader_takes(tmp_path, lags):
    from pinn_jax import closed_loop

    t, u, x = _traj(lags, 4)
    rec = {"t": np.append(t, 4 * lags.dt), "u": u, "x_measured": x}
    closed_loop.save({"summary": {}, "records": rec}, str(tmp_path), system=lags)
    tr = data.read(str(tmp_path / "closed_loop.csv"), lags)
    np.testing.assert_array_equal(tr.x, x)
    assert (tmp_path / "closed_loop.npz").exists()
