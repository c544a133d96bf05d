"""The offline simulator: continuous time (the paper's ground truth) and sampled (the ROS oracle).

Plant (eq. singledyn): q_i' = u_i + delta_i(t), plus n v_d(t) on the leader (eq. u_single_maneuever).

`continuous`: scipy's LSODA on the full state (q, and D_hat for robust_conventional), with
RTOL/ATOL/MAX_STEP below and the closed loop's analytic Jacobian (`_ClosedLoop`); the solution
is sampled every 1/rate_hz seconds for the outputs.

`sampled` (zero-order hold, docs/conventions.md "Step semantics"): with dt = 1/rate_hz,
t_k = k dt for k = 0..N, N = round(duration * rate_hz):
  1. every agent measures q(t_k) and computes u_k (the leader adds n v_d(t_k));
  2. q(t_{k+1}) = q(t_k) + (t_{k+1} - t_k) u_k + int_{t_k}^{t_{k+1}} delta(t) dt, where the
     integral is exact (disturbances are sums of sinusoids, disturbance.Profile.integral);
  3. robust_conventional's D_hat advances by the exact solution of its linear ODE with the
     step-k input held.
The ROS world node calls `plant_step` with the same arguments, so it reproduces this to rounding.
With a channel delay (core/channel.py, docs/conventions.md "Channel delay"), step 1 uses each
agent's own delayed snapshot q(t_{src_m[k, i]}) and step 2 the command that answered step
src_c[k, i] (`_sampled_delayed`); the continuous method refuses a delay.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import laws
from .channel import newest_arrived
from .controller import FormationController
from .disturbance import Profile
from .errors import ScenarioError
from .scenario import Scenario

RTOL = 1e-8
ATOL = 1e-10
MAX_STEP = 0.01


class FunnelExit(RuntimeError):
    """The run cannot go on: in continuous time the exact PPC law left its domain (an error
    outside the funnel, where it is undefined), or a sampled run produced a non-finite command."""


@dataclass
class Trajectory:
    """A run's samples; the same type for offline, live (ROS) and bag runs."""

    t: np.ndarray  # (T,)
    q: np.ndarray  # (T, n, m) world positions
    e: np.ndarray  # (T, l) edge errors
    e_upper: np.ndarray  # (T, l) e_bar(t)
    e_lower: np.ndarray  # (T, l) -e_underbar(t): the signed lower bound
    edges: tuple
    q_star: np.ndarray
    #: centroid velocity and v_d at times cv_t (only with a leader): for `sampled`, the mean
    #: velocity over each period (c_{k+1} - c_k)/dt against v_d(t_k); for `continuous`, the
    #: instantaneous one from the vector field.
    cv_t: np.ndarray | None = None
    centroid_velocity: np.ndarray | None = None
    v_d: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def save_npz(self, path) -> None:
        arrays = dict(t=self.t, q=self.q, e=self.e, e_upper=self.e_upper, e_lower=self.e_lower,
                      edges=np.asarray(self.edges, dtype=np.int64), q_star=self.q_star)
        if self.cv_t is not None:
            arrays.update(cv_t=self.cv_t, centroid_velocity=self.centroid_velocity, v_d=self.v_d)
        np.savez_compressed(path, **arrays)


def plant_step(q: np.ndarray, t0: float, t1: float, u_world: np.ndarray, disturbance: Profile,
               delta: np.ndarray | None = None) -> np.ndarray:
    """One zero-order-hold period of q' = u + delta(t): exact for any sum-of-sinusoids delta.
    `delta`: the disturbance's integral over [t0, t1] when the caller has it (PeriodIntegrals)."""
    return q + (t1 - t0) * u_world + (disturbance.integral(t0, t1) if delta is None else delta)


class PeriodIntegrals:
    """The disturbance's integral over each period [t_k, t_k+1] of a run's grid, evaluated
    `chunk` periods at a time (Profile.integrals: the same numbers as one `integral` per step,
    which cost about ten numpy calls every step). `self[k]` is period k's (n, m) array."""

    def __init__(self, disturbance: Profile, t: np.ndarray, chunk: int = 1000):
        self.disturbance, self.t, self.chunk = disturbance, np.asarray(t, dtype=float), chunk
        self._start, self._table = 0, disturbance.integrals(self.t[:0], self.t[:0])

    def __getitem__(self, k: int) -> np.ndarray:
        i = k - self._start
        if not 0 <= i < len(self._table):
            self._start, end = k, min(k + self.chunk, len(self.t) - 1)
            self._table = self.disturbance.integrals(self.t[k:end], self.t[k + 1:end + 1])
            i = 0
        return self._table[i]


def sample_time(k: int, rate_hz: float) -> float:
    """t_k = k / rate_hz, computed from k (never accumulated)."""
    return k / rate_hz


def subsample_every(rate_hz: float, out_rate_hz: float) -> int:
    """Keep every how many samples of a rate_hz grid to give at most out_rate_hz (all if 0)."""
    return max(1, math.ceil(rate_hz / out_rate_hz)) if out_rate_hz > 0 else 1


def subsample_steps(n_steps: int, every: int) -> list[int]:
    """The kept steps of 0..n_steps: every `every`-th, and always the last (the world's /clock)."""
    kept = list(range(0, n_steps + 1, every))
    return kept if kept[-1] == n_steps else kept + [n_steps]


def leader_term(sc: Scenario, t: float) -> np.ndarray:
    """n v_d(t) on the leader's row, zeros elsewhere (world frame), (n, m)."""
    out = np.zeros((sc.n, sc.m))
    if sc.leader is not None:
        out[sc.leader - 1] = sc.n * sc.v_d.value(t)
    return out


def simulate(sc: Scenario) -> Trajectory:
    """Run the scenario with its law, method, rate, duration and disturbance scale."""
    if sc.method == "sampled":
        return _sampled(sc) if sc.channel.zero else _sampled_delayed(sc)
    if not sc.channel.zero:
        raise ScenarioError("channel", "the continuous method has no channel delay: use method sampled "
                                       "(or a zero channel)")
    return _continuous(sc)


def _meta(sc: Scenario, steps: int, wall: float) -> dict:
    return dict(scenario=sc.name, controller=sc.law, method=sc.method,
                rate_hz=sc.rate_hz if sc.method == "sampled" else None, duration_s=sc.duration,
                n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=steps, wall_time_s=wall)


def make_trajectory(sc: Scenario, t: np.ndarray, q: np.ndarray, meta: dict) -> Trajectory:
    """A sampled run's Trajectory from its states q(t_k): edge errors, the bounds (Algorithm 1
    from q(0), as the agents compute them) and, with a leader, the centroid velocity of each
    period against v_d(t_k). The offline `sampled` method and the ROS world both end here."""
    f = sc.initial_funnel()
    i, j = sc.formation.edge_index
    dist = np.linalg.norm(q[:, i] - q[:, j], axis=2)
    tt = t[:, None]
    traj = Trajectory(t=t, q=q, e=dist - f.d, e_upper=f.e_upper(tt), e_lower=-f.e_lower(tt),
                      edges=sc.formation.edges, q_star=np.asarray(sc.formation.q_star), meta=meta)
    if sc.leader is not None:
        c = q.mean(axis=1)
        traj.cv_t = t[:-1]
        traj.centroid_velocity = np.diff(c, axis=0) / np.diff(t)[:, None]
        # (steps, m) even for a run stopped before its first step
        traj.v_d = np.array([sc.v_d.value(tk) for tk in t[:-1]], dtype=float).reshape(len(t) - 1, q.shape[2])
    return traj


def _sampled(sc: Scenario) -> Trajectory:
    ctrl = FormationController(sc, sc.law, sc.dt)
    dist = sc.scaled_disturbance()
    n_steps = sc.steps
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    q = np.empty((n_steps + 1, sc.n, sc.m))
    q[0] = sc.q0
    d_hat = np.zeros((sc.n, sc.m))
    delta = PeriodIntegrals(dist, t)
    t_start = time.perf_counter()
    robust, lead = sc.law == "robust_conventional", sc.leader is not None
    for k in range(n_steps):
        u, s = ctrl.velocity(t[k], q[k], d_hat)
        if robust:
            d_hat = laws.robust_dhat_step(s, d_hat, sc.robust, t[k + 1] - t[k])
        if lead:
            u = u + leader_term(sc, t[k])
        if not np.isfinite(u).all():  # the edge view only for the message
            margin = np.nanmin(ctrl.command(t[k], q[k], d_hat)[1].margin)
            raise FunnelExit(f"the {sc.law} law gave a non-finite command at t = {t[k]:.6g} s: the run "
                             f"diverged (min funnel margin {margin:.3g})")
        q[k + 1] = plant_step(q[k], t[k], t[k + 1], u, dist, delta[k])
    wall = time.perf_counter() - t_start
    return make_trajectory(sc, t, q, _meta(sc, n_steps, wall))


def _sampled_delayed(sc: Scenario) -> Trajectory:
    """`_sampled` under the channel's delays, exactly as the agents and the world apply them
    (core/channel.py): agent i computes u from its own snapshot q(t_{src_m[k, i]}) (q(0) before
    any sample has arrived) with its clock t_k, the world applies the command that answered
    step src_c[k, i] (zero before any has arrived). The agents' snapshots differ, so the edge
    (i, j) seen by i and by j may be from different samples: the law runs over the 2 l directed
    edges (owner, other), each with its owner's snapshot, sorted by owner so that each agent's
    sum over its edges is one np.add.reduceat segment (every agent of a rigid graph has edges)."""
    n, m, n_steps = sc.n, sc.m, sc.steps
    ctrl = FormationController(sc, sc.law, sc.dt)  # the funnel (Algorithm 1 from q(0)), k, cap, rho
    meas, cmd = sc.channel.step_delays(sc.rate_hz, n_steps, n)
    snap = np.maximum(newest_arrived(meas), 0)  # sample 0 and the history are both q(0)
    src_c = newest_arrived(cmd)
    i, j = ctrl.edge_index
    l = len(i)  # noqa: E741
    order = np.argsort(np.concatenate([i, j]), kind="stable")
    owner, other = np.concatenate([i, j])[order], np.concatenate([j, i])[order]
    edge = np.concatenate([np.arange(l), np.arange(l)])[order]
    starts = np.searchsorted(owner, np.arange(n))  # agent a's directed edges: starts[a]:starts[a + 1]
    funnel = ctrl.funnel.select(edge)
    d_sq = funnel.d * funnel.d
    cap_weight = ctrl.cap_weight[edge]
    robust = sc.law == "robust_conventional"
    dist = sc.scaled_disturbance()
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    q = np.empty((n_steps + 1, n, m))
    q[0] = sc.q0
    u_hist = np.empty((n_steps + 1, n, m))  # u_hist[k]: the commands answering step k (world frame)
    d_hat = np.zeros((n, m))
    agents = np.arange(n)
    delta = PeriodIntegrals(dist, t)
    t_start = time.perf_counter()
    for k in range(n_steps):
        s_e = snap[k, owner]
        qtilde = q[s_e, owner] - q[s_e, other]  # q~_ij = q_i - q_j in the owner's snapshot
        sq = np.einsum("ek,ek->e", qtilde, qtilde)
        eta = sq - d_sq
        if robust:
            s_i = np.add.reduceat(eta[:, None] * qtilde, starts, axis=0)
            u = laws.robust_command(s_i, d_hat, sc.robust)
            d_hat = laws.robust_dhat_step(s_i, d_hat, sc.robust, t[k + 1] - t[k])
        else:
            rho = ctrl.rho(t[k])
            g = laws.edge_gain(sc.law, eta, t[k], funnel, qtilde_sq=sq, k=ctrl.k, dt=ctrl.dt,
                               cap_weight=cap_weight, rho=rho[edge] if np.ndim(rho) else rho)
            u = -np.add.reduceat((ctrl.k * g)[:, None] * qtilde, starts, axis=0)
        u_hist[k] = u + leader_term(sc, t[k])
        if not np.all(np.isfinite(u_hist[k])):
            margin = np.nanmin(ctrl.command(t[k], q[k], d_hat)[1].margin)
            raise FunnelExit(f"the {sc.law} law gave a non-finite command at t = {t[k]:.6g} s: the run "
                             f"diverged (min funnel margin {margin:.3g})")
        src = src_c[k]
        applied = np.where((src >= 0)[:, None], u_hist[np.maximum(src, 0), agents], 0.0)
        q[k + 1] = plant_step(q[k], t[k], t[k + 1], applied, dist, delta[k])
    wall = time.perf_counter() - t_start
    return make_trajectory(sc, t, q, _meta(sc, n_steps, wall))


class _ClosedLoop:
    """The continuous-time closed loop x' = F(t, x) of a scenario, and its Jacobian dF/dx, for
    LSODA. x = q (n m), plus D_hat (n m) for robust_conventional.

    F is what `FormationController.command` (dt = 0) computes, from the same `laws` functions
    and the controller's funnel, gain and rho(t), without the edge view the solver does not
    need; `velocity` also takes a stack of samples (a leading time axis) for the outputs.
    Near q* the loop is stiff (shared/notes/sampled_data.md §2), so LSODA runs BDF and needs
    dF/dx. With u = -sum_j k g(eta_ij) q~_ij and eta = ||q~||^2 - d^2, edge (i, j) adds
    -k [g I + 2 g'(eta) q~ q~^T] to the blocks (i, i) and (j, j) and the opposite to (i, j) and
    (j, i). The disturbance and the leader's n v_d(t) do not depend on x. The edge sums use the
    dense incidence matrix: faster than a sparse one up to n ~ 50, and the Jacobian LSODA
    factorizes is dense anyway.
    """

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.ctrl = FormationController(sc, sc.law, 0.0)
        self.law, self.funnel, self.k = sc.law, self.ctrl.funnel, self.ctrl.k
        self.robust = sc.law == "robust_conventional"
        self.n, self.m = sc.n, sc.m
        self.h = sc.formation.incidence()  # (l, n): H q = col(q~_ij)
        self.h_t = np.ascontiguousarray(self.h.T)
        self.d_sq = self.funnel.d * self.funnel.d
        self.dist = sc.scaled_disturbance()
        i, j = sc.formation.edge_index
        # the agent blocks (row, column) of dF/dq that each edge touches, and their signs
        self.block_rows = np.concatenate([i, i, j, j])
        self.block_cols = np.concatenate([i, j, i, j])
        self.block_signs = np.repeat([1.0, -1.0, -1.0, 1.0], len(i))

    def _edges(self, q):
        """q~ (..., l, m) and eta (..., l) of positions q (..., n, m)."""
        qtilde = self.h @ q
        return qtilde, (qtilde * qtilde).sum(axis=-1) - self.d_sq

    def _edge_sum(self, values, qtilde):
        """R(q)^T v as (..., n, m), like laws.agent_edge_sum: agent i sums v_e q~_ij over its edges."""
        return self.h_t @ (values[..., None] * qtilde)

    def _rho(self, t):
        """rho(t): the controller's (one float) at a float t, else (T, l) at the (T,) times t."""
        return self.funnel.rho(t[:, None]) if isinstance(t, np.ndarray) else self.ctrl.rho(t)

    def velocity(self, t, q, d_hat=None):
        """q' (..., n, m) at time t (a float, or (T,) with q (T, n, m)); also s = R^T eta for
        robust_conventional (else None)."""
        qtilde, eta = self._edges(q)
        batch = isinstance(t, np.ndarray)
        if self.robust:
            s = self._edge_sum(eta, qtilde)
            u = laws.robust_command(s, d_hat, self.sc.robust)
        else:
            s = None
            g = laws.edge_gain(self.law, eta, t, self.funnel, rho=self._rho(t))
            u = -self._edge_sum(self.k * g, qtilde)
        if not self.dist.is_zero:
            u = u + (self.dist.values(t) if batch else self.dist.value(t))
        if self.sc.leader is not None:  # u is a new array here
            u[..., self.sc.leader - 1, :] += self.n * (self.sc.v_d.values(t) if batch else self.sc.v_d.value(t))
        return u, s

    def _split(self, x):
        nm = self.n * self.m
        return x[:nm].reshape(self.n, self.m), (x[nm:].reshape(self.n, self.m) if self.robust else None)

    def rhs(self, t, x):
        q, d_hat = self._split(x)
        qdot, s = self.velocity(t, q, d_hat)
        if not np.isfinite(qdot).all():
            raise FunnelExit(f"the {self.law} law is undefined at t = {t:.6g} s: an edge error left the funnel")
        if self.robust:
            return np.concatenate([qdot.ravel(), laws.robust_dhat_rate(s, d_hat, self.sc.robust).ravel()])
        return qdot.ravel()

    def _edge_sum_jacobian(self, qtilde, g, g_prime):
        """d/dq of sum_j g(eta_ij) q~_ij per agent, (n m, n m): edge e adds
        M_e = g_e I + 2 g'_e q~_e q~_e^T to the blocks (i, i) and (j, j), and -M_e to (i, j), (j, i)."""
        n, m = self.n, self.m
        blocks = 2.0 * g_prime[:, None, None] * qtilde[:, :, None] * qtilde[:, None, :]
        blocks[:, np.arange(m), np.arange(m)] += g[:, None]
        jac = np.zeros((n, m, n, m))
        np.add.at(jac, (self.block_rows, slice(None), self.block_cols, slice(None)),
                  self.block_signs[:, None, None] * np.tile(blocks, (4, 1, 1)))
        return jac.reshape(n * m, n * m)

    def jacobian(self, t, x):
        """dF/dx (len(x), len(x)) at (t, x)."""
        q, d_hat = self._split(x)
        qtilde, eta = self._edges(q)
        if not self.robust:
            rho = self._rho(t)
            g = laws.edge_gain(self.law, eta, t, self.funnel, rho=rho)
            g_prime = laws.edge_gain_derivative(self.law, eta, t, self.funnel, rho=rho)
            return -self.k * self._edge_sum_jacobian(qtilde, g, g_prime)
        p = self.sc.robust
        s = self._edge_sum(eta, qtilde).ravel()
        ds_dq = self._edge_sum_jacobian(qtilde, eta, np.ones_like(eta))  # s = R^T eta: g = eta
        du_ds, du_dd = laws.robust_command_partials(s, d_hat.ravel(), p)
        nm = self.n * self.m
        jac = np.empty((2 * nm, 2 * nm))
        jac[:nm, :nm] = du_ds[:, None] * ds_dq
        jac[:nm, nm:] = np.diag(du_dd)
        jac[nm:, :nm] = laws.robust_dhat_rate_partial(s, p)[:, None] * ds_dq
        jac[nm:, nm:] = -p.theta * np.eye(nm)
        return jac


def _continuous(sc: Scenario) -> Trajectory:
    # imported here: the world node imports this module for the plant, never integrates, and
    # starts with every other process of a run (scipy.integrate costs 0.2 s of CPU to import)
    from scipy.integrate import solve_ivp

    loop = _ClosedLoop(sc)
    n, m = sc.n, sc.m
    robust = loop.robust
    x0 = np.concatenate([sc.q0.ravel(), np.zeros(n * m)]) if robust else sc.q0.ravel()
    n_out = int(round(sc.duration * sc.rate_hz))
    t_out = np.minimum(np.arange(n_out + 1) / sc.rate_hz, sc.duration)  # the sampled method's t_k
    t_start = time.perf_counter()
    sol = solve_ivp(loop.rhs, (0.0, sc.duration), x0, method="LSODA", rtol=RTOL, atol=ATOL,
                    max_step=MAX_STEP, dense_output=True, jac=loop.jacobian)
    if sol.status != 0:
        raise FunnelExit(f"the solver stopped at t = {sol.t[-1]:.6g} s: {sol.message}")
    x = sol.sol(t_out).T
    x[0] = x0
    if t_out[-1] == sol.t[-1]:
        x[-1] = sol.y[:, -1]
    wall = time.perf_counter() - t_start
    q = x[:, : n * m].reshape(-1, n, m)
    traj = make_trajectory(sc, t_out, q, _meta(sc, len(sol.t) - 1, wall))
    if sc.leader is not None:
        d_hat = x[:, n * m:].reshape(-1, n, m) if robust else None
        traj.cv_t = t_out  # the instantaneous centroid velocity at every sample, from the vector field
        traj.centroid_velocity = loop.velocity(t_out, q, d_hat)[0].mean(axis=1)
        traj.v_d = np.vstack([traj.v_d, sc.v_d.value(t_out[-1])])  # make_trajectory's v_d(t_k), k < N
    return traj
