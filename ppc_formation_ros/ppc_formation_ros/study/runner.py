"""The Monte Carlo study on Dask: plan the rows, run them on a cluster, append DIR/results.csv.

The math (draws, one run, the classifier) is in core/study.py. Here:
- **Configs.** A scenario YAML path, or `generated:N:M:SEED`: core/generate.py's scenario
  with its defaults, the file `scripts/make_formation.py --agents N --dimension M --seed SEED`
  writes. Each row records the config and the digest of its YAML text.
- **Tasks.** One Dask task runs one draw (a formation, a scale and a draw index) for every law,
  disturbance scale and robustness setting still to do. The YAML text and the formation's
  Amb(F*) (study/ambiguity.py, DIR/ambiguity.json) are scattered to the workers once, and each
  worker parses the YAML once.
- **Robustness constants.** μ and μ̄ = μ̲ are the scenario's, times each of the plan's factors;
  a row's key records the values. `omega_f_only` runs only the draws in Ω_F ∩ Ω_I.
- **Cluster.** A `dask.distributed.LocalCluster` of `workers` single-threaded processes, or
  an existing scheduler's address (`--scheduler`), whose workers must have this package
  importable.
- **Resumable.** Every finished row is appended to DIR/results.csv at once, and flushed. A
  restart reads the file, drops a torn last line, and skips every row whose key is there.
- **Extended, not regenerated.** A results file of the layout before the robustness constants and
  the start columns gets them (the scenario's μ's; the start recomputed from each row's seed)
  before the study runs.
- **Independent of the workers.** A row depends only on its key (core.study.RowSpec); the file's
  line order is completion order, so compare rows sorted by key.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..core import study
from ..core.errors import ScenarioError
from ..core.scenario import Scenario, read_scenario_text, scenario_from_text
from . import ambiguity

RESULTS = "results.csv"
LOG = "invocations.jsonl"
COLUMNS = study.KEY_FIELDS + study.RESULT_FIELDS
ROBUSTNESS_FIELDS = ("mu", "mu_upper", "mu_lower")
#: the layout before the robustness constants and the start columns (extended in place)
LEGACY_COLUMNS = tuple(c for c in COLUMNS if c not in ROBUSTNESS_FIELDS + study.START_FIELDS)
#: the key fields' types, to read a row's key back from the CSV
_KEY_TYPES = dict(formation=str, digest=str, scale=str, draw=int, master_seed=int, law=str,
                  disturbance_scale=float, method=str, rate_hz=float, duration=float, mu=float,
                  mu_upper=float, mu_lower=float)


@dataclass(frozen=True)
class Config:
    spec: str  # a path relative to the current directory when it is under it (else absolute), or generated:...
    text: str  # the scenario's YAML text
    scenario: Scenario

    @property
    def digest(self) -> str:
        return study.text_digest(self.text)


def canonical_path(spec: str) -> str:
    """One spelling per file: a row's key names its formation's file, so `./config/x.yaml`,
    `config/x.yaml` and its absolute path must be one formation, or a resumed study reruns
    every row and its report counts each draw twice."""
    path = Path(spec).resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


#: a config spec's robot: SPEC+unicycle, or SPEC+unicycle:D (its projection distance, m)
ROBOT_MARK = "+"


def robot_spec(spec: str, model: str | None, projection_distance: float | None) -> str:
    """The config spec of `spec` run on robots of `model` (None: the scenario's own)."""
    if model is None:
        return spec
    return f"{spec}{ROBOT_MARK}{model}" + (f":{projection_distance!r}" if projection_distance is not None else "")


def with_robot(text: str, robot: str) -> str:
    """The scenario YAML text with its `robot:` model (and d) set from a spec's `unicycle[:D]`."""
    model, _, d = robot.partition(":")
    data = yaml.safe_load(text)
    section = dict(data.get("robot") or {}, model=model)
    if d:
        try:
            section["projection_distance"] = float(d)
        except ValueError:
            raise ScenarioError(robot, "expected MODEL or MODEL:D (the projection distance in m)") from None
    data["robot"] = section
    return yaml.safe_dump(data, sort_keys=False)


def load_config(spec: str) -> Config:
    """A YAML path or generated:N:M:SEED, each with an optional +MODEL[:D] (robot_spec); a bad one
    raises ScenarioError (one line)."""
    spec, _, robot = spec.partition(ROBOT_MARK)
    cfg = _load_plain(spec)
    if not robot:
        return cfg
    text = with_robot(cfg.text, robot)
    return Config(f"{cfg.spec}{ROBOT_MARK}{robot}", text, scenario_from_text(text, source=cfg.spec))


def _load_plain(spec: str) -> Config:
    if spec.startswith("generated:"):
        from ..core.generate import generate

        parts = spec.split(":")[1:]
        try:
            n, m, seed = (int(p) for p in parts)
        except ValueError:
            raise ScenarioError(spec, "expected generated:N:M:SEED (agents, dimension, seed)") from None
        if seed < 0:
            raise ScenarioError(spec, "the seed must be >= 0")
        text, _, _ = generate(n, m, seed)
    else:
        spec = canonical_path(spec)
        text = read_scenario_text(spec)
    return Config(spec, text, scenario_from_text(text, source=spec))


_CACHE: dict[str, Scenario] = {}


def base_scenario(spec: str, text: str) -> Scenario:
    """The scenario of a YAML text, parsed once per process."""
    digest = study.text_digest(text)
    if digest not in _CACHE:
        _CACHE[digest] = scenario_from_text(text, source=spec)
    return _CACHE[digest]


def run_rows(spec: str, text: str, amb, rows: list[study.RowSpec]) -> list[dict]:
    """A Dask task: run rows of one formation, whose Amb(F*) is amb (K, n, m)."""
    base = base_scenario(spec, text)
    return [study.run_row(base, r, amb) for r in rows]


def row_key(row: dict) -> tuple:
    """The key of a CSV row (strings) in RowSpec.key() form."""
    return tuple(_KEY_TYPES[f](row[f]) for f in study.KEY_FIELDS)


def spec_of(row: dict) -> study.RowSpec:
    return study.RowSpec(*row_key(row))


def read_results(path: Path) -> list[dict]:
    """The rows of a results file; a torn last line (a killed run) is cut off the file."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        raw = raw[: raw.rfind(b"\n") + 1]
        path.write_bytes(raw)
    reader = csv.DictReader(io.StringIO(raw.decode()))
    if reader.fieldnames is None:
        return []
    if tuple(reader.fieldnames) == LEGACY_COLUMNS:
        raise ScenarioError(str(path), "has the layout without the start columns: any scripts/monte_carlo.py "
                                       "run with this --out extends it")
    if tuple(reader.fieldnames) != COLUMNS:
        raise ScenarioError(str(path), "has other columns than this version writes; use a new --out")
    return list(reader)


def _header(path: Path) -> tuple:
    with open(path, newline="") as fh:
        return tuple(next(csv.reader(fh), ()))


def extend_legacy(out: Path, seed: int, progress: bool = True) -> int:
    """Give a results file of LEGACY_COLUMNS the robustness constants (its scenarios') and the start
    columns (recomputed from each row's seed); returns the rows extended (0 for another layout)."""
    path = Path(out) / RESULTS
    if not path.exists() or _header(path) != LEGACY_COLUMNS:
        return 0
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    configs = {spec: load_config(spec) for spec in dict.fromkeys(r["formation"] for r in rows)}
    for r in rows:
        if configs[r["formation"]].digest != r["digest"]:
            raise ScenarioError(r["formation"], "changed since its rows were made: the starts cannot be recomputed")
    ambs = ambiguity.ensure(list(configs.values()), out, seed, progress)
    starts = {}
    for r in rows:
        perf = configs[r["formation"]].scenario.performance
        r.update(mu=perf.mu, mu_upper=perf.mu_upper, mu_lower=perf.mu_lower)
        spec = spec_of(r)
        draw = (spec.formation, spec.scale, spec.draw, spec.master_seed, spec.mu, spec.mu_upper, spec.mu_lower)
        if draw not in starts:
            base = configs[spec.formation].scenario
            starts[draw] = study.start_fields(study.scenario_for(base, spec), ambs[spec.digest])
        r.update(starts[draw])
    tmp = path.with_suffix(".csv.tmp")
    tmp.write_text(format_row(dict(zip(COLUMNS, COLUMNS))) + "".join(format_row(r) for r in rows))
    tmp.replace(path)
    return len(rows)


def format_row(row: dict) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row[c] for c in COLUMNS])
    return buf.getvalue()


def scaled(value: float, factor: float) -> float:
    """A robustness constant times a factor, to 12 significant digits (0.12 x 0.1 is 0.012)."""
    return float(f"{value * factor:.12g}")


@dataclass(frozen=True)
class Plan:
    configs: tuple[Config, ...]
    scales: tuple[str, ...]
    draws: tuple[int, ...]
    laws: tuple[str, ...]
    disturbance_scales: tuple[float, ...] | None  # None: 0 and each scenario's own scale
    master_seed: int
    method: str
    rate_hz: float
    duration: float
    mu_factors: tuple[float, ...] = (1.0,)  # times the scenario's mu
    mu_bar_factors: tuple[float, ...] = (1.0,)  # times its mu_upper and mu_lower
    omega_f_only: bool = False

    def robustness(self, sc: Scenario) -> list[tuple[float, float, float]]:
        """(mu, mu_upper, mu_lower) of each setting of the plan, for one scenario."""
        p = sc.performance
        return [(scaled(p.mu, fm), scaled(p.mu_upper, fb), scaled(p.mu_lower, fb))
                for fm in self.mu_factors for fb in self.mu_bar_factors]

    def tasks(self):
        """(config, [RowSpec, ...]) per draw, in a fixed order."""
        for c in self.configs:
            dists = self.disturbance_scales
            if dists is None:
                dists = tuple(dict.fromkeys((0.0, float(c.scenario.disturbance_scale))))
            settings = self.robustness(c.scenario)
            for scale in self.scales:
                for draw in self.draws:
                    yield c, [study.RowSpec(c.spec, c.digest, scale, draw, self.master_seed, law, float(ds),
                                            self.method, float(self.rate_hz), float(self.duration), *mus)
                              for mus in settings for law in self.laws for ds in dists]


class Progress:
    """One progress line on stderr: rewritten in place on a terminal, every 10 s otherwise."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.done, self.stream = total, 0, stream
        self.t0 = self.last = time.monotonic()
        self.tty = stream.isatty()

    def update(self, k: int, final: bool = False) -> None:
        self.done += k
        now = time.monotonic()
        if not final and now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        rate = self.done / max(now - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} rows, "
                f"{rate:.1f} rows/s, elapsed {now - self.t0:.0f} s, ETA {eta:.0f} s")
        self.stream.write(("\r" + line + ("\n" if final else "")) if self.tty else line + "\n")
        self.stream.flush()


def open_client(workers: int, scheduler: str | None):
    """A dask.distributed Client: on a new LocalCluster, or on the scheduler at `scheduler`."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="5s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ScenarioError("--scheduler", f"cannot connect to {scheduler}: {exc}") from None
    # loopback only; the scheduler's HTTP server (it always runs) on a free port
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster)


def _in_process(todo, ambs):
    """The same tasks in this process, in plan order (workers = 0: no Dask, for re-runs)."""
    for c, rows in todo:
        yield run_rows(c.spec, c.text, ambs[c.digest], rows)


def _on_dask(client, todo, ambs):
    from dask.distributed import as_completed

    texts = {c.digest: client.scatter(c.text, broadcast=True) for c, _ in todo}
    sets = {d: client.scatter(ambs[d], broadcast=True) for d in texts}
    futures = [client.submit(run_rows, c.spec, texts[c.digest], sets[c.digest], rows, pure=False)
               for c, rows in todo]
    for fut in as_completed(futures):
        yield fut.result()


def in_omega(cfg: Config, amb, spec: study.RowSpec) -> bool:
    """Whether a row's draw starts in Ω_F ∩ Ω_I."""
    f = study.start_fields(study.scenario_for(cfg.scenario, spec), amb)
    return f["in_omega_f"] and f["in_omega_i"]


def pending(plan: Plan, ambs: dict, done: dict, on_row=None) -> tuple[list, int, int]:
    """(todo: [(config, rows not in done)], rows skipped as done, draws outside Ω_F ∩ Ω_I left out)."""
    todo = []
    skipped = outside = 0
    for cfg, rows in plan.tasks():
        if plan.omega_f_only and not in_omega(cfg, ambs[cfg.digest], rows[0]):
            outside += 1
            continue
        for r in rows:
            if r.key() in done:
                skipped += 1
                if on_row:
                    on_row(done[r.key()], True)
        rows = [r for r in rows if r.key() not in done]
        if rows:
            todo.append((cfg, rows))
    return todo, skipped, outside


def _append(path: Path, results, summary: dict, bar, on_row) -> None:
    """Append each task's rows to path as they come, flushed to disk."""
    new_file = not path.exists() or path.stat().st_size == 0
    with open(path, "a", newline="") as fh:
        if new_file:
            fh.write(format_row(dict(zip(COLUMNS, COLUMNS))))
        for rows in results:
            fh.write("".join(format_row(r) for r in rows))
            fh.flush()
            os.fsync(fh.fileno())
            summary["rows_run"] += len(rows)
            if bar:
                bar.update(len(rows))
            if on_row:
                for r in rows:
                    on_row(r, False)
    if bar:
        bar.update(0, final=True)


def _execute(todo, ambs, path, summary, workers, scheduler, progress, on_row, client) -> None:
    """Run the pending tasks on Dask (a client of our own, or the one given) or in this process."""
    own = client is None and (workers > 0 or scheduler)
    if own:
        client = open_client(workers, scheduler)
    bar = Progress(sum(len(r) for _, r in todo)) if progress else None
    try:
        results = _on_dask(client, todo, ambs) if client is not None else _in_process(todo, ambs)
        _append(path, results, summary, bar, on_row)
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()


def run_study(plan: Plan, out: Path, workers: int = 2, scheduler: str | None = None,
              progress: bool = True, on_row=None, client=None) -> dict:
    """Run every row of the plan not yet in out/results.csv; returns a summary of this invocation.

    workers = 0 runs in this process without Dask. `client`: an open dask Client to use (and
    leave open) instead of a new cluster."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    t_extend = time.monotonic()
    extended = extend_legacy(out, plan.master_seed, progress)
    t_extend = time.monotonic() - t_extend
    ambs = ambiguity.ensure(plan.configs, out, plan.master_seed, progress)
    todo, skipped, outside = pending(plan, ambs, {row_key(r): r for r in read_results(path)}, on_row)
    t0 = time.monotonic()
    summary = dict(argv=sys.argv, rows_run=0, rows_skipped=skipped, wall_time_s=0.0,
                   workers=(None if scheduler else workers), scheduler=scheduler)
    if plan.omega_f_only:
        summary["draws_outside_omega"] = outside
    if extended:
        summary["note"] = f"first extended the {extended} rows there with the start columns in {t_extend:.0f} s"
    if todo:
        _execute(todo, ambs, path, summary, workers, scheduler, progress, on_row, client)
    summary["wall_time_s"] = round(time.monotonic() - t0, 3)
    if summary["rows_run"] or extended:
        with open(out / LOG, "a") as fh:
            fh.write(json.dumps(summary) + "\n")
    return summary
