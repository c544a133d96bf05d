"""Amb(F*) of each formation of a study, found once and kept beside its results in DIR/ambiguity.json.

The file maps each formation's YAML digest to how its realizations were found (core/ambiguity.py:
seed, starts, coverage, wall time) and to the realizations themselves, so that every row's
dist_amb is computed from the same set, and the report can say how it was made.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core import ambiguity as amb
from ..core.formation import pairwise_distances

AMBIGUITY = "ambiguity.json"


def load_records(out: Path) -> dict:
    """{digest: record} of DIR/ambiguity.json ({} if there is none)."""
    path = Path(out) / AMBIGUITY
    return json.loads(path.read_text()) if path.exists() else {}


def realizations(record: dict) -> np.ndarray:
    """The (K, n, m) array of a record's realizations."""
    n, m = record["n_agents"], record["dimension"]
    return np.array([r["q"] for r in record["realizations"]], dtype=float).reshape(-1, n, m)


def make_record(cfg, found: amb.Realizations, wall_s: float) -> dict:
    """The JSON record of one formation's search."""
    sc = cfg.scenario
    f = sc.formation
    length = float(np.mean(f.d))
    iu = np.triu_indices(f.n, 1)
    contact = (sc.r_s[:, None] + sc.r_s[None, :])[iu]
    reals = []
    for q, hits in zip(found.realizations, found.hits):
        gaps = pairwise_distances(q)[iu]
        reals.append(dict(q=q.tolist(), hits=int(hits), dist_iso=amb.procrustes_distance(q, f.q_star) / length,
                          infinitesimally_rigid=amb.is_rigid(q, f), min_pair_distance=float(gaps.min()) / length,
                          bodies_overlap=bool(np.any(gaps <= contact))))
    return dict(formation=cfg.spec, name=sc.name, digest=cfg.digest, n_agents=f.n, dimension=f.m, edges=f.l,
                count=found.count, seed=found.seed, starts=found.starts, converged=found.converged,
                last_new_at=found.last_new_at, saturated=found.saturated, unseen_share=found.unseen_share,
                iso_hits=found.iso_hits, batch=amb.BATCH, min_starts=amb.MIN_STARTS, solved_tol=amb.SOLVED_TOL,
                same_tol=amb.SAME_TOL, wall_time_s=round(wall_s, 3), realizations=reals)


def search(cfg, seed: int, progress: bool = True) -> dict:
    """Run the search for one formation (with a progress line on stderr) and return its record."""
    t0 = time.monotonic()

    def say(starts, classes):
        if progress and starts % (16 * amb.BATCH) == 0:
            print(f"Amb({cfg.spec}): {starts} starts, {classes - 1} ambiguous realizations so far",
                  file=sys.stderr, flush=True)

    found = amb.find_realizations(cfg.scenario.formation, seed, progress=say)
    return make_record(cfg, found, time.monotonic() - t0)


def ensure(configs, out: Path, seed: int, progress: bool = True) -> dict:
    """{digest: (K, n, m) Amb(F*)} for the configs: from DIR/ambiguity.json, searched (and saved) where missing."""
    out = Path(out)
    records = load_records(out)
    missing = [c for c in configs if c.digest not in records]
    for c in missing:
        records[c.digest] = search(c, seed, progress)
    if missing:
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / (AMBIGUITY + ".tmp")
        tmp.write_text(json.dumps(records, indent=1) + "\n")
        tmp.replace(out / AMBIGUITY)
    return {c.digest: realizations(records[c.digest]) for c in configs}
