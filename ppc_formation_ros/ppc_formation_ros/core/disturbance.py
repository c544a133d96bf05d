"""Disturbance and leader-velocity profiles: sums of constants and sinusoids, from plain data.

Every profile is a finite sum  c + sum_k A_k wave_k(omega_k t + phi_k)  per coordinate, with
wave = sin or cos. That covers the paper's disturbances exactly, a constant, and band-limited
random noise (a seeded random-phase multisine). Such sums have closed-form integrals, so the
sampled simulator moves each agent by the *exact* integral of delta_i over a period.
No string is ever evaluated: terms are YAML mappings with numeric fields.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import ScenarioError

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True, eq=False)
class Profile:
    """A vector signal of a fixed shape ((n, m) for disturbances, (m,) for v_d)."""

    shape: tuple
    constant: np.ndarray  # shape
    index: np.ndarray  # (K,) flat index into shape
    amplitude: np.ndarray  # (K,)
    omega: np.ndarray  # (K,) rad/s, > 0
    phase: np.ndarray  # (K,)
    is_cos: np.ndarray  # (K,) bool

    @staticmethod
    def zero(shape) -> "Profile":
        e = np.zeros(0)
        return Profile(tuple(shape), np.zeros(shape), np.zeros(0, dtype=np.intp), e, e, e,
                       np.zeros(0, dtype=bool))

    @property
    def is_zero(self) -> bool:
        return not self.amplitude.size and not np.any(self.constant)

    def scaled(self, factor: float) -> "Profile":
        return Profile(self.shape, self.constant * factor, self.index, self.amplitude * factor,
                       self.omega, self.phase, self.is_cos)

    def _accumulate(self, per_term) -> np.ndarray:
        size = math.prod(self.shape)  # math.prod: np.prod on a tuple is slow on this per-step path
        return np.bincount(self.index, weights=per_term, minlength=size).reshape(self.shape)

    def value(self, t: float) -> np.ndarray:
        x = self.omega * t + self.phase
        w = np.where(self.is_cos, np.cos(x), np.sin(x))
        return self.constant + self._accumulate(self.amplitude * w)

    @cached_property
    def _onehot(self) -> np.ndarray:
        """(K, size): term k -> its flat coordinate, for `values`."""
        onehot = np.zeros((self.index.size, int(np.prod(self.shape))))
        onehot[np.arange(self.index.size), self.index] = 1.0
        return onehot

    def values(self, ts) -> np.ndarray:
        """value(t) for every t in ts, vectorized: (len(ts),) + shape."""
        ts = np.asarray(ts, dtype=float)
        x = np.outer(ts, self.omega) + self.phase
        w = self.amplitude * np.where(self.is_cos, np.cos(x), np.sin(x))  # (T, K)
        return (w @ self._onehot).reshape((len(ts),) + tuple(self.shape)) + self.constant

    def integral(self, t0: float, t1: float) -> np.ndarray:
        """The exact integral over [t0, t1], without the cancellation of cos(b) - cos(a).

        int sin = -(cos b - cos a)/w = 2 sin(m) sin(h)/w, int cos = (sin b - sin a)/w
        = 2 cos(m) sin(h)/w, with m the midpoint phase and h = w (t1 - t0)/2.
        """
        mid = self.omega * (0.5 * (t0 + t1)) + self.phase
        half = 0.5 * self.omega * (t1 - t0)
        w = np.where(self.is_cos, np.cos(mid), np.sin(mid))
        return self.constant * (t1 - t0) + self._accumulate(
            2.0 * self.amplitude * w * np.sin(half) / self.omega)

    def integrals(self, t0, t1) -> np.ndarray:
        """`integral` over many periods [t0[p], t1[p]] at once, (P,) + shape: the same operations
        in the same order (terms added one by one, as bincount does), so the same numbers."""
        t0 = np.asarray(t0, dtype=float)[:, None]
        t1 = np.asarray(t1, dtype=float)[:, None]
        mid = self.omega * (0.5 * (t0 + t1)) + self.phase
        half = 0.5 * self.omega * (t1 - t0)
        w = np.where(self.is_cos, np.cos(mid), np.sin(mid))
        per_term = 2.0 * self.amplitude * w * np.sin(half) / self.omega  # (P, K)
        acc = np.zeros((len(t0), math.prod(self.shape)))
        for term, flat in enumerate(self.index.tolist()):
            acc[:, flat] += per_term[:, term]
        span = (t1 - t0).reshape((-1,) + (1,) * len(self.shape))
        return self.constant * span + acc.reshape((-1,) + tuple(self.shape))

    def amplitude_bound(self) -> np.ndarray:
        """An upper bound of |value(t)| per coordinate, over all t."""
        return np.abs(self.constant) + self._accumulate(np.abs(self.amplitude))


def _num(data, key, path, default=None, positive=False):
    if key not in data:
        if default is None:
            raise ScenarioError(f"{path}.{key}", "is required")
        return default
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{path}.{key}", f"must be a number, got {v!r}")
    v = float(v)
    if not np.isfinite(v):
        raise ScenarioError(f"{path}.{key}", f"must be finite, got {v}")
    if positive and v <= 0:
        raise ScenarioError(f"{path}.{key}", f"must be > 0, got {v}")
    return v


def _axis(data, path, m):
    a = data.get("axis")
    if isinstance(a, str) and a in AXES and AXES[a] < m:
        return AXES[a]
    if isinstance(a, int) and not isinstance(a, bool) and 0 <= a < m:
        return a
    raise ScenarioError(f"{path}.axis", f"must be one of {list(AXES)[:m]} (or 0..{m - 1}), got {a!r}")


def _check_keys(data, allowed, path):
    if not isinstance(data, dict):
        raise ScenarioError(path, f"must be a mapping, got {type(data).__name__}")
    extra = set(data) - set(allowed)
    if extra:
        raise ScenarioError(path, f"unknown key(s) {sorted(map(str, extra))}; allowed: {sorted(allowed)}")


def parse_profile(components, *, n: int | None, m: int, path: str) -> Profile:
    """Build a Profile from a list of component mappings. n=None means a single (m,) vector
    (the leader velocity, no `agent` field); otherwise the shape is (n, m), agents 1..n."""
    shape = (m,) if n is None else (n, m)
    if components is None:
        return Profile.zero(shape)
    if not isinstance(components, list):
        raise ScenarioError(path, "must be a list of components")
    acc = _Components(n, m)
    for k, c in enumerate(components):
        p = f"{path}[{k}]"
        if not isinstance(c, dict):
            raise ScenarioError(p, "must be a mapping with a `type`")
        kind = c.get("type")
        if kind == "sinusoid":
            acc.sinusoid(c, p)
        elif kind == "constant":
            acc.constant(c, p)
        elif kind == "random":
            acc.random(c, p)
        else:
            raise ScenarioError(f"{p}.type", f"must be one of sinusoid, constant, random; got {kind!r}")
    return acc.profile(shape)


class _Components:
    """The sinusoids and the constant of a profile, as its components are read."""

    def __init__(self, n: int | None, m: int):
        self.n, self.m = n, m
        self.const = np.zeros((m,) if n is None else (n, m))
        self.idx, self.amp, self.om, self.ph, self.cos = [], [], [], [], []

    def agent_of(self, c, p):
        if self.n is None:
            return None
        a = c.get("agent")
        if isinstance(a, bool) or not isinstance(a, int) or not 1 <= a <= self.n:
            raise ScenarioError(f"{p}.agent", f"must be an agent id in 1..{self.n}, got {a!r}")
        return a

    def add(self, agent, axis: int, amplitude: float, omega: float, phase: float, cos: bool) -> None:
        self.idx.append(axis if agent is None else (agent - 1) * self.m + axis)
        self.amp.append(amplitude)
        self.om.append(omega)
        self.ph.append(phase)
        self.cos.append(cos)

    def sinusoid(self, c, p) -> None:
        _check_keys(c, {"type", "agent", "axis", "wave", "amplitude", "omega", "omega_pi", "phase"}, p)
        agent = self.agent_of(c, p)
        axis = _axis(c, p, self.m)
        wave = c.get("wave", "sin")
        if wave not in ("sin", "cos"):
            raise ScenarioError(f"{p}.wave", f"must be 'sin' or 'cos', got {wave!r}")
        if ("omega" in c) == ("omega_pi" in c):
            raise ScenarioError(p, "give exactly one of `omega` (rad/s) or `omega_pi` (multiples of pi rad/s)")
        omega = (_num(c, "omega", p, positive=True) if "omega" in c
                 else np.pi * _num(c, "omega_pi", p, positive=True))
        self.add(agent, axis, _num(c, "amplitude", p), omega, _num(c, "phase", p, default=0.0), wave == "cos")

    def constant(self, c, p) -> None:
        _check_keys(c, {"type", "agent", "value"}, p)
        agent = self.agent_of(c, p)
        v = c.get("value")
        numbers = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        arr = np.asarray(v, dtype=float) if numbers else None
        if arr is None or arr.shape != (self.m,) or not np.all(np.isfinite(arr)):
            raise ScenarioError(f"{p}.value", f"must be a list of {self.m} finite numbers, got {v!r}")
        if agent is None:
            self.const += arr
        else:
            self.const[agent - 1] += arr

    def random(self, c, p) -> None:
        _check_keys(c, {"type", "agents", "rms", "bandwidth_hz", "components", "seed"}, p)
        n = self.n
        agents = c.get("agents", list(range(1, (n or 1) + 1)) if n else None)
        if n is not None and (not isinstance(agents, list) or not agents or
                              any(isinstance(a, bool) or not isinstance(a, int) or not 1 <= a <= n for a in agents)):
            raise ScenarioError(f"{p}.agents", f"must be a non-empty list of agent ids in 1..{n}")
        rms = _num(c, "rms", p, positive=True)
        bw = _num(c, "bandwidth_hz", p, positive=True)
        ncomp = c.get("components", 16)
        seed = c.get("seed")
        if isinstance(ncomp, bool) or not isinstance(ncomp, int) or ncomp < 1:
            raise ScenarioError(f"{p}.components", f"must be a positive integer, got {ncomp!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"{p}.seed", f"must be a non-negative integer (required), got {seed!r}")
        rng = np.random.default_rng(seed)
        for agent in (agents if n is not None else [None]):
            for axis in range(self.m):
                f = rng.uniform(0.0, bw, size=ncomp)
                f = np.where(f <= 0.0, bw, f)
                phases = rng.uniform(0.0, 2.0 * np.pi, size=ncomp)
                for fk, pk in zip(f, phases):
                    self.add(agent, axis, rms * np.sqrt(2.0 / ncomp), 2.0 * np.pi * fk, pk, False)

    def profile(self, shape) -> Profile:
        return Profile(shape, self.const, np.asarray(self.idx, dtype=np.intp), np.asarray(self.amp, dtype=float),
                       np.asarray(self.om, dtype=float), np.asarray(self.ph, dtype=float),
                       np.asarray(self.cos, dtype=bool))
