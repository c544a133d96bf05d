"""Random scenarios: a minimally and infinitesimally rigid formation grown by Henneberg moves,
a perturbed start that Algorithm 1 admits, and sum-of-sinusoid disturbances on some agents.

Growth (both Henneberg moves below keep a graph generically minimally rigid, in 2D and in
3D). It starts from a simplex of m+1 agents (the complete graph) and adds one agent per move:
- **vertex addition**: the new agent joins m existing agents (+m edges);
- **edge split**: an edge (a, b) is removed and the new agent joins a, b and m-1 others
  (-1 + (m+1) = +m edges).
Both keep l = mn - m(m+1)/2. Every new edge length lies in [edge_min, edge_max]. Every pair of
agents in q* (not only neighbours) is at least edge_min apart. The m edge directions of a
vertex addition are well spread, and a split's new agent sits near the split edge, so each
move keeps the framework infinitesimally rigid with a healthy margin. The finished q* is then
checked with `formation.rigidity_report`: σ_{mn-m(m+1)/2}(R(q*)) must reach
RIGIDITY_MARGIN · edge_max. A failed draw is redrawn (the same generator goes on, so the
result stays deterministic).

Radii: [edge_min, edge_max] must lie inside [r_si + r_sj + μ̲, r_cij - μ̄], so the scenario's
radius and μ checks hold on every edge. q(0) = q* plus, per agent, a displacement drawn
uniformly in a ball of radius `perturbation`. A draw that Algorithm 1 (funnel.py) refuses, or
whose framework is not infinitesimally rigid, is redrawn. The output is validated by
`scenario.scenario_from_dict`, the loader's own checks.

Everything comes from one `numpy.random.Generator` seeded with the seed, and every number is
rounded before it is written. So the same arguments give a byte-identical YAML file.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import yaml

from . import funnel as fn
from .errors import ScenarioError
from .formation import edge_vectors, rigidity_report
from .scenario import Scenario, scenario_from_dict

#: smallest accepted sigma_{mn - m(m+1)/2}(R(q*)) of a generated target, per metre of edge_max
RIGIDITY_MARGIN = 3e-5
#: smallest singular value of the unit edge directions of a vertex addition (1 = orthogonal)
DIRECTION_SPREAD = 0.35
#: decimals written for positions (1 um) and for disturbance numbers
DECIMALS = 6
#: an edge split's new agent is placed at most this share of |ab| off the segment ab
SPLIT_OFFSET = 0.3
#: candidate placements tried at once; batches per agent; redraws of a formation or of q(0)
CANDIDATES = 32
PLACE_TRIES = 50
REDRAWS = 50


@dataclass(frozen=True)
class GeneratorOptions:
    """Everything that shapes a generated scenario, besides n, m and the seed."""

    edge_min: float = 1.0
    edge_max: float = 3.0
    split_share: float = 0.4  # probability that a move is an edge split (if one can be placed)
    perturbation: float = 0.1  # radius of each agent's initial displacement from q* [m]
    safety_radius: float = 0.2
    sensing_radius: float = 5.0
    disturbed_share: float = 0.3  # share of agents with a disturbance (at least one)
    disturbance_amplitude: float = 0.3  # largest amplitude of one sinusoid [m/s]
    duration: float = 10.0
    rate_hz: float = 1000.0
    method: str = "sampled"
    law: str = "ppc"
    k: float = 0.3
    mu: float = 0.12
    mu_upper: float = 0.3
    mu_lower: float = 0.3
    rho0: float = 1.0
    rho_inf: float = 0.03
    a: float = 1.0


@dataclass(frozen=True)
class Move:
    """One Henneberg move: `kind` is "vertex" or "split"; `removed` is the split edge."""

    kind: str
    agent: int
    neighbors: tuple[int, ...]
    removed: tuple[int, int] | None = None


@dataclass
class GeneratedFormation:
    """q* (centred), the edges in the order they were made, and the moves after the simplex."""

    q_star: np.ndarray
    edges: list[tuple[int, int]]
    moves: list[Move] = field(default_factory=list)

    @property
    def n_splits(self) -> int:
        return sum(mv.kind == "split" for mv in self.moves)


def check_options(n: int, m: int, opt: GeneratorOptions) -> None:
    """Raise ScenarioError (one line, naming the option) for any infeasible request."""
    if m not in (2, 3):
        raise ScenarioError("--dimension", f"must be 2 or 3, got {m}")
    if n < m + 1:
        raise ScenarioError("--agents", f"must be at least {m + 1} in {m}D, got {n}")
    if not 0 < opt.edge_min < opt.edge_max:
        raise ScenarioError("--edge-length", f"needs 0 < min < max, got {opt.edge_min} {opt.edge_max}")
    if not 0.0 <= opt.split_share <= 1.0:
        raise ScenarioError("--split-share", f"must be in [0, 1], got {opt.split_share}")
    if not 0.0 <= opt.disturbed_share <= 1.0:
        raise ScenarioError("--disturbed-share", f"must be in [0, 1], got {opt.disturbed_share}")
    for name in ("perturbation", "disturbance_amplitude", "safety_radius"):
        if not np.isfinite(getattr(opt, name)) or getattr(opt, name) < 0:
            raise ScenarioError(f"--{name.replace('_', '-')}", f"must be >= 0, got {getattr(opt, name)}")
    if not (np.isfinite(opt.sensing_radius) and opt.sensing_radius > 0):
        raise ScenarioError("--sensing-radius", f"must be a finite number > 0, got {opt.sensing_radius}")
    lo = 2.0 * opt.safety_radius + opt.mu_lower
    hi = opt.sensing_radius - opt.mu_upper
    if opt.edge_min < lo or opt.edge_max > hi:
        raise ScenarioError("--edge-length", f"[{opt.edge_min}, {opt.edge_max}] must lie inside "
                                             f"[2 r_s + mu_lower, r_c - mu_upper] = [{lo:.6g}, {hi:.6g}]")


def _units(rng, k, m) -> np.ndarray:
    v = rng.normal(size=(k, m))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _spread(p, pts) -> float:
    """Smallest singular value of the unit directions from pts to p (0: degenerate)."""
    u = p - pts
    return float(np.linalg.svd(u / np.linalg.norm(u, axis=1, keepdims=True), compute_uv=False)[-1])


def _try_move(rng, q, edges, split: bool, opt: GeneratorOptions):
    """One batch of CANDIDATES placements for the next agent: (point, neighbours, split edge index)
    or None. A vertex addition is placed edge_min..edge_max from a random agent and joins its m
    nearest agents in range. An edge split is placed near the middle of a random edge (a, b), off
    the segment by at most SPLIT_OFFSET |ab|, and joins a, b and the m-1 nearest others in range.
    On the segment, a split keeps infinitesimal rigidity (the two new collinear edges do the
    job of (a, b)); near it, by continuity, with a margin close to the unsplit one."""
    n, m = q.shape
    k = CANDIDATES
    need = min(m, n)
    if split:
        ks = rng.integers(len(edges), size=k)
        e = np.asarray(edges)[ks] - 1
        a, b = q[e[:, 0]], q[e[:, 1]]
        length = np.linalg.norm(b - a, axis=1, keepdims=True)
        p = (a + rng.uniform(0.35, 0.65, size=(k, 1)) * (b - a)
             + SPLIT_OFFSET * length * rng.uniform(-1, 1, size=(k, 1)) * _units(rng, k, m))
    else:
        p = q[rng.integers(n, size=k)] + rng.uniform(opt.edge_min, opt.edge_max, size=(k, 1)) * _units(rng, k, m)
    dist = np.linalg.norm(p[:, None] - q[None], axis=2)
    in_range = dist <= opt.edge_max
    ok = (dist.min(axis=1) >= opt.edge_min) & (in_range.sum(axis=1) >= need + split)
    if split:
        rows = np.arange(k)
        ok &= in_range[rows, e[:, 0]] & in_range[rows, e[:, 1]]
    for c in np.flatnonzero(ok):
        cand = np.flatnonzero(in_range[c])
        if split:
            cand = cand[(cand != e[c, 0]) & (cand != e[c, 1])]
            nb = np.concatenate([e[c], cand[np.argsort(dist[c, cand], kind="stable")[: m - 1]]])
        else:
            nb = cand[np.argsort(dist[c, cand], kind="stable")[:need]]
        if need < 2 or _spread(p[c], q[nb]) >= DIRECTION_SPREAD:
            return p[c], np.sort(nb), (int(ks[c]) if split else None)
    return None


def _grow(rng, n, m, opt: GeneratorOptions) -> GeneratedFormation | None:
    """Grow from one agent: the first m+1 vertex additions make the simplex (complete graph)."""
    q = np.zeros((1, m))
    edges: list[tuple[int, int]] = []
    moves: list[Move] = []
    budget = PLACE_TRIES * n
    while len(q) < n:
        budget -= 1
        if budget < 0:
            return None
        v = len(q) + 1
        split = len(q) > m and rng.random() < opt.split_share
        got = _try_move(rng, q, edges, split, opt)
        if got is None and split:  # no edge could be split here: this move is a vertex addition
            split = False
            got = _try_move(rng, q, edges, split, opt)
        if got is None:
            continue
        p, nb, k = got
        nb = tuple(int(x) + 1 for x in nb)
        if split:
            moves.append(Move("split", v, nb, edges.pop(k)))
        elif len(q) > m:
            moves.append(Move("vertex", v, nb))
        q = np.vstack([q, p])
        edges.extend((u, v) for u in nb)
    q = np.round(q - q.mean(axis=0), DECIMALS)
    return GeneratedFormation(q_star=q, edges=edges, moves=moves)


def rigid_enough(q, edges, length_scale: float) -> bool:
    """Minimally and infinitesimally rigid, with sigma_{mn-m(m+1)/2}(R(q)) at least
    RIGIDITY_MARGIN * length_scale (R's entries are edge vectors, so its singular values scale
    with the lengths)."""
    rep = rigidity_report(q, edges)
    return rep.minimally_and_infinitesimally_rigid and rep.margin >= RIGIDITY_MARGIN * length_scale


def henneberg_graph(n: int, m: int, rng: np.random.Generator, opt: GeneratorOptions) -> GeneratedFormation:
    """A random minimally and infinitesimally rigid framework (see the module docstring)."""
    for _ in range(REDRAWS):
        g = _grow(rng, n, m, opt)
        if g is not None and rigid_enough(g.q_star, g.edges, opt.edge_max):
            return g
    raise ScenarioError("--edge-length", f"could not grow a rigid {m}D formation of {n} agents in "
                                         f"[{opt.edge_min}, {opt.edge_max}] after {REDRAWS} draws")


def admissible(q0, g: GeneratedFormation, opt: GeneratorOptions) -> bool:
    """Algorithm 1 admits q(0) (funnel.funnel_from_initial_errors) and R(q(0)) has full rank."""
    idx = np.asarray(g.edges).T - 1
    d = np.linalg.norm(edge_vectors(g.q_star, (idx[0], idx[1])), axis=1)
    e0 = np.linalg.norm(edge_vectors(q0, (idx[0], idx[1])), axis=1) - d
    spec = fn.PerformanceSpec(opt.mu, opt.mu_upper, opt.mu_lower, opt.rho0, opt.rho_inf, opt.a)
    try:
        fn.funnel_from_initial_errors(e0, d, 2.0 * opt.safety_radius, opt.sensing_radius, spec)
    except fn.InadmissibleInitialState:
        return False
    return rigidity_report(q0, g.edges).infinitesimally_rigid


def ball(rng, n, m, radius) -> np.ndarray:
    """n points uniform in the m-ball of the given radius."""
    u = rng.normal(size=(n, m))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * radius * rng.uniform(size=(n, 1)) ** (1.0 / m)


def initial_positions(rng, g: GeneratedFormation, opt: GeneratorOptions) -> np.ndarray:
    n, m = g.q_star.shape
    for _ in range(REDRAWS):
        q0 = np.round(g.q_star + ball(rng, n, m, opt.perturbation), DECIMALS)
        if admissible(q0, g, opt):
            return q0
    raise ScenarioError("--perturbation", f"{opt.perturbation} m: no admissible q(0) in {REDRAWS} draws; "
                                          f"use a smaller perturbation or longer edges")


def disturbance_components(rng, n, m, opt: GeneratorOptions) -> list[dict]:
    """One or two sinusoids per axis on a share of the agents, in the paper's style
    (amplitudes up to `disturbance_amplitude`, frequencies 0.5π..2π rad/s)."""
    if opt.disturbance_amplitude == 0 or opt.disturbed_share == 0:
        return []
    count = max(1, int(round(opt.disturbed_share * n)))
    agents = np.sort(rng.choice(n, size=count, replace=False)) + 1
    out = []
    for agent in agents:
        for axis in "xyz"[:m]:
            for _ in range(int(rng.integers(1, 3))):
                out.append(dict(type="sinusoid", agent=int(agent), axis=axis,
                                wave=str(rng.choice(["sin", "cos"])),
                                amplitude=round(float(rng.uniform(-1, 1) * opt.disturbance_amplitude), 3),
                                omega_pi=round(float(rng.uniform(0.5, 2.0)), 2)))
    return out


def scenario_data(n: int, m: int, seed: int, opt: GeneratorOptions = GeneratorOptions(),
                  name: str | None = None) -> tuple[dict, GeneratedFormation]:
    """The scenario mapping (as load_scenario reads it) and the formation with its moves."""
    check_options(n, m, opt)
    rng = np.random.default_rng(seed)
    g = henneberg_graph(n, m, rng, opt)
    q0 = initial_positions(rng, g, opt)
    splits = g.n_splits
    data = dict(
        name=name or f"generated_{m}d_{n}_s{seed}",
        description=(f"random formation (seed {seed}): Henneberg growth from a simplex by "
                     f"{len(g.moves) - splits} vertex additions and {splits} edge splits"),
        dimension=m,
        agents=[dict(id=i + 1, initial=[float(x) for x in q0[i]]) for i in range(n)],
        radii=dict(safety=opt.safety_radius, sensing=opt.sensing_radius),
        target=dict(positions=[[float(x) for x in row] for row in g.q_star]),
        edges=[[int(i), int(j)] for i, j in g.edges],
        performance=dict(mu=opt.mu, mu_upper=opt.mu_upper, mu_lower=opt.mu_lower, rho0=opt.rho0,
                         rho_inf=opt.rho_inf, a=opt.a, rc_rule="algorithm"),
        controller=dict(law=opt.law, k=opt.k, conventional=dict(k=opt.k),
                        robust_conventional=dict(k=opt.k, epsilon=0.01, theta=0.01, w=1.5)),
        disturbance=dict(scale=1.0, components=disturbance_components(rng, n, m, opt)),
        simulation=dict(duration=opt.duration, rate_hz=opt.rate_hz, method=opt.method),
    )
    return data, g


#: libyaml's loader when present (much faster on large scenarios); the same safe schema
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Dumper(yaml.SafeDumper):
    """Block style at the top, flow style for the rows (one agent, edge or term per line)."""


def _scalar(v) -> bool:
    return not isinstance(v, (list, dict))


def _flow_list(dumper, value):
    return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=all(map(_scalar, value)))


def _flow_leaf_dict(dumper, value):
    leaf = all(_scalar(v) or (isinstance(v, list) and all(map(_scalar, v))) for v in value.values())
    return dumper.represent_mapping("tag:yaml.org,2002:map", value.items(), flow_style=leaf)


_Dumper.add_representer(list, _flow_list)
_Dumper.add_representer(dict, _flow_leaf_dict)


def scenario_yaml(data: dict, header: str = "") -> str:
    """The YAML text of a scenario mapping, key order kept, one row per line."""
    body = yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=1_000_000, allow_unicode=True)
    return "".join(f"# {line}\n" for line in header.splitlines()) + body


def generate(n: int, m: int, seed: int, opt: GeneratorOptions = GeneratorOptions(),
             name: str | None = None, header: str = "") -> tuple[str, Scenario, GeneratedFormation]:
    """The YAML text, the validated Scenario it loads as, and the formation with its moves."""
    data, g = scenario_data(n, m, seed, opt, name)
    text = scenario_yaml(data, header)
    sc = scenario_from_dict(yaml.load(text, Loader=_LOADER), source=data["name"])
    return text, sc, g
