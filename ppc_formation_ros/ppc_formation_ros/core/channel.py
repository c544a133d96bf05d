"""The channel-delay model: a seeded one-way delay on every measurement and every command.

Delay is MODELLED here (this machine's kernel has no netem); packet loss in multi-host runs is
real (nftables drops UDP packets). docs/conventions.md "Channel delay" is the reference.

- Each message draws its own delay uniformly in [delay_s - jitter_s, delay_s + jitter_s],
  clipped at 0: every measurement (world -> agent i, sample k) and every command
  (agent i -> world, answering step k).
- Lockstep and the offline `sampled` method count delay in whole control periods
  (`Channel.step_delays`); real time in seconds (`Channel.wall_delays`). Both draw the whole
  (n_steps + 1, n) array at once from two independent streams of the seed (measurements
  [seed, 0], commands [seed, 1]), so the world and the offline method get identical arrays.
- "Latest wins" (`newest_arrived`): a receiver uses the newest message that has arrived; one
  older than a message already delivered is discarded.

Step semantics, with src_m = newest_arrived(meas) and src_c = newest_arrived(cmd):
1. At step k, agent i computes its command from the measurement of sample src_m[k, i] (for
   src < 0, the history: the robots at rest at q(0) before t = 0, i.e. the measurement of
   q(0)), evaluated with ITS clock t_k (its funnel at t_k: it does not know the age). That
   command, including the leader's n v_d(t_k) which the leader agent adds, answers step k.
   robust_conventional's D_hat is the agent's own state, updated every step from what it
   computed.
2. The world applies over [t_k, t_{k+1}) the world-frame command that answered step
   src_c[k, i]; for src < 0, zero velocity.
With a zero channel (`Channel.zero`) src_m[k] = src_c[k] = k: exactly the undelayed loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError

#: a delay x rate must be this close to a whole number of steps (lockstep, offline)
STEP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Channel:
    """One-way delay (and its uniform jitter) of every message, in seconds, and its seed."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name, v in (("delay_ms", self.delay_s), ("jitter_ms", self.jitter_s)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                shown = f"{v * 1e3:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else repr(v)
                raise ScenarioError(f"channel.{name}", f"must be a finite number >= 0, got {shown}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ScenarioError("channel.seed", f"must be a non-negative integer, got {self.seed!r}")

    @property
    def zero(self) -> bool:
        """True when no message is delayed (delay and jitter both 0)."""
        return self.delay_s == 0.0 and self.jitter_s == 0.0

    def whole_steps(self, rate_hz: float) -> tuple[int, int]:
        """(delay, jitter) in whole control periods at rate_hz; ScenarioError if either is not
        a whole number of periods (lockstep and the offline method step in whole periods)."""
        out = []
        for name, v in (("delay_ms", self.delay_s), ("jitter_ms", self.jitter_s)):
            steps = v * rate_hz
            if abs(steps - round(steps)) > STEP_TOLERANCE * max(1.0, steps):
                raise ScenarioError(f"channel.{name}", f"{v * 1e3:g} is not a whole number of "
                                                      f"{1e3 / rate_hz:g} ms steps at {rate_hz:g} Hz")
            out.append(int(round(steps)))
        return out[0], out[1]

    def _streams(self):
        return np.random.default_rng([self.seed, 0]), np.random.default_rng([self.seed, 1])

    def step_delays(self, rate_hz: float, n_steps: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(meas, cmd): int64 arrays (n_steps + 1, n), the delay in whole steps of the message
        of sample k for agent i: D + a seeded uniform integer in [-J, J], clipped at 0."""
        d, j = self.whole_steps(rate_hz)
        shape = (n_steps + 1, n)
        out = []
        for rng in self._streams():
            draw = rng.integers(-j, j, size=shape, endpoint=True) if j else np.zeros(shape, dtype=np.int64)
            out.append(np.maximum(d + draw, 0).astype(np.int64))
        return out[0], out[1]

    def wall_delays(self, n_steps: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(meas, cmd): float arrays (n_steps + 1, n), the delay in seconds of each message in
        real time: continuous uniform in [delay_s - jitter_s, delay_s + jitter_s], clipped at 0."""
        shape = (n_steps + 1, n)
        out = []
        for rng in self._streams():
            draw = rng.uniform(-self.jitter_s, self.jitter_s, size=shape) if self.jitter_s else np.zeros(shape)
            out.append(np.maximum(self.delay_s + draw, 0.0))
        return out[0], out[1]


def newest_arrived(delays: np.ndarray) -> np.ndarray:
    """src[k, i] = max{j <= k : j + delays[j, i] <= k}, or -1 where no message has arrived yet.

    delays: non-negative integer steps (K, n), the message of sample j arriving at step
    j + delays[j, i]. Latest wins: a message older than one already delivered is discarded."""
    delays = np.asarray(delays)
    if delays.ndim != 2 or not np.issubdtype(delays.dtype, np.integer) or (delays < 0).any():
        raise ValueError("delays must be a 2-D array of non-negative integers")
    k_max, n = delays.shape
    rows = np.broadcast_to(np.arange(k_max)[:, None], delays.shape)
    arrival = rows + delays
    inside = arrival < k_max
    newest = np.full((k_max, n), -1, dtype=np.int64)  # newest sample arriving exactly at step a
    np.maximum.at(newest, (arrival[inside], np.broadcast_to(np.arange(n), delays.shape)[inside]), rows[inside])
    return np.maximum.accumulate(newest, axis=0)


def ceil_steps(seconds: float, rate_hz: float) -> int:
    """A delay in whole control periods, rounded up (a delay of 2.0000000001 periods is 2)."""
    return max(0, math.ceil(seconds * rate_hz - STEP_TOLERANCE * max(1.0, seconds * rate_hz)))
