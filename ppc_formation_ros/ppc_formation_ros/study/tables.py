"""Small formatting pieces the Monte Carlo report's tables share: rates, intervals, labels, orders."""
from __future__ import annotations

from ..core import study

LAW_LABEL = {"ppc": "ppc", "conventional": "conventional", "robust_conventional": "robust conv."}


def setting_label(setting) -> str:
    method, rate, duration = setting
    return f"{method} {rate:g} Hz, {duration:g} s"


def scale_order(s: str):
    """q*-centred numbers first, then `box`, then the `start+s` scales."""
    if s == "box":
        return (1, 0.0)
    return (2 if study.around_start(s) else 0, study.parse_scale(s))


def pct(k, n):
    return f"{100.0 * k / n:.1f}" if n else "–"


def ci(k, n):
    lo, hi = study.wilson_interval(k, n)
    return f"{100 * lo:.1f}–{100 * hi:.1f}" if n else "–"


def rate_cell(k, n):
    return f"{pct(k, n)} % [{ci(k, n)}]" if n else "–"


def dist_label(ds: float) -> str:
    return "none" if ds == 0 else f"×{ds:g}"


def disjoint(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether the Wilson 95 % intervals of two proportions k/n do not overlap."""
    (ka, na), (kb, nb) = a, b
    la, ha = study.wilson_interval(ka, na)
    lb, hb = study.wilson_interval(kb, nb)
    return ha < lb or hb < la


def table_row(cells, missing: int = 0, note: str = "") -> str:
    """A Markdown table row of cells, then `missing` dashes and a note where the row has no data."""
    return "| " + " | ".join([*map(str, cells), *["–"] * missing, *([note] if note else [])]) + " |"
