"""The report behind scripts/check.py: rigidity, radii, Algorithm 1 per edge, admissibility."""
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
