"""The Monte Carlo study of wrong-shape convergence: seeded draws, one run, the classifier.

Pure: NumPy plus the public API of scenario, simulate and formation. The Dask orchestration is
in `ppc_formation_ros/study/runner.py`, the front end in `scripts/monte_carlo.py`, and the
report in `scripts/monte_carlo_report.py` (docs/monte_carlo.md).

A **row** is one run: a formation, a perturbation scale, a draw, a law and a disturbance
scale, plus the method, rate, horizon and the robustness constants μ, μ̄, μ̲ of Algorithm 1.
Its initial state depends only on
(master seed, formation text, scale, draw) through `draw_seed`, never on the law, the
disturbance or the worker that runs it. So every law sees the same draws, and the results do
not depend on the number of workers.

**Draws** (`draw_initial`). `L` is the formation's mean edge length and c its centroid.
- A number s: q(0) = q* + s L N(0, I), independently per coordinate.
- `box`: every agent uniform in the cube c ± R, with R the largest |q*_i - c| (+ L/2).
- `start+s`: q(0) = q0 + s L N(0, I) around the scenario's own start q0 (the paper's §6.2 start
  for config/pentagon.yaml).
Robots are bodies, so a draw in which two agents overlap (‖q_i − q_j‖ ≤ r_si + r_sj, any pair)
is redrawn from the same stream.

**Classes** (`classify`), the first that applies:
1. `inadmissible` (ppc only): Algorithm 1 refuses q(0). Some edge starts at or past r_cij (the
   draws never start in collision). The run is not made.
2. `collision`: at some sample, some pair (neighbours or not) is closer than r_si + r_sj.
3. `lost_connectivity`: at some sample, some edge is at least r_cij long. The conventional laws
   on a draw that Algorithm 1 refuses land here at t = 0, without a run.
4. `right_shape`: over the final window (the last WINDOW share of the horizon), every edge error
   |e_ij| ≤ EDGE_TOL·L and the shape error (max over all pairs, formation.shape_error) ≤ SHAPE_TOL·L.
5. `wrong_shape`: over the final window every |e_ij| ≤ EDGE_TOL·L, but the shape error stays
   above SHAPE_TOL·L at every sample: a realization of the edge lengths that is not q*.
6. `not_converged`: anything else, including a run that diverged (a non-finite command).

**Where a row started** (`start_fields`), in units of L, with Procrustes distances with
reflection (core/ambiguity.py): `dist_iso` to Iso(F*), `dist_amb` to the nearest realization of
Amb(F*) (inf when there is none), `in_omega_f` = dist_iso < dist_amb (the paper's Ω_F), and
`in_omega_i` = Algorithm 1 admits q(0) and R(q(0)) has full rank (Ω_I).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass

import numpy as np

from .ambiguity import procrustes_distance, procrustes_distances
from .errors import ScenarioError
from .formation import Formation, pairwise_distances, rigidity_report
from .scenario import Scenario
from .simulate import FunnelExit, simulate

OUTCOMES = ("right_shape", "wrong_shape", "not_converged", "collision", "lost_connectivity", "inadmissible")
STUDY_LAWS = ("ppc", "conventional", "robust_conventional")
#: edge errors count as small below EDGE_TOL * L; a shape error is large above SHAPE_TOL * L
EDGE_TOL = 0.05
SHAPE_TOL = 0.25
#: the final window: this share of the horizon (at least one sample)
WINDOW = 0.1
#: redraws of an overlapping start before giving up
OVERLAP_REDRAWS = 10_000
#: a scale label drawn around the scenario's own start instead of q*
START = "start+"


def mean_edge_length(f: Formation) -> float:
    return float(np.mean(f.d))


def text_digest(text: str) -> str:
    """The first 16 hex digits of the SHA-256 of a scenario's YAML text."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def draw_seed(master_seed: int, formation_digest: str, scale: str, draw: int) -> int:
    """The seed of one draw: a 63-bit integer from (master seed, formation, scale, draw index)."""
    key = f"{int(master_seed)}|{formation_digest}|{scale}|{int(draw)}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 1


def around_start(scale: str) -> bool:
    """Whether a scale label draws around the scenario's own start (`start+s`)."""
    return scale.startswith(START)


def parse_scale(scale: str) -> float | None:
    """A scale label's spread: s for `s` or `start+s` (s a number >= 0), None for `box`. ValueError otherwise."""
    if scale == "box":
        return None
    v = float(scale[len(START):] if around_start(scale) else scale)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"scale must be a finite number >= 0 or 'box', got {scale!r}")
    return v


def _overlaps(q: np.ndarray, r_s: np.ndarray) -> bool:
    n = len(q)
    iu = np.triu_indices(n, 1)
    return bool(np.any(pairwise_distances(q)[iu] <= (r_s[:, None] + r_s[None, :])[iu]))


def draw_initial(sc: Scenario, scale: str, seed: int) -> np.ndarray:
    """q(0) for one draw (see the module docstring); deterministic in (scenario, scale, seed)."""
    rng = np.random.default_rng(seed)
    q_star = np.asarray(sc.formation.q_star)
    length = mean_edge_length(sc.formation)
    s = parse_scale(scale)
    centre = np.asarray(sc.q0, dtype=float) if around_start(scale) else q_star
    c = q_star.mean(axis=0)
    half = float(np.max(np.linalg.norm(q_star - c, axis=1))) + 0.5 * length
    for _ in range(OVERLAP_REDRAWS):
        if s is None:
            q0 = c + rng.uniform(-half, half, size=q_star.shape)
        else:
            q0 = centre + s * length * rng.normal(size=q_star.shape)
        if not _overlaps(q0, sc.r_s):
            return q0
    raise ValueError(f"scale {scale}: no start without overlapping agents in {OVERLAP_REDRAWS} draws")


@dataclass(frozen=True)
class Outcome:
    outcome: str
    #: first sample time of a collision / lost edge (NaN otherwise)
    t_event: float = math.nan
    #: the pair or edge of that event, "i-j" ("" otherwise)
    event_pair: str = ""
    #: final window: max |e_ij|, and min and max of the shape error (NaN without a run)
    window_max_edge_error: float = math.nan
    window_min_shape_error: float = math.nan
    window_max_shape_error: float = math.nan
    #: min over samples and pairs of ||q_i - q_j|| - (r_si + r_sj) (NaN without a run)
    min_clearance: float = math.nan
    #: whether that pair is an edge of the graph (the paper's guarantees cover edges only)
    event_on_edge: bool = False
    simulated: bool = True
    diverged: bool = False


def classify(t: np.ndarray, q: np.ndarray, sc: Scenario) -> Outcome:
    """Classify a trajectory q (T, n, m) at times t (T,) of scenario sc (its q*, radii, edges)."""
    f = sc.formation
    n = f.n
    length = mean_edge_length(f)
    iu = np.triu_indices(n, 1)
    dist = np.linalg.norm(q[:, iu[0]] - q[:, iu[1]], axis=2)  # (T, pairs)
    clearance = dist - (sc.r_s[iu[0]] + sc.r_s[iu[1]])
    i, j = f.edge_index
    edge_len = np.linalg.norm(q[:, i] - q[:, j], axis=2)
    _, r_cij = sc.edge_radii()
    stretch = edge_len - r_cij
    star = f.all_distances[iu]
    w0 = min(len(t) - 1, int(np.floor((1.0 - WINDOW) * (len(t) - 1))))
    shape = np.max(np.abs(dist[w0:] - star), axis=1)
    edge_err = float(np.max(np.abs(edge_len[w0:] - f.d)))
    common = dict(window_max_edge_error=edge_err, window_min_shape_error=float(shape.min()),
                  window_max_shape_error=float(shape.max()), min_clearance=float(clearance.min()))

    def first(mask_t_k, pairs):
        k, p = np.argwhere(mask_t_k)[0]
        a, b = pairs
        return float(t[k]), f"{a[p] + 1}-{b[p] + 1}"

    hit = clearance < 0
    if hit.any():
        te, pair = first(hit, iu)
        a, b = (int(x) for x in pair.split("-"))
        return Outcome("collision", te, pair, event_on_edge=(a, b) in set(f.edges), **common)
    lost = stretch >= 0
    if lost.any():
        te, pair = first(lost, (i, j))
        return Outcome("lost_connectivity", te, pair, event_on_edge=True, **common)
    if not np.all(np.isfinite(q)):
        return Outcome("not_converged", diverged=True, **common)
    if edge_err <= EDGE_TOL * length:
        if shape.max() <= SHAPE_TOL * length:
            return Outcome("right_shape", **common)
        if shape.min() > SHAPE_TOL * length:
            return Outcome("wrong_shape", **common)
    return Outcome("not_converged", **common)


def refused_start(sc: Scenario) -> Outcome | None:
    """The outcome of a start that Algorithm 1 refuses, without a run; None if it admits it.

    For ppc it is `inadmissible`. For the conventional laws, the refused edge starts at or past
    r_cij (or below r_sij), so the run has lost connectivity (or collided) at t = 0."""
    from .funnel import InadmissibleInitialState

    try:
        sc.initial_funnel()
        return None
    except InadmissibleInitialState as exc:
        a, b = sc.formation.edges[exc.edge]
        if sc.law in ("ppc", "ppc_exact"):
            return Outcome("inadmissible", 0.0, f"{a}-{b}", event_on_edge=True, simulated=False)
        kind = "lost_connectivity" if "connectivity" in str(exc) else "collision"
        return Outcome(kind, 0.0, f"{a}-{b}", event_on_edge=True, simulated=False)


@dataclass(frozen=True)
class RowSpec:
    """Everything that determines one run (and its row's key)."""

    formation: str  # the config as given: a YAML path, or generated:N:M:SEED
    digest: str  # text_digest of the scenario's YAML text
    scale: str
    draw: int
    master_seed: int
    law: str
    disturbance_scale: float
    method: str
    rate_hz: float
    duration: float
    mu: float
    mu_upper: float  # μ̄_ij, the same on every edge
    mu_lower: float  # μ̲_ij

    @property
    def seed(self) -> int:
        return draw_seed(self.master_seed, self.digest, self.scale, self.draw)

    def key(self) -> tuple:
        return (self.formation, self.digest, self.scale, self.draw, self.master_seed, self.law,
                float(self.disturbance_scale), self.method, float(self.rate_hz), float(self.duration),
                float(self.mu), float(self.mu_upper), float(self.mu_lower))


#: the key fields of a row, in RowSpec order, then the results
KEY_FIELDS = tuple(f.name for f in dataclasses.fields(RowSpec))
START_FIELDS = ("dist_iso", "dist_amb", "in_omega_f", "in_omega_i")
RESULT_FIELDS = (("name", "n_agents", "dimension", "draw_seed") + START_FIELDS
                 + tuple(f.name for f in dataclasses.fields(Outcome)))


def with_robustness(sc: Scenario, mu: float, mu_upper: float, mu_lower: float) -> Scenario:
    """sc with Algorithm 1's μ, μ̄_ij and μ̲_ij; ScenarioError where the loader would refuse them."""
    d = sc.formation.d
    r_sij, r_cij = sc.edge_radii()
    limits = (("performance.mu", mu, math.inf), ("performance.mu_upper", mu_upper, float(np.min(r_cij - d))),
              ("performance.mu_lower", mu_lower, float(np.min(d - r_sij))))
    for field, v, top in limits:
        if not (math.isfinite(v) and 0 < v <= top):
            raise ScenarioError(field, f"must be > 0 and <= {top:.6g} on every edge, got {v}")
    perf = dataclasses.replace(sc.performance, mu=float(mu), mu_upper=float(mu_upper), mu_lower=float(mu_lower))
    return dataclasses.replace(sc, performance=perf)


def scenario_for(base: Scenario, spec: RowSpec) -> Scenario:
    """The base scenario with the row's law, disturbance, method, rate, horizon, μ's and q(0).

    q(0) is replaced without the loader's admissibility check: refused_start handles that."""
    sc = base.with_overrides(law=spec.law, disturbance_scale=spec.disturbance_scale, method=spec.method,
                             rate_hz=spec.rate_hz, duration=spec.duration)
    sc = with_robustness(sc, spec.mu, spec.mu_upper, spec.mu_lower)
    return dataclasses.replace(sc, q0=draw_initial(base, spec.scale, spec.seed))


def start_fields(sc: Scenario, amb: np.ndarray) -> dict:
    """Where sc.q0 lies: dist_iso, dist_amb (units of L), in_omega_f and in_omega_i (module docstring)."""
    f = sc.formation
    length = mean_edge_length(f)
    dist_iso = procrustes_distance(sc.q0, f.q_star) / length
    dist_amb = float(procrustes_distances(sc.q0, amb).min()) / length if len(amb) else math.inf
    admitted = refused_start(sc) is None
    rigid = rigidity_report(sc.q0, f.edges).infinitesimally_rigid
    return dict(dist_iso=dist_iso, dist_amb=dist_amb, in_omega_f=bool(dist_iso < dist_amb),
                in_omega_i=bool(admitted and rigid))


def run_row(base: Scenario, spec: RowSpec, amb: np.ndarray) -> dict:
    """Run one row and classify it: the row as a flat dict (KEY_FIELDS + RESULT_FIELDS).

    amb: Amb(F*) of the base formation, (K, n, m) (core/ambiguity.py)."""
    sc = scenario_for(base, spec)
    out = refused_start(sc)
    if out is None:
        try:
            traj = simulate(sc)
            out = classify(traj.t, traj.q, sc)
        except FunnelExit:
            out = Outcome("not_converged", diverged=True)
    row = dataclasses.asdict(spec)
    row.update(name=sc.name, n_agents=sc.n, dimension=sc.m, draw_seed=spec.seed)
    row.update(start_fields(sc, amb))
    row.update(dataclasses.asdict(out))
    return row


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k/n (95 % by default)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))
