"""The report's test of the paper's claims where it makes them: Amb(F*), the Remark after Theorem 1
(the right shape from Ω_I ∩ Ω_F), the paper's own §6.2 start, and the robustness constants.

Each function returns Markdown lines computed from a report.Study; nothing is typed in by hand.
"""
from __future__ import annotations

import math
from collections import Counter

from ..core import study
from .tables import LAW_LABEL, disjoint, dist_label, rate_cell, setting_label, table_row

#: bins of the Ω_F margin dist_iso / dist_amb (below 1: inside Ω_F)
BINS = ((0.0, 0.5, "< 0.5 (deep inside Ω_F)"), (0.5, 0.8, "0.5–0.8 (inside)"),
        (0.8, 1.0, "0.8–1 (inside, near the boundary)"), (1.0, 1.25, "1–1.25 (outside, near the boundary)"),
        (1.25, math.inf, "≥ 1.25 (outside)"))
FAILS = ("not_converged", "collision", "lost_connectivity", "inadmissible")


def margin(r) -> float:
    """dist_iso / dist_amb of a row's start (0 when Amb(F*) is empty)."""
    return 0.0 if math.isinf(r["dist_amb"]) else r["dist_iso"] / r["dist_amb"]


def in_omega(r) -> bool:
    return r["in_omega_f"] and r["in_omega_i"]


def sign_test(pairs) -> tuple[int, int, int, float]:
    """(both, only the first, only the second, exact two-sided sign test p) of boolean pairs."""
    from scipy.stats import binomtest

    both = sum(a and b for a, b in pairs)
    only_a = sum(a and not b for a, b in pairs)
    only_b = sum(b and not a for a, b in pairs)
    p = binomtest(only_a, only_a + only_b).pvalue if only_a + only_b else 1.0
    return both, only_a, only_b, p


def _count(rows, outcome) -> tuple[int, int]:
    return sum(r["outcome"] == outcome for r in rows), len(rows)


def ambiguity_section(st) -> list[str]:
    """How Amb(F*) was found, and its size per formation, against what the graph implies."""
    from ..core import ambiguity as amb

    lines = ["## Amb(F*): the ambiguous realizations of each formation", "",
             "Found by a multi-start Newton solve of the edge-length equations (Levenberg–Marquardt, the "
             "frame pinned), deduplicated by the Procrustes distance with reflection (`core/ambiguity.py`), "
             f"in batches of {amb.BATCH} random starts until the count has not grown over the last half of the "
             f"starts (at least {amb.MIN_STARTS}). Kept in `{st.dir}/ambiguity.json` with every realization. "
             "“Expected” is what the graph alone implies where it is grown from K_{m+1} by vertex additions onto "
             "m pairwise neighbours (2^(n−m−1) − 1); “unseen” is the Good–Turing estimate of the chance that "
             "one more start finds a new class.", "",
             "| formation | n | m | edges | Amb(F*) | expected | starts | the last new class at start | count stable | "
             "unseen | nearest flip dist_iso [L] | all infinitesimally rigid | with bodies overlapping | seed | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, spec, n, m in st.formations:
        rec = st.amb.get(name)
        if rec is None:
            lines.append(f"| {name} | {n} | {m} | – | not searched | | | | | | | | | | |")
            continue
        expected = amb.vertex_addition_count(st.scenario(spec).formation)
        reals = rec["realizations"]
        nearest = f"{min(r['dist_iso'] for r in reals):.3f}" if reals else "–"
        lines.append(f"| {name} | {n} | {m} | {rec['edges']} | **{rec['count']}** | "
                     f"{'–' if expected is None else expected} | {rec['starts']} | {rec['last_new_at']} | "
                     f"{'yes' if rec['saturated'] else 'no'} | {rec['unseen_share']:.1e} | {nearest} | "
                     f"{'yes' if all(r['infinitesimally_rigid'] for r in reals) else 'no'} | "
                     f"{sum(r['bodies_overlap'] for r in reals)} | {rec['seed']} | {rec['wall_time_s']:.0f} |")
    return lines


def _omega_table(st, name) -> list[str]:
    lines = [f"### {name}", "", "| law | disturbance | Ω_F ∩ Ω_I: n | right | wrong | the rest: n (outside Ω_I) | right | wrong |",
             "|---|---|---|---|---|---|---|---|"]
    for ds in st.dists(name):
        for law in st.laws:
            rows = [r for r in st.main if r["name"] == name and r["law"] == law and r["disturbance_scale"] == ds]
            ins = [r for r in rows if in_omega(r)]
            rest = [r for r in rows if not in_omega(r)]
            outside_i = sum(not r["in_omega_i"] for r in rest)
            lines.append(f"| {law} | {dist_label(ds)} | {len(ins)} | {rate_cell(*_count(ins, 'right_shape'))} | "
                         f"{rate_cell(*_count(ins, 'wrong_shape'))} | {len(rest)} ({outside_i}) | "
                         f"{rate_cell(*_count(rest, 'right_shape'))} | {rate_cell(*_count(rest, 'wrong_shape'))} |")
    return lines + [""]


def _classes_cell(rows) -> str:
    c = Counter(r["outcome"] for r in rows)
    return " / ".join(str(c[o]) for o in ("right_shape", "wrong_shape", "not_converged", "collision")) + \
        f" / {c['lost_connectivity'] + c['inadmissible']}"


def _margin_table(st, name) -> list[str]:
    lines = [f"#### {name}: classes against the Ω_F margin", "",
             "Each row: the draws whose start has dist_iso / dist_amb in the bin, the same draws for every law; "
             "each law's cell counts right / wrong / not converged / collided / lost or inadmissible.", "",
             "| disturbance | dist_iso / dist_amb | draws | " + " | ".join(LAW_LABEL[law] for law in st.laws) + " |",
             "|---|---|---|" + "---|" * len(st.laws)]
    for ds in st.dists(name):
        for lo, hi, label in BINS:
            cells = {law: [r for r in st.main if r["name"] == name and r["law"] == law and r["disturbance_scale"] == ds
                           and lo <= margin(r) < hi] for law in st.laws}
            n = max(len(c) for c in cells.values())
            if n:
                lines.append(f"| {dist_label(ds)} | {label} | {n} | " + " | ".join(_classes_cell(c) for c in cells.values()) + " |")
    return lines + [""]


def _remark_verdict(st, names) -> list[str]:
    """Whether ppc reached the right shape from every Ω_F ∩ Ω_I start, and how it compares with the others."""
    ppc = [r for r in st.main if r["name"] in names and r["law"] == "ppc" and in_omega(r)]
    wrong, n = _count(ppc, "wrong_shape")
    right, _ = _count(ppc, "right_shape")
    if not n:
        return ["- No ppc run started in Ω_F ∩ Ω_I: these data cannot test the Remark."]
    where = ", ".join(f"{nm} {dist_label(ds)}: {k}/{m}" for nm in names for ds in st.dists(nm)
                      for k, m in [_count([r for r in ppc if r["name"] == nm and r["disturbance_scale"] == ds],
                                          "wrong_shape")] if m)
    head = ("**The Remark does not hold in these data.**" if wrong else "**The Remark holds in these data.**")
    c = Counter(r["outcome"] for r in ppc)
    off_edge = sum(r["outcome"] == "collision" and r["event_on_edge"] != "True" for r in ppc)
    lines = [f"- {head} From Ω_F ∩ Ω_I, ppc ends in the wrong shape in {wrong} of {n} runs "
             f"({rate_cell(wrong, n)}; {where}), and in the right shape in {rate_cell(right, n)}. Of the others, "
             f"{c['collision']} collide ({off_edge} of them between non-neighbours, which the paper does not cover) "
             f"and {c['not_converged']} do not settle."]
    for nm in names:
        for ds in [d for d in st.dists(nm) if d > 0]:
            cell = {law: [r for r in st.main if r["name"] == nm and r["law"] == law and r["disturbance_scale"] == ds
                          and in_omega(r)] for law in st.laws}
            parts = ", ".join(f"{LAW_LABEL[law]} right {rate_cell(*_count(rows, 'right_shape'))} / wrong "
                              f"{rate_cell(*_count(rows, 'wrong_shape'))}" for law, rows in cell.items())
            lines.append(f"- {nm}, disturbance {dist_label(ds)}, from Ω_F ∩ Ω_I: {parts}. "
                         + _compare_ppc(cell))
    return lines


def settled_flips(rows) -> tuple[int, int]:
    """(wrong, right + wrong): the flips among the runs that settled."""
    wrong, right = _count(rows, "wrong_shape")[0], _count(rows, "right_shape")[0]
    return wrong, wrong + right


def _compare_ppc(cell) -> str:
    """ppc against each other law on the flips among the runs that settled (Wilson intervals)."""
    if "ppc" not in cell:
        return ""
    a = settled_flips(cell["ppc"])
    parts = []
    for law, rows in cell.items():
        b = settled_flips(rows)
        if law == "ppc":
            continue
        if not b[1]:
            parts.append(f"{LAW_LABEL[law]} settles in no run, so it cannot be compared")
        elif not disjoint(a, b):
            parts.append(f"against {LAW_LABEL[law]} ({rate_cell(*b)}) not distinguishable")
        else:
            parts.append(f"{'lower' if a[0] / a[1] < b[0] / b[1] else 'higher'} than {LAW_LABEL[law]}'s "
                         f"({rate_cell(*b)}, disjoint intervals)")
    return f"Among the runs that settled, ppc flips in {rate_cell(*a)}: " + "; ".join(parts) + "."


def omega_examples(st, names) -> dict:
    """{(law, name): the deepest inside Ω_F (smallest dist_iso / dist_amb) of its Ω_F ∩ Ω_I wrong shapes}."""
    out = {}
    for r in st.main + st.paper_start:
        if r["name"] in names and in_omega(r) and r["outcome"] == "wrong_shape":
            k = (r["law"], r["name"])
            key = (margin(r), r["scale"], int(r["draw"]), r["disturbance_scale"])
            if k not in out or key < out[k][0]:
                out[k] = (key, r)
    return {k: v[1] for k, v in out.items()}


def _examples(st, rerun_command, names) -> list[str]:
    lines = ["### One re-runnable Ω_F ∩ Ω_I start per law and formation that ends in the wrong shape", "",
             "The deepest inside Ω_F (smallest dist_iso / dist_amb) of the wrong shapes from Ω_F ∩ Ω_I.", "",
             "| law | formation | scale | draw | disturbance | dist_iso / dist_amb | command (prints the class) |",
             "|---|---|---|---|---|---|---|"]
    examples = omega_examples(st, names)
    for law in st.laws:
        for name, r in ((name, examples.get((law, name))) for name in names):
            lines.append(table_row([law, name], 4, "none in these data") if r is None else
                         table_row([law, name, r["scale"], r["draw"], dist_label(r["disturbance_scale"]),
                                    f"{margin(r):.3f}", f"`{rerun_command(r, st)}`"]))
    return lines


def remark_section(st, rerun_command) -> list[str]:
    """The right shape from Ω_F ∩ Ω_I and from the rest, the verdict, the margin bins, the examples."""
    names = [f[0] for f in st.formations if st.amb.get(f[0], {}).get("count")]
    lines = ["## Does ppc reach the right shape from Ω_I ∩ Ω_F? (the paper's Remark after Theorem 1)", "",
             "The Remark claims the right shape for e(0) ∈ Ω_I ∩ Ω_F, even under disturbances, where the "
             "conventional laws can be pushed into Amb(F*) (the Remark after it). Ω_F: nearer q* than any "
             "realization of Amb(F*), by the Procrustes distance with reflection. The formations below are those "
             "with an ambiguous realization (a complete graph has none).", ""]
    lines += _remark_verdict(st, names) + [""]
    for name in names:
        lines += _omega_table(st, name)
    for name in names:
        lines += _margin_table(st, name)
    return lines + _examples(st, rerun_command, names)


def away(r) -> bool:
    """A run that did not settle but stayed off q* (shape error > SHAPE_TOL·L) through its final window."""
    return r["outcome"] == "not_converged" and float(r["window_min_shape_error"]) > study.SHAPE_TOL * r["length"]


def _start_table(rows, laws, title) -> list[str]:
    dists = sorted({r["disturbance_scale"] for r in rows})
    scales = sorted({r["scale"] for r in rows}, key=study.parse_scale)
    lines = [title, "", "| start | law | n | in Ω_F ∩ Ω_I | " + " | ".join(dist_label(d) for d in dists) + " |",
             "|---|---|---|---|" + "---|" * len(dists)]
    for s in scales:
        for law in laws:
            cell = {d: [r for r in rows if r["scale"] == s and r["law"] == law and r["disturbance_scale"] == d]
                    for d in dists}
            n = max(len(c) for c in cell.values())
            if n:
                inside = sum(in_omega(r) for c in cell.values() for r in c) // sum(1 for c in cell.values() if c)
                lines.append(f"| {s} | {law} | {n} | {inside} | " + " | ".join(_start_cell(c) for c in cell.values()) + " |")
    return lines + [""]


def _start_cell(rows) -> str:
    if not rows:
        return "–"
    if len(rows) == 1:
        return rows[0]["outcome"] + (" (off q*)" if away(rows[0]) else "")
    right, wrong = _count(rows, "right_shape"), _count(rows, "wrong_shape")
    return f"right {rate_cell(*right)}, wrong {rate_cell(*wrong)}, off q* {sum(away(r) for r in rows)}"


def paper_start_section(st) -> list[str]:
    """The draws around the scenario's own start (the paper's §6.2 q(0)), per perturbation, law and disturbance."""
    lines = ["## Around the paper's own start (§6.2)", ""]
    if not st.paper_start:
        return lines + ["No draw around a scenario's own start in this study (`--scales start+s`)."]
    lines += ["q(0) = the scenario's start + s·L·N(0, I); `start+0` is the paper's q(0) itself (one run, its class shown). "
              "Each cell: the right- and wrong-shape rates [Wilson 95 %], and “off q*”: the runs that did not settle "
              f"(an edge error above {study.EDGE_TOL:g}·L in the final window) but kept a shape error above "
              f"{study.SHAPE_TOL:g}·L through it, i.e. near a flip without settling on it.", ""]
    checks = [r for r in st.checks if study.around_start(r["scale"])]
    for name in dict.fromkeys(r["name"] for r in st.paper_start):
        lines += _start_table([r for r in st.paper_start if r["name"] == name], st.laws,
                              f"### {name}, {setting_label(st.setting)} (the main setting)")
        for setting in sorted({(r["method"], r["rate_hz"], r["duration"]) for r in checks if r["name"] == name}):
            rows = [r for r in checks if r["name"] == name and (r["method"], r["rate_hz"], r["duration"]) == setting]
            lines += _start_table(rows, st.laws, f"### {name}, {setting_label(setting)} (a check)")
    return lines
