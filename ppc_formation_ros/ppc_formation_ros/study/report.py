"""docs/monte_carlo.md and its plot, from a Monte Carlo study's DIR/results.csv.

Everything in the report is computed from the rows: rates, Wilson 95 % intervals, sample sizes,
the examples and the generation time (DIR/invocations.jsonl). Nothing is typed in by hand.
"""
from __future__ import annotations

import json
import os
from collections import Counter, defaultdict
from pathlib import Path

from ..core import study
from .runner import LOG, RESULTS, read_results

LAW_LABEL = {"ppc": "ppc", "conventional": "conventional", "robust_conventional": "robust conv."}


def _setting(r) -> tuple:
    return (r["method"], float(r["rate_hz"]), float(r["duration"]))


def _setting_label(setting) -> str:
    method, rate, duration = setting
    return f"{method} {rate:g} Hz, {duration:g} s"


def _scale_order(s: str):
    return (1, 0.0) if s == "box" else (0, float(s))


def _pct(k, n):
    return f"{100.0 * k / n:.1f}" if n else "–"


def _ci(k, n):
    lo, hi = study.wilson_interval(k, n)
    return f"{100 * lo:.1f}–{100 * hi:.1f}" if n else "–"


def rate_cell(k, n):
    return f"{_pct(k, n)} % [{_ci(k, n)}]" if n else "–"


def _dist_label(ds: float) -> str:
    return "none" if ds == 0 else f"×{ds:g}"


class Study:
    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir)
        self.rows = read_results(self.dir / RESULTS)
        if not self.rows:
            raise ValueError(f"{self.dir / RESULTS}: no rows")
        for r in self.rows:
            r["disturbance_scale"] = float(r["disturbance_scale"])
            r["duration"] = float(r["duration"])
        for r in self.rows:
            r["rate_hz"] = float(r["rate_hz"])
        # the main setting (method, rate, horizon) is the most common; rows of other settings are checks
        settings = Counter(_setting(r) for r in self.rows)
        self.setting = settings.most_common(1)[0][0]
        self.method, self.rate_hz, self.duration = self.setting
        self.main = [r for r in self.rows if _setting(r) == self.setting]
        self.formations = sorted({(r["name"], r["formation"], int(r["n_agents"]), int(r["dimension"]))
                                  for r in self.main}, key=lambda f: (f[2], f[3], f[0]))
        self.scales = sorted({r["scale"] for r in self.main}, key=_scale_order)
        self.laws = [law for law in study.STUDY_LAWS if any(r["law"] == law for r in self.main)]
        self.cells = defaultdict(Counter)  # (name, law, ds, scale) -> Counter(outcome)
        for r in self.main:
            self.cells[(r["name"], r["law"], r["disturbance_scale"], r["scale"])][r["outcome"]] += 1
        self._scenarios = {}
        self.invocations = []
        log = self.dir / LOG
        if log.exists():
            self.invocations = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        # show the output directory as it was given to the report, wherever the study ran
        absolute = str(self.dir.resolve())
        for inv in self.invocations:
            inv["argv"] = [str(self.dir) if a == absolute else a for a in inv.get("argv", [])]

    def scenario(self, spec):
        """The formation's scenario, loaded once (configs are read from the current directory)."""
        from .runner import load_config

        if spec not in self._scenarios:
            self._scenarios[spec] = load_config(spec).scenario
        return self._scenarios[spec]

    def dists(self, name):
        return sorted({r["disturbance_scale"] for r in self.main if r["name"] == name})

    def draws_per_cell(self, name):
        sizes = {sum(c.values()) for (nm, *_), c in self.cells.items() if nm == name}
        return min(sizes), max(sizes)

    def pooled(self, name, law, ds, outcomes=("wrong_shape",), scales=None):
        k = n = 0
        for s in scales or self.scales:
            c = self.cells.get((name, law, ds, s), Counter())
            k += sum(c[o] for o in outcomes)
            n += sum(c.values())
        return k, n


def _rerun_command(r) -> str:
    return (f"scripts/monte_carlo.py {r['formation']} --draw {r['draw']} --seed {r['master_seed']} "
            f"--scales {r['scale']} --laws {r['law']} --disturbance-scales {float(r['disturbance_scale']):g} "
            f"--method {r['method']} --rate {float(r['rate_hz']):g} --duration {float(r['duration']):g} "
            f"--workers 0 --out /tmp/mc_rerun")


def _findings(st: Study) -> list[str]:
    """Sentences computed from the data: per formation and disturbance, the wrong-shape rates
    pooled over the scales, and whether the 95 % intervals of the best and worst laws overlap."""
    out = []
    for name, spec, n, _ in st.formations:
        if st.scenario(spec).formation.l == n * (n - 1) // 2:
            out.append(f"- **{name}** has a complete graph: its realization is unique up to congruence, so no "
                       "law can reach a wrong shape there, and its wrong-shape rates are a check of the classifier.")
        for ds in st.dists(name):
            rates = []
            for law in st.laws:
                k, n = st.pooled(name, law, ds)
                kc, nc = st.pooled(name, law, ds, outcomes=("wrong_shape", "right_shape"))
                rates.append((k / n if n else float("nan"), law, k, n, kc))
            rates.sort(key=lambda r: (not r[3], r[0] if r[3] else 0.0, r[1:]))  # by rate; no rows (NaN) last
            parts = ", ".join(f"{LAW_LABEL[law]} {rate_cell(k, n)} (wrong / converged: "
                              f"{_pct(k, kc)} %)" for _, law, k, n, kc in rates)
            ranked = [r for r in rates if r[3]]  # a law with no rows here has no rate to compare
            if len(ranked) < 2:
                verdict = "fewer than two laws have runs here: nothing to compare"
            else:
                lo, hi = ranked[0], ranked[-1]
                overlap = study.wilson_interval(lo[2], lo[3])[1] >= study.wilson_interval(hi[2], hi[3])[0]
                verdict = ("the intervals of the lowest and highest overlap: no law is distinguishable here"
                           if overlap else f"{LAW_LABEL[lo[1]]} is lowest and {LAW_LABEL[hi[1]]} highest, "
                                           f"with disjoint 95 % intervals")
            out.append(f"- **{name}, disturbance {_dist_label(ds)}**, all scales pooled: {parts}; {verdict}.")
    return out


def example_rows(st: Study) -> dict:
    """One row per observed outcome class: the first in key order, smallest formation first."""
    order = {f[0]: k for k, f in enumerate(st.formations)}
    out = {}
    for o in study.OUTCOMES:
        cand = [r for r in st.main if r["outcome"] == o]
        if cand:
            out[o] = min(cand, key=lambda r: (order[r["name"]], _scale_order(r["scale"]), int(r["draw"]),
                                              study.STUDY_LAWS.index(r["law"]), r["disturbance_scale"]))
    return out


def _examples(st: Study) -> list[str]:
    lines = ["| class | formation | scale | draw | law | disturbance | command (prints the class) |",
             "|---|---|---|---|---|---|---|"]
    examples = example_rows(st)
    for o in study.OUTCOMES:
        r = examples.get(o)
        if r is None:
            lines.append(f"| {o} | – | – | – | – | – | not observed |")
            continue
        lines.append(f"| {o} | {r['name']} | {r['scale']} | {r['draw']} | {r['law']} | "
                     f"{_dist_label(r['disturbance_scale'])} | `{_rerun_command(r)}` |")
    return lines


def _setting_checks(st: Study) -> list[str]:
    """Per formation: agreement of the class between the main setting and any other setting
    (rate, horizon or method) run on the same rows (same draw, law and disturbance)."""
    by_key = defaultdict(dict)
    for r in st.rows:
        k = (r["name"], r["scale"], r["draw"], r["master_seed"], r["law"], r["disturbance_scale"])
        by_key[k][_setting(r)] = r["outcome"]
    main = st.setting
    lines = []
    for name, *_ in st.formations:
        for other in sorted({_setting(r) for r in st.rows} - {main}):
            both = {k: v for k, v in by_key.items() if k[0] == name and main in v and other in v}
            if not both:
                continue
            same = sum(v[main] == v[other] for v in both.values())
            scales = sorted({k[1] for k in both}, key=_scale_order)
            lines.append(f"- {name}: {_setting_label(main)} against {_setting_label(other)} on the same "
                         f"{len(both)} rows (scales {', '.join(scales)}): the class agrees on {same} "
                         f"({rate_cell(same, len(both))}).")
            changes = Counter((v[main], v[other], k[4]) for k, v in both.items() if v[main] != v[other])
            for (a, b, law), c in changes.most_common():
                lines.append(f"  - {c} × {law}: {a} → {b}")
    return lines


def _rho_at_end(st: Study) -> list[str]:
    """rho(T) / rho_inf of each formation's performance functions (every edge has the same)."""
    out = []
    for name, spec, *_ in st.formations:
        f = st.scenario(spec).initial_funnel()
        out.append(f"{float(f.rho(st.duration)[0] / f.rho_inf[0]):.3f} ({name})")
    return out


def _paired(st: Study) -> list[str]:
    """ppc against each other law on the same draws: who reaches the wrong shape where the
    other does not, with the two-sided exact sign test on the discordant draws."""
    from scipy.stats import binomtest

    outcome = {}
    for r in st.main:
        # a draw is its formation's file and digest, its master seed, scale and index: two seeds or
        # two versions of a formation in one directory are different draws, never one pair
        draw = (r["formation"], r["digest"], r["master_seed"], r["draw"])
        outcome[(r["name"], r["scale"], draw, r["disturbance_scale"], r["law"])] = r["outcome"]
    lines = ["| formation | disturbance | ppc vs | draws | both wrong | only ppc wrong | only the other wrong | sign test p |",
             "|---|---|---|---|---|---|---|---|"]
    for name, *_ in st.formations:
        for ds in st.dists(name):
            for other in (law for law in st.laws if law != "ppc"):
                both = only_p = only_o = n = 0
                for (nm, s, d, dd, law), o in outcome.items():
                    if nm != name or dd != ds or law != "ppc":
                        continue
                    o2 = outcome.get((nm, s, d, dd, other))
                    if o2 is None:
                        continue
                    n += 1
                    a, b = o == "wrong_shape", o2 == "wrong_shape"
                    both += a and b
                    only_p += a and not b
                    only_o += b and not a
                p = binomtest(only_p, only_p + only_o).pvalue if only_p + only_o else 1.0
                lines.append(f"| {name} | {_dist_label(ds)} | {other} | {n} | {both} | {only_p} | {only_o} | {p:.2g} |")
    return lines


def plot(st: Study, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fs = st.formations
    cols = min(2, len(fs))
    rows = (len(fs) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.8 * rows), squeeze=False, sharey=True)
    x = range(len(st.scales))
    colors = {"ppc": "tab:blue", "conventional": "tab:orange", "robust_conventional": "tab:green"}
    for ax, (name, _, n, m) in zip(axes.flat, fs):
        for law in st.laws:
            for di, ds in enumerate(st.dists(name)):
                p, lo, hi = [], [], []
                for s in st.scales:
                    c = st.cells.get((name, law, ds, s), Counter())
                    k, tot = c["wrong_shape"], sum(c.values())
                    a, b = study.wilson_interval(k, tot)
                    p.append(100 * k / tot if tot else float("nan"))
                    lo.append(100 * a)
                    hi.append(100 * b)
                off = 0.08 * (st.laws.index(law) - 1) + 0.025 * di
                xs = [v + off for v in x]
                below = [max(0.0, pv - lv) if pv == pv else 0.0 for pv, lv in zip(p, lo)]
                above = [max(0.0, hv - pv) if pv == pv else 0.0 for pv, hv in zip(p, hi)]
                ax.errorbar(xs, p, yerr=[below, above],
                            color=colors[law], ls=("-", "--", ":", "-.")[di % 4], marker="osD^"[di % 4],
                            ms=4, capsize=2, lw=1.2, label=f"{LAW_LABEL[law]}, dist. {_dist_label(ds)}")
        ax.set_xticks(list(x), st.scales)
        ax.set_title(f"{name} (n = {n}, {m}D)")
        ax.set_xlabel("perturbation scale (σ / mean edge length; box: uniform)")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("wrong-shape rate [%]")
    for ax in list(axes.flat)[len(fs):]:
        ax.axis("off")
    busiest = max(range(len(fs)), key=lambda k: len(st.dists(fs[k][0])))  # the legend shows every style
    axes.flat[busiest].legend(fontsize=7, loc="upper left")
    fig.suptitle("Wrong-shape rate with Wilson 95 % intervals")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(out_dir: Path, md_path: Path, png_path: Path, command: str) -> str:
    st = Study(out_dir)
    plot(st, png_path)
    wall = sum(float(i.get("wall_time_s", 0.0)) for i in st.invocations)
    rel_png = os.path.relpath(Path(png_path).resolve(), Path(md_path).resolve().parent)
    L = [
        "# How often each law reaches the wrong shape: a Monte Carlo study",
        "",
        f"Generated by `{command}` from `{out_dir}/{RESULTS}` ({len(st.rows)} rows). Do not edit by hand:",
        "re-run the study (the commands below; a restart skips rows already done) and the report.",
        "",
        "The paper shows one pentagon in which the classical law ends in a flipped shape and PPC does",
        "not. Here every law runs from the same seeded random initial conditions, and each run is",
        "classified. The data say what they say; the findings below are computed, not written.",
        "",
        "## How the data were made",
        f"- **Runs.** Offline, `{st.method}` method at {st.rate_hz:g} Hz, horizon {st.duration:g} s "
        f"(`core/study.py`, `core.simulate`). The sampled `ppc` law is the sampled-data-aware one "
        f"(docs/sampled_data_law.md); the conventional laws are their zero-order holds.",
        f"- **Generation time.** {wall:.0f} s of wall time ({wall / 60:.1f} min) over {len(st.invocations)} "
        f"invocations, at `nice -n 19` on a 2-core machine shared with other work:",
    ]
    for inv in st.invocations:
        argv = " ".join(inv.get("argv", []))
        L.append(f"  - `{argv}`: {inv.get('rows_run', 0)} rows in {float(inv.get('wall_time_s', 0)):.0f} s "
                 f"({inv.get('workers') or inv.get('scheduler')} workers)" + (f"; {inv['note']}" if inv.get("note") else ""))
    L += ["- **Formations.**", "", "| formation | config | n | m | draws per cell | disturbance scales |",
          "|---|---|---|---|---|---|"]
    for name, spec, n, m in st.formations:
        lo, hi = st.draws_per_cell(name)
        L.append(f"| {name} | `{spec}` | {n} | {m} | {lo if lo == hi else f'{lo}–{hi}'} | "
                 f"{', '.join(_dist_label(d) for d in st.dists(name))} |")
    L += [
        "",
        "  `generated:N:M:SEED` is the scenario of `scripts/make_formation.py --agents N --dimension M "
        "--seed SEED` (random Henneberg formations with vertex additions and edge splits).",
        "- **Draws.** L is the formation's mean edge length. Scale s: q(0) = q* + s·L·N(0, I) per "
        "coordinate; `box`: each agent uniform in a cube around q* (its radius + L/2). A start in "
        "which two robots overlap is redrawn. Each draw's seed comes from the master seed, the "
        "formation's YAML digest, the scale and the draw index, so **every law sees the same draws**, "
        "with and without the disturbance, on any number of workers.",
        "",
        "## Classes",
        f"With L the mean edge length and the final window the last {100 * study.WINDOW:g} % of the horizon "
        "(the first class that applies):",
        "1. `inadmissible` (ppc only): Algorithm 1 refuses q(0), i.e. an edge starts at or past r_cij. "
        "The conventional laws have then `lost_connectivity` at t = 0 (the same draw).",
        "2. `collision`: some pair, neighbours or not, closer than r_si + r_sj at some sample.",
        "3. `lost_connectivity`: some edge at least r_cij long at some sample.",
        f"4. `right_shape`: in the final window every |e_ij| ≤ {study.EDGE_TOL:g}·L and the shape error "
        f"(max over all pairs of |‖q_i − q_j‖ − ‖q*_i − q*_j‖|) ≤ {study.SHAPE_TOL:g}·L.",
        f"5. `wrong_shape`: every |e_ij| ≤ {study.EDGE_TOL:g}·L in the final window, but the shape error "
        f"stays above {study.SHAPE_TOL:g}·L: another realization of the edge lengths (a flip).",
        "6. `not_converged`: anything else (edge errors still large, a shape still changing, or a "
        "diverged run).",
        "",
        "## Findings (computed)",
        "Rates are k/n with Wilson 95 % intervals. “wrong / converged” is wrong_shape / (wrong_shape + "
        "right_shape): the flip rate among the runs that settled, which does not penalize a law for "
        "not settling.",
        "",
    ]
    findings = _findings(st)
    L += findings
    if any("ppc highest, with disjoint" in f for f in findings):
        L += ["",
              "A reading of where ppc is highest, not tested here: ppc's funnel keeps every edge error "
              "inside bounds that shrink from its initial value (Algorithm 1), so the formation keeps the "
              "realization it starts nearest to. That is what protects a formation that starts near q* "
              "from being pushed into a flip by a disturbance (the paper's §6.2), and it is also what "
              "keeps a start nearer a flipped realization flipped. A conventional law may let an edge "
              "error grow on its way to the right shape."]
    L += ["", f"![wrong-shape rate against perturbation scale]({rel_png})", ""]
    L += ["## Wrong-shape rate per law × formation × scale", "",
          "Each cell: rate [Wilson 95 %], n = draws in the cell.", ""]
    for name, *_ in st.formations:
        L += [f"### {name}", "", "| law | disturbance | " + " | ".join(f"scale {s}" for s in st.scales) + " |",
              "|---|---|" + "---|" * len(st.scales)]
        for law in st.laws:
            for ds in st.dists(name):
                cells = []
                for s in st.scales:
                    c = st.cells.get((name, law, ds, s), Counter())
                    cells.append(f"{rate_cell(c['wrong_shape'], sum(c.values()))}, n = {sum(c.values())}")
                L.append(f"| {law} | {_dist_label(ds)} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Every class", "", "Each cell: rate in % [Wilson 95 %]; n per row.", ""]
    for name, *_ in st.formations:
        L += [f"### {name}", "", "| scale | law | disturbance | n | " + " | ".join(study.OUTCOMES) + " |",
              "|---|---|---|---|" + "---|" * len(study.OUTCOMES)]
        for s in st.scales:
            for law in st.laws:
                for ds in st.dists(name):
                    c = st.cells.get((name, law, ds, s), Counter())
                    n = sum(c.values())
                    L.append(f"| {s} | {law} | {_dist_label(ds)} | {n} | "
                             + " | ".join(f"{_pct(c[o], n)} [{_ci(c[o], n)}]" if c[o] else "0" for o in study.OUTCOMES)
                             + " |")
        L.append("")
    coll = Counter((r["law"], r["event_on_edge"] == "True") for r in st.main if r["outcome"] == "collision")
    L += ["## Where the collisions are", "",
          "The paper guarantees collision avoidance between neighbours only. Collisions by law, on an edge "
          "or between non-neighbours:", "", "| law | on an edge | between non-neighbours |", "|---|---|---|"]
    for law in st.laws:
        L.append(f"| {law} | {coll[(law, True)]} | {coll[(law, False)]} |")
    L += ["", "## Paired: ppc against the other laws on the same draws", "",
          "Every law runs from the same draws, so the laws can be compared draw by draw. A small p "
          "(exact two-sided sign test on the draws where exactly one of the two ends in the wrong "
          "shape) means the difference is not chance.", ""]
    L += _paired(st)
    L += ["", "## One re-runnable example per class", "",
          "Each command re-runs that row from its seed (from the repository root) and prints its class.", ""]
    L += _examples(st)
    hz = _setting_checks(st)
    L += ["", "## Why this method, rate and horizon", "",
          f"- The study runs {len(st.main)} simulations within the CPU budget of a shared 2-core machine. "
          f"The `{st.method}` method at {st.rate_hz:g} Hz costs {st.rate_hz * st.duration:g} "
          f"steps per run; the continuous method's stiff solver (LSODA with max_step 0.01 s) takes at least "
          f"{st.duration / 0.01:g} steps and more work per step.",
          f"- At {st.rate_hz:g} Hz the sampled-data-aware `ppc` law is stable by construction "
          "(docs/sampled_data_law.md). Runs that diverged (a non-finite state, counted as not_converged), "
          "per law: " + ", ".join(f"{law} {sum(1 for r in st.main if r['law'] == law and r['diverged'] == 'True')}"
                                  for law in st.laws) + ".",
          f"- At {st.duration:g} s, ρ(t)/ρ∞ is " + ", ".join(_rho_at_end(st)) + ": the funnels have "
          "closed.",
          "- The checks below re-run some rows with a longer horizon or a higher rate, and count the "
          "classes that change. Where they change, the main table's class is that of the main setting "
          "only."]
    L += hz or ["- (No check in this results file.)"]
    L += ["", "## Reproduce", "", "```sh"]
    L += [" ".join(i.get("argv", [])) for i in st.invocations]
    L += [command, "```", ""]
    text = "\n".join(L)
    Path(md_path).write_text(text)
    return text
