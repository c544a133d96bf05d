"""The run's sim time now, as a real-time node sees it (docs/reliability.md "Stamps").

The world publishes step k at its timer's k-th tick, never before: at wall time W0 + t_k at the
earliest, for the time W0 of its first tick. The earliest arrival seen, min(wall - t) over the
/clock messages of a trusted writer (never over measurements: one accepted from an outsider would
move the origin its way), bounds W0 + the least latency from above,
so wall - that origin is a sim time no genuine stamp can be ahead of by more than the
latency's spread; a late or catching-up world only makes stamps look older. A world that
skipped ticks (a stall) has a later W0 from then on: the minimum is over the last WINDOW
stamps only. Before MIN_SAMPLES stamps the origin is not trusted (None).

In real time the world publishes /clock at every step, before that step's measurements and from
the same participant, so they reach a reader in that order: `latest_ns`, the newest /clock, is a
sim time no genuine measurement is ahead of at all.
"""
from __future__ import annotations

import struct
import time
from collections import deque

from rosgraph_msgs.msg import Clock as ClockMsg

from ppc_formation_msgs_py import qos, raw, topics

from .spin import take_queued
from .trust import WriterTrust

MIN_SAMPLES = 10
WINDOW = 64


class RunClock:
    def __init__(self, node, writers=("/world", "/player")):
        self._offsets = deque(maxlen=WINDOW)  # wall - sim of the last stamps taken, s
        self._origin = 0.0
        self.samples = 0
        self.latest_ns = None  # the newest /clock of a trusted writer
        self.trust = WriterTrust(node, topics.CLOCK, writers)
        self.sub = node.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, qos.CLOCK_LISTENER, raw=True,
                                            event_callbacks=self.trust.callbacks)
        self.trust.attach(self.sub)

    def _on_clock(self, data: bytes) -> None:
        if not self.trust.trusted:  # a /clock with a foreign writer could move the origin
            return
        try:
            ns = raw.stamp_ns(data)
        except struct.error:  # a truncated /clock is no clock
            return
        self.took(ns, time.perf_counter())

    def catch_up(self) -> int | None:
        """Take the /clock messages already queued (a node that was behind handles a measurement
        before the clocks that came with it); the newest /clock."""
        for data in take_queued(self.sub):
            self._on_clock(data)
        return self.latest_ns

    def took(self, ns: int, wall: float) -> None:
        """A /clock of the run, stamped ns, taken at `wall` (perf_counter)."""
        self.latest_ns = ns if self.latest_ns is None else max(self.latest_ns, ns)
        self._offsets.append(wall - ns / 1e9)
        self._origin = min(self._offsets)
        self.samples += 1

    def now_ns(self, wall: float | None = None) -> int | None:
        """The latest sim time the run can be at, at `wall` (default now); None until MIN_SAMPLES."""
        if self.samples < MIN_SAMPLES:
            return None
        return int(((time.perf_counter() if wall is None else wall) - self._origin) * 1e9)
