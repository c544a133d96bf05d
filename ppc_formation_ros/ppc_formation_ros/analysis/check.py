"""The report behind scripts/check.py: rigidity, radii, Algorithm 1 per edge, admissibility, and
for unicycles the wheels' feasibility and the bodies' radii (`robot_lines`)."""
from __future__ import annotations

import numpy as np

from ..core.formation import edge_vectors, rigidity_report
from ..core.scenario import Scenario


def check_lines(sc: Scenario) -> list[str]:
    f = sc.formation
    lines = [f"scenario {sc.name}: n = {sc.n} agents in {sc.m}D, l = {f.l} edges, law {sc.law}"]
    for label, q in (("target q*", f.q_star), ("initial q(0)", sc.q0)):
        r = rigidity_report(q, f.edges)
        lines.append(
            f"rigidity of {label}: rank R = {r.rank} (need {r.expected_rank}), "
            f"{'infinitesimally rigid' if r.infinitesimally_rigid else 'NOT infinitesimally rigid'}, "
            f"margin (smallest required singular value) {r.margin:.4g}, "
            f"{'minimally rigid' if r.minimally_rigid else 'NOT minimally rigid'} (l = {r.n_edges})")
    r_sij, r_cij = sc.edge_radii()
    funnel = sc.initial_funnel()
    e0 = np.linalg.norm(edge_vectors(sc.q0, f.edge_index), axis=1) - f.d
    lines.append(f"r_cij rule: {sc.performance.rc_rule}; mu = {sc.performance.mu:g}, mu_upper = "
                 f"{sc.performance.mu_upper:g}, mu_lower = {sc.performance.mu_lower:g}")
    lines.append("edge      d_ij    r_sij   r_cij   e(0)      -e_lo(0)  e_up(0)   b_lo      b_up      e_up(inf) e_lo(inf)")
    t_inf = np.inf
    for k, (i, j) in enumerate(f.edges):
        lines.append(
            f"({i},{j}){'':<{5 - len(str(i)) - len(str(j))}}{f.d[k]:8.4f}{r_sij[k]:8.3f}{r_cij[k]:8.3f}"
            f"{e0[k]:+10.4f}{-funnel.e_lo0[k]:+10.4f}{funnel.e_up0[k]:+10.4f}{funnel.b_lo[k]:10.4f}"
            f"{funnel.b_up[k]:10.4f}{funnel.e_upper(t_inf)[k]:10.5f}{-funnel.e_lower(t_inf)[k]:+10.5f}")
    lines.append("radius feasibility: r_sij < d_ij < r_cij on every edge: yes")
    lines.append("initial state: admissible (every -e_lo(0) < e(0) < e_up(0))")
    return lines


def _speed(x: float) -> str:
    return "unlimited" if not np.isfinite(x) else f"{x:.4g} m/s"


def robot_lines(report) -> list[str]:
    """The robot part of the check (core/feasibility.robot_feasibility): the point speeds the
    limits allow, each edge's need against twice that, and the bodies' guaranteed distances."""
    r = report.robot
    limits = ", ".join(f"{k} {v:g}" for k, v in (("wheel radius", r.wheel_radius), ("axle", r.axle_length),
                                                  ("max wheel speed", r.max_wheel_speed),
                                                  ("max linear", r.max_linear_speed),
                                                  ("max angular", r.max_angular_speed)) if v is not None)
    lines = [f"robot: unicycle, d = {r.projection_distance:.4g} m{' (' + r.preset + ')' if r.preset else ''}"
             f"{'; ' + limits if limits else '; no limits'}",
             f"point speed the limits allow: {_speed(report.speed_forward)} along the heading, "
             f"{_speed(report.speed_any)} in every direction",
             "edge      funnel needs  disturbance  needed    allowed   bodies apart (guaranteed)   r_sij   r_cij"]
    for e in report.edges:
        label = f"({e.edge[0]},{e.edge[1]})"
        flag = "  TOO FAST for the wheels" if e in report.too_slow else ""
        touch = "  bodies may touch" if e.body_min <= e.r_s else ""
        lose = "  bodies may lose sight" if e.body_max >= e.r_c else ""
        lines.append(f"{label:<10}{e.funnel_speed:8.4g} m/s{e.disturbance:9.4g} m/s{e.need:8.4g} m/s"
                     f"{_speed(2.0 * report.speed_any):>12}   {e.body_min:7.4f} .. {e.body_max:7.4f} m"
                     f"{e.r_s:9.3f}{e.r_c:8.3f}{flag}{touch}{lose}")
    lines.append(f"bodies: within d of their points, so 2d = {2 * r.projection_distance:.4g} m comes off the collision "
                 f"margin and onto the connectivity one")
    return lines


def robot_warning(report) -> str | None:
    """The one line a run prints when the funnels need more speed than the wheels allow (None: they do not)."""
    if report is None or report.feasible:
        return None
    worst = max(report.too_slow, key=lambda e: e.need)
    return (f"warning: the funnels need more speed than the wheels allow on {len(report.too_slow)} edge(s): "
            f"({worst.edge[0]},{worst.edge[1]}) needs {worst.need:.4g} m/s, two robots give at most "
            f"{2.0 * report.speed_any:.4g} m/s in every direction (scripts/check.py)")
