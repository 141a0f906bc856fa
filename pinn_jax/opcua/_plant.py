"""A simulated plant as an OPC UA server: the reference integration of the plant's equations
(``closed_loop.plant_step``, with any ``plant.params`` mismatch) behind the tags of
``default_tags``, measurement noise as in ``closed_loop.run`` (``default_rng(seed)``, one row
per sample), faults injected on command.

Each measured state is a Double variable with a status code, a source timestamp (the plant
time of its sample, from the server's start), ``EngineeringUnits`` and ``EURange``; the
inputs, the setpoints and the controller's status tags are writable.  The clock either runs
in real time scaled by ``time_factor`` (plant time per wall time), or, ``deterministic``,
advances one sample per call of the ``advance`` method (the controller calls it after
writing its moves), which makes a closed loop over the network reproduce
``python -m pinn_jax.mpc`` bitwise.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
from typing import Any, NamedTuple

import numpy as np

from pinn_jax import closed_loop
from pinn_jax.opcua._tags import TagMap
from pinn_jax.systems.base import System

FAULTS = ("freeze", "nan", "bad", "spike", "clear", "drop", "restart")
"""Faults: on one measured state for some samples ``freeze`` (the last value and timestamp
held), ``nan`` (a NaN value, good status), ``bad`` (status BadSensorFailure), ``spike`` (the
value plus an offset in state units), ``clear`` (every fault on the state ended); on the
server ``drop`` (every client connection closed) and ``restart`` (the server stopped and
started again after ``value`` seconds, the plant running on)."""

EPOCH = _dt.datetime(2026, 1, 1, tzinfo=_dt.timezone.utc)
"""The wall-clock origin of the plant time in source timestamps (deterministic mode)."""


def stamp_seconds(stamp: _dt.datetime) -> float:
    """A source timestamp as seconds after ``EPOCH`` (a naive one taken as UTC)."""
    return (stamp.replace(tzinfo=EPOCH.tzinfo) - EPOCH).total_seconds()


class Fault(NamedTuple):
    """An active fault: its ``kind``, the samples left and the spike offset ``value``."""

    kind: str
    samples: int
    value: float


class PlantState(NamedTuple):
    """The simulated plant: sample ``k``, true state ``x`` (nx,), the trajectory so far
    (``xs`` (k + 1, nx), ``us`` (k, nu) applied) and the active faults per state."""

    k: int
    x: np.ndarray
    xs: list[np.ndarray]
    us: list[np.ndarray]
    faults: dict[int, Fault]


def _ua():
    from asyncua import ua

    return ua


class Plant:
    """One simulated plant on a plant server: its tags, the reference integration of
    ``plant_system`` (the plant's equations, with any parameter mismatch), its noise stream
    ``default_rng(seed)``, faults and trajectory.  ``setpoints`` (n_tracked,) the setpoints,
    or (N, n_tracked) an operator's schedule written on the setpoint tags at each sample
    (held after its end), from the sample at which the controller's heartbeat first
    appears (its first cycle)."""

    def __init__(self, system: System, tags: TagMap, x0: np.ndarray, u0: np.ndarray,
                 setpoints: np.ndarray, seed: int, plant_system: System | None = None) -> None:
        self.system, self.tags = system, tags
        self.plant = closed_loop.plant_step(plant_system or system)
        self.rng = np.random.default_rng(seed)
        sp = np.asarray(setpoints, np.float64)
        self.schedule = sp[None] if sp.ndim == 1 else sp
        x0 = np.asarray(x0, np.float64)
        self.state = PlantState(0, x0, [x0], [], {})
        self.u = np.asarray(u0, np.float64).copy()
        self.nodes: dict[str, Any] = {}
        self._last_meas: list[Any] = [None] * system.nx
        self.host: Any = None
        self.schedule_start: int | None = None

    async def add(self, server: Any, idx: int) -> None:
        """This plant's object, variables and methods in ``server``'s namespace ``idx``."""
        ua = _ua()
        self.nodes = {}
        obj = await server.nodes.objects.add_object(ua.NodeId.from_string(self.tags.plant),
                                                    self.tags.plant.rsplit("=", 1)[-1])
        await self._variables(obj, idx)
        await obj.add_method(ua.NodeId.from_string(self.tags.advance), "advance", self._advance,
                             [], [ua.VariantType.Int64])
        await obj.add_method(ua.NodeId.from_string(self.tags.fault), "fault", self._fault,
                             [ua.VariantType.String, ua.VariantType.String,
                              ua.VariantType.Int64, ua.VariantType.Double],
                             [ua.VariantType.String])

    async def _variables(self, obj: Any, idx: int) -> None:
        ua, s = _ua(), self.system
        lo, hi = s.physical_state_range
        for i, name in enumerate(s.state_names):
            v = await obj.add_variable(ua.NodeId.from_string(self.tags.states[i]), name, 0.0,
                                       varianttype=ua.VariantType.Double)
            await v.add_property(idx, "EURange", ua.Range(float(lo[i]), float(hi[i])))
            await v.add_property(idx, "EngineeringUnits", ua.EUInformation(
                DisplayName=ua.LocalizedText(s.state_units[i])))
            self.nodes[f"x{i}"] = v
        for j, name in enumerate(s.input_names):
            v = await obj.add_variable(ua.NodeId.from_string(self.tags.inputs[j]), name,
                                       float(self.u[j]), varianttype=ua.VariantType.Double)
            await v.add_property(idx, "EURange", ua.Range(float(s.u_lo[j]), float(s.u_hi[j])))
            await v.set_writable()
            self.nodes[f"u{j}"] = v
        for j, node in enumerate(self.tags.setpoints):
            v = await obj.add_variable(ua.NodeId.from_string(node), node.rsplit(".", 1)[-1],
                                       float(self.schedule[0, j]), varianttype=ua.VariantType.Double)
            await v.set_writable()
            self.nodes[f"sp{j}"] = v
        init = {"mode": ("auto", ua.VariantType.String), "heartbeat": (-1, ua.VariantType.Int64),
                "solve_ms": (0.0, ua.VariantType.Double), "alarms": ("", ua.VariantType.String),
                "guard": (False, ua.VariantType.Boolean), "overruns": (0, ua.VariantType.Int64)}
        for tag, node in self.tags.status.items():
            val, vt = init[tag]
            v = await obj.add_variable(ua.NodeId.from_string(node), tag, val, varianttype=vt)
            await v.set_writable()
            self.nodes[tag] = v

    def _measurement(self, i: int, value: float, stamp: _dt.datetime) -> Any:
        ua = _ua()
        f = self.state.faults.get(i)
        if f is not None and f.kind == "freeze" and self._last_meas[i] is not None:
            return self._last_meas[i]
        status = ua.StatusCode(ua.StatusCodes.Good)
        if f is not None and f.kind == "nan":
            value = float("nan")
        elif f is not None and f.kind == "spike":
            value = value + f.value
        elif f is not None and f.kind == "bad":
            status = ua.StatusCode(ua.StatusCodes.BadSensorFailure)
        return ua.DataValue(ua.Variant(float(value), ua.VariantType.Double), status, stamp, stamp)

    def _stamp(self) -> _dt.datetime:
        """The source timestamp of the current sample: its plant time after ``EPOCH``."""
        t = self.state.k * self.system.dt * self.system.seconds_per_time_unit
        return EPOCH + _dt.timedelta(seconds=t)

    async def _publish(self) -> None:
        """Write sample k's measurements (true state plus this sample's noise row)."""
        noise = self.rng.normal(0.0, self.system.noise_std, size=(self.system.nx,))
        xm = self.state.x + noise
        stamp = self._stamp()
        for i in range(self.system.nx):
            dv = self._measurement(i, float(xm[i]), stamp)
            await self.nodes[f"x{i}"].write_value(dv)
            self._last_meas[i] = dv
        self.state = self.state._replace(faults={
            i: f._replace(samples=f.samples - 1) for i, f in self.state.faults.items()
            if f.samples > 1})

    async def step(self) -> int:
        """Integrate one sample under the inputs now on the input tags; publish the next
        measurement; the new sample index."""
        async with self.host.lock:
            u = np.array([await self.nodes[f"u{j}"].read_value()
                          for j in range(self.system.nu)], np.float64)
            x = np.asarray(self.plant(self.state.x, u), np.float64)
            st = self.state
            if self.schedule_start is None and await self.nodes["heartbeat"].read_value() >= 0:
                self.schedule_start = st.k
            self.state = st._replace(k=st.k + 1, x=x, xs=[*st.xs, x], us=[*st.us, u])
            k = min(self.state.k - (self.schedule_start or 0), len(self.schedule) - 1)
            if len(self.schedule) > 1 and self.schedule_start is not None:
                for j in range(self.schedule.shape[1]):
                    await self.nodes[f"sp{j}"].write_value(float(self.schedule[k, j]))
            await self._publish()
            return self.state.k

    async def _advance(self, parent: Any) -> list[Any]:
        ua = _ua()
        if not self.host.deterministic:
            raise ua.UaStatusCodeError(ua.StatusCodes.BadNotSupported)
        return [ua.Variant(await self.step(), ua.VariantType.Int64)]

    async def _fault(self, parent: Any, kind: Any, state: Any, samples: Any, value: Any
                     ) -> list[Any]:
        ua = _ua()
        kind, state = str(kind.Value), str(state.Value)
        if kind in ("drop", "restart"):  # after the reply, which the drop would cut off
            host = self.host
            fn = host.drop if kind == "drop" else lambda: host.restart(float(value.Value))
            asyncio.get_running_loop().call_later(0.05, lambda: asyncio.ensure_future(fn()))
            return [ua.Variant(kind, ua.VariantType.String)]
        if kind not in FAULTS or state not in self.system.state_names:
            raise ua.UaStatusCodeError(ua.StatusCodes.BadInvalidArgument)
        self.inject(kind, state, int(samples.Value), float(value.Value))
        return [ua.Variant(f"{kind} on {state}", ua.VariantType.String)]

    def inject(self, kind: str, state: str, samples: int = 1, value: float = 0.0) -> None:
        """Start the fault ``kind`` (``FAULTS``) on the measured ``state`` from the next
        published sample on, for ``samples`` samples; ``ValueError`` naming a bad argument."""
        if kind not in FAULTS:
            raise ValueError(f"fault kind={kind!r}: must be one of {FAULTS}")
        if state not in self.system.state_names:
            raise ValueError(f"fault state={state!r}: must be one of {self.system.state_names}")
        i = self.system.state_names.index(state)
        faults = dict(self.state.faults)
        faults.pop(i, None)
        if kind != "clear":
            faults[i] = Fault(kind, max(int(samples), 1), float(value))
        self.state = self.state._replace(faults=faults)

    def trajectory(self) -> dict[str, np.ndarray]:
        """The true states (k + 1, nx) and the inputs applied (k, nu) so far."""
        return {"x_plant": np.stack(self.state.xs),
                "u": np.asarray(self.state.us, np.float64).reshape(-1, self.system.nu)}


class PlantServer:
    """Simulated plants behind one asyncua server at ``endpoint``: ``await start()``, then
    either ``await run(duration_s)`` (real time, every plant stepped each sample) or let
    each plant's controller call its ``advance`` (``deterministic``); ``await stop()``.
    With ``plants`` > 1 the plants are copies with their own tags (``{case}_{i}.x.CA``,
    ``default_tags(prefix=...)``) and noise seeds ``seed + i``; ``self.plants`` lists them,
    and ``state``, ``nodes``, ``step``, ``inject``, ``trajectory`` are the first one's."""

    def __init__(self, system: System, tags: TagMap, x0: np.ndarray, u0: np.ndarray,
                 setpoints: np.ndarray, *, endpoint: str, seed: int, deterministic: bool,
                 time_factor: float = 1.0, plant_system: System | None = None,
                 security: Any = None, plants: int = 1, tracked: tuple[int, ...] = ()
                 ) -> None:
        from pinn_jax.opcua._tags import default_tags

        self.system, self.endpoint = system, endpoint
        self.deterministic, self.time_factor = bool(deterministic), float(time_factor)
        self.security = security
        each = [tags] if plants == 1 else [default_tags(system, tracked, prefix=f"{system.name}_{i}")
                                           for i in range(plants)]
        self.plants = [Plant(system, t, x0, u0, setpoints, seed + i, plant_system)
                       for i, t in enumerate(each)]
        for p in self.plants:
            p.host = self
        self.server: Any = None
        self.lock = asyncio.Lock()

    @property
    def state(self) -> PlantState:
        return self.plants[0].state

    @property
    def nodes(self) -> dict[str, Any]:
        return self.plants[0].nodes

    async def step(self) -> int:
        return await self.plants[0].step()

    def inject(self, kind: str, state: str, samples: int = 1, value: float = 0.0) -> None:
        """``Plant.inject`` on the first plant."""
        self.plants[0].inject(kind, state, samples, value)

    def trajectory(self) -> dict[str, np.ndarray]:
        return self.plants[0].trajectory()

    async def start(self, publish: bool = True) -> None:
        """Build the address space and start serving; publishes sample 0 (``publish``)."""
        from asyncua import Server

        self.server = Server()
        await self.server.init()
        self.server.set_endpoint(self.endpoint)
        self.server.set_server_name(f"pinn_jax plant {self.system.name}")
        if self.security is not None:
            await self.security.apply_server(self.server)
        idx = await self.server.register_namespace(f"urn:pinn_jax:plant:{self.system.name}")
        if idx != 2:
            raise RuntimeError(f"plant namespace got index {idx}, the tags expect 2")
        for p in self.plants:
            await p.add(self.server, idx)
        await self.server.start()
        if publish:
            for p in self.plants:
                await p._publish()

    async def drop(self) -> None:
        """Close every client connection; the server keeps listening."""
        for t in list(self.server.iserver.asyncio_transports):
            t.close()

    async def restart(self, downtime_s: float = 0.5) -> None:
        """Stop the server, wait ``downtime_s``, start it again with the inputs, setpoints,
        status tags and last measurements it held (the plants themselves run on)."""
        async with self.lock:
            keep = [{k: await v.read_data_value() for k, v in p.nodes.items()
                     if not k.startswith("x")} for p in self.plants]
            await self.stop()
            await asyncio.sleep(downtime_s)
            await self.start(publish=False)
            for p, kept in zip(self.plants, keep, strict=True):
                for k, dv in kept.items():
                    await p.nodes[k].write_value(dv.Value)
                for i, dv in enumerate(p._last_meas):
                    if dv is not None:
                        await p.nodes[f"x{i}"].write_value(dv)

    async def run(self, duration_s: float) -> None:
        """Real time: one sample every ``dt`` of plant time divided by ``time_factor``, for
        ``duration_s`` seconds of wall time."""
        period = self.system.dt * self.system.seconds_per_time_unit / self.time_factor
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        i = 0
        while (i + 1) * period <= duration_s:
            i += 1
            await asyncio.sleep(max(0.0, t0 + i * period - loop.time()))
            for p in self.plants:
                await p.step()

    async def stop(self) -> None:
        """Stop serving."""
        if self.server is not None:
            await self.server.stop()
            self.server = None
