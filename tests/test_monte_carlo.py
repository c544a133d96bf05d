"""The Monte Carlo study: the classifier on hand-made trajectories, seeds, Dask independence of
the worker count, resumable output, re-running a row from its seed, and bad input."""
import csv
import dataclasses
import runpy
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG, ROOT
from ppc_formation_ros.core import study
from ppc_formation_ros.core.formation import pairwise_distances, shape_error
from ppc_formation_ros.study.ambiguity import load_records, realizations
from ppc_formation_ros.study.report import Study, example_rows, rate_cell, report
from ppc_formation_ros.study.runner import (COLUMNS, LEGACY_COLUMNS, RESULTS, Plan, load_config, open_client,
                                           read_results, row_key, run_study, spec_of)


def still(q, seconds=10.0, rate=10.0):
    """A trajectory that holds q for `seconds`."""
    t = np.arange(int(seconds * rate) + 1) / rate
    return t, np.repeat(np.asarray(q, dtype=float)[None], len(t), axis=0)


def reflect(p, a, b):
    """p mirrored across the line through a and b (2D)."""
    u = (b - a) / np.linalg.norm(b - a)
    v = p - a
    return a + 2 * np.dot(v, u) * u - v


def flipped_pentagon(pentagon):
    """Agent 5 has only the neighbours 1 and 4: mirroring it across the line 1-4 keeps every
    edge length and changes the shape (distances 5-2 and 5-3)."""
    q = np.array(pentagon.formation.q_star)
    q[4] = reflect(q[4], q[0], q[3])
    return q


def test_the_flipped_pentagon_is_a_wrong_shape(pentagon):
    q = flipped_pentagon(pentagon)
    i, j = pentagon.formation.edge_index
    assert np.allclose(np.linalg.norm(q[i] - q[j], axis=1), pentagon.formation.d, atol=1e-12)
    assert shape_error(q, pentagon.formation) > 1.0
    out = study.classify(*still(q), pentagon)
    assert out.outcome == "wrong_shape"
    assert out.window_max_edge_error < 1e-9 and out.window_min_shape_error > 1.0


def test_a_rotated_translated_target_is_the_right_shape(pentagon):
    c, s = np.cos(0.7), np.sin(0.7)
    q = np.asarray(pentagon.formation.q_star) @ np.array([[c, -s], [s, c]]).T + [3.0, -1.0]
    assert study.classify(*still(q), pentagon).outcome == "right_shape"


def test_a_collision_is_found_with_its_time_and_pair(pentagon):
    t, q = still(pentagon.formation.q_star)
    k = 30  # at t = 3 s agent 3 passes 0.1 m from agent 1 (edge 1-3)
    q[k, 2] = q[k, 0] + [0.1, 0.0]
    out = study.classify(t, q, pentagon)
    assert out.outcome == "collision" and out.t_event == pytest.approx(3.0)
    assert out.event_pair == "1-3" and out.event_on_edge and out.min_clearance < 0
    # a non-neighbour pair (2, 5) counts too
    t, q = still(pentagon.formation.q_star)
    q[50, 4] = q[50, 1] + [0.0, 0.3]
    out = study.classify(t, q, pentagon)
    assert out.outcome == "collision" and out.event_pair == "2-5" and not out.event_on_edge


def test_a_lost_edge_is_lost_connectivity(pentagon):
    t, q = still(pentagon.formation.q_star)
    q[20:40, 4] += [6.0, 0.0]  # edge 4-5 (and 1-5) past r_c = 5 for two seconds, then back
    out = study.classify(t, q, pentagon)
    assert out.outcome == "lost_connectivity" and out.t_event == pytest.approx(2.0) and out.event_on_edge


def test_runs_that_do_not_settle_are_not_converged(pentagon):
    q_star = np.asarray(pentagon.formation.q_star)
    # every edge 20 % long at the end
    assert study.classify(*still(1.2 * q_star), pentagon).outcome == "not_converged"
    # edge errors small, but the shape jumps between q* and the flipped pentagon in the window
    t, q = still(q_star)
    q[-3:] = flipped_pentagon(pentagon)
    assert study.classify(t, q, pentagon).outcome == "not_converged"
    # a diverged run
    t, q = still(q_star)
    q[-1] = np.nan
    out = study.classify(t, q, pentagon)
    assert out.outcome == "not_converged" and out.diverged


def test_a_refused_start_is_inadmissible_for_ppc_only(pentagon):
    q0 = np.array(pentagon.formation.q_star)
    q0[4] += [6.0, 0.0]  # edges 1-5 and 4-5 start past r_c
    for law, outcome in (("ppc", "inadmissible"), ("conventional", "lost_connectivity"),
                         ("robust_conventional", "lost_connectivity")):
        sc = dataclasses.replace(pentagon.with_overrides(law=law), q0=q0)
        out = study.refused_start(sc)
        assert out.outcome == outcome and not out.simulated and out.t_event == 0.0
    assert study.refused_start(pentagon) is None


def test_draws_are_seeded_by_formation_scale_and_index_only(pentagon):
    seeds = {study.draw_seed(1, "abc", s, d) for s in ("0.1", "box") for d in range(50)}
    assert len(seeds) == 100 and all(0 <= x < 2**63 for x in seeds)
    assert study.draw_seed(1, "abc", "0.1", 3) == study.draw_seed(1, "abc", "0.1", 3)
    for scale in ("0.1", "0.6", "box"):
        q0 = study.draw_initial(pentagon, scale, 7)
        assert np.array_equal(q0, study.draw_initial(pentagon, scale, 7))
        iu = np.triu_indices(5, 1)
        assert pairwise_distances(q0)[iu].min() > 0.4  # no two robots overlap
    rows = [study.RowSpec("p", "d", "0.3", 2, 9, law, ds, "sampled", 100.0, 1.0, 0.12, mu_bar, mu_bar)
            for law in study.STUDY_LAWS for ds in (0.0, 1.0) for mu_bar in (0.3, 0.03)]
    assert len({r.seed for r in rows}) == 1
    with pytest.raises(ValueError):
        study.parse_scale("-1")
    # around the scenario's own start (the paper's q(0)): start+0 is that start
    assert np.array_equal(study.draw_initial(pentagon, "start+0", 7), pentagon.q0)
    near = study.draw_initial(pentagon, "start+0.02", 7)
    assert 0 < np.max(np.abs(near - pentagon.q0)) < 0.2 * study.mean_edge_length(pentagon.formation)
    assert study.parse_scale("start+0.05") == 0.05 and study.around_start("start+0.05")
    with pytest.raises(ValueError):
        study.parse_scale("start+x")


def test_wilson_interval():
    assert study.wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert study.wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert study.wilson_interval(200, 200)[1] == 1.0


def small_plan(draws=10):
    return Plan(configs=(load_config(str(CONFIG / "pentagon.yaml")),), scales=("0.3", "box"),
                draws=tuple(range(draws)), laws=("ppc", "robust_conventional"), disturbance_scales=None,
                master_seed=5, method="sampled", rate_hz=100.0, duration=1.0)


def sorted_rows(path):
    return sorted((tuple(r.values()) for r in read_results(path)))


@pytest.fixture(scope="module")
def one_worker():
    client = open_client(1, None)
    yield client
    client.cluster.close()
    client.close()


def test_a_small_study_gives_identical_rows_on_one_and_two_workers_resumes_and_reruns(tmp_path, one_worker):
    plan = small_plan()  # 20 draws (10 per scale) x 2 laws x 2 disturbance scales
    one, two = tmp_path / "one", tmp_path / "two"
    assert len(one_worker.scheduler_info()["workers"]) == 1
    s1 = run_study(plan, one, progress=False, client=one_worker)
    # a 2-worker LocalCluster, reached by its address as with --scheduler
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address="127.0.0.1:0") as cl:
        s2 = run_study(plan, two, scheduler=cl.scheduler_address, progress=False)
    assert s1["rows_run"] == s2["rows_run"] == 80
    assert sorted_rows(one / RESULTS) == sorted_rows(two / RESULTS)
    assert run_study(plan, tmp_path / "here", workers=0, progress=False)["rows_run"] == 80  # no Dask
    assert sorted_rows(tmp_path / "here" / RESULTS) == sorted_rows(two / RESULTS)
    rows = read_results(one / RESULTS)
    assert {r["outcome"] for r in rows} <= set(study.OUTCOMES)
    assert len({row_key(r) for r in rows}) == 80

    # resumable: drop 5 rows and tear the last line; a restart runs exactly the missing rows
    lines = (one / RESULTS).read_text().splitlines(keepends=True)
    (one / RESULTS).write_text("".join(lines[:-5]) + lines[-5][:17])
    s3 = run_study(plan, one, progress=False, client=one_worker)
    assert s3["rows_run"] == 5 and s3["rows_skipped"] == 75
    assert sorted_rows(one / RESULTS) == sorted_rows(two / RESULTS)

    # re-running any row from its seed and parameters reproduces it, class and figures
    base = plan.configs[0].scenario
    amb = realizations(load_records(one)[plan.configs[0].digest])
    for r in rows[::7]:
        again = study.run_row(base, spec_of(r), amb)
        assert again["outcome"] == r["outcome"]
        assert all(str(again[c]) == r[c] for c in COLUMNS)

    # the report: every class has a line in the examples table, a PNG is written
    md, png = tmp_path / "report.md", tmp_path / "plot.png"
    text = report(two, md, png, "scripts/monte_carlo_report.py two")
    assert png.stat().st_size > 10_000 and md.read_text() == text
    assert "## Findings (computed)" in text and "80 rows" in text
    for o in study.OUTCOMES:
        assert f"| {o} |" in text

    def wrong(scale):  # ppc's wrong shapes without disturbance at a scale, from the rows
        return sum(r["outcome"] == "wrong_shape" and r["law"] == "ppc" and r["scale"] == scale
                   and r["disturbance_scale"] == "0.0" for r in rows)

    assert f"| ppc | none | {rate_cell(wrong('0.3'), 10)}, n = 10 | {rate_cell(wrong('box'), 10)}, n = 10 |" in text


COMMITTED = ROOT / "docs" / "monte_carlo"


def test_the_committed_reports_examples_reproduce_their_class(monkeypatch):
    """Each example of docs/monte_carlo.md (one per class, each law's deepest Ω_F wrong shape), and a
    row of the paper's-start draws and of the μ sweep, re-run from its seed with today's code, gets its
    class and its start columns."""
    from ppc_formation_ros.study.remark import omega_examples

    monkeypatch.chdir(ROOT)  # the rows name their configs relative to the repository root
    st = Study(COMMITTED)
    examples = example_rows(st)
    assert {"right_shape", "wrong_shape", "collision"} <= set(examples)
    omega = omega_examples(st, ["pentagon"])
    assert ("ppc", "pentagon") in omega
    chosen = list(examples.values()) + list(omega.values()) + [st.paper_start[-1], st.sweep[-1]]
    bases = {}
    records = load_records(COMMITTED)
    for r in chosen:
        if r["formation"] not in bases:
            bases[r["formation"]] = load_config(r["formation"])
        assert bases[r["formation"]].digest == r["digest"], f"{r['formation']} changed since the study"
        again = study.run_row(bases[r["formation"]].scenario, spec_of(r), realizations(records[r["digest"]]))
        assert again["outcome"] == r["outcome"]
        assert all(str(again[c]) == str(r[c]) for c in study.START_FIELDS)


def test_the_report_of_a_missing_study_exits_2(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "monte_carlo_report.py"), str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "results.csv" in r.stderr


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "monte_carlo.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def run_here(capsys, *args):
    """The script's main in this process (no interpreter start): (exit code, stdout, stderr)."""
    argv = sys.argv
    sys.argv = ["monte_carlo.py", *map(str, args)]
    try:
        runpy.run_path(str(ROOT / "scripts" / "monte_carlo.py"), run_name="__main__")
        code = 0
    except SystemExit as exc:
        code = exc.code
    finally:
        sys.argv = argv
    out = capsys.readouterr()
    return code, out.out, out.err


def test_rerun_command_prints_the_class(tmp_path):
    r = run(CONFIG / "pentagon.yaml", "--draw", 3, "--seed", 5, "--scales", "0.3", "--laws", "ppc",
            "--disturbance-scales", 0, "--duration", 1, "--workers", 0, "--out", tmp_path, "--no-progress")
    assert r.returncode == 0, r.stderr
    row, = read_results(tmp_path / RESULTS)
    assert r.stdout.strip() == (f"pentagon scale 0.3 draw 3 ppc disturbance x0 mu 0.12 mu_bar 0.3: {row['outcome']}, "
                                f"in Omega_F {row['in_omega_f']} (formation digest {row['digest']})")
    assert row["draw_seed"] == str(study.draw_seed(5, row["digest"], "0.3", 3))


@pytest.mark.parametrize("args, field", [
    (["nope.yaml", "--draws", 2, "--seed", 1], "nope.yaml"),
    (["generated:8:x:1", "--draws", 2, "--seed", 1], "generated:8:x:1"),
    (["generated:8:4:1", "--draws", 2, "--seed", 1], "--dimension"),
    (["PENTAGON", "--draws", 0, "--seed", 1], "--draws"),
    (["PENTAGON", "--draws", 2, "--seed", -3], "--seed"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--scales", "big"], "--scales"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--laws", "pid"], "--laws"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--workers", -1], "--workers"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--rate", 0], "simulation.rate_hz"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--disturbance-scales", -1], "--disturbance-scales"),
    (["PENTAGON", "--draws", 2, "--draw", 1, "--seed", 1], "--draw"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--scheduler", "tcp://127.0.0.1:9"], "--scheduler"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--scales", "start+x"], "--scales"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--mu-factors", 0], "--mu-factors"),
    (["PENTAGON", "--draws", 2, "--seed", 1, "--mu-bar-factors", 1, 100], "performance.mu_upper"),
])
def test_bad_input_exits_2_with_one_line(args, field, tmp_path, capsys):
    args = [CONFIG / "pentagon.yaml" if a == "PENTAGON" else a for a in args]
    code, _, err = run_here(capsys, *args, "--out", tmp_path / "out")
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and field in lines[0], err
    assert not (tmp_path / "out" / RESULTS).exists()


def test_a_results_file_of_another_layout_is_refused(tmp_path):
    (tmp_path / RESULTS).write_text("a,b\n1,2\n")
    r = run(CONFIG / "pentagon.yaml", "--draws", 1, "--seed", 1, "--out", tmp_path)
    assert r.returncode == 2 and "other columns" in r.stderr
    assert list(csv.reader((tmp_path / RESULTS).open())) == [["a", "b"], ["1", "2"]]


@pytest.mark.parametrize("law", ["ppc", "conventional", "robust_conventional"])
def test_a_law_with_no_runs_for_a_formation_is_never_ranked(law, tmp_path, monkeypatch):
    """A law with no rows for a formation had a NaN rate, and every comparison with NaN is
    false: the report called it lowest or highest "with disjoint 95 % intervals"."""
    from ppc_formation_ros.study.report import LAW_LABEL, Study, findings

    monkeypatch.chdir(ROOT)
    with open(COMMITTED / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    name = "pentagon"
    kept = [r for r in rows if not (r["name"] == name and r["law"] == law)]
    assert len(kept) < len(rows)
    with open(tmp_path / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(kept)
    lines = [f for f in findings(Study(tmp_path)) if f.startswith(f"- **{name}, disturbance")]
    assert lines
    label = LAW_LABEL[law]
    for line in lines:
        assert f"{label} right" not in line and f"{label} lowest" not in line and f"{label} highest" not in line, line


def test_a_law_that_never_settles_is_never_the_safest(tmp_path, monkeypatch):
    """The conventional law under the pentagon's disturbance neither reaches the right shape nor the
    wrong one: the findings say so, and never rank its 0 % wrong shapes lowest."""
    from ppc_formation_ros.study.report import Study, findings

    monkeypatch.chdir(ROOT)
    st = Study(COMMITTED)
    line = next(f for f in findings(st) if f.startswith("- **pentagon, disturbance ×1**"))
    right, n = st.pooled("pentagon", "conventional", 1.0, outcomes=("right_shape",))
    wrong, _ = st.pooled("pentagon", "conventional", 1.0)
    assert right == wrong == 0 < n
    assert "conventional settles in no run (0 right, 0 wrong)" in line
    assert "conventional lowest" not in line.split("wrong among the runs that settled")[-1]


def test_one_formation_file_is_one_formation_however_it_is_spelled(tmp_path, monkeypatch):
    """`./config/x.yaml`, `config/x.yaml` and the absolute path are one file: a study resumed
    with another spelling ran every row again and its report counted each draw twice."""
    monkeypatch.chdir(ROOT)
    spellings = ["config/pentagon.yaml", "./config/pentagon.yaml", str(CONFIG / "pentagon.yaml")]
    assert {load_config(s).spec for s in spellings} == {"config/pentagon.yaml"}
    plan = dataclasses.replace(small_plan(draws=2), configs=(load_config(spellings[1]),), laws=("ppc",),
                               scales=("0.3",))
    assert run_study(plan, tmp_path, workers=0, progress=False)["rows_run"] == 4
    again = dataclasses.replace(plan, configs=(load_config(spellings[2]),))
    s = run_study(again, tmp_path, workers=0, progress=False)
    assert (s["rows_run"], s["rows_skipped"]) == (0, 4) and len(read_results(tmp_path / RESULTS)) == 4


def test_rows_say_where_they_started_and_a_legacy_file_is_extended_not_regenerated(tmp_path):
    plan = dataclasses.replace(small_plan(draws=4), laws=("ppc",), duration=0.5)
    fresh = tmp_path / "fresh"
    assert run_study(plan, fresh, workers=0, progress=False)["rows_run"] == 16
    record, = load_records(fresh).values()
    assert record["count"] == 3 and record["saturated"] and len(record["realizations"]) == 3
    rows = read_results(fresh / RESULTS)
    base = plan.configs[0].scenario
    for r in rows:
        sc = study.scenario_for(base, spec_of(r))
        assert {k: str(v) for k, v in study.start_fields(sc, realizations(record)).items()} == \
            {k: r[k] for k in study.START_FIELDS}
        assert (r["in_omega_f"] == "True") == (float(r["dist_iso"]) < float(r["dist_amb"]))
        assert (r["mu"], r["mu_upper"], r["mu_lower"]) == ("0.12", "0.3", "0.3")
    assert {r["in_omega_f"] for r in rows} == {"True", "False"}  # scale 0.3 and box starts fall on both sides
    # the same rows in the layout without the robustness constants and the start columns
    old = tmp_path / "old"
    old.mkdir()
    with open(old / RESULTS, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=LEGACY_COLUMNS, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    s = run_study(plan, old, workers=0, progress=False)
    assert s["rows_run"] == 0 and "extended the 16 rows" in s["note"]
    assert sorted_rows(old / RESULTS) == sorted_rows(fresh / RESULTS)


def test_omega_f_only_runs_the_draws_in_omega_f_and_the_mu_sweep_keys_its_constants(tmp_path):
    plan = dataclasses.replace(small_plan(draws=6), laws=("ppc",), disturbance_scales=(0.0,), duration=0.5,
                               mu_bar_factors=(1.0, 0.25), mu_factors=(1.0, 0.1), omega_f_only=True)
    s = run_study(plan, tmp_path, workers=0, progress=False)
    rows = read_results(tmp_path / RESULTS)
    assert s["draws_outside_omega"] > 0 and len(rows) == 4 * (12 - s["draws_outside_omega"])
    assert all(r["in_omega_f"] == "True" and r["in_omega_i"] == "True" for r in rows)
    assert {(r["mu"], r["mu_upper"]) for r in rows} == {("0.12", "0.3"), ("0.12", "0.075"), ("0.012", "0.3"),
                                                        ("0.012", "0.075")}
    # the constants reach Algorithm 1: a smaller mu_bar caps the bounds
    r = next(r for r in rows if r["mu_upper"] == "0.075")
    funnel = study.scenario_for(plan.configs[0].scenario, spec_of(r)).initial_funnel()
    assert max(funnel.e_up0.min(), funnel.e_lo0.min()) <= 0.075


def test_the_report_tests_the_remark_the_paper_start_and_the_sweep(tmp_path):
    cfg = load_config(str(CONFIG / "pentagon.yaml"))
    main = Plan(configs=(cfg,), scales=("0.3", "0.6"), draws=tuple(range(8)), laws=("ppc", "robust_conventional"),
                disturbance_scales=(0.0, 1.0), master_seed=3, method="sampled", rate_hz=100.0, duration=3.0)
    run_study(main, tmp_path, workers=0, progress=False)
    run_study(dataclasses.replace(main, scales=("start+0.05",), draws=(0, 1, 2), disturbance_scales=(2.0,)),
              tmp_path, workers=0, progress=False)
    run_study(dataclasses.replace(main, laws=("ppc",), mu_bar_factors=(1.0, 0.5), omega_f_only=True),
              tmp_path, workers=0, progress=False)
    text = report(tmp_path, tmp_path / "r.md", tmp_path / "r.png", "report")
    rows = read_results(tmp_path / RESULTS)
    inside = [r for r in rows if r["law"] == "ppc" and r["mu_upper"] == "0.3" and r["in_omega_f"] == "True"
              and r["in_omega_i"] == "True" and not r["scale"].startswith("start")]
    wrong = sum(r["outcome"] == "wrong_shape" for r in inside)
    verdict = "does not hold" if wrong else "holds"
    assert f"**The Remark {verdict} in these data.** From Ω_F ∩ Ω_I, ppc ends in the wrong shape in {wrong} of {len(inside)} runs" in text
    assert "| pentagon | 5 | 2 | 7 | **3** | 3 |" in text  # Amb(F*) and what the graph implies
    assert "## Around the paper's own start (§6.2)" in text and "| start+0.05 | ppc | 3 |" in text
    half = [r for r in rows if r["mu_upper"] == "0.15" and r["disturbance_scale"] == "1.0"]
    right = sum(r["outcome"] == "right_shape" for r in half)
    assert f"| 0.12 (×1) | 0.15 (×0.5) | ×1 | {len(half)} | {rate_cell(right, len(half))} |" in text
    # the report's rows are split: the sweep and the paper-start rows stay out of the main tables
    assert f"({len(rows)} rows)" in text and "| ppc | none | " in text
