"""The controller as an OPC UA client service: each cycle it reads the measurements, checks
them (``_checks``), runs one sample of the closed-loop policy (``closed_loop.cycle``: the
estimator, the guarded MPC step, the fallback rules), writes the moves within the bounds and
move limits, writes its status tags and appends the cycle to the historian.

Modes (the operator-writable ``mode`` tag): ``auto`` moves the inputs; in ``manual`` and
``hold`` the service writes no move and tracks the inputs it reads back, so that a switch to
auto is bumpless.  Faults never escape the loop: a rejected measurement is replaced by the
model's prediction (or skipped by the estimator); ``reject_limit`` cycles in a row with a
rejection, or a failed predictor, hold the last move with an alarm; a lost connection is
retried with backoff and the loop resumes from the inputs read back.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any, NamedTuple

import numpy as np

from pinn_jax import closed_loop, mpc
from pinn_jax.opcua import _checks
from pinn_jax.opcua._errors import is_io_error, refusal, refused
from pinn_jax.opcua._feed import Feed
from pinn_jax.opcua._plant import stamp_seconds
from pinn_jax.opcua._state import state_from_json, state_json
from pinn_jax.opcua._tags import MODES, TagMap
from pinn_jax.systems.base import System

log = logging.getLogger("pinn_jax.serve")


class ServiceSettings(NamedTuple):
    """``opcua.*``: the server ``endpoint``; ``deterministic`` (advance the plant server one
    sample per cycle) or real time scaled by ``time_factor``; ``staleness_s`` (plant
    seconds a measurement may lag the newest one; None: 1.5 sampling periods);
    ``reject_limit`` (cycles in a row with a rejected measurement before holding);
    ``cycles`` (0: until stopped); the reconnect backoff, from ``reconnect_s`` doubling up
    to ``reconnect_max_s``; ``deadline_s``, the wall seconds a solve may take in real time
    before the shifted plan is applied instead (None: half the cycle; 0: no deadline, the
    solve runs in the event loop's thread); ``phase_s``, the
    offset of this loop's cycles (several loops in one process spread over the cycle);
    ``subscribe``, in real time the measurements by subscription between cycles (``Feed``;
    False, and always in deterministic mode: a read request every cycle) at the publishing
    interval ``publishing_ms`` (wall ms; 0: the server's fastest)."""

    endpoint: str
    deterministic: bool = False
    time_factor: float = 1.0
    staleness_s: float | None = None
    reject_limit: int = 3
    cycles: int = 0
    reconnect_s: float = 0.2
    reconnect_max_s: float = 5.0
    deadline_s: float | None = None
    phase_s: float = 0.0
    subscribe: bool = True
    publishing_ms: float = 10.0


class Plan(NamedTuple):
    """What the service controls: the system, the controller and its MPC settings, the
    tracked and measured states, the estimator, the start state and input."""

    system: System
    controller: closed_loop.Controller
    settings: mpc.MPCSettings
    tracked: tuple[int, ...]
    measured: tuple[int, ...] | None
    estimator: Any
    x0: np.ndarray
    u_prev: np.ndarray


class Service:
    """One control loop on an OPC UA server: ``await run()`` connects, cycles and returns a
    summary; ``moves`` holds every move written."""

    def __init__(self, plan: Plan, tags: TagMap, settings: ServiceSettings,
                 historian: Any = None, security: Any = None) -> None:
        self.plan, self.tags, self.s = plan, tags, settings
        self.historian, self.security = historian, security
        sysm = plan.system
        self.loop = closed_loop.build_loop(sysm, plan.controller, plan.settings, plan.x0,
                                           plan.u_prev, plan.measured, plan.estimator, None)
        self.state = closed_loop.start(self.loop, plan.settings, plan.x0, plan.u_prev)
        self.compile_s = closed_loop.compile_loop(self.loop, self.state, plan.x0, sysm.nx)
        self.k, self.first, self.mode = 0, True, "auto"
        self.period = sysm.dt * sysm.seconds_per_time_unit
        self.staleness = 1.5 * self.period if settings.staleness_s is None else float(
            settings.staleness_s)
        self.limits = closed_loop.input_limits(sysm)
        if settings.deadline_s is None and not settings.deterministic:
            self.s = settings._replace(deadline_s=0.5 * self.period / settings.time_factor)
        self.client: Any = None
        self.nodes: dict[str, list[Any]] = {}
        self.moves: list[np.ndarray] = []
        self.counts = {"cycles": 0, "rejected": 0, "held": 0, "reconnects": 0,
                       "overruns": 0, "late_cycles": 0, "predictor_failures": 0,
                       "guard_steps": 0, "errors": 0, "polled_reads": 0}
        self.start_lag_ms: list[float] = []
        self.solve_ms: list[float] = []
        self.cycle_ms: list[float] = []
        self.policy_ms: list[float] = []
        self.parts_ms: dict[str, list[float]] = {"read": [], "write": [], "historian": []}
        self.rejected_run = 0
        self.resync = False  # after a reconnect: the next move starts from the inputs read
        self.pending: Any = None  # a solve past its deadline, still running
        self.feed: Feed | None = None
        self.status_names: list[str] = []
        self.status_sent: dict[str, Any] = {}  # the status tags written on this connection
        self.connections = 0
        self._overruns_seen = 0
        if historian is not None:
            self._resume(historian.last())

    def _resume(self, last: dict[str, Any] | None) -> None:
        """Continue after the historian's last committed cycle: its controller state, mode
        and cycle count."""
        if last is None or last["state"] is None:
            return
        self.state = state_from_json(last["state"], self.state)
        self.k, self.first, self.mode = int(last["k"]) + 1, False, str(last["mode"])

    # ------------------------------------------------------------------ connection
    async def connect(self) -> None:
        """Connect and resolve every tag (``ValueError`` naming an unknown node id)."""
        from asyncua import Client, ua

        self.client = Client(self.s.endpoint, timeout=4)
        # a session lost with its connection (and its subscriptions) ends this soon on the
        # server; publishing and asyncua's keep-alive probes hold a live one open
        self.client.session_timeout = 1e3 * max(10.0, 3 * self.period / self.s.time_factor)
        if self.security is not None:
            await self.security.apply_client(self.client)
        try:
            await self.client.connect()
        except Exception as err:  # noqa: BLE001 - a refusal is a config error, else retried
            if refusal(err) is not None:
                raise refused(self.s.endpoint, err) from err
            raise
        t = self.tags
        groups = {"states": t.states, "inputs": t.inputs, "setpoints": t.setpoints,
                  "status": tuple(t.status[k] for k in sorted(t.status))}
        self.nodes = {g: [self.client.get_node(ua.NodeId.from_string(n)) for n in ids]
                      for g, ids in groups.items()}
        self.status_names = sorted(t.status)
        self.status_sent = {}
        self.mode_node = self.nodes["status"][self.status_names.index("mode")]
        every = [n for g in groups for n in self.nodes[g]]
        values = await self.client.read_attributes(every, ua.AttributeIds.NodeClass)
        for node, dv in zip(every, values, strict=True):
            if not dv.StatusCode.is_good():
                await self.client.disconnect()
                raise ValueError(f"config opcua.tags: node {node.nodeid.to_string()!r} is "
                                 f"unknown on {self.s.endpoint} ({dv.StatusCode.name})")
        self.plant_obj = self.client.get_node(ua.NodeId.from_string(t.plant))
        self.advance = self.client.get_node(ua.NodeId.from_string(t.advance))
        try:
            await self._subscribe()
        except ValueError:
            await self.client.disconnect()
            raise
        self.connections += 1

    async def _subscribe(self) -> None:
        """A new feed of the tags a cycle reads (none in deterministic mode or without
        ``subscribe``)."""
        if self.feed is not None:
            await self.feed.close()
            self.feed = None
        if self.s.subscribe and not self.s.deterministic:
            sysm = self.plan.system
            feed = Feed(self._read_nodes(), sysm.nx, sysm.nu,
                        self.period / self.s.time_factor, self.s.time_factor)
            await feed.start(self.client, self.s.publishing_ms)
            self.feed = feed

    def _read_nodes(self) -> list[Any]:
        """The nodes a cycle reads: the states, inputs, setpoints and the mode."""
        n = self.nodes
        return [*n["states"], *n["inputs"], *n["setpoints"], self.mode_node]

    async def _reconnect(self) -> None:
        """Retry the connection with doubling backoff until it holds."""
        wait = self.s.reconnect_s
        while True:
            self.counts["reconnects"] += 1
            try:
                if self.client is not None:
                    try:
                        await self.client.disconnect()
                    except Exception:  # the old session is gone either way
                        pass
                await self.connect()
                log.warning("reconnected to %s", self.s.endpoint)
                self.resync = True
                return
            except Exception as err:  # noqa: BLE001 - every failure retries
                if isinstance(err, ValueError):
                    raise
                log.warning("reconnect to %s failed (%s); retry in %.1f s", self.s.endpoint,
                            type(err).__name__, wait)
                await asyncio.sleep(wait)
                wait = min(2 * wait, self.s.reconnect_max_s)

    # ------------------------------------------------------------------ one cycle
    async def _read(self) -> tuple[_checks.Reading, np.ndarray, np.ndarray, str]:
        from asyncua import ua

        sysm = self.plan.system
        dvs = None if self.feed is None else self.feed.current(time.monotonic())
        if dvs is None:
            dvs = await self.client.read_attributes(self._read_nodes(), ua.AttributeIds.Value)
            self.counts["polled_reads"] += int(self.feed is not None)
        xs, us = dvs[:sysm.nx], dvs[sysm.nx:sysm.nx + sysm.nu]
        sps = dvs[sysm.nx + sysm.nu:-1]
        val = np.array([np.nan if d.Value is None or d.Value.Value is None else
                        float(d.Value.Value) for d in xs])
        code = np.array([int(d.StatusCode.value) for d in xs], np.int64)
        stamps = [d.SourceTimestamp for d in xs]
        secs = np.array([np.nan if s is None else stamp_seconds(s) for s in stamps])
        newest = np.nanmax(secs) if np.any(np.isfinite(secs)) else np.nan
        age = np.where(np.isfinite(secs), newest - secs, np.inf)
        u_read = np.array([float(d.Value.Value) for d in us], np.float64)
        sp = np.array([float(d.Value.Value) for d in sps], np.float64)
        mode = str(dvs[-1].Value.Value)
        return _checks.Reading(val, code, age), u_read, sp, mode

    def _measurement(self, reading: _checks.Reading, why: np.ndarray) -> np.ndarray:
        """The measurement the policy sees: rejected states replaced by the model's one-step
        prediction from the last state used (with an estimator: NaN, which it skips)."""
        xm = np.where(why == 0, reading.value, np.nan)
        if not np.any(why) or self.loop.est is not None or self.state.last_meas is None:
            return xm
        pred = np.asarray(self.loop.predict1(self.state.last_meas, self.state.last_u))
        return np.where(why == 0, xm, pred)

    def _solve(self, xm: np.ndarray, sp: np.ndarray, state: closed_loop.LoopState,
               first: bool) -> tuple[np.ndarray, closed_loop.LoopState, dict[str, Any]]:
        """One sample of the policy from ``state`` (pure: the service commits the result);
        the move, the next state and the record row."""
        t0 = time.perf_counter()
        sysm, st = self.plan.system, self.plan.settings
        rec = closed_loop.new_records(sysm, st, 1, xm)
        x_ref = np.zeros(sysm.nx)
        x_ref[np.asarray(self.plan.tracked)] = sp
        u, state = closed_loop.cycle(0, first, xm, x_ref, state, self.loop, st, rec)
        rec["policy_time_s"] = np.array([time.perf_counter() - t0])
        return u, state, rec

    def _overrun(self, xm: np.ndarray) -> tuple[np.ndarray, closed_loop.LoopState,
                                                dict[str, Any]]:
        """The move of a solve that missed its deadline, by the policy's rule for a rejected
        solve (``closed_loop.next_move``: the previous plan's next move, held over the plan);
        flagged as a fallback."""
        st, sysm, settings = self.state, self.plan.system, self.plan.settings
        move = closed_loop.next_move(False, closed_loop.no_solve(settings, sysm.nx), st.plan,
                                     st.u_last, self.first, self.limits)
        rec = closed_loop.new_records(sysm, settings, 1, xm)
        rec["fallback"][0] = True
        rec["x_estimate"][0] = xm
        rec["policy_time_s"] = np.zeros(1)
        state = st._replace(u_last=move.u, plan=move.plan, x_warm=move.x_warm)
        return np.asarray(move.u), state, rec

    async def _control(self, xm: np.ndarray, sp: np.ndarray, u_read: np.ndarray, hold: bool
                       ) -> tuple[np.ndarray | None, dict[str, Any], closed_loop.LoopState]:
        """One sample of the policy within the deadline (real time; the late solve is
        dropped and the shifted plan applied, counted in ``overruns``); the move to write
        (None: none in manual, hold or after a predictor failure), the record row and the
        controller's next state (the cycle commits it once the write went through)."""
        if self.pending is not None:  # a late solve still running: let it finish, unused
            await self.pending
            self.pending = None
        if self.s.deterministic or not self.s.deadline_s:
            u, state, rec = self._solve(xm, sp, self.state, self.first)
        else:
            task = asyncio.ensure_future(asyncio.to_thread(self._solve, xm, sp, self.state,
                                                           self.first))
            try:
                u, state, rec = await asyncio.wait_for(asyncio.shield(task), self.s.deadline_s)
            except (asyncio.TimeoutError, TimeoutError):
                self.pending = task
                self.counts["overruns"] += 1
                u, state, rec = self._overrun(xm)
        st = self.plan.settings
        if hold or self.mode != "auto" or bool(rec["predictor_failed"][0]):
            state = state._replace(u_last=u_read, plan=np.tile(u_read, (st.M, 1)),
                                   x_warm=np.full_like(state.x_warm, np.nan),
                                   last_u=None if state.last_meas is None else u_read)
            u = None
        return u, rec, state

    def _safe(self, u: np.ndarray, u_read: np.ndarray) -> np.ndarray:
        """``u`` within the input bounds and one move limit of the input read back."""
        lim = self.limits
        u = np.clip(u, np.maximum(lim.u_lo, u_read - lim.du_max),
                    np.minimum(lim.u_hi, u_read + lim.du_max))
        return np.asarray(u, np.float64)

    def _status(self, alarms: list[str], solve_ms: float, guard: bool
                ) -> tuple[dict[str, Any], list[Any], list[Any]]:
        """The status tags of this cycle that differ from those last written on this
        connection (the heartbeat always does): their values, nodes and variants."""
        from asyncua import ua

        kinds = {"heartbeat": ua.VariantType.Int64, "solve_ms": ua.VariantType.Double,
                 "alarms": ua.VariantType.String, "guard": ua.VariantType.Boolean,
                 "overruns": ua.VariantType.Int64}
        now = {"heartbeat": self.k, "solve_ms": float(solve_ms), "alarms": "; ".join(alarms),
               "guard": bool(guard), "overruns": self.counts["overruns"]}
        nodes = dict(zip(self.status_names, self.nodes["status"], strict=True))
        new = {k: v for k, v in now.items() if k in nodes and self.status_sent.get(k) != v}
        return new, [nodes[k] for k in new], [ua.Variant(v, kinds[k]) for k, v in new.items()]

    async def cycle(self) -> dict[str, Any]:
        """One cycle: read, check, solve, write, record; the historian row."""
        from asyncua import ua

        t0 = time.perf_counter()
        reading, u_read, sp, mode = await self._read()
        t_read = time.perf_counter()
        if mode not in MODES:
            mode = "hold"
        self.mode = mode
        sysm = self.plan.system
        why = _checks.check(sysm, reading, self.staleness)
        alarms = _checks.alarms(sysm, why)
        self.rejected_run = self.rejected_run + 1 if np.any(why) else 0
        self.counts["rejected"] += int(np.any(why))
        hold = self.rejected_run >= self.s.reject_limit
        if hold:
            alarms.append(f"measurements rejected {self.rejected_run} cycles in a row: hold")
        if self.resync:  # bumpless after a reconnect: from the inputs the plant holds
            self.state = self.state._replace(u_last=u_read)
            self.resync = False
        u, rec, state = await self._control(self._measurement(reading, why), sp, u_read, hold)
        if bool(rec["predictor_failed"][0]):
            self.counts["predictor_failures"] += 1
            alarms.append("predictor failed: hold")
        if bool(rec["fallback"][0]) and self.counts["overruns"] > self._overruns_seen:
            alarms.append("solve overran its deadline: the shifted plan applied")
        self._overruns_seen = self.counts["overruns"]
        solve_ms = 1e3 * float(rec["solve_time_s"][0])
        status, nodes, vals = self._status(alarms, solve_ms, bool(rec["guard_active"][0]))
        if u is not None:  # the moves first, then the status, in one request
            u = self._safe(u, u_read)
            nodes = [*self.nodes["inputs"], *nodes]
            vals = [*(ua.Variant(float(v), ua.VariantType.Double) for v in u), *vals]
        t_write = time.perf_counter()
        await self.client.write_values(nodes, vals)
        t_written = time.perf_counter()
        self.state, self.first = state, False
        self.status_sent.update(status)
        if self.feed is not None and u is not None:
            self.feed.wrote(u, time.monotonic())
        applied = u_read if u is None else u
        self.counts["held"] += int(u is None and self.mode == "auto")
        self.counts["guard_steps"] += int(rec["guard_active"][0])
        row = {"k": self.k, "t": self.k * sysm.dt, "wall_time": time.time(), "mode": self.mode,
               "x_raw": reading.value, "status": reading.status, "rejected": why,
               "x_estimate": rec["x_estimate"][0], "setpoint": sp, "u": applied,
               "solve_ms": solve_ms, "guard": bool(rec["guard_active"][0]),
               "guard_bound": float(rec["guard_bound"][0]), "alarms": alarms,
               "state": state_json(self.state)}
        if self.historian is not None:
            self.historian.append(row)
        t_end = time.perf_counter()
        for part, ms in (("read", t_read - t0), ("write", t_written - t_write),
                         ("historian", t_end - t_written)):
            self.parts_ms[part].append(1e3 * ms)
        self.moves.append(np.asarray(applied))
        self.solve_ms.append(solve_ms)
        self.policy_ms.append(1e3 * float(rec["policy_time_s"][0]))
        self.cycle_ms.append(1e3 * (t_end - t0))
        self.counts["cycles"] += 1
        self.k += 1
        return row

    async def _cycle_error(self, err: BaseException) -> None:
        """A cycle that raised (not a lost connection): logged with its traceback, counted
        in ``errors`` and raised on the alarm tag; no move is written, so the inputs hold."""
        from asyncua import ua

        self.counts["errors"] += 1
        self.k += 1  # the sample goes by without a move
        log.error("cycle %d failed: %s: %s", self.k - 1, type(err).__name__, err, exc_info=err)
        alarm = f"cycle {self.k - 1} failed ({type(err).__name__}): inputs held"
        nodes = dict(zip(self.status_names, self.nodes["status"], strict=True))
        if "alarms" in nodes:
            try:
                await self.client.write_values([nodes["alarms"]],
                                               [ua.Variant(alarm, ua.VariantType.String)])
                self.status_sent["alarms"] = alarm
            except Exception:  # noqa: BLE001 - the alarm is best effort; the count is not
                pass

    async def run(self) -> dict[str, Any]:
        """Cycle until ``settings.cycles`` are done (0: until cancelled); the summary."""
        from asyncua import ua

        await self.connect()
        loop = asyncio.get_running_loop()
        period = self.period / self.s.time_factor
        t_next = loop.time() + self.s.phase_s
        await asyncio.sleep(self.s.phase_s)
        done, advance = 0, False
        try:
            while self.s.cycles == 0 or done < self.s.cycles:
                try:
                    if not advance:
                        self.start_lag_ms.append(1e3 * max(0.0, loop.time() - t_next))
                        await self.cycle()
                        advance = self.s.deterministic
                    if advance:
                        await self.plant_obj.call_method(self.advance)
                        advance = False
                except Exception as err:  # noqa: BLE001 - no fault escapes the loop
                    if refusal(err) is not None:
                        raise refused(self.s.endpoint, err) from err
                    if not is_io_error(err) and not isinstance(err, ua.UaStatusCodeError):
                        await self._cycle_error(err)  # the inputs hold; counted, alarmed
                        advance = self.s.deterministic
                        continue
                    log.warning("cycle %d: %s: %s", self.k, type(err).__name__, err)
                    await self._reconnect()
                    continue
                done += 1
                if not self.s.deterministic:
                    t_next += period
                    if self.feed is not None:  # the schedule kept clear of the samples
                        t_next = self.feed.clear_of_samples(t_next)
                    if loop.time() > t_next:  # the cycle took longer than its period
                        self.counts["late_cycles"] += 1
                        t_next = loop.time()
                    await asyncio.sleep(max(0.0, t_next - loop.time()))
        finally:
            if self.feed is not None:
                await self.feed.close()
            try:
                await self.client.disconnect()
            except Exception:  # noqa: BLE001 - the connection may be gone already
                pass
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """Counts, and the median / p95 / p99 / max of the times (ms): ``solve_ms`` the MPC
        solve, ``policy_ms`` the whole sample of the closed-loop policy (the solve, the
        offset-free estimate or the estimator, the guard and the move rules: what a cycle of
        ``python -m pinn_jax.mpc`` runs), ``cycle_ms`` the whole cycle; ``overhead_ms`` is the
        cycle less the solve, ``service_overhead_ms`` the cycle less the policy sample (the
        communication, checks, historian and hand-offs the service adds), of which
        ``read_ms`` is the measurement read, ``write_ms`` the moves' and status tags' write
        and ``historian_ms`` the row's encoding and commit."""
        def stats(v: list[float]) -> dict[str, float]:
            a = np.asarray(v if v else [np.nan])
            return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
                    "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}

        return {**self.counts, "solve_ms": stats(self.solve_ms), "cycle_ms": stats(self.cycle_ms),
                "policy_ms": stats(self.policy_ms),
                "overhead_ms": stats(list(np.subtract(self.cycle_ms, self.solve_ms))),
                "service_overhead_ms": stats(list(np.subtract(self.cycle_ms, self.policy_ms))),
                "start_lag_ms": stats(self.start_lag_ms),
                **{f"{part}_ms": stats(v) for part, v in self.parts_ms.items()},
                "mode": self.mode, "compile_s": self.compile_s}
