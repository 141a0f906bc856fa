"""The service's measurements by subscription: the server pushes each change of the tags a
cycle reads (states, inputs, setpoints, mode) between cycles, so that a cycle takes them from
this cache instead of waiting on a read request.  The states come on a fast subscription
(``publishing_ms``, default 10 ms; at 0 an asyncua server sends no keep-alive and the client
takes the subscription for dead between samples); the inputs, setpoints and mode on one
publishing every quarter cycle, so that the echo of the cycle's own move arrives
after the cycle rather than inside its write, and an operator's setpoint or mode reaches the
next cycle.

The cache stands in for a read only when it holds what a read would return at that instant:

- every tag has a value, and a new measurement sample has arrived since the subscription began
  (the first values may be a period old);
- the plant's next sample is not yet due: the newest sample was published (its source
  timestamp plus the smallest publication delay seen) less than a sampling period less
  ``margin_s`` ago, so no newer one can be in flight;
- the newest sample is whole: every state carries its timestamp, or it arrived ``margin_s``
  ago and a state that did not move with it is left to the staleness check (a frozen value);
- every input written by the last cycle has come back (its value is the one written, or a
  change arrived after the write);
- the subscriptions are alive (a status change or a failed consumer ends the cache).

Otherwise the cycle reads, and the service counts it (``polled_reads``).  The notifications
carry the same ``DataValue`` (value, status, source timestamp) as a read, so the checks see
the same data either way.  Setpoints, mode and inputs written by others reach the cache within
a quarter cycle.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import numpy as np

from pinn_jax.opcua._plant import stamp_seconds

log = logging.getLogger("pinn_jax.serve")


class Feed:
    """The latest ``DataValue`` of each of ``nodes`` (order: ``nx`` states, then ``nu``
    inputs, then the rest), kept by two subscriptions; ``period_s`` is the sampling period in
    wall seconds and ``time_factor`` the plant seconds per wall second of the timestamps."""

    def __init__(self, nodes: list[Any], nx: int, nu: int, period_s: float,
                 time_factor: float = 1.0) -> None:
        self.nodes, self.nx, self.nu = nodes, nx, nu
        self.period_s, self.time_factor = float(period_s), float(time_factor)
        self.values: list[Any] = [None] * len(nodes)
        self.arrived = np.full(len(nodes), -np.inf)  # time.monotonic() of each last change
        self.stamp_s = np.full(nx, -np.inf)  # each state's source timestamp (s after EPOCH)
        self.newest_s = -np.inf  # the newest state timestamp
        self.newest_at = -np.inf  # when the first state of the newest sample arrived
        self.delay_s = np.inf  # the smallest arrival less timestamp (wall s) of a new sample
        self.written: tuple[float, np.ndarray] | None = None  # (time, inputs) of the last write
        self.interval_s = 0.0  # the server's revised publishing interval of the states
        self.margin_s = 0.0
        self.alive = True
        self.tasks: list[asyncio.Task[None]] = []

    async def start(self, client: Any, interval_ms: float) -> None:
        """Subscribe every node, each change (value, status or source timestamp) reported
        (``ValueError`` naming a node the server refuses)."""
        try:
            fast = await self._subscribe(client, float(interval_ms), range(self.nx))
            # the interval the server revised to (asyncua updates the parameters with it)
            self.interval_s = float(fast.parameters.RequestedPublishingInterval) / 1e3
            self.margin_s = self.interval_s + 0.05 * self.period_s
            await self._subscribe(client, 250.0 * self.period_s,
                                  range(self.nx, len(self.nodes)))
        except BaseException:
            await self.close()
            raise

    async def _subscribe(self, client: Any, interval_ms: float, which: range) -> Any:
        """One subscription of the nodes ``which`` (client handle: index + 1) and its
        consumer task."""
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
        self.tasks.append(asyncio.ensure_future(self._consume(sub)))
        results = await sub.create_monitored_items(items)
        bad = [self.nodes[i].nodeid.to_string() for i, r in zip(which, results, strict=True)
               if isinstance(r, ua.StatusCode)]
        if bad:
            raise ValueError(f"config opcua.tags: cannot subscribe {bad}")
        return sub

    async def _consume(self, sub: Any) -> None:
        """Note each change of ``sub``; a status change (the session or subscription lost)
        or a failure ends the cache, logged."""
        try:
            async for ev in sub:
                item = getattr(getattr(ev, "data", None), "monitored_item", None)
                if item is not None:
                    self.note(int(item.ClientHandle) - 1, item.Value, time.monotonic())
                elif getattr(ev, "notification", None) is not None:
                    self.alive = False
                    log.warning("subscription status %s: the cycles read until reconnected",
                                ev.notification.Status)
        except Exception as err:  # noqa: BLE001 - logged; the cycles read from now on
            self.alive = False
            log.warning("subscription consumer failed (%s: %s): the cycles read",
                        type(err).__name__, err)

    def note(self, i: int, dv: Any, now: float) -> None:
        """Node ``i`` changed to ``dv`` at ``now`` (monotonic s)."""
        self.values[i], self.arrived[i] = dv, now
        if i >= self.nx or dv.SourceTimestamp is None:
            return
        s = stamp_seconds(dv.SourceTimestamp)
        self.stamp_s[i] = s
        if s > self.newest_s:
            if np.isfinite(self.newest_s):  # a sample published since the subscription began
                self.delay_s = min(self.delay_s, now - s / self.time_factor)
            self.newest_s, self.newest_at = s, now

    def wrote(self, u: np.ndarray, now: float) -> None:
        """The cycle wrote the inputs ``u`` at ``now``."""
        self.written = (now, np.asarray(u, np.float64))

    def current(self, now: float) -> list[Any] | None:
        """The cached values in node order if they are what a read would return at ``now``
        (the rules above), else None."""
        if not self.alive or any(v is None for v in self.values) or not np.isfinite(
                self.delay_s):
            return None
        published = self.newest_s / self.time_factor + self.delay_s
        if now - published > self.period_s - self.margin_s:
            return None
        if np.any(self.stamp_s < self.newest_s) and now - self.newest_at < self.margin_s:
            return None
        if self.written is not None:
            t_w, u = self.written
            for j in range(self.nu):
                dv = self.values[self.nx + j]
                same = dv.Value is not None and dv.Value.Value == float(u[j])
                if not (same or self.arrived[self.nx + j] > t_w):
                    return None
        return list(self.values)

    def clear_of_samples(self, t: float) -> float:
        """The cycle start ``t`` (monotonic s), moved to ``margin_s`` after the plant's
        sample when it falls within ``margin_s`` of one (there the cache could be a sample
        behind and the cycle would read); ``t`` itself while the samples' timing is unknown."""
        if not np.isfinite(self.delay_s) or self.margin_s <= 0:
            return t
        published = self.newest_s / self.time_factor + self.delay_s
        since = (t - published) % self.period_s  # from the last sample due at or before t
        if since < self.margin_s:
            return t - since + self.margin_s
        if since > self.period_s - self.margin_s:
            return t - since + self.period_s + self.margin_s
        return t

    async def close(self) -> None:
        """Stop consuming (the service then closes the session, and the server its
        subscriptions with it, or at the session timeout when the connection is lost)."""
        for task in self.tasks:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - or the session is gone
                pass
        self.tasks = []
