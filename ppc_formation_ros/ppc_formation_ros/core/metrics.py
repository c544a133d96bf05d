"""Trajectory -> the summary.json figures. One implementation for offline, live and bag runs."""
from __future__ import annotations

import json
import math

import numpy as np

from . import funnel as fn
from .formation import pairwise_distances

#: exactly the keys of summary.json, in order (README "summary.json")
SUMMARY_KEYS = (
    "scenario", "controller", "method", "rate_hz", "duration_s", "n_agents", "dimension",
    "disturbance_scale", "final_shape_error", "final_max_abs_edge_error", "min_funnel_margin",
    "funnel_violation_samples", "funnel_exit_events", "max_centroid_velocity_error", "steps", "wall_time_s",
    "real_time_factor", "loop_lost_at",
)


def left_domain(sc, q: np.ndarray) -> tuple[int, str] | None:
    """(the first sample, why) at which states q (T, n, m) have left the law's domain: a
    non-finite state, or an edge at or past its sensing radius r_cij, or at or inside its collision
    radius r_sij (docs/reliability.md "Overloaded loops"); None if they never do."""
    i, j = sc.formation.edge_index
    with np.errstate(invalid="ignore", over="ignore"):
        dist = np.sqrt(np.einsum("tek,tek->te", q[:, i] - q[:, j], q[:, i] - q[:, j]))
        r_s, r_c = sc.edge_radii()
        bad = ~np.isfinite(dist) | (dist >= r_c) | (dist <= r_s)
    bad |= ~np.all(np.isfinite(q), axis=(1, 2))[:, None]
    steps = np.flatnonzero(bad.any(axis=1))
    if not steps.size:
        return None
    k = int(steps[0])
    if not np.all(np.isfinite(q[k])):
        return k, "a non-finite state"
    e = int(np.flatnonzero(bad[k])[0])
    a, b = sc.formation.edges[e]
    side = (f"past its sensing radius r_c = {r_c[e]:.4g}" if dist[k, e] >= r_c[e]
            else f"inside its collision radius r_s = {r_s[e]:.4g}")
    return k, f"edge ({a},{b}) is {dist[k, e]:.4g} m long, {side}: the formation left the law's domain"


class DomainCheck:
    """left_domain's test of one state, cheap enough for every step of a control loop."""

    def __init__(self, sc):
        self.i, self.j = sc.formation.edge_index
        r_s, r_c = sc.edge_radii()
        self.rs_sq, self.rc_sq = r_s * r_s, r_c * r_c

    def inside(self, q: np.ndarray) -> bool:
        """Whether every edge of the state q (n, m) is strictly inside (r_sij, r_cij) (False if not finite)."""
        d = q[self.i] - q[self.j]
        sq = np.einsum("ek,ek->e", d, d)
        return bool(np.all((sq < self.rc_sq) & (sq > self.rs_sq)))


def funnel_margins(traj) -> np.ndarray:
    """(T, l) margins min(e - e_lower, e_upper - e) / (e_upper - e_lower); > 0 iff inside."""
    return fn.funnel_margin(traj.e, traj.e_upper, -traj.e_lower)


def funnel_exit_events(margins: np.ndarray) -> int:
    outside = margins <= 0
    return int(np.sum(outside[0]) + np.sum(outside[1:] & ~outside[:-1]))


def summarize(traj, extra: dict | None = None) -> dict:
    """The summary of a run. `traj.meta` supplies the run description (scenario ... wall_time_s).

    - final_shape_error: max over ALL pairs of | ||q_i - q_j|| - ||q*_i - q*_j|| | at the end;
    - min_funnel_margin: min over edges and samples of the margin (NaN samples count as -inf);
    - funnel_violation_samples: the number of samples at which at least one edge is not
      strictly inside its bounds;
    - funnel_exit_events: the number of times an edge went from inside to outside (an edge
      outside at t = 0 counts once);
    - max_centroid_velocity_error: max_k ||c'(t_k) - v_d(t_k)|| (None without a leader, or
      before the first step: a run stopped at t = 0 has no centroid velocity).
    """
    meta = traj.meta
    q_end = traj.q[-1]
    star = pairwise_distances(np.asarray(traj.q_star))
    margins = np.nan_to_num(funnel_margins(traj), nan=-np.inf)
    cv_err = None
    if traj.centroid_velocity is not None and len(traj.centroid_velocity):
        cv_err = float(np.max(np.linalg.norm(traj.centroid_velocity - traj.v_d, axis=1)))
    wall = float(meta["wall_time_s"])
    out = dict(
        scenario=meta["scenario"], controller=meta["controller"], method=meta["method"],
        rate_hz=meta["rate_hz"], duration_s=float(meta["duration_s"]), n_agents=int(meta["n_agents"]),
        dimension=int(meta["dimension"]), disturbance_scale=float(meta["disturbance_scale"]),
        final_shape_error=float(np.max(np.abs(pairwise_distances(q_end) - star))),
        final_max_abs_edge_error=float(np.max(np.abs(traj.e[-1]))),
        min_funnel_margin=float(np.min(margins)),
        funnel_violation_samples=int(np.sum(np.any(margins <= 0, axis=1))),
        funnel_exit_events=funnel_exit_events(margins),
        max_centroid_velocity_error=cv_err, steps=int(meta["steps"]), wall_time_s=wall,
        real_time_factor=float(meta["duration_s"]) / wall if wall > 0 else None,
        loop_lost_at=meta.get("loop_lost_at"),  # s: where a run that left the law's domain stopped
    )
    out.update(robot_summary(traj))
    if extra:
        out.update(extra)
    return out


def robot_summary(traj) -> dict:
    """The keys a unicycle or MuJoCo run adds: `robot`, `projection_distance` and, per agent,
    `saturated_steps` (the steps whose command the agent saturated); `plant`."""
    meta, out = traj.meta, {}
    if traj.saturated_steps is not None:
        out.update(robot=meta["robot"], projection_distance=float(meta["projection_distance"]),
                   saturated_steps=[int(x) for x in traj.saturated_steps])
    if meta.get("plant", "kinematic") != "kinematic":
        out.update(plant=meta["plant"])
    return out


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def write_summary(summary: dict, path) -> None:
    with open(path, "w") as fh:
        json.dump({k: _json_safe(v) for k, v in summary.items()}, fh, indent=2)
        fh.write("\n")
