"""The Monte Carlo study on Dask: plan the rows, run them on a cluster, append DIR/results.csv.

The math (draws, one run, the classifier) is in core/study.py. Here:
- **Configs.** A scenario YAML path, or `generated:N:M:SEED`: core/generate.py's scenario
  with its defaults, the file `scripts/make_formation.py --agents N --dimension M --seed SEED`
  writes. Each row records the config and the digest of its YAML text.
- **Tasks.** One Dask task runs one draw (a formation, a scale and a draw index) for every law
  and disturbance scale still to do. The YAML text is scattered to the workers once, and each
  worker parses it once.
- **Cluster.** A `dask.distributed.LocalCluster` of `workers` single-threaded processes, or
  an existing scheduler's address (`--scheduler`), whose workers must have this package
  importable.
- **Resumable.** Every finished row is appended to DIR/results.csv at once, and flushed. A
  restart reads the file, drops a torn last line, and skips every row whose key is there.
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

from ..core import study
from ..core.errors import ScenarioError
from ..core.scenario import Scenario, read_scenario_text, scenario_from_text

RESULTS = "results.csv"
LOG = "invocations.jsonl"
COLUMNS = study.KEY_FIELDS + study.RESULT_FIELDS
#: the key fields' types, to read a row's key back from the CSV
_KEY_TYPES = dict(formation=str, digest=str, scale=str, draw=int, master_seed=int, law=str,
                  disturbance_scale=float, method=str, rate_hz=float, duration=float)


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


def load_config(spec: str) -> Config:
    """A YAML path or generated:N:M:SEED; a bad one raises ScenarioError (one line)."""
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


def run_rows(spec: str, text: str, rows: list[study.RowSpec]) -> list[dict]:
    """A Dask task: run rows of one formation (parsed once per worker process)."""
    digest = study.text_digest(text)
    if digest not in _CACHE:
        _CACHE[digest] = scenario_from_text(text, source=spec)
    return [study.run_row(_CACHE[digest], r) for r in rows]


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
    if tuple(reader.fieldnames) != COLUMNS:
        raise ScenarioError(str(path), "has other columns than this version writes; use a new --out")
    return list(reader)


def format_row(row: dict) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row[c] for c in COLUMNS])
    return buf.getvalue()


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

    def tasks(self):
        """(config, [RowSpec, ...]) per draw, in a fixed order."""
        for c in self.configs:
            dists = self.disturbance_scales
            if dists is None:
                dists = tuple(dict.fromkeys((0.0, float(c.scenario.disturbance_scale))))
            for scale in self.scales:
                for draw in self.draws:
                    yield c, [study.RowSpec(c.spec, c.digest, scale, draw, self.master_seed, law, float(ds),
                                            self.method, float(self.rate_hz), float(self.duration))
                              for law in self.laws for ds in dists]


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


def _in_process(todo):
    """The same tasks in this process, in plan order (workers = 0: no Dask, for re-runs)."""
    for c, rows in todo:
        yield run_rows(c.spec, c.text, rows)


def _on_dask(client, todo):
    from dask.distributed import as_completed

    texts = {c.digest: client.scatter(c.text, broadcast=True) for c, _ in todo}
    futures = [client.submit(run_rows, c.spec, texts[c.digest], rows, pure=False) for c, rows in todo]
    for fut in as_completed(futures):
        yield fut.result()


def run_study(plan: Plan, out: Path, workers: int = 2, scheduler: str | None = None,
              progress: bool = True, on_row=None, client=None) -> dict:
    """Run every row of the plan not yet in out/results.csv; returns a summary of this invocation.

    workers = 0 runs in this process without Dask. `client`: an open dask Client to use (and
    leave open) instead of a new cluster."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    done = {row_key(r): r for r in read_results(path)}
    todo = []
    skipped = 0
    for cfg, rows in plan.tasks():
        for r in rows:
            if r.key() in done:
                skipped += 1
                if on_row:
                    on_row(done[r.key()], True)
        rows = [r for r in rows if r.key() not in done]
        if rows:
            todo.append((cfg, rows))
    total = sum(len(r) for _, r in todo)
    t0 = time.monotonic()
    summary = dict(argv=sys.argv, rows_run=0, rows_skipped=skipped, wall_time_s=0.0,
                   workers=(None if scheduler else workers), scheduler=scheduler)
    if total:
        new_file = not path.exists() or path.stat().st_size == 0
        own = client is None and (workers > 0 or scheduler)
        if own:
            client = open_client(workers, scheduler)
        bar = Progress(total) if progress else None
        try:
            results = _on_dask(client, todo) if client is not None else _in_process(todo)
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
        finally:
            if own:
                cluster = getattr(client, "cluster", None)
                client.close()
                if cluster is not None:
                    cluster.close()
    summary["wall_time_s"] = round(time.monotonic() - t0, 3)
    if summary["rows_run"]:
        with open(out / LOG, "a") as fh:
            fh.write(json.dumps(summary) + "\n")
    return summary
