"""Algorithm 1, the performance functions and the error transformation (paper §4.1-§4.3).

Everything here is vectorized over edges: each argument is a scalar or an (l,) array.
Both endpoints of an edge call the same functions with arguments that are symmetric in (i, j),
so they obtain bit-identical bounds (see `combined_radii` and `quantize_initial_error`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: r_cij rules. "algorithm": Algorithm 1 line 1, r_cij = min(r_ci, r_cj).
#: "section3": §3's connectivity radius, r_cij = min(r_ci + r_sj, r_cj + r_si).
RC_RULES = ("algorithm", "section3")

#: Algorithm 1 uses e_ij(0) rounded to this quantum (metres), so that both endpoints, whose
#: measurements of ||q~_ij|| differ in the last bits when their frames are rotated, agree
#: bit for bit on the bounds (unless the two values straddle a rounding boundary: probability
#: about 2e-16 / 1e-9 per edge). A nanometre is far below any sensor's resolution.
E0_QUANTUM = 1e-9


class InadmissibleInitialState(ValueError):
    """The initial error of an edge is not strictly inside the bounds Algorithm 1 allows."""

    def __init__(self, edge: int, message: str):
        super().__init__(message)
        self.edge = edge


@dataclass(frozen=True)
class PerformanceSpec:
    """Scenario-level parameters of Algorithm 1 and of rho_ij(t) (the same for every edge)."""

    mu: float
    mu_upper: float  # the formation robustness constant mu_bar_ij
    mu_lower: float  # mu_underbar_ij
    rho0: float
    rho_inf: float
    a: float
    rc_rule: str = "algorithm"


def combined_radii(r_s_i, r_s_j, r_c_i, r_c_j, rule: str = "algorithm"):
    """(r_sij, r_cij) for an edge; symmetric in (i, j) to the bit (+ and min commute)."""
    r_sij = np.add(r_s_i, r_s_j)
    if rule == "algorithm":
        r_cij = np.minimum(r_c_i, r_c_j)
    elif rule == "section3":
        r_cij = np.minimum(np.add(r_c_i, r_s_j), np.add(r_c_j, r_s_i))
    else:
        raise ValueError(f"unknown rc_rule {rule!r}; expected one of {RC_RULES}")
    return r_sij, r_cij


def quantize_initial_error(e0):
    return np.round(np.asarray(e0, dtype=float) / E0_QUANTUM) * E0_QUANTUM


def algorithm1(e0, d, r_sij, r_cij, mu, mu_upper, mu_lower):
    """Algorithm 1: the initial bounds (e_up(0), e_lo(0)), both positive magnitudes.

    The admissible set is -e_lo(0) < e(0) < e_up(0). The paper's remark ("if e(0) > 0 and
    -(|e(0)|+mu) < -d then take e_lo(0) = d") never fires here: for e(0) >= 0 line 5 caps
    e_lo(0) at mu_lower <= d - r_sij < d, which keeps the lower bound above a collision.
    """
    e0 = np.asarray(e0, dtype=float)
    grow = np.abs(e0) + mu
    nonneg = e0 >= 0
    e_up = np.where(nonneg, np.minimum(grow, np.subtract(r_cij, d)), np.minimum(grow, mu_upper))
    e_lo = np.where(nonneg, np.minimum(grow, mu_lower), np.minimum(grow, np.subtract(d, r_sij)))
    return e_up, e_lo


def b_from_initial_bounds(e_up0, e_lo0, d, rho0):
    """eq. (bebeta): b_up rho0 = e_up0^2 + 2 d e_up0 and b_lo rho0 = 2 d e_lo0 - e_lo0^2."""
    b_up = (e_up0 * e_up0 + 2.0 * d * e_up0) / rho0
    b_lo = (2.0 * d * e_lo0 - e_lo0 * e_lo0) / rho0
    return b_up, b_lo


@dataclass(frozen=True, eq=False)
class Funnel:
    """The prescribed performance bounds of a set of edges, fixed at t = 0 by Algorithm 1."""

    d: np.ndarray
    b_up: np.ndarray
    b_lo: np.ndarray
    rho0: np.ndarray
    rho_inf: np.ndarray
    a: np.ndarray
    e_up0: np.ndarray
    e_lo0: np.ndarray

    def rho(self, t):
        """eq. (rho_ij): rho(t) = (rho0 - rho_inf) exp(-a t) + rho_inf."""
        return rho_value(t, self.rho0, self.rho_inf, self.a)

    def rho_dot(self, t):
        return -self.a * (self.rho0 - self.rho_inf) * np.exp(-self.a * t)

    def e_upper(self, t):
        """eq. (ppb_e): the upper error bound e_bar(t) (positive)."""
        return upper_bound(self.d, self.b_up, self.rho(t))

    def e_lower(self, t):
        """eq. (ppb_e): the magnitude of the lower bound e_underbar(t); the bound is -e_lower."""
        return lower_bound(self.d, self.b_lo, self.rho(t))

    def select(self, idx) -> "Funnel":
        """The funnel of a subset of edges (an agent's own edges)."""
        return Funnel(**{k: np.asarray(getattr(self, k))[idx] for k in _FUNNEL_FIELDS})

    def to_plain(self) -> dict:
        """Its fields as lists of floats (JSON: floats round-trip exactly)."""
        return {k: np.asarray(getattr(self, k), dtype=float).tolist() for k in _FUNNEL_FIELDS}

    @staticmethod
    def from_plain(data: dict) -> "Funnel":
        """The inverse of to_plain (KeyError, TypeError or ValueError for bad data)."""
        return Funnel(**{k: np.asarray(data[k], dtype=float) for k in _FUNNEL_FIELDS})


# The formulas below take arrays (numpy, the default) or Python floats: pass math's exp, sqrt,
# log and the builtin min for floats. An agent's few edges are evaluated on floats, where
# numpy's per-call overhead would dominate (laws.edge_gain_scalar); both use these lines.

def rho_value(t, rho0, rho_inf, a, exp=np.exp):
    """eq. (rho_ij)."""
    return (rho0 - rho_inf) * exp(-a * t) + rho_inf


def upper_bound(d, b_up, rho, sqrt=np.sqrt):
    """eq. (ppb_e): e_bar = -d + sqrt(d^2 + b_up rho), evaluated as b_up rho / (d + sqrt(...)).

    The two forms are equal; the second does not subtract nearly equal numbers, so e_bar keeps
    its relative accuracy when b_up rho << d^2 (a narrow funnel on a long edge)."""
    brho = b_up * rho
    return brho / (d + sqrt(d * d + brho))


def lower_bound(d, b_lo, rho, sqrt=np.sqrt):
    """eq. (ppb_e): the magnitude e_underbar = d - sqrt(d^2 - b_lo rho), evaluated as
    b_lo rho / (d + sqrt(d^2 - b_lo rho)) for the same reason as `upper_bound`."""
    brho = b_lo * rho
    return brho / (d + sqrt(d * d - brho))


_FUNNEL_FIELDS = ("d", "b_up", "b_lo", "rho0", "rho_inf", "a", "e_up0", "e_lo0")


def funnel_from_initial_errors(e0, d, r_sij, r_cij, spec: PerformanceSpec) -> Funnel:
    """Run Algorithm 1 on (quantized) initial errors and build the funnel; check admissibility."""
    e0q = quantize_initial_error(e0)
    d = np.asarray(d, dtype=float)
    e_up0, e_lo0 = algorithm1(e0q, d, r_sij, r_cij, spec.mu, spec.mu_upper, spec.mu_lower)
    for k in range(np.size(e0q)):
        ek, up, lo = np.ravel(e0q)[k], np.ravel(e_up0)[k], np.ravel(e_lo0)[k]
        if not -lo < ek < up:
            side = "connectivity (r_cij - d_ij)" if ek >= 0 else "collision (d_ij - r_sij)"
            raise InadmissibleInitialState(
                k, f"edge {k}: initial error e(0) = {ek:.6g} is not inside the admissible bounds "
                   f"(-{lo:.6g}, {up:.6g}) of Algorithm 1: it violates the {side} limit")
    b_up, b_lo = b_from_initial_bounds(e_up0, e_lo0, d, spec.rho0)
    shape = np.shape(d)
    full = lambda v: np.broadcast_to(np.asarray(v, dtype=float), shape).copy()  # noqa: E731
    return Funnel(d=d, b_up=b_up, b_lo=b_lo, rho0=full(spec.rho0), rho_inf=full(spec.rho_inf),
                  a=full(spec.a), e_up0=e_up0, e_lo0=e_lo0)


def modulated_error(eta, rho):
    """eq. (modu): eta_hat = eta / rho."""
    return eta / rho


def transform(eta_hat, b_up, b_lo, log=None):
    """eq. (sigmaij): sigma = 1/2 ln((b_up eta_hat + b_up b_lo) / (b_up b_lo - b_lo eta_hat)).

    Defined only for -b_lo < eta_hat < b_up. On arrays (log=None: numpy's) it returns NaN
    outside; with a float `log` (math.log) the caller must check `inside` first.
    """
    if log is not None:
        return 0.5 * log((b_up * (eta_hat + b_lo)) / (b_lo * (b_up - eta_hat)))
    with np.errstate(invalid="ignore", divide="ignore"):
        return 0.5 * np.log((b_up * (eta_hat + b_lo)) / (b_lo * (b_up - eta_hat)))


def xi(eta_hat, rho, b_up, b_lo):
    """eq. (xi_ij): xi = (1/rho) [1/(eta_hat + b_lo) - 1/(eta_hat - b_up)] (arrays or floats;
    on floats, only inside the funnel)."""
    if isinstance(eta_hat, float):
        return (1.0 / (eta_hat + b_lo) + 1.0 / (b_up - eta_hat)) / rho
    with np.errstate(divide="ignore"):
        return (1.0 / (eta_hat + b_lo) + 1.0 / (b_up - eta_hat)) / rho


def inside(eta_hat, b_up, b_lo):
    return (eta_hat > -b_lo) & (eta_hat < b_up)


def funnel_margin(e, e_upper, e_lower_mag, minimum=np.minimum):
    """min(e + e_lo, e_up - e) / (e_up + e_lo): > 0 iff -e_lo < e < e_up (per element)."""
    return minimum(e + e_lower_mag, e_upper - e) / (e_upper + e_lower_mag)
