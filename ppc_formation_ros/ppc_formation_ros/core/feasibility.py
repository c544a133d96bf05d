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
3. Delay and loss (`loop_delay`). A loop whose command acts d periods after its measurement,
   x_{k+1} = x_k - kappa x_{k-d}, is stable iff kappa < laws.delay_gain_limit(d)
   (2 sin(pi / (2(2d + 1)))), so 1. compares the law's fastest mode with that limit instead of 2;
   "ppc" declares a delay bound (performance.delay_bound_ms) that lowers its cap to
   laws.delay_kappa. The disturbance acts for 1 + d periods before a command answers it, so 2.
   takes the drift over (1 + d) dt. Loss is an extra hold of the last command (real time; in
   lockstep the world waits for every message, so loss costs time, not steps).
4. Robots (`robot_feasibility`, docs/robots.md "Feasibility"). A funnel forces each edge's length
   to change at least as fast as its bound shrinks once the bound reaches the initial error:
   a (|eta_ij(0)| - b rho_inf) / (2 ||q~_ij(0)||), b the side's b_up or b_lo, on top of the
   disturbance's relative speed (worst-case direction). Its two ends move at most at the point
   speed the wheels allow in every direction (Robot.point_speed): an edge that needs more than
   twice that is flagged. The bodies are within d of their points, so the funnel keeps their
   distances within 2 d more than it keeps the points'.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from . import funnel as fn
from . import laws
from .channel import STEP_TOLERANCE, Channel, ceil_steps
from .errors import ScenarioError
from .formation import edge_vectors, rigidity_matrix
from .robots import Robot
from .scenario import Scenario

#: width / drift below which a feasible edge is reported as marginal (measured on the bundled
#: scenarios: docs/rate_sweep.md)
MARGINAL_RATIO = 1.5
GRID_HZ = 200.0  # time grid of the disturbance maximum and of the stability scan
MODES = ("lockstep", "realtime")
#: real time: the allowance for the processing latency of one loop (the world's publish, the
#: agent's reception, law and publish, the world's reception) on top of the channel's delays:
#: above the measured measurement -> command latency p99 of 5.4 ms at 100 Hz on one host
#: (docs/performance.md)
COMPUTE_S = 0.006
#: RELIABLE delivery under loss: a lost packet is resent after the writer's next heartbeat and
#: the reader's NACK, so each loss of one message adds up to one heartbeat period (the Fast DDS
#: profile's heartbeatPeriod: 5 ms measured in shared/notes/field.md "Networks")
RESEND_S = 0.005


@dataclass(frozen=True)
class LoopDelay:
    """The total loop delay the analysis counts: d control periods from a measurement to the
    first period its command acts on (measurement hop + command hop, and loss)."""

    mode: str  # lockstep | realtime
    delay_s: float  # one-way channel delay of each hop
    jitter_s: float
    loss_pct: float
    steps: int  # d
    loss_steps: int = 0  # of which from loss (real time)
    losses_in_a_row: int = 0  # the longest run of losses of one message counted (real time)
    seconds: float = 0.0  # the latency behind d, s (lockstep: 2(D + J))
    compute_s: float = 0.0  # real time: the processing allowance counted in `seconds`
    resend_s: float = 0.0  # real time: the resend time of one loss
    measured_s: float | None = None  # real time: a measured loop latency, instead of the channel's and the allowance

    def describe(self) -> str:
        chan = f"channel {self.delay_s * 1e3:g} ± {self.jitter_s * 1e3:g} ms each way"
        if self.mode == "lockstep":
            line = (f"{chan} -> d = {self.steps} step{'s' * (self.steps != 1)} (measurement + command, each "
                    f"rounded up to whole periods)")
            if self.loss_pct > 0:
                line += (f"; loss {self.loss_pct:g} %: lockstep waits for every message (RELIABLE), so loss "
                         f"costs time, not steps")
            return line
        if self.measured_s is not None:
            chan = f"a measured loop delay of {self.measured_s * 1e3:g} ms"
        else:
            chan += f", + {self.compute_s * 1e3:g} ms processing allowance"
        line = (f"{chan} -> d = floor(L / dt) = {self.steps} step{'s' * (self.steps != 1)} "
                f"(L = {self.seconds * 1e3:.4g} ms")
        if self.loss_pct > 0:
            line += (f"; loss {self.loss_pct:g} %: up to {self.losses_in_a_row} loss(es) of one message in a row "
                     f"expected in the run, each resent after {self.resend_s * 1e3:g} ms: {self.loss_steps} of "
                     f"the {self.steps} steps")
        return line + ")"


def realtime_delay_steps(latency_s: float, rate_hz: float) -> int:
    """Real time: the world applies over [t_k, t_{k+1}) the newest command that reached it by
    t_{k+1}; a command answering step j reaches it at t_j + L (L = tau_m + processing + tau_c),
    so it is first used on step j + floor(L / dt)."""
    return max(0, math.floor(latency_s * rate_hz + STEP_TOLERANCE * max(1.0, latency_s * rate_hz)))


def losses_in_a_row(loss_pct: float, messages: int) -> int:
    """The longest run r of consecutive losses of one message that the run is expected to see
    at least once: the largest r >= 1 with messages x p^r >= 1 (1 for any p > 0; 0 for no loss).
    Each lost transmission of a RELIABLE message waits for one more heartbeat."""
    p = loss_pct / 100.0
    if p <= 0.0:
        return 0
    r = 1
    while messages * p ** (r + 1) >= 1.0:
        r += 1
    return r


def loop_delay(rate_hz: float, delay_s: float = 0.0, jitter_s: float = 0.0, loss_pct: float = 0.0,
               mode: str = "lockstep", *, messages: int = 1, compute_s: float = COMPUTE_S,
               resend_s: float = RESEND_S, measured_s: float | None = None) -> LoopDelay:
    """The loop delay d in control periods at rate_hz of a channel with a one-way delay
    delay_s ± jitter_s on each hop and loss_pct % packet loss; `messages` is how many messages
    the run sends (2 n (N + 1)), for the losses expected in a row.

    lockstep (and the offline method): each hop is ceil((D + J) rate) periods, d their sum;
    loss adds nothing (the world waits for every message). realtime: d = floor(L / dt),
    L = 2 (D + J) + compute_s + r resend_s (`realtime_delay_steps`, `losses_in_a_row`), or, with
    `measured_s` (a measured measurement -> command latency, e.g. summary.json's latency_p99_ms),
    L = measured_s + r resend_s."""
    for name, v in (("channel.delay_ms", delay_s), ("channel.jitter_ms", jitter_s)):
        if not (math.isfinite(v) and v >= 0):
            raise ScenarioError(name, f"must be a finite number >= 0, got {v * 1e3:g}")
    if not (math.isfinite(loss_pct) and 0.0 <= loss_pct < 100.0):
        raise ScenarioError("loss_pct", f"must be a percentage in [0, 100), got {loss_pct:g}")
    if mode not in MODES:
        raise ScenarioError("mode", f"must be one of {list(MODES)}, got {mode!r}")
    if mode == "lockstep":
        return LoopDelay(mode, delay_s, jitter_s, loss_pct, steps=2 * ceil_steps(delay_s + jitter_s, rate_hz),
                         seconds=2.0 * (delay_s + jitter_s))
    if measured_s is not None and not (math.isfinite(measured_s) and measured_s >= 0):
        raise ScenarioError("measured_delay_ms", f"must be a finite number >= 0, got {measured_s * 1e3:g}")
    base = 2.0 * (delay_s + jitter_s) + compute_s if measured_s is None else measured_s
    r = losses_in_a_row(loss_pct, messages)
    steps = realtime_delay_steps(base + r * resend_s, rate_hz)
    return LoopDelay(mode, delay_s, jitter_s, loss_pct, steps=steps,
                     loss_steps=steps - realtime_delay_steps(base, rate_hz), losses_in_a_row=r,
                     seconds=base + r * resend_s, compute_s=compute_s, resend_s=resend_s, measured_s=measured_s)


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
    periods: int = 1  # the drift is over 1 + d periods (d: the loop delay)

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
    delay: LoopDelay = LoopDelay("lockstep", 0.0, 0.0, 0.0, 0)
    kappa: float = 0.0  # the law's largest fastest mode dt lambda over the run (at q*)
    kappa_limit: float = 2.0  # laws.delay_gain_limit(delay.steps): stable iff kappa < this
    delay_bound_steps: int = 0  # "ppc": the declared delay bound, in periods at this rate

    @property
    def funnel_feasible(self) -> bool:
        return all(e.infeasible_from is None for e in self.edges)

    @property
    def verdict(self) -> str:
        """infeasible (the funnel is too narrow for the drift: no controller holds it),
        unstable (the law's loop is), marginal or feasible."""
        if not self.funnel_feasible:
            return "infeasible"
        if not self.stable:
            return "unstable"
        return "marginal" if any(e.verdict == "marginal" for e in self.edges) else "feasible"

    @property
    def ok(self) -> bool:
        """The verdict is feasible or marginal (check.py exits 0)."""
        return self.verdict in ("feasible", "marginal")

    def lines(self, max_edges: int | None = None) -> list[str]:
        """The report, one edge a row. With `max_edges`, a larger formation's table keeps every
        edge that is not feasible and, up to `max_edges` rows in all, the feasible edges with the
        least margin (smallest width/drift), in edge order; one last line says how many
        feasible edges were left out and the least margin among them."""
        out = [f"feasibility of {self.scenario} with {self.law} at {self.rate_hz:g} Hz "
               f"(disturbance bound from {self.disturbance_source}): {self.verdict.upper()}"]
        d, lim = self.delay.steps, self.kappa_limit
        delayed = d > 0 or self.delay.delay_s > 0 or self.delay.jitter_s > 0 or self.delay.loss_pct > 0
        if delayed:
            out.append(f"  loop delay ({self.delay.mode}): {self.delay.describe()}; stable while the fastest mode "
                       f"dt*lambda < 2 sin(pi/(2(2d+1))) = {lim:.4g}")
        bound_ms = f"performance.delay_bound_ms >= {d / self.rate_hz * 1e3:.4g}"
        if self.law == "ppc" and self.stable:
            cap = (f"from t = {self.cap_active_from:.3g} s" if self.cap_active_from is not None else "never")
            bound = (f"declared delay bound {self.delay_bound_steps} step{'s' * (self.delay_bound_steps != 1)}; "
                     if self.delay_bound_steps or delayed else "")
            out.append(f"  discrete loop: stable by design ({bound}gain cap active {cap}; fastest mode dt*lambda = "
                       f"{laws.delay_kappa(self.delay_bound_steps):.3g} < {lim:.3g} where it binds). The exact law "
                       f"would need {self.rate_needed_for_stability:.4g} Hz.")
        elif self.law == "ppc":
            out.append(f"  discrete loop: UNSTABLE from t = {self.unstable_from:.3g} s: the loop delay of {d} steps "
                       f"exceeds the declared delay bound of {self.delay_bound_steps} (fastest mode dt*lambda = "
                       f"{self.kappa:.3g} >= {lim:.3g}); needs {bound_ms}")
        elif self.stable:
            out.append(f"  discrete loop: stable over the run (dt*lambda_max at the end = {self.lambda_end:.3g} < "
                       f"{lim:.4g})")
        else:
            fix = (f"needs a rate above {self.rate_needed_for_stability:.4g} Hz, or the sampled-data-aware law 'ppc'"
                   if d == 0 else f"needs the sampled-data-aware law 'ppc' with {bound_ms}")
            out.append(f"  discrete loop: UNSTABLE from t = {self.unstable_from:.3g} s (dt*lambda_max reaches "
                       f"{self.kappa:.3g} >= {lim:.4g}); {fix}")
        drift_head = "drift/period" if d == 0 else f"drift/{d + 1} periods"
        labels = [f"({e.edge[0]},{e.edge[1]})" for e in self.edges]
        w = max([8] + [len(x) + 1 for x in labels])  # (100,101) and longer at n > 100
        out.append(f"  {'edge':<{w + 2}}disturbance   {drift_head}  funnel width(inf)  width/drift  verdict")
        shown = self._shown_edges(max_edges)
        for k in sorted(shown):
            e, label = self.edges[k], labels[k]
            tail = ""
            if e.infeasible_from is not None:
                tail = f"  from t = {e.infeasible_from:.3g} s; {e.fixes()}"
            ratio = "no drift" if e.drift == 0 else f"{e.ratio:.3g}"
            out.append(f"  {label:<{w}}{e.disturbance:10.4g} m/s {e.drift * 1e3:9.4g} mm {e.width_inf * 1e3:13.4g} mm"
                       f"{ratio:>13}  {e.verdict}{tail}")
        if left := [e for k, e in enumerate(self.edges) if k not in shown]:
            least = min(e.ratio for e in left)
            out.append(f"  ... and {len(left)} more edges, all feasible"
                       + (f" (width/drift >= {least:.3g})" if np.isfinite(least) else " (no drift)"))
        return out

    def _shown_edges(self, max_edges: int | None) -> set[int]:
        """Indexes of the edges a table of at most `max_edges` rows shows (lines): every edge
        that is not feasible, then the feasible ones by width/drift, smallest first."""
        every = range(len(self.edges))
        if max_edges is None or len(self.edges) <= max_edges:
            return set(every)
        flagged = [k for k in every if self.edges[k].verdict != "feasible"]
        rest = sorted((k for k in every if self.edges[k].verdict == "feasible"), key=lambda k: self.edges[k].ratio)
        return set(flagged + rest[:max(0, max_edges - len(flagged))])


@functools.lru_cache(maxsize=16)
def edge_disturbance_bound(sc: Scenario, declared: float | None = None) -> tuple[np.ndarray, str]:
    """Per edge, how fast the disturbance can change the edge's length, in m/s.

    From the model: max_t |u_ij(t) . (delta_i(t) - delta_j(t))|, with u_ij the edge direction
    along the continuous-time PPC solution of the points (the paper's ground truth; kinematic,
    unsaturated) on a GRID_HZ grid; the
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
        nominal = simulate(sc.with_overrides(method="continuous", rate_hz=GRID_HZ, law="ppc", channel=Channel(),
                                             robot_model="single_integrator", plant="kinematic"))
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


def _fastest_modes(sc: Scenario, law: str, dt: float, ts: np.ndarray, lam_exact: np.ndarray, limit: float):
    """The law's fastest mode dt lambda_max at q* at each time of ts, exact wherever it could
    reach `limit`. "ppc": the per-edge secant gain is min(G(t), cap_e), so min(dt lambda_exact,
    the cap's kappa) bounds it (lambda_max grows with every edge weight); where that bound
    reaches the limit, it is computed exactly."""
    q, edges = sc.formation.q_star, sc.formation.edges
    k = sc.k_for(law)
    if law == "ppc_exact":
        return dt * lam_exact
    if law != "ppc":  # conventional, and robust_conventional's linear part: G = 1
        return np.full(len(ts), dt * _lambda_max(q, edges, np.full(len(edges), k)))
    i, j = sc.formation.edge_index
    sq = np.sum((q[i] - q[j]) ** 2, axis=1)
    cap = laws.ppc_gain_cap(sq, k, dt, sc.gain_cap_scale * laws.edge_metropolis_weights(sc.formation))
    kappa = np.minimum(dt * lam_exact, dt * _lambda_max(q, edges, k * cap))
    f = sc.initial_funnel()
    for n_t in np.nonzero(kappa >= limit)[0]:
        kappa[n_t] = dt * _lambda_max(q, edges, k * np.minimum(_secant_gain(f, ts[n_t]), cap))
    return kappa


def edge_reports(sc: Scenario, f, dbar: np.ndarray, dt: float, delay_steps: int,
                 delay_seconds: float) -> list[EdgeReport]:
    """Per edge, whether the funnel is wide enough for the disturbance's drift over the
    1 + delay_steps periods before a command answers it, and what would make it so."""
    periods = 1 + delay_steps
    rho_inf = f.rho_inf
    w_inf = np.minimum(fn.upper_bound(f.d, f.b_up, rho_inf), fn.lower_bound(f.d, f.b_lo, rho_inf))
    reports = []
    for e, (ij, db) in enumerate(zip(sc.formation.edges, dbar)):
        drift = db * dt * periods
        # a rate with dt + tau < width / disturbance, tau the delay in seconds (fixed as the rate changes)
        room = w_inf[e] - db * delay_seconds
        d = f.d[e]
        rho_up = ((drift + d) ** 2 - d ** 2) / f.b_up[e]
        rho_lo = (d ** 2 - (d - drift) ** 2) / f.b_lo[e] if drift < d else np.inf
        rho_crit = max(rho_up, rho_lo)
        infeasible_from = None
        if rho_crit >= rho_inf[e]:
            frac = (rho_crit - rho_inf[e]) / (f.rho0[e] - rho_inf[e])
            infeasible_from = 0.0 if frac >= 1.0 else float(-np.log(max(frac, 1e-300)) / f.a[e])
            if infeasible_from > sc.duration:
                infeasible_from = None
        reports.append(EdgeReport(edge=ij, disturbance=float(db), drift=float(drift), width_inf=float(w_inf[e]),
                                  infeasible_from=infeasible_from,
                                  rate_needed=float(db / room) if room > 0 else float("inf"),
                                  rho_inf_needed=float(rho_crit), rho_inf_max=float(f.rho0[e]), periods=periods))
    return reports


def tolerated_delay_profile(sc: Scenario, rate_hz: float | None = None, law: str | None = None, *,
                            adaptive: bool = False, max_steps: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(ts, d) on a GRID_HZ grid of the run: the largest loop delay d(t), in periods, that the law
    holds at time t; -1 where not even none. Fixed gains: the delayed loop's stability,
    x_{k+1} = x_k - kappa(t) x_{k-d} (kappa(t) < laws.delay_gain_limit(d)). The PPC laws also need
    each funnel wide enough at t for the disturbance's drift over 1 + d periods. `adaptive`: the
    agents run "ppc" with the cap of their measured delay d (core/loop.py), stable for any d, but
    that cap contracts an error by only laws.delay_kappa(d) a period, so the drift beyond the
    declared bound is divided by it, relative to the declared bound's."""
    rate = rate_hz or sc.rate_hz
    law = law or sc.law
    dbar, _ = edge_disturbance_bound(sc, sc.disturbance_bound)  # does not depend on the rate
    if rate != sc.rate_hz:
        sc = dataclasses.replace(sc, rate_hz=rate)
    dt = 1.0 / rate
    f = sc.initial_funnel()
    ts = np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
    adaptive = adaptive and law == "ppc"
    kappa = np.zeros(len(ts))
    if not adaptive:
        q, edges, k = sc.formation.q_star, sc.formation.edges, sc.k_for(law)
        lam_exact = np.array([_lambda_max(q, edges, k * _secant_gain(f, t)) for t in ts])
        kappa = _fastest_modes(sc, law, dt, ts, lam_exact, laws.delay_gain_limit(max_steps))
    rho = f.rho(ts[:, None])  # (T, l)
    d0 = sc.delay_bound_steps
    tolerated = np.full(len(ts), -1)
    holds = np.ones(len(ts), dtype=bool)
    for d in range(max_steps + 1):
        holds &= kappa < laws.delay_gain_limit(d)
        if law in ("ppc", "ppc_exact"):
            slow = (min(1.0, laws.delay_kappa(d0)) / min(1.0, laws.delay_kappa(d))) if adaptive and d > d0 else 1.0
            holds &= np.all(rho > _rho_critical(f, dbar * dt * (1 + d) * slow), axis=1)
        if not holds.any():
            break
        tolerated[holds] = d
    return ts, tolerated


def _rho_critical(f, drift: np.ndarray) -> np.ndarray:
    """Per edge, the rho below which the funnel's half-width is no wider than `drift` (edge_reports)."""
    d = f.d
    rho_up = ((drift + d) ** 2 - d ** 2) / f.b_up
    with np.errstate(invalid="ignore"):
        rho_lo = np.where(drift < d, (d ** 2 - (d - drift) ** 2) / f.b_lo, np.inf)
    return np.maximum(rho_up, rho_lo)


def tolerated_delay_steps(sc: Scenario, rate_hz: float | None = None, law: str | None = None, *,
                          adaptive: bool = False, max_steps: int = 64) -> int:
    """The largest loop delay, in periods, that the law holds over the whole run
    (tolerated_delay_profile's least d); -1 if not even none."""
    return int(tolerated_delay_profile(sc, rate_hz, law, adaptive=adaptive, max_steps=max_steps)[1].min())


def analyze(sc: Scenario, rate_hz: float | None = None, law: str | None = None,
            declared_bound: float | None = None, *, delay_s: float | None = None, jitter_s: float | None = None,
            loss_pct: float = 0.0, mode: str = "lockstep", compute_s: float = COMPUTE_S,
            resend_s: float = RESEND_S, measured_delay_s: float | None = None) -> Feasibility:
    """The feasibility report of `sc` at rate_hz (default: the scenario's) with `law`, under a
    channel delay_s ± jitter_s on each hop (default: the scenario's channel) and loss_pct % loss,
    in `mode` lockstep (also the offline method) or realtime (`loop_delay`)."""
    rate = rate_hz or sc.rate_hz
    law = law or sc.law
    dt = 1.0 / rate
    original = sc  # the disturbance bound does not depend on the rate (and is cached for it)
    if rate != sc.rate_hz:  # the declared delay bound, and so the cap, depend on the rate
        sc = dataclasses.replace(sc, rate_hz=rate)
    delay = loop_delay(rate, sc.channel.delay_s if delay_s is None else delay_s,
                       sc.channel.jitter_s if jitter_s is None else jitter_s, loss_pct, mode,
                       messages=2 * sc.n * (int(round(sc.duration * rate)) + 1), compute_s=compute_s,
                       resend_s=resend_s, measured_s=measured_delay_s)
    limit = laws.delay_gain_limit(delay.steps)
    f = sc.initial_funnel()
    q, edges = sc.formation.q_star, sc.formation.edges
    k = sc.k_for(law)
    ts = np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
    # the exact PPC law's loop eigenvalue along the run (monotone in t: rho decreases)
    lam_exact = np.array([_lambda_max(q, edges, k * _secant_gain(f, t)) for t in ts])
    rate_stab = float(lam_exact.max() / 2.0)
    cap_from = None
    kappa = _fastest_modes(sc, law, dt, ts, lam_exact, limit)
    unstable = np.nonzero(kappa >= limit)[0]
    stable = unstable.size == 0
    unstable_from = None if stable else float(ts[unstable[0]])
    if law in ("ppc", "ppc_exact"):
        i, j = sc.formation.edge_index
        sq = np.sum((q[i] - q[j]) ** 2, axis=1)
        first = float(np.min(cap_binds_from(f, sq, k, dt, sc.gain_cap_scale * laws.edge_metropolis_weights(sc.formation))))
        cap_from = first if first <= sc.duration else None
        lam_end = float(lam_exact[-1] * dt)
    else:
        lam_end = float(kappa[-1])

    dbar, source = edge_disturbance_bound(original, declared_bound if declared_bound is not None
                                          else sc.disturbance_bound)
    reports = edge_reports(sc, f, dbar, dt, delay.steps, delay.seconds)
    return Feasibility(scenario=sc.name, law=law, rate_hz=rate, disturbance_source=source, stable=stable,
                       unstable_from=unstable_from, lambda_end=lam_end, rate_needed_for_stability=rate_stab,
                       cap_active_from=cap_from, edges=tuple(reports), delay=delay, kappa=float(kappa.max()),
                       kappa_limit=limit, delay_bound_steps=sc.delay_bound_steps)


@dataclass(frozen=True)
class RobotEdge:
    """One edge of a unicycle scenario: the speed its funnel needs, and its bodies' distances."""

    edge: tuple[int, int]
    funnel_speed: float  # m/s the funnel's shrinking bound forces on the edge's length
    disturbance: float  # m/s, the disturbance's relative speed (worst-case direction)
    body_min: float  # the bodies' least distance the funnel guarantees, d_ij - e_lo(0) - 2 d
    body_max: float  # and their largest, d_ij + e_up(0) + 2 d
    r_s: float  # r_sij
    r_c: float  # r_cij

    @property
    def need(self) -> float:
        return self.funnel_speed + self.disturbance


@dataclass(frozen=True)
class RobotFeasibility:
    """Whether the wheels can hold the funnels, and what 2 d does to the collision and
    connectivity radii (docs/robots.md "Feasibility")."""

    robot: Robot
    speed_forward: float  # the point speed the limits allow along the heading, m/s
    speed_any: float  # and in every direction
    edges: tuple[RobotEdge, ...]

    @property
    def too_slow(self) -> tuple[RobotEdge, ...]:
        """The edges whose funnel needs more than twice the point speed of every direction."""
        return tuple(e for e in self.edges if e.need > 2.0 * self.speed_any)

    @property
    def feasible(self) -> bool:
        return not self.too_slow


def _funnel_speed(f: fn.Funnel, e0: np.ndarray, qtilde0: np.ndarray) -> np.ndarray:
    """Per edge, |de_bound/dt| when the bound reaches e(0): a (|eta(0)| - b rho_inf) / (2 ||q~(0)||),
    0 where it never does."""
    norm = np.linalg.norm(qtilde0, axis=1)
    eta0 = norm * norm - f.d * f.d
    b = np.where(e0 >= 0, f.b_up, f.b_lo)
    return np.maximum(0.0, f.a * (np.abs(eta0) - b * f.rho_inf) / (2.0 * norm))


def robot_feasibility(sc: Scenario) -> RobotFeasibility | None:
    """The robot report of a unicycle scenario (None for single integrators)."""
    robot = sc.robot
    if not robot.unicycle:
        return None
    f = sc.initial_funnel()
    i, j = sc.formation.edge_index
    qtilde0 = edge_vectors(sc.q0, sc.formation.edge_index)
    e0 = np.linalg.norm(qtilde0, axis=1) - f.d
    ts = np.arange(0.0, sc.duration + 0.5 / GRID_HZ, 1.0 / GRID_HZ)
    dist = sc.scaled_disturbance().values(ts)
    if sc.leader is not None:
        dist[:, sc.leader - 1] += sc.n * sc.v_d.values(ts)
    rel = np.max(np.linalg.norm(dist[:, i] - dist[:, j], axis=2), axis=0)
    r_sij, r_cij = sc.edge_radii()
    two_d = 2.0 * robot.projection_distance
    speed = _funnel_speed(f, e0, qtilde0)
    edges = tuple(RobotEdge(edge=ij, funnel_speed=float(speed[k]), disturbance=float(rel[k]),
                            body_min=float(f.d[k] - f.e_lo0[k] - two_d), body_max=float(f.d[k] + f.e_up0[k] + two_d),
                            r_s=float(r_sij[k]), r_c=float(r_cij[k]))
                  for k, ij in enumerate(sc.formation.edges))
    fwd, any_dir = robot.point_speed()
    return RobotFeasibility(robot=robot, speed_forward=fwd, speed_any=any_dir, edges=edges)
