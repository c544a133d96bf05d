"""The report's μ sweep: ppc's right- and wrong-shape rates as Algorithm 1's μ and the robustness
constants μ̄_ij = μ̲_ij shrink (the paper's Remark on robustness to distortion), on the same draws."""
from __future__ import annotations

from .remark import sign_test
from .tables import LAW_LABEL, dist_label, rate_cell


def _draw(r) -> tuple:
    return (r["formation"], r["digest"], r["master_seed"], r["scale"], r["draw"], r["disturbance_scale"])


def _settings(st, name) -> list[tuple]:
    """The paper's (mu, mu_upper, mu_lower) first, then the swept ones, largest first."""
    swept = {(r["mu"], r["mu_upper"], r["mu_lower"]) for r in st.sweep if r["name"] == name}
    return [st.default[name]] + sorted(swept, key=lambda s: (-s[0], -s[1]))


def _label(setting, default) -> str:
    mu, up, _ = setting
    return f"{mu:g} (×{mu / default[0]:g}) | {up:g} (×{up / default[1]:g})"


def _rows_by_setting(st, name, law="ppc") -> dict:
    """{setting: {draw: outcome}} of a law, on the draws the sweep ran."""
    draws = {_draw(r) for r in st.sweep if r["name"] == name}
    out = {}
    for r in st.main + st.sweep:
        if r["name"] == name and r["law"] == law and _draw(r) in draws:
            out.setdefault((r["mu"], r["mu_upper"], r["mu_lower"]), {})[_draw(r)] = r["outcome"]
    return out


def _verdicts(st, name, by) -> list[str]:
    """For μ and for μ̄ = μ̲: ppc's wrong shapes at the paper's value against the smallest, paired."""
    default = st.default[name]
    lines = []
    for k, what, fixed in ((0, "μ", (1, 2)), (1, "μ̄ = μ̲", (0,))):
        alone = [s for s in by if s != default and all(s[j] == default[j] for j in fixed)]
        if not alone:
            continue
        small = min(alone, key=lambda s: s[k])
        for ds in sorted({d[-1] for d in by[small]}):
            common = [d for d in by[small] if d[-1] == ds and d in by[default]]
            pairs = [(by[small][d] == "wrong_shape", by[default][d] == "wrong_shape") for d in common]
            _, only_small, only_paper, p = sign_test(pairs)
            ws, wp = sum(a for a, _ in pairs), sum(b for _, b in pairs)
            if p < 0.05:
                word = "fewer" if ws < wp else "more"
                verdict = f"{word} wrong shapes with the smaller {what} (sign test p = {p:.2g})"
            else:
                verdict = f"not distinguishable (sign test p = {p:.2g})"
            lines.append(f"- {name}, disturbance {dist_label(ds)}: {what} at ×{small[k] / default[k]:g} of the paper's "
                         f"value gives {ws} wrong shapes on {len(common)} draws, the paper's value {wp} "
                         f"(only the smaller wrong: {only_small}, only the paper's: {only_paper}): {verdict}.")
    return lines


def _reference(st, name) -> list[str]:
    """The other laws (which do not use μ) on the same draws, for comparison."""
    lines = []
    for law in (law for law in st.laws if law != "ppc"):
        by = _rows_by_setting(st, name, law).get(st.default[name], {})
        for ds in sorted({d[-1] for d in by}):
            out = [o for d, o in by.items() if d[-1] == ds]
            right, wrong = sum(o == "right_shape" for o in out), sum(o == "wrong_shape" for o in out)
            lines.append(f"- {LAW_LABEL[law]} on the same draws, disturbance {dist_label(ds)}: right "
                         f"{rate_cell(right, len(out))}, wrong {rate_cell(wrong, len(out))}.")
    return lines


def sweep_section(st) -> list[str]:
    """The table of ppc's rates per setting and disturbance, the paired verdicts, and the reference laws."""
    lines = ["## The robustness constants μ, μ̄_ij and μ̲_ij (μ sweep)", ""]
    names = list(dict.fromkeys(r["name"] for r in st.sweep))
    if not names:
        return lines + ["No row of this study sweeps the robustness constants (`--mu-factors`, `--mu-bar-factors`)."]
    lines += ["The paper says that smaller μ̄_ij, μ̲_ij and μ make the formation more robust to distortion. "
              "ppc on the draws of the sweep (the Ω_F ∩ Ω_I draws it ran), each setting on the same draws; "
              "the paper's value first.", ""]
    for name in names:
        by = _rows_by_setting(st, name)
        dists = sorted({d[-1] for s in by.values() for d in s})
        lines += [f"### {name}", "", "| μ | μ̄ = μ̲ | disturbance | n | right | wrong | not converged or collided |",
                  "|---|---|---|---|---|---|---|"]
        for setting in (s for s in _settings(st, name) if s in by):
            for ds in dists:
                out = [o for d, o in by[setting].items() if d[-1] == ds]
                right, wrong = sum(o == "right_shape" for o in out), sum(o == "wrong_shape" for o in out)
                lines.append(f"| {_label(setting, st.default[name])} | {dist_label(ds)} | {len(out)} | "
                             f"{rate_cell(right, len(out))} | {rate_cell(wrong, len(out))} | "
                             f"{rate_cell(len(out) - right - wrong, len(out))} |")
        lines += [""] + _verdicts(st, name, by) + _reference(st, name) + [""]
    return lines
