"""The measured tables of docs/robots.md (scripts/robots_table.py): PPC and the two conventional
laws at disturbance x1, x2, x4, offline `sampled` at 1 kHz, on the unicycle pentagon
(kinematic) and on MuJoCo's holonomic and differential-drive pentagons, and the MuJoCo rows that
change one gain or limit. Each table replaces the block between its markers in the page."""
from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path
from typing import NamedTuple

from ..core.metrics import summarize
from ..core.scenario import load_scenario
from ..core.simulate import FunnelExit, simulate
from ..plants import make_plant
from . import common as cli

ROOT = Path(__file__).resolve().parents[3]
SCALES = (1.0, 2.0, 4.0)
LAWS = ("ppc", "conventional", "robust_conventional")


class Row(NamedTuple):
    label: str
    config: str
    law: str
    overrides: dict = {}  # Scenario.with_overrides
    robot: dict = {}  # fields of the Robot
    mujoco: dict = {}  # fields of the MujocoSpec


def _rows() -> dict[str, list[Row]]:
    tables = {"unicycle": [], "holonomic": [], "drive": []}
    for law in LAWS:
        tables["unicycle"] += [Row(f"{law}, points", "pentagon_unicycle.yaml", law, dict(robot_model="single_integrator")),
                               Row(f"{law}, unicycles", "pentagon_unicycle.yaml", law)]
        tables["holonomic"].append(Row(law, "pentagon_mujoco.yaml", law))
        tables["drive"].append(Row(law, "pentagon_unicycle_mujoco.yaml", law))
    tables["unicycle"] += [Row("ppc, unicycles, gritsbot limits", "pentagon_unicycle.yaml", "ppc",
                               robot=dict(wheel_radius=0.016, axle_length=0.11, max_wheel_speed=12.5)),
                           Row("ppc, unicycles, turtlebot3_burger limits", "pentagon_unicycle.yaml", "ppc",
                               robot=dict(max_linear_speed=0.22, max_angular_speed=2.84))]
    for params in (dict(gain=20.0), dict(gain=5.0), dict(force_limit=100.0), dict(force_limit=30.0)):
        tables["holonomic"].append(Row(f"ppc, {_params(params)}", "pentagon_mujoco.yaml", "ppc", mujoco=params))
    for params in (dict(disturbance_gain=None), dict(disturbance_gain=20.0), dict(torque_limit=0.1),
                   dict(wheel_gain=0.01), dict(friction=0.2), dict(wheel_armature=0.0003), dict(timestep=0.0002)):
        tables["drive"].append(Row(f"ppc, {_params(params)}", "pentagon_unicycle_mujoco.yaml", "ppc", mujoco=params))
    return tables


def _params(params: dict) -> str:
    return ", ".join(f"{k} {'default' if v is None else f'{v:g}'}" for k, v in params.items())


def scenario(row: Row, scale: float, duration: float | None):
    sc = load_scenario(ROOT / "config" / row.config).with_overrides(law=row.law, disturbance_scale=scale,
                                                                     duration=duration, **row.overrides)
    return dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, **row.robot),
                               mujoco=dataclasses.replace(sc.mujoco, **row.mujoco))


def cell(row: Row, scale: float, duration: float | None) -> tuple[str, float, int]:
    """"shape error / min margin" (and the saturated steps' share), or how it failed; the run's
    wall time and physics steps (MuJoCo)."""
    sc = scenario(row, scale, duration)
    plant = make_plant(sc)
    start = time.perf_counter()
    try:
        s = summarize(simulate(sc, plant))
    except FunnelExit as exc:
        when = re.search(r"t = ([0-9.e+-]+) s|in \[([0-9.e+-]+),", str(exc))
        at = next(g for g in when.groups() if g) if when else "?"
        return f"diverged at {float(at):.3g} s", time.perf_counter() - start, 0
    text = f"{s['final_shape_error']:.4f} / {s['min_funnel_margin']:+.3g}"
    if sc.robot.limited:
        text += f" ({sum(s['saturated_steps']) / (sc.n * sc.steps):.0%} saturated)"
    physics = sc.steps * round(sc.dt / sc.mujoco.timestep) if sc.plant == "mujoco" else 0
    return text, s["wall_time_s"], physics


def table(rows: list[Row], duration: float | None) -> tuple[list[str], float, int]:
    lines = ["| law, model | x1 | x2 | x4 |", "|---|---|---|---|"]
    wall, physics = 0.0, 0
    for row in rows:
        cells = []
        for scale in SCALES:
            text, w, p = cell(row, scale, duration)
            cells.append(text)
            wall, physics = (wall + w, physics + p) if p else (wall, physics)
        lines.append(f"| {row.label} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines, wall, physics


def replace_block(page: str, name: str, lines: list[str]) -> str:
    """The page with the block between `<!-- table:NAME -->` and `<!-- /table:NAME -->` replaced."""
    start, end = f"<!-- table:{name} -->", f"<!-- /table:{name} -->"
    if start not in page or end not in page:
        raise SystemExit(f"error: {name}: the page has no {start} ... {end} block")
    head, rest = page.split(start, 1)
    return head + start + "\n" + "\n".join(lines) + "\n" + end + rest.split(end, 1)[1]


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--only", choices=("unicycle", "holonomic", "drive"), action="append",
                   help="regenerate only this table (repeatable; default: all)")
    p.add_argument("--duration", type=cli.positive, help="simulated seconds (default: the scenarios' 20 s)")
    p.add_argument("--page", default=str(ROOT / "docs" / "robots.md"))
    args = p.parse_args(argv)
    page = Path(args.page).read_text()
    for name, rows in _rows().items():
        if args.only and name not in args.only:
            continue
        lines, wall, physics = table(rows, args.duration)
        if physics:
            lines.append(f"\nMuJoCo: {physics / wall:,.0f} physics steps/s over these runs (law included).")
        page = replace_block(page, name, lines)
        Path(args.page).write_text(page)
    print(f"wrote {args.page}")
    return cli.EXIT_OK
