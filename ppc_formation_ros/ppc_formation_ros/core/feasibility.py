"""Sampled-data feasibility: will the loop be stable at this rate, and is the funnel wide enough
for what the disturbance can do in one period? (docs/sampled_data_law.md)

1. Stability. Near the target, the PPC law acts like g = G eta with the secant gain
   G_e(t) = (1/2)(1/b_lo + 1/b_up)^2 / rho_e(t)^2. The sampled loop eta_{k+1} = (I - M) eta_k has
   M = dt A(t), A = 2 R^T K G(t) R at q*. It is stable while dt lambda_max(A) < 2. The exact
   law's A grows like 1/rho^2, so it goes unstable at some t*; "ppc" caps G so that
   dt lambda_max <= KAPPA < 2 (laws.gain_cap_scale). "conventional" has G = 1.
2. Funnel width. During one period the disturbance moves an edge's length by up to
   dt * max_t |u_ij . (delta_i(t) - delta_j(t))| before any controller can react, u_ij the edge
   direction along the continuous-time solution (the leader's n v_d counts as a disturbance
   for its neighbours; a declared bound B gives 2B). If that drift reaches the funnel's half-width
   min(e_up(t), e_lo(t)), no sampled controller can keep the error inside: the edge is
   infeasible from that t. Below MARGINAL_RATIO x the drift the aware law's finite per-step
   contraction leaves little room: "marginal".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import laws
from .channel import Channel
from .formation import rigidity_matrix
from .scenario import Scenario

#: width / drift below which a feasible edge is reported as marginal (measured on the bundled
#: scenarios: docs/rate_sweep.md)
MARGINAL_RATIO = 1.5
GRID_HZ = 200.0  # time grid of the disturbance maximum and of the stability scan


@dataclass(frozen=True)
class EdgeReport:
    edge: tuple[int, int]
    disturbance: float  # max_t |u_ij . (delta_i - delta_j)| [m/s]
    drift: float  # per period [m]
    width_inf: float  # min(e_up, e_lo) as t -> infinity [m]
    infeasible_from: float | None  # first t with width(t) <= drift, or None
    rate_needed: float  # Hz for drift < width_inf
    rho_inf_needed: float  # rho_inf for width_inf > drift at this rate
    rho_inf_max: float = float("inf")  # rho0: a larger rho_inf is no funnel (scenario rule)

    @property
    def ratio(self) -> float:
        return self.width_inf / self.drift if self.drift > 0 else float("inf")

    @property
    def verdict(self) -> str:
        if self.infeasible_from is not None:
            return "infeasible"
        return "marginal" if self.ratio < MARGINAL_RATIO else "feasible"

    def fixes(self) -> str:
        """The changes that make this edge feasible, in words (a fix that does not exist is
        said so, never as inf)."""
        out = []
        if np.isfinite(self.rate_needed):
            out.append(f"rate > {self.rate_needed:.4g} Hz")
        if self.rho_inf_needed < self.rho_inf_max:
            out.append(f"rho_inf > {self.rho_inf_needed:.4g}")
        if not out:
            return "no rate or rho_inf makes it feasible"
        if self.rho_inf_needed >= self.rho_inf_max:
            return f"needs {out[0]} (no rho_inf below rho0 = {self.rho_inf_max:g} is wide enough)"
        return "needs " + " or ".join(out)


@dataclass(frozen=True)
class Feasibility:
    scenario: str
    law: str
    rate_hz: float
    disturbance_source: str
    stable: bool
    unstable_from: float | None  # the law's own loop: first t with dt lambda_max >= 2
    lambda_end: float  # dt lambda_max(A) at the end of the run (for "ppc": of the exact law)
    rate_needed_for_stability: float  # for the EXACT law over the whole run
    cap_active_from: float | None  # "ppc": first t at which the cap binds on some edge
    edges: tuple[EdgeReport, ...]

    @property
    def funnel_feasible(self) -> bool:
        return all(e.infeasible_from is None for e in self.edges)

    @property
    def verdict(self) -> str:
        if not self.stable or not self.funnel_feasible:
            return "infeasible"
        return "marginal" if any(e.verdict == "marginal" for e in self.edges) else "feasible"

    def lines(self) -> list[str]:
        out = [f"feasibility of {self.scenario} with {self.law} at {self.rate_hz:g} Hz "
               f"(disturbance bound from {self.disturbance_source}): {self.verdict.upper()}"]
        if self.law == "ppc":
            cap = (f"from t = {self.cap_active_from:.3g} s" if self.cap_active_from is not None else "never")
            out.append(f"  discrete loop: stable by design (gain cap active {cap}; fastest mode dt*lambda = "
                       f"{laws.KAPPA:g} < 2 where it binds). The exact law would need {self.rate_needed_for_stability:.4g} Hz.")
        elif self.stable:
            out.append(f"  discrete loop: stable over the run (dt*lambda_max at the end = {self.lambda_end:.3g} < 2)")
        else:
            out.append(f"  discrete loop: UNSTABLE from t = {self.unstable_from:.3g} s (dt*lambda_max reaches "
                       f"{self.lambda_end:.3g} >= 2); needs a rate above {self.rate_needed_for_stability:.4g} Hz, "
                       f"or the sampled-data-aware law 'ppc'")
        out.append("  edge      disturbance   drift/period  funnel width(inf)  width/drift  verdict")
        for e in self.edges:
            tail = ""
            if e.infeasible_from is not None:
                tail = f"  from t = {e.infeasible_from:.3g} s; {e.fixes()}"
            ratio = "no drift" if e.drift == 0 else f"{e.ratio:.3g}"
            out.append(f"  ({e.edge[0]},{e.edge[1]}){'':<{5 - len(str(e.edge[0])) - len(str(e.edge[1]))}}"
                       f"{e.disturbance:10.4g} m/s {e.drift * 1e3:9.4g} mm {e.width_inf * 1e3:13.4g} mm"
                       f"{ratio:>13}  {e.verdict}{tail}")
        return out


def edge_disturbance_bound(sc: Scenario, declared: float | None = None) -> tuple[np.ndarray, str]:
    """Per edge, how fast the disturbance can change the edge's length, in m/s.

    From the model: max_t |u_ij(t) . (delta_i(t) - delta_j(t))|, with u_ij the edge direction
    along the continuous-time PPC solution (the paper's ground truth) on a GRID_HZ grid; the
    leader's n v_d counts as a disturbance of the leader. Declared (real robots, no model):
    2 x declared (both ends pushing apart at full strength), plus the leader's n max||v_d||."""
    from .simulate import FunnelExit, simulate

    i, j = sc.formation.edge_index
    if declared is not None:
        lead = 0.0
        if sc.leader is not None:
            ts = np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
            lead = sc.n * float(np.max(np.linalg.norm(sc.v_d.values(ts), axis=1)))
        on_leader = (i == (sc.leader or 0) - 1) | (j == (sc.leader or 0) - 1)
        return 2.0 * declared + lead * on_leader, f"a declared bound of {declared:g} m/s per agent"
    try:
        nominal = simulate(sc.with_overrides(method="continuous", rate_hz=GRID_HZ, law="ppc", channel=Channel()))
    except FunnelExit:
        nominal = None
    ts = nominal.t if nominal is not None else np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
    d = sc.scaled_disturbance().values(ts)
    if sc.leader is not None:
        d[:, sc.leader - 1] += sc.n * sc.v_d.values(ts)
    rel = d[:, i] - d[:, j]
    if nominal is None:  # no nominal path: the worst case over all directions
        return np.max(np.linalg.norm(rel, axis=2), axis=0), "the disturbance model (worst-case direction)"
    qt = nominal.q[:, i] - nominal.q[:, j]
    u = qt / np.linalg.norm(qt, axis=2, keepdims=True)
    return np.max(np.abs(np.sum(u * rel, axis=2)), axis=0), "the disturbance model along the nominal path"


def _secant_gain(funnel, t):
    return 0.5 * (1.0 / funnel.b_lo + 1.0 / funnel.b_up) ** 2 / funnel.rho(t) ** 2


def cap_binds_from(f, qtilde_sq, k, dt, cap_weight) -> np.ndarray:
    """Per edge, the first t at which the exact law's secant gain near eta = 0 exceeds the aware
    law's cap at edge length^2 qtilde_sq (inf: never; 0: from the start). Local data only, so
    an agent can report it for its own edges."""
    cap = laws.ppc_gain_cap(qtilde_sq, k, dt, cap_weight)
    rho_star = np.sqrt(0.5 * (1.0 / f.b_lo + 1.0 / f.b_up) ** 2 / cap)  # G(t) > cap <=> rho(t) < rho_star
    frac = (rho_star - f.rho_inf) / (f.rho0 - f.rho_inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(frac >= 1.0, 0.0, -np.log(np.clip(frac, 1e-300, None)) / f.a)
    return np.where(rho_star <= f.rho_inf, np.inf, t)


def _lambda_max(q, edges, weights) -> float:
    r = rigidity_matrix(q, edges)
    return float(np.linalg.eigvalsh(2.0 * r.T @ (r * weights[:, None])).max())


def analyze(sc: Scenario, rate_hz: float | None = None, law: str | None = None,
            declared_bound: float | None = None) -> Feasibility:
    rate = rate_hz or sc.rate_hz
    law = law or sc.law
    dt = 1.0 / rate
    f = sc.initial_funnel()
    q, edges = sc.formation.q_star, sc.formation.edges
    k = sc.k_for(law)
    ts = np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
    # the exact PPC law's loop eigenvalue along the run (monotone in t: rho decreases)
    lam_exact = np.array([_lambda_max(q, edges, k * _secant_gain(f, t)) for t in ts])
    rate_stab = float(lam_exact.max() / 2.0)
    cap_from = None
    if law in ("ppc", "ppc_exact"):
        lam = lam_exact * dt
        unstable = np.nonzero(lam >= 2.0)[0]
        i, j = sc.formation.edge_index
        sq = np.sum((q[i] - q[j]) ** 2, axis=1)
        first = float(np.min(cap_binds_from(f, sq, k, dt, sc.gain_cap_scale * laws.edge_metropolis_weights(sc.formation))))
        cap_from = first if first <= sc.duration else None
        if law == "ppc":
            stable, unstable_from = True, None
        else:
            stable = unstable.size == 0
            unstable_from = None if stable else float(ts[unstable[0]])
        lam_end = float(lam[-1])
    elif law == "conventional":
        lam_end = dt * _lambda_max(q, edges, np.full(len(edges), k))
        stable, unstable_from = lam_end < 2.0, (None if lam_end < 2.0 else 0.0)
    else:  # robust_conventional: its linear part, as the conventional law
        lam_end = dt * _lambda_max(q, edges, np.full(len(edges), k))
        stable, unstable_from = lam_end < 2.0, (None if lam_end < 2.0 else 0.0)

    dbar, source = edge_disturbance_bound(sc, declared_bound if declared_bound is not None else sc.disturbance_bound)
    rho_inf = f.rho_inf
    w_inf = np.minimum(-f.d + np.sqrt(f.d ** 2 + f.b_up * rho_inf), f.d - np.sqrt(f.d ** 2 - f.b_lo * rho_inf))
    reports = []
    for e, (ij, db) in enumerate(zip(edges, dbar)):
        drift = db * dt
        d = f.d[e]
        rho_up = ((drift + d) ** 2 - d ** 2) / f.b_up[e]
        rho_lo = (d ** 2 - (d - drift) ** 2) / f.b_lo[e] if drift < d else np.inf
        rho_crit = max(rho_up, rho_lo)
        infeasible_from = None
        if rho_crit >= rho_inf[e]:
            span = f.rho0[e] - rho_inf[e]
            frac = (rho_crit - rho_inf[e]) / span
            infeasible_from = 0.0 if frac >= 1.0 else float(-np.log(max(frac, 1e-300)) / f.a[e])
            if infeasible_from > sc.duration:
                infeasible_from = None
        reports.append(EdgeReport(edge=ij, disturbance=float(db), drift=float(drift), width_inf=float(w_inf[e]),
                                  infeasible_from=infeasible_from,
                                  rate_needed=float(db / w_inf[e]) if w_inf[e] > 0 else float("inf"),
                                  rho_inf_needed=float(rho_crit), rho_inf_max=float(f.rho0[e])))
    return Feasibility(scenario=sc.name, law=law, rate_hz=rate, disturbance_source=source, stable=stable,
                       unstable_from=unstable_from, lambda_end=lam_end, rate_needed_for_stability=rate_stab,
                       cap_active_from=cap_from, edges=tuple(reports))
