"""The control laws, written once, over per-edge and per-agent arrays.

Each law is split in two layers that every caller shares:
1. an *edge gain* g_ij(eta_ij, t) (scalar per edge, frame independent), and
2. an *assembly* u_i = -sum_j k_ij g_ij q~_ij, either per agent in its local frame
   (eq. u_single_decen_frame: `local_command`) or stacked for all agents (eq. u_single:
   `stacked_command`, literally -R^T (k g)).

Laws:
- "ppc_exact": the paper's law, g = xi sigma (eq. u_single). Undefined outside the funnel: NaN
  in continuous time; sampled, the edges outside fall back to the capped gain of "ppc".
- "ppc": the sampled-data-aware PPC law (docs/sampled_data_law.md); in continuous time (dt = 0)
  it is exactly "ppc_exact".
- "conventional": u = -k R^T eta (Cai & Huang 2014), g = eta.
- "robust_conventional": eq. (contr_normal_robus) of §6.2, with its adaptive state D_hat.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import funnel as fn
from .formation import rigidity_matrix

LAWS = ("ppc", "ppc_exact", "conventional", "robust_conventional")
PPC_LAWS = ("ppc", "ppc_exact")


@dataclass(frozen=True)
class RobustParams:
    """eq. (contr_normal_robus): k, epsilon, theta and the adaptation weight w (W = w I)."""

    k: float
    epsilon: float
    theta: float
    w: float


# ---------------------------------------------------------------------------------- edge gains

def ppc_exact_edge_gain(eta, t, f: fn.Funnel, rho=None):
    """g_ij = xi_ij sigma_ij (eq. u_single_decen); NaN where the sample is outside the funnel.
    `rho` = f.rho(t) may be given by a caller that already has it."""
    rho = f.rho(t) if rho is None else rho
    eta_hat = fn.modulated_error(eta, rho)
    return fn.xi(eta_hat, rho, f.b_up, f.b_lo) * fn.transform(eta_hat, f.b_up, f.b_lo)


def conventional_edge_gain(eta):
    return np.asarray(eta, dtype=float)


#: The aware law's design target: near the target formation, the fastest mode of the linearized
#: zero-order-hold loop contracts by |1 - KAPPA| per period (stable for 0 < KAPPA < 2; 1 is
#: deadbeat). docs/sampled_data_law.md.
KAPPA = 1.5
#: with a declared delay bound of d steps, the aware law's fastest mode is this fraction of the
#: largest stable one, delay_gain_limit(d) (KAPPA = KAPPA_FRACTION x 2 at d = 0)
KAPPA_FRACTION = 0.75


def delay_gain_limit(d: int) -> float:
    """The largest stable gain of x_{k+1} = x_k - kappa x_{k-d} (a loop whose measurement, or
    command, is d periods old): stable iff 0 < kappa < 2 sin(pi / (2 (2d + 1))); 2 at d = 0,
    1 at d = 1 (docs/sampled_data_law.md "Delay" derives it)."""
    if d < 0:
        raise ValueError(f"a delay is a number of steps >= 0, got {d}")
    return 2.0 * math.sin(math.pi / (2.0 * (2 * d + 1)))


def delay_kappa(d: int) -> float:
    """The aware law's fastest mode at the target when it declares a loop-delay bound of d
    steps: KAPPA_FRACTION x delay_gain_limit(d) (KAPPA at d = 0)."""
    return KAPPA_FRACTION * delay_gain_limit(d)
_MIN_SQ_DIST = 1e-12


def metropolis_weights(degree_i, degree_j):
    """1 / max(deg_i, deg_j) per edge: the weights of an agent's edges sum to at most 1."""
    return 1.0 / np.maximum(degree_i, degree_j)


def edge_metropolis_weights(formation) -> np.ndarray:
    """(l,) metropolis_weights of every edge of a formation."""
    i, j = formation.edge_index
    return metropolis_weights(formation.degrees[i], formation.degrees[j])


def gain_cap_scale(formation, kappa: float = KAPPA) -> float:
    """The scenario constant c of the gain cap, so that with D_e = c w_e / ||q~_e||^2 the loop
    matrix R^T D R at the target q* has largest eigenvalue kappa. Static scenario data: every
    agent is given the same c. Without it (c = kappa / 2) Gershgorin guarantees lambda <= kappa
    for any geometry; at the target, the real lambda is smaller, and c recovers the difference."""
    i, j = formation.edge_index
    q = formation.q_star
    sq = np.sum((q[i] - q[j]) ** 2, axis=1)
    w = edge_metropolis_weights(formation) / sq
    n, m = q.shape
    if n * m <= 300:
        r = rigidity_matrix(q, formation.edges)
        lam = np.linalg.eigvalsh(r.T @ (r * w[:, None])).max()
    else:  # large formations: R is sparse (2m entries a row), and only the top eigenvalue is needed
        from scipy.sparse import csr_matrix
        from scipy.sparse.linalg import eigsh

        l = len(i)  # noqa: E741
        v = q[i] - q[j]
        rows = np.repeat(np.arange(l), 2 * m)
        cols = np.concatenate([(i[:, None] * m + np.arange(m)), (j[:, None] * m + np.arange(m))], axis=1).ravel()
        vals = np.concatenate([v, -v], axis=1).ravel()
        r = csr_matrix((vals, (rows, cols)), shape=(l, n * m))
        lam = float(eigsh((r.T @ r.multiply(w[:, None])).tocsc(), k=1, which="LA", tol=1e-10,
                          v0=np.ones(n * m))[0][0])
    return float(kappa / lam)


def ppc_gain_cap(qtilde_sq, k, dt, cap_weight):
    """Largest secant gain g/eta an edge may use at control period dt: 2 dt k G <= w / ||q~||^2,
    with w = c / max(deg_i, deg_j) (local and static quantities only)."""
    return cap_weight / (2.0 * dt * np.asarray(k) * np.maximum(qtilde_sq, _MIN_SQ_DIST))


def ppc_aware_edge_gain(eta, t, f: fn.Funnel, qtilde_sq, k, dt, cap_weight, rho=None):
    """The sampled-data-aware PPC gain: the paper's g = xi sigma, with its secant gain g/eta
    capped so that the zero-order-hold loop at period dt stays stable. Outside the funnel
    (where the paper's law is undefined) it uses the capped gain, which pushes the error back
    towards zero with the largest stable effort. Always finite for finite inputs."""
    return _limit(ppc_exact_edge_gain(eta, t, f, rho), ppc_gain_cap(qtilde_sq, k, dt, cap_weight) * eta, True)


def _limit(g, cap, everywhere: bool):
    """g where it is finite (and, if `everywhere`, no larger than cap), else cap; never NaN."""
    keep = np.isfinite(g) & (np.abs(g) <= np.abs(cap)) if everywhere else np.isfinite(g)
    limited = np.where(keep, g, cap)
    return np.where(np.isfinite(limited), limited, 0.0)


def edge_gain(law: str, eta, t, f: fn.Funnel, *, qtilde_sq=None, k=None, dt=0.0, cap_weight=None, rho=None):
    """g_ij for any law but robust_conventional (whose per-agent term is not an edge gain:
    it uses g = eta and adds `robust_command`). dt = 0 means continuous time.

    Sampled (dt > 0), "ppc_exact" is the paper's law wherever it is defined; on an edge whose
    sample left the funnel (where it is undefined) it falls back to the capped gain of "ppc",
    so that a naive law fails safely: a bounded command, and the exit is reported by the caller.
    """
    if law in PPC_LAWS and dt > 0.0:
        if law == "ppc":
            return ppc_aware_edge_gain(eta, t, f, qtilde_sq, k, dt, cap_weight, rho)
        g = ppc_exact_edge_gain(eta, t, f, rho)
        if np.all(np.isfinite(g)):
            return g
        return _limit(g, ppc_gain_cap(qtilde_sq, k, dt, cap_weight) * eta, False)
    if law in PPC_LAWS:
        return ppc_exact_edge_gain(eta, t, f, rho)
    if law in ("conventional", "robust_conventional"):
        return conventional_edge_gain(eta)
    raise ValueError(f"unknown law {law!r}; expected one of {LAWS}")


def edge_gain_scalar(law: str, eta: float, rho: float, b_up: float, b_lo: float, qtilde_sq: float = 0.0,
                     k: float = 0.0, dt: float = 0.0, cap_weight: float = 0.0) -> float:
    """`edge_gain` of one edge, on Python floats, with rho = rho_ij(t) given.

    The formulas and branches are `edge_gain`'s, without numpy's per-call overhead;
    tests/test_laws.py checks that the two agree."""
    if law in ("conventional", "robust_conventional"):
        return eta
    if law not in PPC_LAWS:
        raise ValueError(f"unknown law {law!r}; expected one of {LAWS}")
    eta_hat = fn.modulated_error(eta, rho)
    if -b_lo < eta_hat < b_up:
        g = fn.xi(eta_hat, rho, b_up, b_lo) * fn.transform(eta_hat, b_up, b_lo, math.log)
    else:
        g = math.nan  # outside the funnel the paper's law is undefined
    if dt <= 0.0:
        return g
    finite = math.isfinite(g)
    if law == "ppc_exact" and finite:
        return g
    cap = cap_weight / (2.0 * dt * k * max(qtilde_sq, _MIN_SQ_DIST)) * eta  # ppc_gain_cap(...) * eta
    limited = g if finite and (law == "ppc_exact" or abs(g) <= abs(cap)) else cap
    return limited if math.isfinite(limited) else 0.0


def ppc_exact_edge_gain_derivative(eta, t, f: fn.Funnel, rho=None):
    """dg/deta of the paper's gain g = xi sigma at a fixed t (eta_hat = eta / rho):
    g' = xi' sigma + xi^2 / 2, since d sigma / d eta = xi / 2 and
    xi' = d xi / d eta = (1/rho^2) [1/(b_up - eta_hat)^2 - 1/(eta_hat + b_lo)^2].
    NaN where the sample is outside the funnel (like the gain). `rho` as in ppc_exact_edge_gain."""
    rho = f.rho(t) if rho is None else rho
    eta_hat = fn.modulated_error(eta, rho)
    xi = fn.xi(eta_hat, rho, f.b_up, f.b_lo)
    with np.errstate(divide="ignore"):
        xi_prime = (1.0 / (f.b_up - eta_hat) ** 2 - 1.0 / (eta_hat + f.b_lo) ** 2) / (rho * rho)
    return xi_prime * fn.transform(eta_hat, f.b_up, f.b_lo) + 0.5 * xi * xi


def edge_gain_derivative(law: str, eta, t, f: fn.Funnel, rho=None):
    """dg_ij/deta_ij of the continuous-time (dt = 0) `edge_gain`, from which the continuous
    simulator builds the closed loop's Jacobian. robust_conventional's edge term is g = eta."""
    if law in PPC_LAWS:
        return ppc_exact_edge_gain_derivative(eta, t, f, rho)
    if law in ("conventional", "robust_conventional"):
        return np.ones_like(np.asarray(eta, dtype=float))
    raise ValueError(f"unknown law {law!r}; expected one of {LAWS}")


# ---------------------------------------------------------------------------------- assemblies

def local_command(qtilde_local, k, g):
    """eq. (u_single_decen_frame): u_i^i = -sum_j k_ij g_ij q~_ij^i; qtilde_local is (deg, m)."""
    return -np.einsum("e,ek->k", np.asarray(k) * g, qtilde_local)


def stacked_command(qtilde, edge_index, n, k, g, operator=None):
    """eq. (u_single): u = -R(q)^T (K g), returned as (n, m) (R^T applied edge by edge)."""
    return -agent_edge_sum(np.asarray(k) * g, qtilde, edge_index, n, operator)


#: up to this many entries (n l), edge_sum_operator is a dense array, which is cheaper to apply
#: than a sparse one at that size (docs/performance.md, figure F3)
DENSE_EDGE_SUM_MAX = 2000


def edge_sum_operator(edge_index, n):
    """The (n x l) signed incidence S with S[i, e] = +1 and S[j, e] = -1 for e = (i, j), so that
    S @ (v q~) sums v_e q~_ij over each agent's edges (q~_ji = -q~_ij at j). Build it once per
    formation: sparse, applying it costs O(l), like R(q)^T, without forming R(q); dense up to
    DENSE_EDGE_SUM_MAX entries, where numpy's product is faster than scipy's call."""
    from scipy.sparse import csr_matrix

    i, j = edge_index
    l = len(i)  # noqa: E741
    rows = np.concatenate([i, j])
    cols = np.concatenate([np.arange(l), np.arange(l)])
    vals = np.concatenate([np.ones(l), -np.ones(l)])
    op = csr_matrix((vals, (rows, cols)), shape=(n, l))
    return op.toarray() if n * l <= DENSE_EDGE_SUM_MAX else op


def agent_edge_sum(values_e, qtilde, edge_index, n, operator=None):
    """(R(q)^T v) as (n, m): agent i sums v_e q~_ij over its edges (q~_ji = -q~_ij at j).
    `operator` is edge_sum_operator(edge_index, n), when the caller keeps one."""
    op = edge_sum_operator(edge_index, n) if operator is None else operator
    return np.asarray(op @ (values_e[:, None] * qtilde))


# ---------------------------------------------------------------------- robust conventional law

def robust_command(s, d_hat, p: RobustParams, tanh=np.tanh):
    """u_i = -k s_i - D_i * tanh(D_i * k s_i / eps), element-wise; s_i = (R^T eta)_i.

    The tanh and |.| act on coordinates, so this baseline depends on each agent's frame
    orientation (unlike the PPC and conventional laws). It is evaluated in the agent's frame.
    Arrays, or one coordinate's floats with tanh=math.tanh (the agent's float path).
    """
    ks = p.k * s
    return -ks - d_hat * tanh(d_hat * ks / p.epsilon)


def robust_dhat_rate(s, d_hat, p: RobustParams):
    """D_hat' = W |k R^T eta| - theta D_hat."""
    return p.w * np.abs(p.k * s) - p.theta * d_hat


def robust_dhat_step(s, d_hat, p: RobustParams, dt: float, exp=np.exp, abs_=np.abs):
    """Exact solution of D_hat' = w|k s| - theta D_hat over dt with s held (zero-order hold).
    Arrays, or floats with exp=math.exp and abs_=abs (as `robust_command`)."""
    decay = exp(-p.theta * dt)
    return decay * d_hat + (1.0 - decay) / p.theta * (p.w * abs_(p.k * s))


def robust_command_partials(s, d_hat, p: RobustParams):
    """Element-wise partial derivatives (du/ds, du/dD_hat) of `robust_command`:
    with z = D k s / eps, du/ds = -k - (D^2 k / eps) sech^2 z and du/dD = -tanh z - z sech^2 z."""
    z = d_hat * (p.k * s) / p.epsilon
    with np.errstate(over="ignore"):  # cosh overflows to inf for |z| > 710: sech^2 = 0 there
        sech2 = 1.0 / np.cosh(z) ** 2
    return -p.k - d_hat * d_hat * (p.k / p.epsilon) * sech2, -np.tanh(z) - z * sech2


def robust_dhat_rate_partial(s, p: RobustParams):
    """Element-wise d(D_hat')/ds of `robust_dhat_rate`: w |k| sign(s) (0 at s = 0, where |.| has
    no derivative); d(D_hat')/dD_hat is -theta."""
    return p.w * abs(p.k) * np.sign(s)
