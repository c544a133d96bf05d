"""The real-time loop's delay, measured: what an agent does about its own delay, and how the world
tells a loop that holds from one that is lost (docs/reliability.md "Overloaded loops").

- An agent estimates its loop delay from the age of the measurements it answers
  (`DelayEstimator`) and runs the aware law with the gain cap of that delay
  (`cap_scale_for_delay`), never of a hand-set constant.
- The world watches the age of every command it applies (`LoopWatch`) against the largest
  delay the law tolerates at this rate (core/feasibility.tolerated_delay_steps): an agent whose
  commands are older than that on more than OVERRUN_FRACTION of a window's steps has lost its
  loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import laws

#: the world's window over which late commands are counted, in steps (at least) and seconds, and
#: how many steps it needs before it judges: a burst of late commands (a stall of the machine) is
#: not a lost loop, a sustained share is (the rows of docs/realtime.md)
WINDOW_STEPS = 100
WINDOW_S = 0.5
MIN_STEPS = 50
#: the share of a window's steps whose applied command may be older than the tolerated delay
OVERRUN_FRACTION = 0.1
#: the agent's window of measured delays, in answered steps, the quantile it takes (the share of
#: late answers the world tolerates: OVERRUN_FRACTION), and the answers it needs before it judges
DELAY_WINDOW = 200
DELAY_QUANTILE = 0.9
DELAY_MIN_SAMPLES = 100


def cap_scale_for_delay(c_declared: float, d_declared: int, d: int) -> float:
    """The gain cap's scale c for a loop delay of d steps, from the c the scenario declared for
    d_declared: c is proportional to the fastest mode laws.delay_kappa(d) (laws.gain_cap_scale)."""
    if d == d_declared:
        return c_declared
    return c_declared * laws.delay_kappa(d) / laws.delay_kappa(d_declared)


def delay_steps(latency_s: float, rate_hz: float) -> int:
    """The periods a command of this loop latency is late by: it acts first on step j + floor(L / dt)."""
    return max(0, math.floor(latency_s * rate_hz + 1e-9))


class DelayEstimator:
    """An agent's loop latency from the measurements it answers, in real time: each answer adds
    the measurement's age when the command goes out, plus the smallest age at receipt seen so far
    as the command's own hop. `steps()` is the DELAY_QUANTILE of the last DELAY_WINDOW answers,
    in whole periods. Plain Python on an agent's hot path: numpy's first quantile costs 17 ms,
    which five agents at SCHED_FIFO paid at once, and the world with them."""

    def __init__(self, rate_hz: float, window: int = DELAY_WINDOW):
        self.rate_hz, self.window = rate_hz, window
        self._lat = [0.0] * window
        self._count = 0
        self._hop = math.inf

    def add(self, age_at_receipt_s: float, age_at_answer_s: float) -> None:
        self._hop = min(self._hop, max(0.0, age_at_receipt_s))
        self._lat[self._count % self.window] = max(0.0, age_at_answer_s) + self._hop
        self._count += 1

    @property
    def samples(self) -> int:
        return min(self._count, self.window)

    def latency_s(self) -> float:
        """The DELAY_QUANTILE of the window's loop latencies (0 before any answer): the
        ceil(q n)-th smallest."""
        n = self.samples
        if n == 0:
            return 0.0
        return sorted(self._lat[:n])[min(n - 1, math.ceil(DELAY_QUANTILE * n) - 1)]

    def steps(self) -> int:
        return delay_steps(self.latency_s(), self.rate_hz)


class DelayAdaptation:
    """An agent's aware law following its own measured delay: the declared bound d0 (and its cap
    scale c0) until the measured delay needs more, then the cap of the measured delay. `update`
    every REESTIMATE_EVERY answers returns the new (d, c) when d changes, else None."""

    REESTIMATE_EVERY = 25

    def __init__(self, rate_hz: float, declared_steps: int, declared_scale: float):
        self.estimator = DelayEstimator(rate_hz)
        self.d0, self.c0 = declared_steps, declared_scale
        self.d = declared_steps

    def add(self, age_at_receipt_s: float, age_at_answer_s: float) -> tuple[int, float] | None:
        est = self.estimator
        est.add(age_at_receipt_s, age_at_answer_s)
        if est._count % self.REESTIMATE_EVERY or est.samples < DELAY_MIN_SAMPLES:
            return None
        d = max(self.d0, est.steps())
        if d == self.d:
            return None
        self.d = d
        return d, cap_scale_for_delay(self.c0, self.d0, d)


class DelayProfile:
    """The largest loop delay, in periods, the law holds from each of `times` on
    (core/feasibility.tolerated_delay_profile's change points); a negative one is not watched."""

    def __init__(self, times, steps):
        self.times, self.steps = [float(t) for t in times], [int(d) for d in steps]
        self._i = 0

    @property
    def watched(self) -> bool:
        return any(d >= 0 for d in self.steps)

    def at(self, t: float) -> int:
        """d(t), for t not decreasing from call to call (a run's steps)."""
        while self._i + 1 < len(self.times) and self.times[self._i + 1] <= t:
            self._i += 1
        return self.steps[self._i]


@dataclass(frozen=True)
class Overrun:
    """A lost loop: which agent, when, and what was measured."""

    agent: int  # 1-based
    step: int
    tolerated: int  # the delay in periods the law held then
    late_share: float  # of the window's steps whose applied command was older than tolerated
    window: int  # steps
    starved: bool = False  # judged as every agent answered again after all were silent (LoopWatch.resumed)


class LoopWatch:
    """The world's count, per agent, of the steps in the last `window` whose applied command was
    older than the law tolerated then.

    An agent that has gone silent may have a dead process (the exit policy's case) or a starved
    one. Its steps are kept aside (`silent` in `record`): `resumed` counts them as late once the
    same process answers again, so a starved loop is an overrun; `forget` drops them for an agent
    whose process was replaced."""

    def __init__(self, n: int, rate_hz: float, window: int | None = None, fraction: float = OVERRUN_FRACTION):
        self.window = window or max(WINDOW_STEPS, math.ceil(WINDOW_S * rate_hz))
        self.fraction = fraction
        self._late = np.zeros((self.window, n), dtype=bool)
        self._aside = np.zeros((self.window, n), dtype=bool)  # late while silent: not counted yet
        self._count = np.zeros(n, dtype=np.int64)
        self.steps = 0
        self.late_steps = np.zeros(n, dtype=np.int64)  # over the whole run

    def record(self, k: int, ages: np.ndarray, tolerated: int, silent: np.ndarray | None = None) -> Overrun | None:
        """The ages (steps, per agent) of the commands applied over step k, when the law holds
        `tolerated` periods of delay, and which agents are silent; the first agent whose loop is
        lost, if any."""
        late = ages > tolerated
        aside = np.zeros_like(late) if silent is None else late & silent
        late &= ~aside
        slot = self.steps % self.window
        self._count += late
        self._count -= self._late[slot]
        self._late[slot], self._aside[slot] = late, aside
        self.steps += 1
        self.late_steps += late
        return self._lost(k, tolerated)

    def resumed(self, agent: int, k: int, tolerated: int) -> Overrun | None:
        """Agent `agent` (0-based) answers again from the same process: its silent steps in the
        window were late."""
        back = self._aside[:, agent]
        n_back = int(np.count_nonzero(back))
        if not n_back:  # it was silent alone (not set aside): nothing changes
            return None
        self._late[:, agent] |= back
        self._count[agent] += n_back
        self.late_steps[agent] += n_back
        back[:] = False
        return self._lost(k, tolerated, starved=True)

    def forget(self, agent: int) -> None:
        """Agent `agent`'s process was replaced: its silent steps were a dead process's."""
        self._aside[:, agent] = False

    def _lost(self, k: int, tolerated: int, starved: bool = False) -> Overrun | None:
        if self.steps < MIN_STEPS:
            return None
        worst = int(self._count.argmax())
        filled = min(self.steps, self.window)
        if self._count[worst] > self.fraction * filled:
            return Overrun(agent=worst + 1, step=k, tolerated=tolerated, late_share=float(self._count[worst] / filled),
                           window=self.window, starved=starved)
        return None
