"""The service's measurements by subscription: the server pushes each change of the tags a
cycle reads (states, inputs, setpoints, mode) between cycles, so that a cycle takes them from
this cache instead of waiting on a read request.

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
        self.sub: Any = None
        self.task: asyncio.Task[None] | None = None

    async def start(self, client: Any, interval_ms: float) -> None:
        """Subscribe every node, each change (value, status or source timestamp) reported."""
        from asyncua import ua

        self.sub = await client.create_subscription(float(interval_ms), None)
        # the interval the server revised to (asyncua updates the parameters with it)
        self.interval_s = float(self.sub.parameters.RequestedPublishingInterval) / 1e3
        self.margin_s = self.interval_s + 0.05 * self.period_s
        flt = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
        items = []
        for i, node in enumerate(self.nodes):
            params = ua.MonitoringParameters(ClientHandle=i + 1, SamplingInterval=0.0,
                                             Filter=flt, QueueSize=1, DiscardOldest=True)
            items.append(ua.MonitoredItemCreateRequest(
                ItemToMonitor=ua.ReadValueId(NodeId=node.nodeid,
                                             AttributeId=ua.AttributeIds.Value),
                MonitoringMode=ua.MonitoringMode.Reporting, RequestedParameters=params))
        results = await self.sub.create_monitored_items(items)
        bad = [n.nodeid.to_string() for n, r in zip(self.nodes, results, strict=True)
               if isinstance(r, ua.StatusCode)]
        if bad:
            raise ValueError(f"config opcua.tags: cannot subscribe {bad}")
        self.task = asyncio.ensure_future(self._consume())

    async def _consume(self) -> None:
        async for ev in self.sub:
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
        """Stop consuming (the subscription goes with the session)."""
        if self.task is not None:
            self.task.cancel()
            try:
                await self.task
            except BaseException:  # noqa: BLE001 - cancelled, or the session already gone
                pass
            self.task = None
