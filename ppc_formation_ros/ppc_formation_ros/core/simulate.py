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
Step 2 is the plant's (core/plant.py, or a MuJoCo plant from ppc_formation_ros.plants): the ROS
world node steps the same plant with the same arguments, so it reproduces this to rounding.
With a channel delay (core/channel.py, docs/conventions.md "Channel delay"), step 1 uses each
agent's own delayed snapshot q(t_{src_m[k, i]}) and step 2 the command that answered step
src_c[k, i] (`_sampled_delayed`); the continuous method refuses a delay.

Unicycles (docs/robots.md): q holds the law's points xi. Each agent computes its command in its
body frame R(theta_i) and turns it into a saturated twist (core/robots.py); the plant integrates
the twists (`_sampled_unicycle`, `_UnicycleLoop` in continuous time).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import laws
from . import robots as rb
from .channel import newest_arrived
from .controller import FormationController
from .errors import ScenarioError
from .plant import KinematicUnicycle, kinematic_plant, plant_step  # noqa: F401 - plant_step: the world node's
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
    #: unicycles: (T, n) headings, and per agent the steps whose command was saturated (n,)
    heading: np.ndarray | None = None
    saturated_steps: np.ndarray | None = None

    def head(self, k: int) -> "Trajectory":
        """The samples 0..k of a run whose loop was lost at step k (summary key loop_lost_at)."""
        cut = {name: getattr(self, name)[:k + 1] for name in ("t", "q", "e", "e_upper", "e_lower", "heading")
               if getattr(self, name) is not None}
        cut.update({name: getattr(self, name)[:k] for name in ("cv_t", "centroid_velocity", "v_d")
                    if getattr(self, name) is not None})
        meta = dict(self.meta, duration_s=float(self.t[k]), steps=k, loop_lost_at=float(self.t[k]))
        return dataclasses.replace(self, meta=meta, **cut)

    def body_positions(self) -> np.ndarray:
        """(T, n, m) body positions: q itself, or d behind the point for a unicycle."""
        if self.heading is None:
            return self.q
        robot = rb.Robot(model="unicycle", projection_distance=float(self.meta["projection_distance"]))
        return rb.bodies(robot, self.q, self.heading)

    def save_npz(self, path) -> None:
        arrays = dict(t=self.t, q=self.q, e=self.e, e_upper=self.e_upper, e_lower=self.e_lower,
                      edges=np.asarray(self.edges, dtype=np.int64), q_star=self.q_star)
        if self.cv_t is not None:
            arrays.update(cv_t=self.cv_t, centroid_velocity=self.centroid_velocity, v_d=self.v_d)
        if self.heading is not None:
            arrays.update(heading=self.heading, saturated_steps=self.saturated_steps,
                          projection_distance=float(self.meta["projection_distance"]))
        np.savez_compressed(path, **arrays)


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


def simulate(sc: Scenario, plant=None) -> Trajectory:
    """Run the scenario with its law, method, rate, duration and disturbance scale on `plant`
    (default: the kinematic plant of its robot model; ppc_formation_ros.plants.make_plant builds
    the scenario's own, MuJoCo too)."""
    if plant is None:
        if sc.plant != "kinematic":
            raise ScenarioError("plant", f"the {sc.plant} plant is built by ppc_formation_ros.plants.make_plant: "
                                         f"this front end runs the kinematic plant only")
        plant = kinematic_plant(sc.robot, sc.scaled_disturbance())
    if sc.method == "sampled":
        if sc.robot.unicycle:
            return _sampled_unicycle(sc, plant)
        return _sampled(sc, plant) if sc.channel.zero else _sampled_delayed(sc, plant)
    if not sc.channel.zero:
        raise ScenarioError("channel", "the continuous method has no channel delay: use method sampled "
                                       "(or a zero channel)")
    return _continuous_unicycle(sc) if sc.robot.unicycle else _continuous(sc)


def _meta(sc: Scenario, steps: int, wall: float, plant=None) -> dict:
    meta = dict(scenario=sc.name, controller=sc.law, method=sc.method,
                rate_hz=sc.rate_hz if sc.method == "sampled" else None, duration_s=sc.duration,
                n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=steps, wall_time_s=wall)
    if sc.robot.unicycle:
        meta.update(robot=sc.robot.model, projection_distance=sc.robot.projection_distance)
    if plant is not None and plant.kind != "kinematic":
        meta.update(plant=plant.kind)
    return meta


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


def _sampled(sc: Scenario, plant=None) -> Trajectory:
    ctrl = FormationController(sc, sc.law, sc.dt)
    dist = sc.scaled_disturbance()
    plant = plant or kinematic_plant(sc.robot, dist)
    n_steps = sc.steps
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    q = np.empty((n_steps + 1, sc.n, sc.m))
    state = plant.initial_state(sc.initial_pose())
    q[0] = plant.pose(state).p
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
        state = plant.step(state, t[k], t[k + 1], u, delta[k])
        q[k + 1] = plant.pose(state).p
    wall = time.perf_counter() - t_start
    return make_trajectory(sc, t, q, _meta(sc, n_steps, wall, plant))


class _DirectedLaw:
    """The law over the 2 l directed edges (owner, other), each seen by its owner, sorted by owner
    so that each agent's sum over its edges is one np.add.reduceat segment (every agent of a
    rigid graph has edges). What the agents compute, stacked: for delayed snapshots, which
    differ between an edge's two ends, and for frames that turn (unicycles)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.ctrl = ctrl = FormationController(sc, sc.law, sc.dt)  # the funnel (Algorithm 1 from q(0)), k, cap, rho
        i, j = ctrl.edge_index
        l = len(i)  # noqa: E741
        order = np.argsort(np.concatenate([i, j]), kind="stable")
        self.owner, self.other = np.concatenate([i, j])[order], np.concatenate([j, i])[order]
        self.edge = np.concatenate([np.arange(l), np.arange(l)])[order]
        self.starts = np.searchsorted(self.owner, np.arange(sc.n))  # agent a's edges: starts[a]:starts[a + 1]
        self.funnel = ctrl.funnel.select(self.edge)
        self.d_sq = self.funnel.d * self.funnel.d
        self.cap_weight = ctrl.cap_weight[self.edge]
        self.robust = sc.law == "robust_conventional"

    def command(self, t0: float, t1: float, qtilde: np.ndarray, d_hat: np.ndarray):
        """Every agent's command (n, m) at t0, and robust_conventional's D_hat at t1, from
        q~_ij = q_i - q_j of each directed edge in its owner's view."""
        sq = np.einsum("ek,ek->e", qtilde, qtilde)
        eta = sq - self.d_sq
        ctrl, starts = self.ctrl, self.starts
        if self.robust:
            s_i = np.add.reduceat(eta[:, None] * qtilde, starts, axis=0)
            u = laws.robust_command(s_i, d_hat, self.sc.robust)
            return u, laws.robust_dhat_step(s_i, d_hat, self.sc.robust, t1 - t0)
        rho = ctrl.rho(t0)
        g = laws.edge_gain(self.sc.law, eta, t0, self.funnel, qtilde_sq=sq, k=ctrl.k, dt=ctrl.dt,
                           cap_weight=self.cap_weight, rho=rho[self.edge] if np.ndim(rho) else rho)
        return -np.add.reduceat((ctrl.k * g)[:, None] * qtilde, starts, axis=0), d_hat

    def diverged(self, t: float, q: np.ndarray, d_hat) -> FunnelExit:
        """The error of a non-finite command at t, with the formation's min funnel margin at q."""
        margin = np.nanmin(self.ctrl.command(t, q, d_hat)[1].margin)
        return FunnelExit(f"the {self.sc.law} law gave a non-finite command at t = {t:.6g} s: the run "
                          f"diverged (min funnel margin {margin:.3g})")


def _sampled_delayed(sc: Scenario, plant=None) -> Trajectory:
    """`_sampled` under the channel's delays, exactly as the agents and the world apply them
    (core/channel.py): agent i computes u from its own snapshot q(t_{src_m[k, i]}) (q(0) before
    any sample has arrived) with its clock t_k, the world applies the command that answered
    step src_c[k, i] (zero before any has arrived). The agents' snapshots differ, so the edge
    (i, j) seen by i and by j may be from different samples: the law runs over directed edges."""
    n, m, n_steps = sc.n, sc.m, sc.steps
    law = _DirectedLaw(sc)
    owner, other = law.owner, law.other
    meas, cmd = sc.channel.step_delays(sc.rate_hz, n_steps, n)
    snap = np.maximum(newest_arrived(meas), 0)  # sample 0 and the history are both q(0)
    src_c = newest_arrived(cmd)
    dist = sc.scaled_disturbance()
    plant = plant or kinematic_plant(sc.robot, dist)
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    q = np.empty((n_steps + 1, n, m))
    state = plant.initial_state(sc.initial_pose())
    q[0] = plant.pose(state).p
    u_hist = np.empty((n_steps + 1, n, m))  # u_hist[k]: the commands answering step k (world frame)
    d_hat = np.zeros((n, m))
    agents = np.arange(n)
    delta = PeriodIntegrals(dist, t)
    t_start = time.perf_counter()
    for k in range(n_steps):
        s_e = snap[k, owner]
        u, d_hat = law.command(t[k], t[k + 1], q[s_e, owner] - q[s_e, other], d_hat)  # in the owner's snapshot
        u_hist[k] = u + leader_term(sc, t[k])
        if not np.all(np.isfinite(u_hist[k])):
            raise law.diverged(t[k], q[k], d_hat)
        src = src_c[k]
        applied = np.where((src >= 0)[:, None], u_hist[np.maximum(src, 0), agents], 0.0)
        state = plant.step(state, t[k], t[k + 1], applied, delta[k])
        q[k + 1] = plant.pose(state).p
    wall = time.perf_counter() - t_start
    return make_trajectory(sc, t, q, _meta(sc, n_steps, wall, plant))


def _law_points(robot: rb.Robot, pose) -> tuple[np.ndarray, np.ndarray]:
    """The law's points (n, 2) and the headings (n,) of a unicycle plant's pose."""
    return rb.points(robot, pose.p, pose.heading), pose.heading


def _sampled_unicycle(sc: Scenario, plant) -> Trajectory:
    """The sampled method for unicycles (with the channel's delays, as `_sampled_delayed`): agent
    i measures q~_ij = R(theta_i)^T (xi_i - xi_j) in its body frame at its snapshot, computes u
    there (the leader adds R(theta_L)^T n v_d(t_k)) and publishes the saturated twist
    (robots.twists); the world's driver limits what it applies (robots.driver_limit), and the
    plant integrates it over the period."""
    n, n_steps, robot = sc.n, sc.steps, sc.robot
    law = _DirectedLaw(sc)
    owner, other = law.owner, law.other
    meas, cmd = sc.channel.step_delays(sc.rate_hz, n_steps, n)
    snap = np.maximum(newest_arrived(meas), 0)
    src_c = newest_arrived(cmd)
    dist = sc.scaled_disturbance()
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    xi, heading = np.empty((n_steps + 1, n, 2)), np.empty((n_steps + 1, n))
    state = plant.initial_state(sc.initial_pose())
    xi[0], heading[0] = _law_points(robot, plant.pose(state))
    vw_hist = np.empty((n_steps + 1, n, 2))  # vw_hist[k]: the twists answering step k
    saturated = np.zeros(n, dtype=np.int64)
    d_hat = np.zeros((n, 2))
    agents = np.arange(n)
    delta = PeriodIntegrals(dist, t)
    lead = None if sc.leader is None else sc.leader - 1
    t_start = time.perf_counter()
    for k in range(n_steps):
        s_e = snap[k, owner]
        rel = np.einsum("ek,ekc->ec", xi[s_e, owner] - xi[s_e, other], rb.heading_rotations(heading[s_e, owner]))
        u, d_hat = law.command(t[k], t[k + 1], rel, d_hat)
        if lead is not None:
            u[lead] += (sc.n * sc.v_d.value(t[k])) @ rb.heading_rotations(heading[snap[k, lead], lead])
        if not np.all(np.isfinite(u)):
            raise law.diverged(t[k], xi[k], d_hat)
        vw_hist[k], sat = rb.twists(robot, u)
        saturated += sat
        src = src_c[k]
        applied = np.where((src >= 0)[:, None], vw_hist[np.maximum(src, 0), agents], 0.0)
        state = plant.step(state, t[k], t[k + 1], rb.driver_limit(robot, applied)[0], delta[k])
        xi[k + 1], heading[k + 1] = _law_points(robot, plant.pose(state))
    wall = time.perf_counter() - t_start
    traj = make_trajectory(sc, t, xi, _meta(sc, n_steps, wall, plant))
    traj.heading, traj.saturated_steps = heading, saturated
    return traj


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


def _solve(sc: Scenario, rhs, x0: np.ndarray, jac=None):
    """LSODA from x0 over the run, read at the sampled method's t_k: (t_out, x (T, len(x0)),
    accepted solver steps, wall time)."""
    # imported here: the world node imports this module for the plant, never integrates, and
    # starts with every other process of a run (scipy.integrate costs 0.2 s of CPU to import)
    from scipy.integrate import solve_ivp

    n_out = int(round(sc.duration * sc.rate_hz))
    t_out = np.minimum(np.arange(n_out + 1) / sc.rate_hz, sc.duration)  # the sampled method's t_k
    t_start = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, sc.duration), x0, method="LSODA", rtol=RTOL, atol=ATOL,
                    max_step=MAX_STEP, dense_output=True, jac=jac)
    if sol.status != 0:
        raise FunnelExit(f"the solver stopped at t = {sol.t[-1]:.6g} s: {sol.message}")
    x = sol.sol(t_out).T
    x[0] = x0
    if t_out[-1] == sol.t[-1]:
        x[-1] = sol.y[:, -1]
    return t_out, x, len(sol.t) - 1, time.perf_counter() - t_start


def _continuous(sc: Scenario) -> Trajectory:
    loop = _ClosedLoop(sc)
    n, m = sc.n, sc.m
    robust = loop.robust
    x0 = np.concatenate([sc.q0.ravel(), np.zeros(n * m)]) if robust else sc.q0.ravel()
    t_out, x, solver_steps, wall = _solve(sc, loop.rhs, x0, loop.jacobian)
    q = x[:, : n * m].reshape(-1, n, m)
    traj = make_trajectory(sc, t_out, q, _meta(sc, solver_steps, wall))
    if sc.leader is not None:
        d_hat = x[:, n * m:].reshape(-1, n, m) if robust else None
        traj.cv_t = t_out  # the instantaneous centroid velocity at every sample, from the vector field
        traj.centroid_velocity = loop.velocity(t_out, q, d_hat)[0].mean(axis=1)
        traj.v_d = np.vstack([traj.v_d, sc.v_d.value(t_out[-1])])  # make_trajectory's v_d(t_k), k < N
    return traj


class _UnicycleLoop(_ClosedLoop):
    """The continuous-time closed loop of unicycles: x = (x, y, theta) of every agent (3 n), plus
    D_hat (2 n) in the body frames for robust_conventional. Each agent's command is computed in
    its body frame from the points xi (robots.points), saturated (robots.twists) and integrated
    by the kinematic unicycle; LSODA estimates the Jacobian by finite differences."""

    def __init__(self, sc: Scenario):
        super().__init__(sc)
        self.robot = sc.robot
        self.plant = KinematicUnicycle(sc.robot, self.dist)

    def _split(self, x):
        n = self.n
        return x[:3 * n].reshape(n, 3), (x[3 * n:].reshape(n, 2) if self.robust else None)

    def twists(self, t: float, pose: np.ndarray, d_hat):
        """Every agent's twist (n, 2) and saturation (n,) at (t, pose), and D_hat' (or None)."""
        rot = rb.heading_rotations(pose[:, 2])
        qtilde, eta = self._edges(rb.points(self.robot, pose[:, :2], pose[:, 2]))
        rate = None
        if self.robust:
            s = np.einsum("nk,nkc->nc", self._edge_sum(eta, qtilde), rot)
            u = laws.robust_command(s, d_hat, self.sc.robust)
            rate = laws.robust_dhat_rate(s, d_hat, self.sc.robust)
        else:
            g = laws.edge_gain(self.law, eta, t, self.funnel, rho=self._rho(t))
            u = np.einsum("nk,nkc->nc", -self._edge_sum(self.k * g, qtilde), rot)
        if self.sc.leader is not None:
            a = self.sc.leader - 1
            u[a] += (self.n * self.sc.v_d.value(t)) @ rot[a]
        vw, saturated = rb.twists(self.robot, u)
        return vw, saturated, rate

    def rhs(self, t, x):
        pose, d_hat = self._split(x)
        vw, _, rate = self.twists(t, pose, d_hat)
        if not np.isfinite(vw).all():
            raise FunnelExit(f"the {self.law} law is undefined at t = {t:.6g} s: an edge error left the funnel")
        dx = self.plant.rate(pose, vw, self.dist.value(t)).ravel()
        return np.concatenate([dx, rate.ravel()]) if self.robust else dx

    def point_velocity(self, t: float, x) -> tuple[np.ndarray, np.ndarray]:
        """The points' velocity xi' = p' + d theta' (-sin, cos) (n, 2), and the saturation (n,)."""
        pose, d_hat = self._split(x)
        vw, saturated, _ = self.twists(t, pose, d_hat)
        dx = self.plant.rate(pose, vw, self.dist.value(t))
        th = pose[:, 2]
        turn = self.robot.projection_distance * dx[:, 2:3] * np.column_stack([-np.sin(th), np.cos(th)])
        return dx[:, :2] + turn, saturated


def _continuous_unicycle(sc: Scenario) -> Trajectory:
    """The continuous method for unicycles (LSODA, as `_continuous`); saturated_steps counts the
    output samples at which an agent's command is saturated."""
    loop = _UnicycleLoop(sc)
    n = sc.n
    pose0 = loop.plant.initial_state(sc.initial_pose())
    x0 = np.concatenate([pose0.ravel(), np.zeros(2 * n)]) if loop.robust else pose0.ravel()
    t_out, x, solver_steps, wall = _solve(sc, loop.rhs, x0)
    pose = x[:, :3 * n].reshape(-1, n, 3)
    xi = rb.points(sc.robot, pose[..., :2], pose[..., 2])
    traj = make_trajectory(sc, t_out, xi, _meta(sc, solver_steps, wall))
    traj.heading, traj.saturated_steps = pose[..., 2], np.zeros(n, dtype=np.int64)
    if sc.robot.limited or sc.leader is not None:
        rates = [loop.point_velocity(tk, xk) for tk, xk in zip(t_out, x)]
        traj.saturated_steps = np.sum([sat for _, sat in rates], axis=0).astype(np.int64)
        if sc.leader is not None:
            traj.cv_t = t_out
            traj.centroid_velocity = np.array([v.mean(axis=0) for v, _ in rates])
            traj.v_d = np.vstack([traj.v_d, sc.v_d.value(t_out[-1])])
    return traj
