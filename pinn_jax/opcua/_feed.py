"""The service's measurements by subscription: the server pushes each change of the tags a
cycle reads (states, inputs, setpoints, mode) between cycles, so that a cycle takes them from
this cache instead of waiting on a read request.  The states come on a fast subscription
(``publishing_ms``; 0: the server's fastest, at once for asyncua); the inputs, setpoints and
mode on one publishing every quarter cycle, so that the echo of the cycle's own move arrives
after the cycle rather than inside its write, and an operator's setpoint or mode reaches the
next cycle.

The cache stands in for a read only when it holds what a read would return at that instant:

- every tag has a value;
- the newest measurement sample arrived less than one sampling period less ``margin_s`` ago,
  so the plant's next sample is not yet due (one published but still in flight would make
  the cache a sample old);
- every input written by the last cycle has come back (its value is the one written, or a
  change arrived after the write).

Otherwise the cycle reads, and the service counts it (``polled_reads``).  The notifications
carry the same ``DataValue`` (value, status, source timestamp) as a read, so the checks see
the same data either way.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np


class Feed:
    """The latest ``DataValue`` of each of ``nodes`` (order: ``nx`` states, then ``nu``
    inputs, then the rest), kept by one subscription on ``client``."""

    def __init__(self, nodes: list[Any], nx: int, nu: int, period_s: float) -> None:
        self.nodes, self.nx, self.nu, self.period_s = nodes, nx, nu, float(period_s)
        self.values: list[Any] = [None] * len(nodes)
        self.arrived = np.full(len(nodes), -np.inf)  # time.monotonic() of each last change
        self.sample_at = -np.inf  # arrival of the newest measurement sample
        self.newest_stamp: Any = None
        self.written: tuple[float, np.ndarray] | None = None  # (time, inputs) of the last write
        self.interval_s = 0.0  # the server's revised publishing interval
        self.margin_s = 0.0
        self.tasks: list[asyncio.Task[None]] = []

    async def start(self, client: Any, interval_ms: float) -> None:
        """Subscribe every node, each change (value, status or source timestamp) reported."""
        fast = await self._subscribe(client, float(interval_ms), range(self.nx))
        # the interval the server revised to (asyncua updates the parameters with it)
        self.interval_s = float(fast.parameters.RequestedPublishingInterval) / 1e3
        self.margin_s = self.interval_s + 0.05 * self.period_s
        await self._subscribe(client, 250.0 * self.period_s, range(self.nx, len(self.nodes)))

    async def _subscribe(self, client: Any, interval_ms: float, which: range) -> Any:
        from asyncua import ua

        sub = await client.create_subscription(interval_ms, None)
        flt = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
        items = []
        for i in which:
            params = ua.MonitoringParameters(ClientHandle=i + 1, SamplingInterval=0.0,
                                             Filter=flt, QueueSize=1, DiscardOldest=True)
            items.append(ua.MonitoredItemCreateRequest(
                ItemToMonitor=ua.ReadValueId(NodeId=self.nodes[i].nodeid,
                                             AttributeId=ua.AttributeIds.Value),
                MonitoringMode=ua.MonitoringMode.Reporting, RequestedParameters=params))
        results = await sub.create_monitored_items(items)
        bad = [self.nodes[i].nodeid.to_string() for i, r in zip(which, results, strict=True)
               if isinstance(r, ua.StatusCode)]
        if bad:
            raise ValueError(f"config opcua.tags: cannot subscribe {bad}")
        self.tasks.append(asyncio.ensure_future(self._consume(sub)))
        return sub

    async def _consume(self, sub: Any) -> None:
        async for ev in sub:
            item = getattr(getattr(ev, "data", None), "monitored_item", None)
            if item is not None:
                self.note(int(item.ClientHandle) - 1, item.Value, time.monotonic())

    def note(self, i: int, dv: Any, now: float) -> None:
        """Node ``i`` changed to ``dv`` at ``now`` (monotonic s)."""
        self.values[i], self.arrived[i] = dv, now
        stamp = dv.SourceTimestamp
        if i < self.nx and stamp is not None and (self.newest_stamp is None
                                                  or stamp > self.newest_stamp):
            self.newest_stamp, self.sample_at = stamp, now

    def wrote(self, u: np.ndarray, now: float) -> None:
        """The cycle wrote the inputs ``u`` at ``now``."""
        self.written = (now, np.asarray(u, np.float64))

    def current(self, now: float) -> list[Any] | None:
        """The cached values in node order if they are what a read would return at ``now``
        (the rules above), else None."""
        if any(v is None for v in self.values):
            return None
        if now - self.sample_at > self.period_s - self.margin_s:
            return None
        if self.written is not None:
            t_w, u = self.written
            for j in range(self.nu):
                dv = self.values[self.nx + j]
                same = dv.Value is not None and dv.Value.Value == float(u[j])
                if not (same or self.arrived[self.nx + j] > t_w):
                    return None
        return list(self.values)

    async def close(self) -> None:
        """Stop consuming (the subscriptions go with the session)."""
        for task in self.tasks:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - or the session is gone
                pass
        self.tasks = []
