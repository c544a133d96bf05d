"""Controllers that hold a law's state: one agent in its local frame, or the stacked formation.

`AgentController` is what an agent node runs: it sees only its neighbours' relative positions
in its own frame, runs Algorithm 1 on the first one, then applies the law. `FormationController`
is the same computation stacked over all edges in the world frame, for the offline simulator;
tests check that the two agree (tests/test_laws.py).
"""
from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import funnel as fn
from . import laws
from .scenario import Scenario


@dataclass(frozen=True)
class EdgeView:
    """What an agent (or the formation) knows about its edges at one sample."""

    t: float
    e: np.ndarray  # (l,) distance errors
    e_upper: np.ndarray  # (l,) upper bounds e_bar(t)
    e_lower: np.ndarray  # (l,) signed lower bounds -e_underbar(t)
    margin: np.ndarray  # (l,) funnel margin; <= 0 means outside the funnel

    @property
    def outside(self) -> np.ndarray:
        return ~(self.margin > 0)


class AgentStep(NamedTuple):
    """An agent's output at one sample on Python floats: the command u_i^i (m,) and, per edge
    in `spec.neighbors` order, the EdgeView's numbers. What the agent node runs every period:
    building numpy arrays for a handful of numbers cost more than the law itself."""

    u: list
    e: list
    e_upper: list
    e_lower: list
    margin: list

    @property
    def outside(self) -> tuple:
        return tuple(not (x > 0) for x in self.margin)


def edge_view(t, dist, f: fn.Funnel, rho=None) -> EdgeView:
    """The view at time t from the edge lengths; `rho` = f.rho(t) if the caller has it."""
    e = dist - f.d
    rho = f.rho(t) if rho is None else rho
    up, lo = fn.upper_bound(f.d, f.b_up, rho), fn.lower_bound(f.d, f.b_lo, rho)
    return EdgeView(t=float(t), e=e, e_upper=up, e_lower=-lo, margin=fn.funnel_margin(e, up, lo))


@dataclass(frozen=True)
class AgentSpec:
    """Everything one agent is given: its own data, its neighbours' static data, the law."""

    agent: int
    neighbors: tuple[int, ...]
    d: tuple[float, ...]
    r_s: float
    r_c: float
    neighbor_r_s: tuple[float, ...]
    neighbor_r_c: tuple[float, ...]
    degree: int
    neighbor_degrees: tuple[int, ...]
    performance: fn.PerformanceSpec
    law: str
    k: float
    robust: laws.RobustParams
    dt: float  # control period; 0 = continuous time
    m: int
    gain_cap_scale: float = 0.75  # c of the aware law's cap (laws.gain_cap_scale); static scenario data

    @staticmethod
    def from_scenario(sc: Scenario, agent: int, law: str | None = None, dt: float | None = None) -> "AgentSpec":
        nb = sc.formation.neighbors(agent)
        deg = sc.formation.degrees
        law = law or sc.law
        return AgentSpec(
            agent=agent, neighbors=tuple(nb),
            d=tuple(float(sc.formation.all_distances[agent - 1, j - 1]) for j in nb),
            r_s=float(sc.r_s[agent - 1]), r_c=float(sc.r_c[agent - 1]),
            neighbor_r_s=tuple(float(sc.r_s[j - 1]) for j in nb),
            neighbor_r_c=tuple(float(sc.r_c[j - 1]) for j in nb),
            degree=int(deg[agent - 1]), neighbor_degrees=tuple(int(deg[j - 1]) for j in nb),
            performance=sc.performance, law=law, k=sc.k_for(law), robust=sc.robust,
            dt=sc.dt if dt is None else dt, m=sc.m, gain_cap_scale=sc.gain_cap_scale)


@dataclass
class AgentController:
    """One agent's PPC (or baseline) controller, in its own local frame."""

    spec: AgentSpec
    funnel: fn.Funnel | None = None
    d_hat: np.ndarray = field(default=None)  # robust_conventional's adaptive state (m,)

    def __post_init__(self):
        if self.d_hat is None:
            self.d_hat = np.zeros(self.spec.m)
        self.cap_weight = self.spec.gain_cap_scale * laws.metropolis_weights(
            self.spec.degree, np.asarray(self.spec.neighbor_degrees))
        self._edges = None  # per-edge constants as floats, once the funnel is known

    def ensure_funnel(self, relative) -> None:
        """Algorithm 1 on this first sample, if it has not run yet (InadmissibleInitialState)."""
        if self.funnel is None:
            s = self.spec
            dist = np.sqrt(np.einsum("ek,ek->e", np.asarray(relative, dtype=float), np.asarray(relative, dtype=float)))
            d = np.asarray(s.d)
            r_sij, r_cij = fn.combined_radii(s.r_s, np.asarray(s.neighbor_r_s), s.r_c,
                                             np.asarray(s.neighbor_r_c), s.performance.rc_rule)
            self.funnel = fn.funnel_from_initial_errors(dist - d, d, r_sij, r_cij, s.performance)

    def set_gain_cap_scale(self, c: float) -> None:
        """Run the aware law with the gain cap's scale c from now on (core/loop.py: the cap of a
        measured loop delay)."""
        self.spec = dataclasses.replace(self.spec, gain_cap_scale=c)
        self.cap_weight = c * laws.metropolis_weights(self.spec.degree, np.asarray(self.spec.neighbor_degrees))
        self._edges = None

    def command(self, t: float, relative) -> tuple[np.ndarray, EdgeView]:
        """u_i^i from the neighbours' relative positions R_i^T (q_j - q_i), (deg, m), in
        `spec.neighbors` order. The first call runs Algorithm 1 (and may raise
        InadmissibleInitialState)."""
        if self.funnel is None:
            return self._command_arrays(t, relative)
        out = self._command_floats(t, relative)
        return np.array(out.u), EdgeView(t=float(t), e=np.array(out.e), e_upper=np.array(out.e_upper),
                                         e_lower=np.array(out.e_lower), margin=np.array(out.margin))

    def step(self, t: float, relative) -> AgentStep:
        """`command` on Python floats: the same numbers (the same code after Algorithm 1's first
        sample), as an AgentStep."""
        if self.funnel is None:
            u, v = self._command_arrays(t, relative)
            return AgentStep(u.tolist(), v.e.tolist(), v.e_upper.tolist(), v.e_lower.tolist(), v.margin.tolist())
        return self._command_floats(t, relative)

    def _command_arrays(self, t, relative):
        s = self.spec
        qtilde = -np.asarray(relative, dtype=float)  # q~_ij = q_i - q_j = -(q_j - q_i)
        sq = np.einsum("ek,ek->e", qtilde, qtilde)
        dist = np.sqrt(sq)
        d = np.asarray(s.d)
        if self.funnel is None:
            r_sij, r_cij = fn.combined_radii(s.r_s, np.asarray(s.neighbor_r_s), s.r_c,
                                             np.asarray(s.neighbor_r_c), s.performance.rc_rule)
            self.funnel = fn.funnel_from_initial_errors(dist - d, d, r_sij, r_cij, s.performance)
        eta = sq - d * d
        g = laws.edge_gain(s.law, eta, t, self.funnel, qtilde_sq=sq, k=s.k, dt=s.dt,
                           cap_weight=self.cap_weight)
        if s.law == "robust_conventional":
            sum_eta = np.einsum("e,ek->k", eta, qtilde)
            u = laws.robust_command(sum_eta, self.d_hat, s.robust)
            self.d_hat = laws.robust_dhat_step(sum_eta, self.d_hat, s.robust, s.dt)
        else:
            u = laws.local_command(qtilde, s.k, g)
        return u, edge_view(t, dist, self.funnel)

    def _command_floats(self, t, relative) -> AgentStep:
        """The same law and view as `_command_arrays`, on Python floats (an agent's few edges)."""
        s = self.spec
        if self._edges is None:
            f = self.funnel
            rho_params = list(zip(*(np.asarray(a, dtype=float).tolist() for a in (f.rho0, f.rho_inf, f.a))))
            # Algorithm 1 gives every edge the scenario's rho0, rho_inf and a: then rho(t) is one
            # number per step (None: the funnel's edges differ, and each edge computes its own)
            self._rho_shared = rho_params[0] if len(set(rho_params)) == 1 else None
            self._edges = list(zip(*(np.asarray(a, dtype=float).tolist() for a in (
                f.d, f.d * f.d, f.b_up, f.b_lo, self.cap_weight)), rho_params))
        rows = relative.tolist() if isinstance(relative, np.ndarray) else relative
        law, k, dt = s.law, float(s.k), float(s.dt)
        shared = self._rho_shared
        rho = None if shared is None else fn.rho_value(t, *shared, math.exp)
        gain, upper, lower, margin_of = laws.edge_gain_scalar, fn.upper_bound, fn.lower_bound, fn.funnel_margin
        sqrt, mul = math.sqrt, operator.mul
        gs, e, up, lo, margin = [], [], [], [], []
        for (d, dd, b_up, b_lo, w, rho_edge), row in zip(self._edges, rows):
            sq = sum(map(mul, row, row))  # |q~|^2 (sum adds floats left to right on Python 3.11)
            if shared is None:
                rho = fn.rho_value(t, *rho_edge, math.exp)
            gs.append(gain(law, sq - dd, rho, b_up, b_lo, sq, k, dt, w))
            ei, upi, loi = sqrt(sq) - d, upper(d, b_up, rho, sqrt), lower(d, b_lo, rho, sqrt)
            e.append(ei), up.append(upi), lo.append(-loi)
            margin.append(margin_of(ei, upi, loi, min))
        # q~_ij = -(q_j - q_i) = -row, and negation is exact: sum_j v_j q~_ij = -sum_j v_j row,
        # summed over the edges in their order
        columns = list(zip(*rows)) if gs else [()] * s.m
        if law == "robust_conventional":  # s = R^T eta in the agent's frame; g = eta
            p = s.robust
            s_eta = [-sum(map(mul, gs, column)) for column in columns]
            d_hat = self.d_hat.tolist()
            u = [laws.robust_command(x, dh, p, math.tanh) for x, dh in zip(s_eta, d_hat)]
            self.d_hat = np.array([laws.robust_dhat_step(x, dh, p, dt, math.exp, abs)
                                   for x, dh in zip(s_eta, d_hat)])
        else:  # laws.local_command: u = -sum_j k g q~_ij = sum_j (k g) row
            kgs = [k * g for g in gs]
            u = [float(sum(map(mul, kgs, column))) for column in columns]
        return AgentStep(u, e, up, lo, margin)


@dataclass
class FormationController:
    """The same laws stacked over the whole formation in the world frame (offline simulator)."""

    scenario: Scenario
    law: str
    dt: float  # 0 = continuous
    funnel: fn.Funnel = None

    def __post_init__(self):
        sc = self.scenario
        self.funnel = self.funnel or sc.initial_funnel()
        self.k = sc.k_for(self.law)
        self.edge_index = sc.formation.edge_index
        self.cap_weight = sc.gain_cap_scale * laws.edge_metropolis_weights(sc.formation)
        self.d = sc.formation.d
        self.edge_sum = laws.edge_sum_operator(self.edge_index, sc.n)
        self.rho = _rho_function(self.funnel)

    def command(self, t, q, d_hat=None):
        """World-frame commands (n, m) without the leader term, and the edge view.

        For robust_conventional, also returns s = R^T eta (n, m) for the D_hat update."""
        u, s, sq, rho = self._velocity(t, q, d_hat)
        return u, edge_view(t, np.sqrt(sq), self.funnel, rho), s

    def velocity(self, t, q, d_hat=None):
        """`command`'s (u, s) without the edge view, which the offline loop does not need: its
        Trajectory takes the errors and bounds from q afterwards."""
        return self._velocity(t, q, d_hat)[:2]

    def _velocity(self, t, q, d_hat):
        i, j = self.edge_index
        qtilde = q[i] - q[j]
        sq = np.einsum("ek,ek->e", qtilde, qtilde)
        eta = sq - self.d * self.d
        rho = self.rho(t)
        if self.law == "robust_conventional":
            s = laws.agent_edge_sum(eta, qtilde, self.edge_index, q.shape[0], self.edge_sum)
            return laws.robust_command(s, d_hat, self.scenario.robust), s, sq, rho
        g = laws.edge_gain(self.law, eta, t, self.funnel, qtilde_sq=sq, k=self.k, dt=self.dt,
                           cap_weight=self.cap_weight, rho=rho)
        return laws.stacked_command(qtilde, self.edge_index, q.shape[0], self.k, g, self.edge_sum), None, sq, rho


def _rho_function(f: fn.Funnel):
    """t -> rho(t) of every edge. The performance parameters are scenario-wide, so rho is one
    number per sample, computed once on floats (as each agent does, with math.exp) instead of
    once per edge."""
    r0, ri, a = (np.asarray(x, dtype=float) for x in (f.rho0, f.rho_inf, f.a))
    if r0.size and all(np.all(x == x.flat[0]) for x in (r0, ri, a)):
        r0, ri, a = float(r0.flat[0]), float(ri.flat[0]), float(a.flat[0])
        return lambda t: fn.rho_value(float(t), r0, ri, a, math.exp)
    return f.rho
