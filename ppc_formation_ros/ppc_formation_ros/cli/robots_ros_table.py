"""The ROS tables of docs/robots.md "Through ROS" (scripts/robots_ros_table.py): PPC and the two
conventional laws at disturbance x1, x2, x4 on the unicycle pentagon (kinematic) and on MuJoCo's
holonomic and differential-drive pentagons, each run through the ROS system in lockstep (with
its largest difference from the offline `sampled` method) and in real time, and PPC on the lab
interface. Each cell is one run of the launcher; its result is kept in a cache file, so that the
tables can be made a part at a time (`--only`, `--modes`); each table whose cells are all known
replaces the block between its markers in the page."""
from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..core.scenario import load_scenario
from ..launcher import run_formation
from ..plants import make_plant
from . import common as cli
from .robots_table import LAWS, ROOT, SCALES, replace_block

TABLES = {"ros_unicycle": "pentagon_unicycle.yaml", "ros_holonomic": "pentagon_mujoco.yaml",
          "ros_drive": "pentagon_unicycle_mujoco.yaml"}
MODES = ("lockstep", "realtime", "lab")
REALTIME_HZ = 500.0  # what this 2-core machine sustains unrecorded (docs/performance.md)


class Cell(NamedTuple):
    table: str
    law: str
    scale: float
    mode: str  # lockstep, realtime, or lab (the lab interface, lockstep)

    @property
    def key(self) -> str:
        return f"{self.table}/{self.law}/x{self.scale:g}/{self.mode}"


def cells(tables, modes) -> list[Cell]:
    """The runs of the tables asked for; the lab interface's rows are PPC's only."""
    return [Cell(t, law, scale, mode) for t in tables for mode in modes for law in LAWS for scale in SCALES
            if mode != "lab" or law == "ppc"]


def measure(cell: Cell, duration: float | None, rate: float, out: Path) -> dict:
    """One run of the launcher (no bag, no plots): its summary's figures, and in lockstep its
    largest difference from the offline `sampled` method."""
    from ..core.simulate import FunnelExit, simulate

    sc = load_scenario(ROOT / "config" / TABLES[cell.table]).with_overrides(
        law=cell.law, disturbance_scale=cell.scale, duration=duration,
        rate_hz=rate if cell.mode == "realtime" else None)
    mode = "realtime" if cell.mode == "realtime" else "lockstep"
    run_dir = out / cell.key.replace("/", "_")
    res = run_formation(sc, mode, run_dir, plots=False, record=False,
                        interface="lab" if cell.mode == "lab" else "ours", report=lambda m: None)
    s = res.summary or {}
    got = dict(exit_code=res.exit_code, final_shape_error=s.get("final_shape_error"),
               min_funnel_margin=s.get("min_funnel_margin"), loop_lost_at=s.get("loop_lost_at"),
               latency_p99_ms=s.get("latency_p99_ms"), rate_hz=sc.rate_hz)
    if mode == "lockstep" and s:
        z = np.load(run_dir / "trajectory.npz")
        try:  # as far as the ROS run went (a run that left its domain stopped there)
            short = sc.with_overrides(duration=float(z["t"][-1]))
            got["offline_diff"] = float(np.max(np.abs(z["q"] - simulate(short, make_plant(short)).q)))
        except FunnelExit:
            got["offline_diff"] = None
    return got


def text(got: dict) -> str:
    if got["final_shape_error"] is None:  # no run: the warm-up refused the rate (exit 2), or a failure
        return "warm-up refused the rate (exit 2)" if got["exit_code"] == 2 else f"exit {got['exit_code']}"
    out = f"{got['final_shape_error']:.4f} / {got['min_funnel_margin']:+.3g}"
    if got["loop_lost_at"] is not None:
        out += f" (lost at {got['loop_lost_at']:.3g} s, exit {got['exit_code']})"
    return out


def table(name: str, cache: dict) -> list[str] | None:
    """The table's lines, or None while a cell of it is unknown."""
    lines = ["| law, run | x1 | x2 | x4 | |", "|---|---|---|---|---|"]
    for mode in MODES:
        for law in LAWS if mode != "lab" else ("ppc",):
            got = [cache.get(Cell(name, law, scale, mode).key) for scale in SCALES]
            if any(g is None for g in got):
                return None
            if mode == "realtime":
                label = f"{law}, real time {got[0]['rate_hz']:g} Hz"
                p99 = [g["latency_p99_ms"] for g in got if g["latency_p99_ms"] is not None]
                last = f"latency p99 {max(p99):.3g} ms" if p99 else ""
            else:
                label = f"{law}, lockstep" + (", lab interface" if mode == "lab" else "")
                diffs = [g.get("offline_diff") for g in got]
                last = (f"max \\|ROS − offline\\| {max(diffs):.1e}" if all(d is not None for d in diffs)
                        else "offline diverged")
            lines.append(f"| {label} | " + " | ".join(text(g) for g in got) + f" | {last} |")
    return lines


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--only", choices=tuple(TABLES), action="append", help="run only this table's cells (repeatable)")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES), help="run only these rows' cells")
    p.add_argument("--duration", type=cli.positive, help="simulated seconds (default: the scenarios' 20 s)")
    p.add_argument("--rate", type=cli.positive, default=REALTIME_HZ, help="the real-time rows' rate (default %(default)g)")
    p.add_argument("--cache", default="runs/robots_ros/cache.json", help="the cells' results (default: %(default)s)")
    p.add_argument("--again", action="store_true", help="run cells already in the cache again")
    p.add_argument("--page", default=str(ROOT / "docs" / "robots.md"))
    args = p.parse_args(argv)
    cache_path = Path(args.cache)
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    for cell in cells(args.only or TABLES, args.modes):
        if cell.key in cache and not args.again:
            continue
        cache[cell.key] = got = measure(cell, args.duration, args.rate, cache_path.parent)
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        cache_path.write_text(json.dumps(cache, indent=1))
        print(f"{cell.key}: {text(got)}", flush=True)
    page = Path(args.page).read_text()
    for name in TABLES:
        lines = table(name, cache)
        if lines is not None:
            page = replace_block(page, name, lines)
    Path(args.page).write_text(page)
    print(f"wrote {args.page}")
    return cli.EXIT_OK
