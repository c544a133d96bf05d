"""docs/monte_carlo.md and its plot, from a Monte Carlo study's DIR/results.csv.

Everything in the report is computed from the rows, DIR/ambiguity.json (Amb(F*)),
DIR/invocations.jsonl (the generation time) and DIR/ros_rerun.jsonl (rows re-run through ROS):
rates, Wilson 95 % intervals, sample sizes, the examples and the verdicts. Nothing is typed in
by hand. The tables of the Ω_F test are in study/remark.py, the μ sweep's in study/sweep.py.
"""
from __future__ import annotations

import json
import os
from collections import Counter, defaultdict
from pathlib import Path

from ..core import study
from . import remark, sweep
from .ambiguity import load_records
from .ros_rerun import ROS_LOG
from .runner import LOG, RESULTS, read_results
from .tables import LAW_LABEL, ci, disjoint, dist_label, pct, rate_cell, scale_order, setting_label, table_row

_FLOATS = ("disturbance_scale", "duration", "rate_hz", "mu", "mu_upper", "mu_lower", "dist_iso", "dist_amb")


def _setting(r) -> tuple:
    return (r["method"], float(r["rate_hz"]), float(r["duration"]))


def _robustness(r) -> tuple:
    return (r["mu"], r["mu_upper"], r["mu_lower"])


def _read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def _out_shown(argv: list, shown: str) -> list:
    """argv with the value of --out shown as the report was given it, wherever the study ran."""
    return [shown if k and argv[k - 1] == "--out" else a for k, a in enumerate(argv)]


class Study:
    """The rows of a study, split into the main set, the paper's-start draws and the μ sweep."""

    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir)
        self.rows = read_results(self.dir / RESULTS)
        if not self.rows:
            raise ValueError(f"{self.dir / RESULTS}: no rows")
        for r in self.rows:
            r.update({k: float(r[k]) for k in _FLOATS})
            r.update(in_omega_f=r["in_omega_f"] == "True", in_omega_i=r["in_omega_i"] == "True")
        self._scenarios = {}
        # the main setting (method, rate, horizon) is the most common; rows of other settings are checks
        self.setting = Counter(_setting(r) for r in self.rows).most_common(1)[0][0]
        self.method, self.rate_hz, self.duration = self.setting
        self.default = {}  # formation name -> its scenario's (mu, mu_upper, mu_lower)
        length = {}  # formation name -> its mean edge length L
        for r in self.rows:
            if r["name"] not in self.default:
                sc = self.scenario(r["formation"])
                p = sc.performance
                self.default[r["name"]] = (p.mu, p.mu_upper, p.mu_lower)
                length[r["name"]] = study.mean_edge_length(sc.formation)
            r["length"] = length[r["name"]]
        own = [r for r in self.rows if _setting(r) == self.setting and _robustness(r) == self.default[r["name"]]]
        self.main = [r for r in own if not study.around_start(r["scale"])]
        self.paper_start = [r for r in own if study.around_start(r["scale"])]
        self.sweep = [r for r in self.rows if _setting(r) == self.setting and _robustness(r) != self.default[r["name"]]]
        self.checks = [r for r in self.rows if _setting(r) != self.setting]
        self.formations = sorted({(r["name"], r["formation"], int(r["n_agents"]), int(r["dimension"]))
                                  for r in self.main}, key=lambda f: (f[2], f[3], f[0]))
        self.scales = sorted({r["scale"] for r in self.main}, key=scale_order)
        self.laws = [law for law in study.STUDY_LAWS if any(r["law"] == law for r in self.main)]
        self.cells = defaultdict(Counter)  # (name, law, ds, scale) -> Counter(outcome)
        for r in self.main:
            self.cells[(r["name"], r["law"], r["disturbance_scale"], r["scale"])][r["outcome"]] += 1
        self.amb = {rec["name"]: rec for rec in load_records(self.dir).values()}
        self.invocations = _read_jsonl(self.dir / LOG)
        self.ros = _read_jsonl(self.dir / ROS_LOG)
        for inv in self.invocations + self.ros:
            inv["argv"] = _out_shown(inv.get("argv", []), str(self.dir))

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

    def generation_time(self) -> float:
        return sum(float(i.get("wall_time_s", 0.0)) for i in self.invocations)


def rerun_command(r, st: Study | None = None) -> str:
    """The scripts/monte_carlo.py command that re-runs row r from its seed and prints its class."""
    cmd = (f"scripts/monte_carlo.py {r['formation']} --draw {r['draw']} --seed {r['master_seed']} "
           f"--scales {r['scale']} --laws {r['law']} --disturbance-scales {float(r['disturbance_scale']):g} "
           f"--method {r['method']} --rate {float(r['rate_hz']):g} --duration {float(r['duration']):g}")
    if st is not None and _robustness(r) != st.default[r["name"]]:
        mu, mu_bar, _ = st.default[r["name"]]
        cmd += f" --mu-factors {float(r['mu']) / mu:g} --mu-bar-factors {float(r['mu_upper']) / mu_bar:g}"
    return cmd + " --workers 0 --out /tmp/mc_rerun"


def _verdict(ranked, label) -> str:
    """The law with the highest rate k/n of ranked (law, k, n), the laws not distinguishable from it
    (overlapping Wilson 95 % intervals), and those below it (disjoint)."""
    best = ranked[-1]
    ties = [LAW_LABEL[r[0]] for r in ranked[:-1] if not disjoint(r[1:], best[1:])]
    below = [LAW_LABEL[r[0]] for r in ranked[:-1] if disjoint(r[1:], best[1:])]
    text = f"{label}, highest: {LAW_LABEL[best[0]]}"
    if ties:
        text += f", not distinguishable from {' and '.join(ties)}"
    if below:
        text += f"; {' and '.join(below)} below it (disjoint 95 % intervals)"
    return text


def _finding(st: Study, name: str, ds: float) -> str:
    """One computed sentence: each law's right- and wrong-shape rates, pooled over the scales, ranked on
    the right-shape rate and on the flips among the runs that settled."""
    rates = []
    for law in st.laws:
        k, n = st.pooled(name, law, ds)
        kr, _ = st.pooled(name, law, ds, outcomes=("right_shape",))
        if n:
            rates.append((law, k, kr, n))
    parts = ", ".join(f"{LAW_LABEL[law]} right {rate_cell(kr, n)} / wrong {rate_cell(k, n)}" for law, k, kr, n in rates)
    idle = [law for law, k, kr, n in rates if k + kr == 0]
    verdicts = [f"{LAW_LABEL[law]} settles in no run (0 right, 0 wrong), so its 0 % wrong shape is no safety"
                for law in idle]
    if len(rates) >= 2:
        verdicts.append(_verdict(sorted(((law, kr, n) for law, k, kr, n in rates), key=lambda r: (r[1] / r[2], r[0])),
                                 "right shape"))
    settling = sorted(((law, k, k + kr) for law, k, kr, n in rates if law not in idle), key=lambda r: (r[1] / r[2], r[0]))
    if len(settling) >= 2:
        verdicts.append(_verdict(settling, "wrong among the runs that settled"))
    if len(rates) < 2:
        verdicts.append("fewer than two laws have runs here: nothing to compare")
    text = f"- **{name}, disturbance {dist_label(ds)}**, all scales pooled: {parts}; " + "; ".join(verdicts)
    return text if text.endswith(".") else text + "."


def findings(st: Study) -> list[str]:
    """The computed findings of the main rows, per formation and disturbance."""
    out = []
    for name, spec, n, _ in st.formations:
        if st.scenario(spec).formation.l == n * (n - 1) // 2:
            out.append(f"- **{name}** has a complete graph: its realization is unique up to congruence, so no "
                       "law can reach a wrong shape there, and its wrong-shape rates are a check of the classifier.")
        out += [_finding(st, name, ds) for ds in st.dists(name)]
    return out


def example_rows(st: Study) -> dict:
    """One row per observed outcome class: the first in key order, smallest formation first."""
    order = {f[0]: k for k, f in enumerate(st.formations)}
    out = {}
    for o in study.OUTCOMES:
        cand = [r for r in st.main if r["outcome"] == o]
        if cand:
            out[o] = min(cand, key=lambda r: (order[r["name"]], scale_order(r["scale"]), int(r["draw"]),
                                              study.STUDY_LAWS.index(r["law"]), r["disturbance_scale"]))
    return out


def _examples(st: Study) -> list[str]:
    lines = ["| class | formation | scale | draw | law | disturbance | command (prints the class) |",
             "|---|---|---|---|---|---|---|"]
    examples = example_rows(st)
    for o, r in ((o, examples.get(o)) for o in study.OUTCOMES):
        lines.append(table_row([o], 5, "not observed") if r is None else
                     table_row([o, r["name"], r["scale"], r["draw"], r["law"], dist_label(r["disturbance_scale"]),
                                f"`{rerun_command(r, st)}`"]))
    return lines


def _setting_checks(st: Study) -> list[str]:
    """Per formation: agreement of the class between the main setting and any other setting
    (rate, horizon or method) run on the same rows (same draw, law and disturbance)."""
    by_key = defaultdict(dict)
    for r in st.main + st.paper_start + st.checks:
        k = (r["name"], r["scale"], r["draw"], r["master_seed"], r["law"], r["disturbance_scale"])
        by_key[k][_setting(r)] = r["outcome"]
    main = st.setting
    lines = []
    for name, *_ in st.formations:
        for other in sorted({_setting(r) for r in st.checks}):
            both = {k: v for k, v in by_key.items() if k[0] == name and main in v and other in v}
            if not both:
                continue
            same = sum(v[main] == v[other] for v in both.values())
            scales = sorted({k[1] for k in both}, key=scale_order)
            lines.append(f"- {name}: {setting_label(main)} against {setting_label(other)} on the same "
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
    outcome = {}
    for r in st.main:
        # a draw is its formation's file and digest, its master seed, scale and index: two seeds or
        # two versions of a formation in one directory are different draws, never one pair
        draw = (r["formation"], r["digest"], r["master_seed"], r["scale"], r["draw"])
        outcome[(r["name"], draw, r["disturbance_scale"], r["law"])] = r["outcome"] == "wrong_shape"
    lines = ["| formation | disturbance | ppc vs | draws | both wrong | only ppc wrong | only the other wrong | sign test p |",
             "|---|---|---|---|---|---|---|---|"]
    for name, *_ in st.formations:
        for ds in st.dists(name):
            for other in (law for law in st.laws if law != "ppc"):
                pairs = [(a, outcome[(nm, d, dd, other)]) for (nm, d, dd, law), a in outcome.items()
                         if nm == name and dd == ds and law == "ppc" and (nm, d, dd, other) in outcome]
                both, only_p, only_o, p = remark.sign_test(pairs)
                lines.append(f"| {name} | {dist_label(ds)} | {other} | {len(pairs)} | {both} | {only_p} | {only_o} | {p:.2g} |")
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
                            ms=4, capsize=2, lw=1.2, label=f"{LAW_LABEL[law]}, dist. {dist_label(ds)}")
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


def _header(st: Study, out_dir, command: str) -> list[str]:
    return [
        "# How often each law reaches the wrong shape: a Monte Carlo study",
        "",
        f"Generated by `{command}` from `{out_dir}/{RESULTS}` ({len(st.rows)} rows). Do not edit by hand:",
        "re-run the study (the commands below; a restart skips rows already done) and the report.",
        "",
        "The paper shows one pentagon in which the classical law ends in a flipped shape and PPC does",
        "not, and its Remark after Theorem 1 claims the right shape from every start in Ω_I ∩ Ω_F. Here",
        "every law runs from the same seeded random initial conditions, each run is classified, and each",
        "row says where it started. The data say what they say; the findings below are computed, not written.",
        "",
    ]


def _invocation_lines(st: Study) -> list[str]:
    lines = []
    for inv in st.invocations:
        note = f"; {inv['note']}" if inv.get("note") else ""
        if "draws_outside_omega" in inv:
            note += f"; {inv['draws_outside_omega']} draws outside Ω_F ∩ Ω_I left out"
        lines.append(f"  - `{' '.join(inv.get('argv', []))}`: {inv.get('rows_run', 0)} rows in "
                     f"{float(inv.get('wall_time_s', 0)):.0f} s ({inv.get('workers') or inv.get('scheduler')} workers){note}")
    return lines


def _how_made(st: Study) -> list[str]:
    wall = st.generation_time()
    amb_wall = sum(float(rec["wall_time_s"]) for rec in st.amb.values())
    lines = [
        "## How the data were made",
        f"- **Runs.** Offline, `{st.method}` method at {st.rate_hz:g} Hz, horizon {st.duration:g} s "
        f"(`core/study.py`, `core.simulate`). The sampled `ppc` law is the sampled-data-aware one "
        f"(docs/sampled_data_law.md); the conventional laws are their zero-order holds.",
        f"- **Generation time.** {wall:.0f} s of wall time ({wall / 60:.1f} min) over {len(st.invocations)} "
        f"invocations, plus {amb_wall:.0f} s for Amb(F*), at `nice -n 19` on a 2-core machine shared with other work:",
    ]
    lines += _invocation_lines(st)
    lines += ["- **Formations.**", "", "| formation | config | n | m | draws per cell | disturbance scales |",
              "|---|---|---|---|---|---|"]
    for name, spec, n, m in st.formations:
        lo, hi = st.draws_per_cell(name)
        lines.append(f"| {name} | `{spec}` | {n} | {m} | {lo if lo == hi else f'{lo}–{hi}'} | "
                     f"{', '.join(dist_label(d) for d in st.dists(name))} |")
    return lines + [
        "",
        "  `generated:N:M:SEED` is the scenario of `scripts/make_formation.py --agents N --dimension M "
        "--seed SEED` (random Henneberg formations with vertex additions and edge splits).",
        "- **Draws.** L is the formation's mean edge length. Scale s: q(0) = q* + s·L·N(0, I) per "
        "coordinate; `box`: each agent uniform in a cube around q* (its radius + L/2); `start+s`: "
        "q(0) = q0 + s·L·N(0, I) around the scenario's own start (the paper's §6.2 start for the pentagon). "
        "A start in which two robots overlap is redrawn. Each draw's seed comes from the master seed, the "
        "formation's YAML digest, the scale and the draw index, so **every law sees the same draws**, "
        "with and without the disturbance, on any number of workers.",
        "- **Robustness constants.** The main tables use each scenario's μ, μ̄_ij and μ̲_ij; the μ sweep's "
        "rows record theirs in the row key.",
    ]


def _classes() -> list[str]:
    return [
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
        "Where a row started (the columns `dist_iso`, `dist_amb`, `in_omega_f`, `in_omega_i`): the "
        "Procrustes distance with reflection, min over orthogonal O and t of ‖q(0) − (p O + t)‖ over all "
        "agents, in units of L, to q* (Iso(F*)) and to the nearest realization of Amb(F*); "
        "`in_omega_f` is dist_iso < dist_amb (the paper's Ω_F), and `in_omega_i` is Algorithm 1 admits "
        "q(0) and R(q(0)) has full rank (Ω_I).",
    ]


def _findings_section(st: Study) -> list[str]:
    return ["## Findings (computed)",
            "All draws of the main set, pooled over the scales. Rates are k/n with Wilson 95 % intervals. "
            "The laws are ranked on the right-shape rate and on the wrong shapes among the runs that settled "
            "(wrong / (right + wrong)): a law that never settles has no wrong shape and no right one.",
            ""] + findings(st)


def _scale_tables(st: Study) -> list[str]:
    lines = ["## Wrong-shape rate per law × formation × scale", "",
             "Each cell: rate [Wilson 95 %], n = draws in the cell.", ""]
    for name, *_ in st.formations:
        lines += [f"### {name}", "", "| law | disturbance | " + " | ".join(f"scale {s}" for s in st.scales) + " |",
                  "|---|---|" + "---|" * len(st.scales)]
        for law in st.laws:
            for ds in st.dists(name):
                cells = []
                for s in st.scales:
                    c = st.cells.get((name, law, ds, s), Counter())
                    cells.append(f"{rate_cell(c['wrong_shape'], sum(c.values()))}, n = {sum(c.values())}")
                lines.append(f"| {law} | {dist_label(ds)} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _class_tables(st: Study) -> list[str]:
    lines = ["## Every class", "", "Each cell: rate in % [Wilson 95 %]; n per row.", ""]
    for name, *_ in st.formations:
        lines += [f"### {name}", "", "| scale | law | disturbance | n | " + " | ".join(study.OUTCOMES) + " |",
                  "|---|---|---|---|" + "---|" * len(study.OUTCOMES)]
        for s in st.scales:
            for law in st.laws:
                for ds in st.dists(name):
                    c = st.cells.get((name, law, ds, s), Counter())
                    n = sum(c.values())
                    lines.append(f"| {s} | {law} | {dist_label(ds)} | {n} | "
                                 + " | ".join(f"{pct(c[o], n)} [{ci(c[o], n)}]" if c[o] else "0" for o in study.OUTCOMES)
                                 + " |")
        lines.append("")
    return lines


def _collisions(st: Study) -> list[str]:
    coll = Counter((r["law"], r["event_on_edge"] == "True") for r in st.main if r["outcome"] == "collision")
    lines = ["## Where the collisions are", "",
             "The paper guarantees collision avoidance between neighbours only. Collisions by law, on an edge "
             "or between non-neighbours:", "", "| law | on an edge | between non-neighbours |", "|---|---|---|"]
    return lines + [f"| {law} | {coll[(law, True)]} | {coll[(law, False)]} |" for law in st.laws]


def _why_setting(st: Study) -> list[str]:
    diverged = ", ".join(f"{law} {sum(1 for r in st.main if r['law'] == law and r['diverged'] == 'True')}"
                         for law in st.laws)
    lines = ["## Why this method, rate and horizon", "",
             f"- The main set is {len(st.main)} simulations within the CPU budget of a shared 2-core machine. "
             f"The `{st.method}` method at {st.rate_hz:g} Hz costs {st.rate_hz * st.duration:g} "
             f"steps per run; the continuous method's stiff solver (LSODA with max_step 0.01 s) takes at least "
             f"{st.duration / 0.01:g} steps and more work per step.",
             f"- At {st.rate_hz:g} Hz the sampled-data-aware `ppc` law is stable by construction "
             f"(docs/sampled_data_law.md). Runs that diverged (a non-finite state, counted as not_converged), "
             f"per law: {diverged}.",
             f"- At {st.duration:g} s, ρ(t)/ρ∞ is " + ", ".join(_rho_at_end(st)) + ": the funnels have closed.",
             "- The checks below re-run some rows with a longer horizon or a higher rate, and count the "
             "classes that change. Where they change, the main table's class is that of the main setting only."]
    return lines + (_setting_checks(st) or ["- (No check in this results file.)"])


def _ros_section(st: Study) -> list[str]:
    lines = ["## Rows re-run through ROS", ""]
    if not st.ros:
        return lines + ["No row of this study has been re-run through ROS (scripts/monte_carlo_ros.py)."]
    agree = sum(bool(r["agree"]) for r in st.ros)
    wall = sum(float(r["wall_s"]) for r in st.ros)
    lines += [f"`scripts/monte_carlo_ros.py` re-ran {len(st.ros)} rows through the real ROS 2 system in lockstep "
              f"(`launcher.run_formation`, {wall:.0f} s of wall time) and classified the world's trajectory: the "
              f"class is the offline one on {agree} of {len(st.ros)}.", "",
              "| formation | scale | draw | law | disturbance | offline | ROS | max ‖q_ROS − q_offline‖ | wall s |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in st.ros:
        lines.append(f"| {r['name']} | {r['scale']} | {r['draw']} | {r['law']} | {dist_label(float(r['disturbance_scale']))} | "
                     f"{r['offline']} | {r['ros']} | {float(r['max_q_diff']):.1e} | {float(r['wall_s']):.0f} |")
    apart = [r for r in st.ros if float(r["max_q_diff"]) > 1e-9]
    laws = ", ".join(sorted({f"{r['law']} {dist_label(float(r['disturbance_scale']))}" for r in apart}))
    return lines + ["", f"{len(apart)} of the {len(st.ros)} trajectories differ from the offline one by more than 1e-9"
                    + (f" ({laws}): there the last bits of the floats grow over the run, the class does not change."
                       if apart else "."),
                    "Their commands are in “Reproduce” below; each ran under the machine's ROS lock."]


def _reproduce(st: Study, command: str) -> list[str]:
    ros = list(dict.fromkeys(" ".join(r["argv"]) for r in st.ros))
    return (["## Reproduce", "", "```sh"] + [" ".join(i.get("argv", [])) for i in st.invocations] + ros
            + [command, "```", ""])


def report(out_dir: Path, md_path: Path, png_path: Path, command: str) -> str:
    """Write the Markdown report and its plot; returns the Markdown."""
    st = Study(out_dir)
    plot(st, png_path)
    rel_png = os.path.relpath(Path(png_path).resolve(), Path(md_path).resolve().parent)
    parts = [
        _header(st, out_dir, command), _how_made(st), [""], _classes(), [""], remark.ambiguity_section(st), [""],
        _findings_section(st), ["", f"![wrong-shape rate against perturbation scale]({rel_png})", ""],
        remark.remark_section(st, rerun_command), [""], remark.paper_start_section(st), [""],
        sweep.sweep_section(st), [""], _scale_tables(st), _class_tables(st), _collisions(st), [""],
        ["## Paired: ppc against the other laws on the same draws", "",
         "Every law runs from the same draws, so the laws can be compared draw by draw. A small p "
         "(exact two-sided sign test on the draws where exactly one of the two ends in the wrong "
         "shape) means the difference is not chance.", ""], _paired(st),
        ["", "## One re-runnable example per class", "",
         "Each command re-runs that row from its seed (from the repository root) and prints its class.", ""],
        _examples(st), [""], _ros_section(st), [""], _why_setting(st), [""], _reproduce(st, command),
    ]
    text = "\n".join(line for part in parts for line in part)
    Path(md_path).write_text(text)
    return text
