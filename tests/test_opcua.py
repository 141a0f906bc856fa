"""The plant network against a real asyncua server on localhost: the deterministic closed loop
over OPC UA equals ``closed_loop.run`` bitwise; injected faults are rejected, alarmed and
recorded, never escape; manual mode and a restart from the historian are bumpless; bad tags
and settings name their key."""

from __future__ import annotations

import asyncio
import datetime
import os
import socket
import time

import numpy as np
import pytest

pytest.importorskip("asyncua")

from pinn_jax import data, historian, opcua  # noqa: E402
from pinn_jax.cli import setup  # noqa: E402
from pinn_jax.cli.serve import serve  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _exp(case: str = "cstr", steps: int = 12, config_dir: str | None = None):
    """The case's experiment with one polished start (``mpc.polish=1``): the same cycle as the
    default's three, at half its compile time."""
    return setup.experiment(setup.compose_case(case, ["seed=0", "mpc.polish=1"],
                                               config_dir=config_dir), steps)


async def _loop(exp, ctrl, cycles, *, db=None, faults=(), actions=None, reject_limit=3):
    """A plant server and a service on one event loop; faults (cycle, kind, state, samples,
    value) are injected before the plant publishes that cycle's sample."""
    tags = opcua.default_tags(exp.system, exp.tracked)
    ep = f"opc.tcp://127.0.0.1:{_port()}/pinn_jax/"
    srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint, endpoint=ep,
                            seed=exp.seed, deterministic=True, plant_system=exp.plant_system)
    await srv.start()
    plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, exp.measured, exp.estimator,
                      exp.x0, exp.u_prev)
    settings = opcua.ServiceSettings(ep, deterministic=True, reject_limit=reject_limit)
    svc = opcua.Service(plan, tags, settings, db)
    rows = []
    try:
        await svc.connect()
        for k in range(cycles):
            for f in faults:
                if f[0] == k + 1:
                    srv.inject(*f[1:])
            if actions and k in actions:
                await actions[k](srv)
            rows.append(await svc.cycle())
            await svc.plant_obj.call_method(svc.advance)
        await svc.client.disconnect()
    finally:
        await srv.stop()
    return svc, srv, rows


@pytest.fixture(scope="module")
def cstr():
    exp = _exp()
    return exp, setup.controller(exp)


def test_deterministic_loop_over_opcua_equals_the_closed_loop_bitwise(cstr):
    exp, ctrl = cstr
    ref = exp.run(ctrl, progress=False)["records"]
    svc, srv, _ = asyncio.run(_loop(exp, ctrl, exp.steps))
    tr = srv.trajectory()
    assert np.array_equal(tr["u"], ref["u"])
    assert np.array_equal(tr["x_plant"], ref["x_plant"])
    summ = svc.summary()
    assert summ["rejected"] == 0 and summ["held"] == 0
    # the policy sample holds the solve; the cycle holds the policy sample
    assert all(p >= s for p, s in zip(svc.policy_ms, svc.solve_ms, strict=True))
    assert len(svc.policy_ms) == exp.steps
    assert 0.0 < summ["service_overhead_ms"]["median"] <= summ["overhead_ms"]["median"]


@pytest.mark.parametrize("kind,value,reason", [("nan", 0.0, "nan"), ("bad", 0.0, "status"),
                                               ("spike", 50.0, "range"),
                                               ("freeze", 0.0, "stale")])
def test_a_faulty_measurement_is_rejected_alarmed_recorded_and_the_moves_stay_feasible(
        cstr, tmp_path, kind, value, reason):
    exp, ctrl = cstr
    h = historian.Historian(str(tmp_path / "h.db"), historian.meta_of(exp.system))
    state = exp.system.state_names[0] if kind != "spike" else exp.system.state_names[0]
    samples = 3 if kind != "freeze" else 4
    svc, srv, rows = asyncio.run(_loop(exp, ctrl, exp.steps, db=h,
                                       faults=[(2, kind, state, samples, value)]))
    why = np.array([r["rejected"][0] for r in rows])
    assert np.any(why == opcua.REASONS.index(reason)), why
    assert any(f"{state}: {reason}" in "; ".join(r["alarms"]) for r in rows)
    u = np.asarray(srv.trajectory()["u"])
    lo, hi, du = exp.system.u_lo, exp.system.u_hi, exp.system.du_max
    assert np.all(u >= lo) and np.all(u <= hi)
    prev = np.vstack([exp.u_prev, u[:-1]])
    assert np.all(np.abs(u - prev) <= du * (1 + 1e-12))
    assert len(h.rows()) == exp.steps
    h.close()


def test_rejections_in_a_row_hold_the_last_move_with_an_alarm(cstr):
    exp, ctrl = cstr
    state = exp.system.state_names[1]
    svc, srv, rows = asyncio.run(_loop(exp, ctrl, 8, faults=[(2, "bad", state, 6, 0.0)],
                                       reject_limit=2))
    held = [r for r in rows if any("hold" in a for a in r["alarms"])]
    assert held and svc.summary()["held"] == len(held)
    u = srv.trajectory()["u"]
    first = rows.index(held[0])
    assert np.array_equal(u[first], u[first - 1])


def test_manual_mode_tracks_the_operator_and_auto_resumes_within_one_move(cstr):
    exp, ctrl = cstr
    u_op = np.clip(exp.u_prev + 0.5 * exp.system.du_max, exp.system.u_lo, exp.system.u_hi)

    async def manual(srv):
        await srv.nodes["mode"].write_value("manual")
        for j, v in enumerate(u_op):
            await srv.nodes[f"u{j}"].write_value(float(v))

    async def auto(srv):
        await srv.nodes["mode"].write_value("auto")

    svc, srv, rows = asyncio.run(_loop(exp, ctrl, 8, actions={3: manual, 6: auto}))
    u = srv.trajectory()["u"]
    assert [r["mode"] for r in rows][3:6] == ["manual"] * 3
    assert np.array_equal(u[5], u_op)  # the operator's input stands
    assert np.all(np.abs(u[6] - u[5]) <= exp.system.du_max * (1 + 1e-12))


def test_a_restarted_service_resumes_from_the_historian(cstr, tmp_path):
    exp, ctrl = cstr
    path = str(tmp_path / "h.db")
    h = historian.Historian(path, historian.meta_of(exp.system))
    asyncio.run(_loop(exp, ctrl, 4, db=h))
    h.close()
    h2 = historian.Historian(path, historian.meta_of(exp.system))
    plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, exp.measured, exp.estimator,
                      exp.x0, exp.u_prev)
    svc = opcua.Service(plan, opcua.default_tags(exp.system, exp.tracked),
                        opcua.ServiceSettings("opc.tcp://127.0.0.1:1/"), h2)
    last = h2.last()
    assert svc.k == 4 and not svc.first
    assert np.array_equal(svc.state.u_last, last["u"]) and np.array_equal(
        svc.state.plan, np.asarray(last["state"]["plan"]))
    h2.close()


def test_history_export_is_plant_data(cstr, tmp_path):
    exp, ctrl = cstr
    path = str(tmp_path / "h.db")
    h = historian.Historian(path, historian.meta_of(exp.system))
    _, srv, _ = asyncio.run(_loop(exp, ctrl, 6, db=h, faults=[(3, "nan", "T", 1, 0.0)]))
    h.close()
    from pinn_jax.cli.history import main

    out = tmp_path / "run.csv"
    assert main(["export", path, "--out", str(out)]) == 0
    tr = data.read(str(out), exp.system)
    assert tr.x.shape == (6, exp.system.nx) and np.isnan(tr.x[3, 1])
    assert np.array_equal(tr.u, srv.trajectory()["u"])
    assert main(["export", str(tmp_path / "none.db"), "--out", str(tmp_path / "x.csv")]) == 2
    assert not (tmp_path / "x.csv").exists()


def test_history_export_of_a_user_plant_names_the_config_dir(tmp_path, capsys):
    from pinn_jax.cli.history import main

    path = str(tmp_path / "h.db")
    historian.Historian(path, {**historian.meta_of(_exp().system), "system": "myplant"}).close()
    assert main(["export", path, "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "case 'myplant'" in err and "--config-dir" in err and "Traceback" not in err
    assert not (tmp_path / "x.csv").exists()


def test_historian_of_another_plant_is_refused(tmp_path):
    exp = _exp()
    path = str(tmp_path / "h.db")
    historian.Historian(path, historian.meta_of(exp.system)).close()
    with pytest.raises(ValueError, match="another plant"):
        historian.Historian(path, {**historian.meta_of(exp.system), "dt": 1.0})


def test_bad_tags_and_settings_name_their_key():
    exp = _exp()
    with pytest.raises(ValueError, match="opcua.tags.states.nope"):
        opcua.tag_map(exp.system, exp.tracked, {"states": {"nope": "ns=2;s=x"}})
    with pytest.raises(ValueError, match="opcua.tags.inputs.F"):
        opcua.tag_map(exp.system, exp.tracked, {"inputs": {exp.system.input_names[0]: 3}})
    cfg = setup.compose_case("cstr", ["opcua.staleness_s=0", "opcua.allow_insecure=true"])
    with pytest.raises(ValueError, match="opcua.staleness_s"):
        serve(cfg)
    with pytest.raises(ValueError, match="opcua.allow_insecure"):
        serve(setup.compose_case("cstr", []))
    cfg = setup.compose_case("cstr", ["opcua.publishing_ms=-5", "opcua.allow_insecure=true"])
    with pytest.raises(ValueError, match="opcua.publishing_ms=-5"):
        serve(cfg)


def test_an_unknown_node_id_is_refused_before_any_write(cstr):
    exp, ctrl = cstr

    async def go():
        tags = opcua.default_tags(exp.system, exp.tracked)
        ep = f"opc.tcp://127.0.0.1:{_port()}/pinn_jax/"
        srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint,
                                endpoint=ep, seed=0, deterministic=True)
        await srv.start()
        bad = tags._replace(inputs=("ns=2;s=no.such.input",) + tags.inputs[1:])
        plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, None, None, exp.x0,
                          exp.u_prev)
        try:
            with pytest.raises(ValueError, match="no.such.input"):
                await opcua.Service(plan, bad, opcua.ServiceSettings(ep)).connect()
            return [await srv.nodes[f"u{j}"].read_value() for j in range(exp.system.nu)]
        finally:
            await srv.stop()

    assert np.array_equal(asyncio.run(go()), exp.u_prev)


async def _run_with(exp, ctrl, cycles, event, *, db=None, security=(None, None), keep=None):
    """``Service.run`` for ``cycles`` deterministic cycles while ``event(srv)`` runs once the
    plant reaches sample 3 (a dropped connection, a restart)."""
    tags = opcua.default_tags(exp.system, exp.tracked)
    ep = f"opc.tcp://127.0.0.1:{_port()}/pinn_jax/"
    srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint, endpoint=ep,
                            seed=exp.seed, deterministic=True, security=security[0])
    await srv.start()
    plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, None, None, exp.x0,
                      exp.u_prev)
    svc = opcua.Service(plan, tags, opcua.ServiceSettings(ep, deterministic=True, cycles=cycles,
                                                          reconnect_s=0.1), db, security[1])

    async def trigger():
        while srv.state.k < 3:
            await asyncio.sleep(0.01)
        if event is not None:
            await event(srv)

    try:
        task = asyncio.create_task(trigger())
        summary = await svc.run()
        task.cancel()
    finally:
        if keep is not None:
            keep.update(k=srv.state.k, u=[await srv.nodes[f"u{j}"].read_value()
                                          for j in range(exp.system.nu)])
        await srv.stop()
    return svc, srv, summary


@pytest.mark.parametrize("event", ["drop", "restart"])
def test_the_loop_survives_a_dropped_connection_and_a_server_restart(cstr, tmp_path, event):
    exp, ctrl = cstr
    h = historian.Historian(str(tmp_path / "h.db"), historian.meta_of(exp.system))
    fn = (lambda srv: srv.drop()) if event == "drop" else (lambda srv: srv.restart(0.3))
    svc, srv, summary = asyncio.run(_run_with(exp, ctrl, 8, fn, db=h))
    assert summary["reconnects"] >= 1 and summary["cycles"] == 8
    assert [r["k"] for r in h.rows()] == list(range(8))
    u = srv.trajectory()["u"]
    assert len(u) == 8
    prev = np.vstack([exp.u_prev, u[:-1]])
    assert np.all(np.abs(u - prev) <= exp.system.du_max * (1 + 1e-12))
    h.close()


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    paths = opcua.make_certificates(str(d))
    users = d / "users"
    users.write_text("operator:" + opcua.hash_password("s3cret") + "\n")
    server = opcua.Security("SignAndEncrypt", paths["server_cert"], paths["server_key"],
                            users_file=str(users))
    client = lambda **kw: opcua.Security("SignAndEncrypt", paths["client_cert"],  # noqa: E731
                                         paths["client_key"], paths["server_cert"], **kw)
    return server, client


def test_a_secure_loop_runs_and_the_password_stays_out_of_the_record(cstr, certs, tmp_path):
    exp, ctrl = cstr
    server, client = certs
    h = historian.Historian(str(tmp_path / "h.db"), historian.meta_of(exp.system))
    sec = client(user="operator", password="s3cret")
    assert "s3cret" not in repr(sec)
    _, srv, summary = asyncio.run(_run_with(exp, ctrl, 4, None, db=h, security=(server, sec)))
    assert summary["cycles"] == 4 and len(srv.trajectory()["u"]) == 4
    h.close()
    assert b"s3cret" not in (tmp_path / "h.db").read_bytes()


@pytest.mark.parametrize("who,match", [("wrong password", "BadUserAccessDenied"),
                                       ("no certificate", "a certificate is needed"),
                                       ("anonymous", "BadUserAccessDenied")])
def test_refused_sessions_name_the_reason_and_write_nothing(cstr, certs, who, match):
    exp, ctrl = cstr
    server, client = certs
    sec = {"wrong password": client(user="operator", password="nope"),
           "no certificate": None, "anonymous": client()}[who]
    state, keep = {}, {}

    async def go():
        try:
            await _run_with(exp, ctrl, 2, None, security=(server, sec), keep=keep)
        except ValueError as err:
            state["err"] = str(err)

    asyncio.run(go())
    assert "refused" in state["err"] and match in state["err"]
    assert keep["k"] == 0 and np.array_equal(keep["u"], exp.u_prev)  # nothing reached the plant


def _server_thread(exp, port):
    """A deterministic plant server on its own event loop in a thread; (server, loop, stop)."""
    import threading

    tags = opcua.default_tags(exp.system, exp.tracked)
    srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint,
                            endpoint=f"opc.tcp://127.0.0.1:{port}/pinn_jax/", seed=exp.seed,
                            deterministic=True)
    loop = asyncio.new_event_loop()
    ready = threading.Event()

    def main():
        asyncio.set_event_loop(loop)
        loop.run_until_complete(srv.start())
        ready.set()
        loop.run_forever()

    threading.Thread(target=main, daemon=True).start()
    assert ready.wait(60)
    stop = lambda: asyncio.run_coroutine_threadsafe(srv.stop(), loop).result(30)  # noqa: E731
    return srv, loop, stop


@pytest.mark.slow
def test_kill_9_loses_no_committed_cycle_and_the_restart_is_bumpless(cstr, tmp_path):
    import os
    import signal
    import sqlite3
    import subprocess
    import sys
    import time

    exp, ctrl = cstr
    port = _port()
    srv, loop, stop = _server_thread(exp, port)
    db = str(tmp_path / "h.db")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "pinn_jax.serve", "case=cstr", "opcua.allow_insecure=true",
         "opcua.deterministic=true", f"opcua.endpoint=opc.tcp://127.0.0.1:{port}/pinn_jax/",
         f"opcua.historian={db}", f"hydra.run.dir={tmp_path / 'run'}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        t0 = time.time()
        while time.time() - t0 < 240:
            time.sleep(0.05)
            if os.path.exists(db):
                with sqlite3.connect(db) as con:
                    try:
                        if con.execute("SELECT COUNT(*) FROM cycles").fetchone()[0] >= 6:
                            break
                    except sqlite3.OperationalError:
                        pass
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        con = sqlite3.connect(db)
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        ks = [r[0] for r in con.execute("SELECT k FROM cycles ORDER BY k")]
        con.close()
        assert ks == list(range(len(ks))) and len(ks) >= 6
        h = historian.Historian(db, historian.meta_of(exp.system))
        last = h.last()
        plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, None, None, exp.x0,
                          exp.u_prev)
        svc = opcua.Service(plan, opcua.default_tags(exp.system, exp.tracked),
                            opcua.ServiceSettings(f"opc.tcp://127.0.0.1:{port}/pinn_jax/",
                                                  deterministic=True, cycles=2), h)
        summary = asyncio.run(svc.run())
        rows = h.rows()
        h.close()
    finally:
        stop()
        loop.call_soon_threadsafe(loop.stop)
    assert summary["cycles"] == 2 and rows[-2]["k"] == last["k"] + 1
    assert np.all(np.abs(rows[-2]["u"] - last["u"]) <= exp.system.du_max * (1 + 1e-12))


def test_a_solve_past_its_deadline_applies_the_shifted_plan_and_is_counted(cstr):
    exp, ctrl = cstr
    tags = opcua.default_tags(exp.system, exp.tracked)

    async def go():
        ep = f"opc.tcp://127.0.0.1:{_port()}/pinn_jax/"
        srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint,
                                endpoint=ep, seed=0, deterministic=False, time_factor=400.0)
        await srv.start()
        plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, None, None, exp.x0,
                          exp.u_prev)
        svc = opcua.Service(plan, tags, opcua.ServiceSettings(
            ep, time_factor=400.0, cycles=6, deadline_s=1e-5), None)
        try:
            return svc, await svc.run()
        finally:
            await srv.stop()

    svc, summary = asyncio.run(go())
    assert summary["overruns"] >= 5 and summary["cycles"] == 6
    u = np.asarray(svc.moves)
    assert np.all(u >= exp.system.u_lo) and np.all(u <= exp.system.u_hi)


@pytest.mark.slow
def test_deterministic_loop_over_opcua_equals_the_closed_loop_on_the_fourtank(monkeypatch):
    here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples",
                        "fourtank")
    monkeypatch.syspath_prepend(here)  # the plant module, as PYTHONPATH gives it to the CLIs
    exp = _exp("fourtank", 10, here)
    ctrl = setup.controller(exp)
    ref = exp.run(ctrl, progress=False)["records"]
    _, srv, _ = asyncio.run(_loop(exp, ctrl, exp.steps))
    assert np.array_equal(srv.trajectory()["u"], ref["u"])
    assert np.array_equal(srv.trajectory()["x_plant"], ref["x_plant"])


def test_a_cycle_that_raises_is_counted_and_alarmed_and_the_loop_goes_on(cstr, monkeypatch):
    exp, ctrl = cstr
    calls = {"n": 0}
    real = opcua.Service._solve

    def flaky(self, *a):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("injected")
        return real(self, *a)

    monkeypatch.setattr(opcua.Service, "_solve", flaky)
    svc, srv, summary = asyncio.run(_run_with(exp, ctrl, 5, None))
    assert summary["errors"] == 1 and summary["cycles"] == 4 and len(srv.trajectory()["u"]) == 5
    u = srv.trajectory()["u"]
    assert np.array_equal(u[2], u[1])  # the failed cycle wrote nothing: the input held


def _dv(value: float, stamp_s: float | None):
    from asyncua import ua

    stamp = None if stamp_s is None else opcua.EPOCH + datetime.timedelta(seconds=stamp_s)
    return ua.DataValue(ua.Variant(value, ua.VariantType.Double), SourceTimestamp=stamp)


def test_the_feed_stands_in_for_a_read_only_while_no_newer_sample_can_be_in_flight():
    feed = opcua.Feed([None] * 5, nx=2, nu=2, period_s=1.0)  # plant s = wall s
    feed.margin_s = 0.1
    assert feed.current(0.0) is None  # nothing cached yet
    for i in range(5):
        feed.note(i, _dv(float(i), 10.0), 0.5)  # the values at subscription, sample 10
    assert feed.current(0.6) is None  # sample 10 may be a period old: wait for a new one
    feed.note(0, _dv(5.0, 11.0), 1.02)  # sample 11, state 0 first (published at 1.0)
    assert feed.current(1.05) is None  # state 1 of the same sample may be on its way
    feed.note(1, _dv(6.0, 11.0), 1.03)
    assert [d.Value.Value for d in feed.current(1.5)] == [5.0, 6.0, 2.0, 3.0, 4.0]
    assert feed.current(1.95) is None  # sample 12 is due: it may be on its way
    feed.note(0, _dv(7.0, 12.0), 2.06)  # a late arrival: the smallest delay (0.02 s) stays
    assert feed.delay_s == pytest.approx(1.02 - 11.0)
    assert feed.current(2.1) is None  # state 1 has not moved yet
    assert feed.current(2.2) is not None  # ... nor a margin later: frozen, for the checks
    feed.note(1, _dv(6.0, 9.0), 2.3)  # an older stamp is not a newer sample
    assert feed.newest_s == pytest.approx((opcua.EPOCH.replace(second=12) - opcua.EPOCH)
                                          .total_seconds())
    # sample 12 was published at 2.02: a cycle start within the margin of a sample moves to
    # a margin after it
    assert feed.clear_of_samples(2.5) == pytest.approx(2.5)
    assert feed.clear_of_samples(2.05) == pytest.approx(2.12)
    assert feed.clear_of_samples(2.95) == pytest.approx(3.12)
    feed.wrote(np.array([7.0, 3.0]), 2.4)  # input 0 moved, input 1 held at its value
    assert feed.current(2.5) is None  # the move has not come back yet
    feed.note(2, _dv(7.0, None), 2.45)
    assert feed.current(2.5) is not None
    feed.alive = False  # a status change: the session is gone
    assert feed.current(2.5) is None


@pytest.mark.parametrize("phase_s", [pytest.param(0.05, marks=pytest.mark.slow), 0.0])
# between the samples; on them (the schedule moves off them)
def test_real_time_measurements_come_by_subscription_and_equal_a_read(cstr, monkeypatch,
                                                                      phase_s):
    exp, ctrl = cstr
    nx, nu = exp.system.nx, exp.system.nu
    tags = opcua.default_tags(exp.system, exp.tracked)
    factor = exp.system.dt * exp.system.seconds_per_time_unit / 0.1  # a 0.1 s cycle
    same: list[bool] = []
    real = opcua.Service._read

    async def checked(self):
        from asyncua import ua

        fed = None if self.feed is None else self.feed.current(time.monotonic())
        out = await real(self)
        if fed is not None:
            nodes = [*self.nodes["states"], *self.nodes["inputs"]]
            read = await self.client.read_attributes(nodes, ua.AttributeIds.Value)
            key = lambda d: (d.Value.Value, d.StatusCode.value, d.SourceTimestamp)  # noqa: E731
            same.append([key(d) for d in fed[:nx + nu]] == [key(d) for d in read])
        return out

    monkeypatch.setattr(opcua.Service, "_read", checked)

    async def go():
        ep = f"opc.tcp://127.0.0.1:{_port()}/pinn_jax/"
        srv = opcua.PlantServer(exp.system, tags, exp.x0, exp.u_prev, exp.setpoint,
                                endpoint=ep, seed=0, deterministic=False, time_factor=factor)
        await srv.start()
        plan = opcua.Plan(exp.system, ctrl, exp.settings, exp.tracked, None, None, exp.x0,
                          exp.u_prev)
        svc = opcua.Service(plan, tags, opcua.ServiceSettings(
            ep, time_factor=factor, cycles=15, phase_s=phase_s), None)
        run = asyncio.ensure_future(svc.run())
        while not svc.connections and not run.done():
            await asyncio.sleep(0.002)
        plant = asyncio.ensure_future(srv.run(3.0))  # samples every 0.1 s, the cycles between
        try:
            return await run
        finally:
            plant.cancel()
            await srv.stop()

    summary = asyncio.run(go())
    # reads: the first cycle (no sample since connecting), and those due at a sample before
    # its timing is known; on the samples every cycle would read without the schedule's move
    assert summary["cycles"] == 15 and summary["polled_reads"] <= 4
    assert len(same) >= 11 and all(same)
