"""The offline simulator: continuous time (the paper's ground truth) and sampled (the ROS oracle).

Plant (eq. singledyn): q_i' = u_i + delta_i(t), plus n v_d(t) on the leader (eq. u_single_maneuever).

`continuous`: scipy's LSODA on the full state (q, and D_hat for robust_conventional), with
RTOL/ATOL/MAX_STEP below; the solution is sampled every 1/rate_hz seconds for the outputs.

`sampled` (zero-order hold, docs/conventions.md "Step semantics"): with dt = 1/rate_hz,
t_k = k dt for k = 0..N, N = round(duration * rate_hz):
  1. every agent measures q(t_k) and computes u_k (the leader adds n v_d(t_k));
  2. q(t_{k+1}) = q(t_k) + (t_{k+1} - t_k) u_k + int_{t_k}^{t_{k+1}} delta(t) dt, where the
     integral is exact (disturbances are sums of sinusoids, disturbance.Profile.integral);
  3. robust_conventional's D_hat advances by the exact solution of its linear ODE with the
     step-k input held.
The ROS world node calls `plant_step` with the same arguments, so it reproduces this to rounding.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import laws
from .controller import FormationController
from .disturbance import Profile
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


def plant_step(q: np.ndarray, t0: float, t1: float, u_world: np.ndarray, disturbance: Profile) -> np.ndarray:
    """One zero-order-hold period of q' = u + delta(t): exact for any sum-of-sinusoids delta."""
    return q + (t1 - t0) * u_world + disturbance.integral(t0, t1)


def sample_time(k: int, rate_hz: float) -> float:
    """t_k = k / rate_hz, computed from k (never accumulated)."""
    return k / rate_hz


def leader_term(sc: Scenario, t: float) -> np.ndarray:
    """n v_d(t) on the leader's row, zeros elsewhere (world frame), (n, m)."""
    out = np.zeros((sc.n, sc.m))
    if sc.leader is not None:
        out[sc.leader - 1] = sc.n * sc.v_d.value(t)
    return out


def simulate(sc: Scenario) -> Trajectory:
    """Run the scenario with its law, method, rate, duration and disturbance scale."""
    return _sampled(sc) if sc.method == "sampled" else _continuous(sc)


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
        traj.v_d = np.array([sc.v_d.value(tk) for tk in t[:-1]])
    return traj


def _sampled(sc: Scenario) -> Trajectory:
    ctrl = FormationController(sc, sc.law, sc.dt)
    dist = sc.scaled_disturbance()
    n_steps = sc.steps
    t = np.array([sample_time(k, sc.rate_hz) for k in range(n_steps + 1)])
    q = np.empty((n_steps + 1, sc.n, sc.m))
    q[0] = sc.q0
    d_hat = np.zeros((sc.n, sc.m))
    t_start = time.perf_counter()
    for k in range(n_steps):
        u, view, s = ctrl.command(t[k], q[k], d_hat)
        if sc.law == "robust_conventional":
            d_hat = laws.robust_dhat_step(s, d_hat, sc.robust, t[k + 1] - t[k])
        u = u + leader_term(sc, t[k])
        if not np.all(np.isfinite(u)):
            raise FunnelExit(f"the {sc.law} law gave a non-finite command at t = {t[k]:.6g} s: the run "
                             f"diverged (min funnel margin {np.nanmin(view.margin):.3g})")
        q[k + 1] = plant_step(q[k], t[k], t[k + 1], u, dist)
    wall = time.perf_counter() - t_start
    return make_trajectory(sc, t, q, _meta(sc, n_steps, wall))


def _continuous(sc: Scenario) -> Trajectory:
    ctrl = FormationController(sc, sc.law, 0.0)
    dist = sc.scaled_disturbance()
    n, m = sc.n, sc.m
    robust = sc.law == "robust_conventional"

    def velocity(t, x):
        q = x[: n * m].reshape(n, m)
        d_hat = x[n * m:].reshape(n, m) if robust else None
        u, view, s = ctrl.command(t, q, d_hat)
        qdot = u + leader_term(sc, t) + dist.value(t)
        return qdot, s, d_hat

    def rhs(t, x):
        qdot, s, d_hat = velocity(t, x)
        if not np.all(np.isfinite(qdot)):
            raise FunnelExit(f"the {sc.law} law is undefined at t = {t:.6g} s: an edge error left the funnel")
        if robust:
            return np.concatenate([qdot.ravel(), laws.robust_dhat_rate(s, d_hat, sc.robust).ravel()])
        return qdot.ravel()

    x0 = np.concatenate([sc.q0.ravel(), np.zeros(n * m)]) if robust else sc.q0.ravel()
    n_out = int(round(sc.duration * sc.rate_hz))
    t_out = np.minimum(np.arange(n_out + 1) / sc.rate_hz, sc.duration)  # the sampled method's t_k
    t_start = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, sc.duration), x0, method="LSODA", rtol=RTOL, atol=ATOL,
                    max_step=MAX_STEP, dense_output=True)
    if sol.status != 0:
        raise FunnelExit(f"the solver stopped at t = {sol.t[-1]:.6g} s: {sol.message}")
    x = sol.sol(t_out).T
    x[0] = x0
    if t_out[-1] == sol.t[-1]:
        x[-1] = sol.y[:, -1]
    wall = time.perf_counter() - t_start
    q = x[:, : n * m].reshape(-1, n, m)
    views = [ctrl.command(tk, qk, None if not robust else xk[n * m:].reshape(n, m))[1]
             for tk, qk, xk in zip(t_out, q, x)]
    traj = Trajectory(t=t_out, q=q, e=np.array([v.e for v in views]),
                      e_upper=np.array([v.e_upper for v in views]),
                      e_lower=np.array([v.e_lower for v in views]), edges=sc.formation.edges,
                      q_star=np.asarray(sc.formation.q_star),
                      meta=_meta(sc, len(sol.t) - 1, wall))
    if sc.leader is not None:
        traj.cv_t = t_out
        traj.centroid_velocity = np.array([velocity(tk, xk)[0].mean(axis=0) for tk, xk in zip(t_out, x)])
        traj.v_d = np.array([sc.v_d.value(tk) for tk in t_out])
    return traj
