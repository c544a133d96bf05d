"""The real-time loop measured before the first step (docs/reliability.md "Overloaded loops").

The world sends every agent the measurement of q(0) on its own topic, at the run's rate,
stamped at negative times on the run's grid; each agent answers with a zero command of the same
stamp, which the world never applies (robots stand still). Sustained means a p99 latency under
one period and under 1 % of the measurements unanswered. A rate that is not sustained is tried
again at 1/2, 1/4, ... of it, so that the world can name the highest rate this machine holds.
"""
from __future__ import annotations

import math
import time

import numpy as np
from rclpy.clock import Clock, ClockType

from ppc_formation_msgs_py import raw

PREROLL = 0.1  # the share of each attempt's first ticks left out (cold caches, first wake-ups)
MIN_TICKS = 20
DIVISORS = (1, 2, 4, 8, 16)  # the rates tried: rate / divisor, until one is sustained
UNANSWERED_LIMIT = 0.01


def sustained(latencies_s: np.ndarray, period_s: float) -> tuple[bool, float, float]:
    """(sustained, p99 latency in s, unanswered share) of an attempt's latencies (NaN: no answer)."""
    answered = latencies_s[np.isfinite(latencies_s)]
    unanswered = 1.0 - answered.size / max(latencies_s.size, 1)
    p99 = float(np.percentile(answered, 99)) if answered.size else math.inf
    return p99 < period_s and unanswered < UNANSWERED_LIMIT, p99, unanswered


class WarmUp:
    """Runs the attempts on the world's behalf; `done(ok, message)` is called once at the end."""

    def __init__(self, world, seconds: float, done):
        self.world, self.done = world, done
        rate = world.sc.rate_hz
        self.ticks = [max(MIN_TICKS, math.ceil(seconds * rate / m)) for m in DIVISORS]
        self._cursor = -sum(t * m for t, m in zip(self.ticks, DIVISORS))  # steps, increasing to 0
        self.attempt, self._tick_no = 0, 0
        self.results = []  # (rate, ok, p99, unanswered)
        self._sent = {}  # stamp ns -> (attempt, tick, wall sent)
        self._lat = None
        self._timer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

    def start(self) -> None:
        n, m = self.world.sc.n, DIVISORS[self.attempt]
        self._lat = np.full((self.ticks[self.attempt], n), np.nan)
        self._tick_no = 0
        self._timer = self.world.create_timer(m * self.world.sc.dt, self._tick, clock=self._steady)

    def _tick(self) -> None:
        if self._tick_no == len(self._lat):
            self._timer.cancel()
            self.world.destroy_timer(self._timer)
            # the last answers get the longest time a sustained loop takes: one period
            self._timer = self.world.create_timer(DIVISORS[self.attempt] * self.world.sc.dt, self._evaluate,
                                                  clock=self._steady)
            return
        ns = raw.warmup_stamp(self._cursor, self.world.sc.rate_hz)
        self._cursor += DIVISORS[self.attempt]
        self._sent[ns] = (self.attempt, self._tick_no, time.perf_counter())
        self._tick_no += 1
        self.world.publish_warmup(ns)

    def answered(self, agent_index: int, ns: int) -> None:
        """A zero command answering warm-up stamp ns arrived from agent_index (0-based)."""
        sent = self._sent.get(ns)
        if sent is None or sent[0] != self.attempt:
            return
        _, tick, wall = sent
        if np.isnan(self._lat[tick, agent_index]):
            self._lat[tick, agent_index] = time.perf_counter() - wall

    def _evaluate(self) -> None:
        self._timer.cancel()
        self.world.destroy_timer(self._timer)
        m = DIVISORS[self.attempt]
        rate = self.world.sc.rate_hz / m
        ok, p99, unanswered = sustained(self._lat[int(PREROLL * len(self._lat)):], 1.0 / rate)
        self.results.append((rate, ok, p99, unanswered))
        if ok or self.attempt + 1 == len(DIVISORS):
            return self.done(self.results[0][1], self.summary())
        self.attempt += 1
        self.start()

    def summary(self) -> str:
        rate, ok, p99, unanswered = self.results[0]
        head = (f"warm-up at {rate:g} Hz: p99 measurement -> command latency {p99 * 1e3:.3g} ms against a "
                f"period of {1e3 / rate:.3g} ms, {unanswered:.1%} of the measurements unanswered")
        if ok:
            return f"{head}: sustained"
        held = [r for r, good, _, _ in self.results if good]
        best = (f"the highest rate sustained here is {held[0]:g} Hz" if held
                else f"no rate down to {self.results[-1][0]:g} Hz was sustained")
        return f"{head}: {rate:g} Hz is not sustainable on this machine; {best}"
