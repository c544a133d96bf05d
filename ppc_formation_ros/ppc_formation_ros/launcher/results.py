"""A run's results: its summary and trajectory from the world's ground truth, and the lines
the launcher says about them."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.run_output import write_run
from ..bag.info import lost_line
from ..core.feasibility import analyze
from ..core.scenario import Scenario
from ..core.simulate import make_trajectory
from .processes import tail

STUCK_SHOWN = 3  # a world that timed out waiting for agents: the log tails of at most this many
#: the feasibility report printed before a run shows at most this many edges (every edge that is
#: not feasible always); DIR/feasibility.txt has them all
REPORT_EDGES = 12


@dataclass
class RunResult:
    exit_code: int
    summary: dict | None = None
    messages: list[str] = field(default_factory=list)


def feasibility_report(sc: Scenario, mode: str, out: Path) -> list[str]:
    """The lines printed before a run: the feasibility report, its table cut to REPORT_EDGES
    rows (never an edge that is not feasible). The whole report goes to DIR/feasibility.txt."""
    report = analyze(sc, mode=mode)
    whole, lines = report.lines(), report.lines(max_edges=REPORT_EDGES)
    path = out / "feasibility.txt"
    path.write_text("\n".join(whole) + "\n")
    if len(lines) < len(whole):
        lines[-1] += f": every edge in {path}"
    return lines


def report_summary(s: dict, sc: Scenario, say) -> None:
    """The lines a finished run adds about its faults."""
    if not s["complete"]:
        say(f"the run stopped at t = {s['duration_s']:g} s of {sc.duration:g} s: wrote the summary and "
            f"trajectory of the {s['steps']} steps done")
    if s["funnel_exit_events"]:
        say(f"funnel: {s['funnel_exit_events']} exit events; {s['funnel_violation_samples']} of {s['steps'] + 1} "
            f"samples had an edge outside its bounds (min margin {s['min_funnel_margin']:.3g}); the agents "
            f"reported each exit on /diagnostics and in their logs")
    if s["dropped_messages"]:
        say(f"dropped invalid messages: {s['dropped_messages']} (reported on /diagnostics and in the logs)")
    if any(s.get("unanswered_steps", ())):
        say(f"steps no command answered (a late agent answered a newer measurement), per agent: "
            f"{s['unanswered_steps']}")
    if any(s.get("late_commands", ())):
        say(f"commands that came more than one period after their measurement (the robot moved on an "
            f"older one meanwhile), per agent: {s['late_commands']}")
    if any(s["stale_command_steps"]):
        say(f"steps with a stale or absent command (velocity zero), per agent: {s['stale_command_steps']}")


def bag_lacks(s: dict) -> str | None:
    """The line that fails a run whose bag lacks messages, from the recorder's own count
    (summary.json's `bag_lost_messages`), however the recorder ended: one stopped by a signal
    (its 60 s to finish past, or a Ctrl-C) writes its count but exits 0."""
    lost = s.get("bag_lost_messages") or {}
    return lost_line(lost) if lost else None


def collect_stats(*logs: Path, key: str = "dropped_messages") -> dict:
    """The nodes' counts under `key` (logs/stats/*.json, written at shutdown), added up per name:
    the drops per reason, or the recorder's lost messages per topic (`bag_lost_messages`)."""
    total: dict[str, int] = {}
    for stats in _stats_files(*logs):
        for name, count in stats.get(key, {}).items():
            total[name] = total.get(name, 0) + int(count)
    return total


def write_live_run(sc: Scenario, world_npz: Path, out: Path, plots: bool, restarts=None, more_logs=(),
                   extra_summary: dict | None = None) -> dict:
    """summary.json and trajectory.npz from the world's ground truth, as the offline simulator
    writes them (the same `make_trajectory` and `summarize`), plus the run's fault counts (from
    out/logs and `more_logs`, the other hosts' log folders)."""
    z = np.load(world_npz)
    t = z["t"]
    meta = dict(scenario=sc.name, controller=sc.law, method="sampled", rate_hz=sc.rate_hz,
                duration_s=float(t[-1]), n_agents=sc.n, dimension=sc.m, disturbance_scale=sc.disturbance_scale,
                steps=int(z["steps"]), wall_time_s=float(z["wall_time_s"]))
    traj = robot_trajectory(make_trajectory(sc, t, z["q"], dict(meta, **robot_meta(sc))), z)
    extra = {}
    if str(z["mode"]) == "realtime":
        per_step = z["latency_s"][:-1]  # (steps, agents); NaN: no command answered that step
        lat = per_step[np.isfinite(per_step)] * 1e3
        extra = dict(latency_p50_ms=float(np.percentile(lat, 50)) if lat.size else None,
                     latency_p99_ms=float(np.percentile(lat, 99)) if lat.size else None,
                     # a late agent answers the newest measurement: the steps it skipped have no answer
                     unanswered_steps=[int(x) for x in np.isnan(per_step).sum(axis=0)],
                     # answered after the next tick: its robot moved on an older command meanwhile
                     late_commands=[int(x) for x in (np.nan_to_num(per_step) > sc.dt).sum(axis=0)])
    logs = [out / "logs", *more_logs]
    lost_at = float(z["loop_lost_at"]) if "loop_lost_at" in z.files else float("nan")
    extra.update(channel_delay_ms=sc.channel.delay_s * 1e3, channel_jitter_ms=sc.channel.jitter_s * 1e3,
                 complete=not bool(z["partial"]), dropped_messages=collect_stats(*logs),
                 bag_lost_messages=collect_stats(*logs, key="bag_lost_messages"),
                 stale_command_steps=[int(x) for x in z["stale_command_steps"]],
                 agent_restarts=[int(x) for x in (restarts if restarts is not None else np.zeros(sc.n))],
                 loop_lost_at=None if np.isnan(lost_at) else lost_at,
                 foreign_writers=most_foreign_writers(*logs),
                 untrusted_steps=[int(w + a) for w, a in zip(_array(z, "untrusted_steps", sc.n),
                                                             agent_counts(sc.n, *logs, key="untrusted_steps"))],
                 **(extra_summary or {}))
    extra.update(robot_counts(z))
    if str(z["mode"]) == "realtime":
        extra.update(overrun_steps=[int(x) for x in _array(z, "overrun_steps", sc.n)],
                     warmup=str(z["warmup"]) if "warmup" in z.files else "")
    return write_run(traj, out, extra=extra, plots=plots)


def robot_meta(sc: Scenario) -> dict:
    """The run description's robot keys, as the offline simulator writes them (core/simulate._meta)."""
    meta = dict(robot=sc.robot.model, projection_distance=sc.robot.projection_distance) if sc.robot.unicycle else {}
    return dict(meta, plant=sc.plant) if sc.plant != "kinematic" else meta


def robot_trajectory(traj, z):
    """A unicycle run's headings and saturated steps from the world's output, onto its trajectory."""
    if "heading" in z.files:
        traj.heading, traj.saturated_steps = z["heading"], z["saturated_steps"]
    return traj


def robot_counts(z) -> dict:
    """A unicycle run's commands beyond the drivers' limits, per agent; the lab interface's name."""
    out = dict(over_limit_commands=[int(x) for x in z["over_limit_commands"]]) if "heading" in z.files else {}
    if "interface" in z.files and str(z["interface"]) != "ours":
        out.update(interface=str(z["interface"]))
    return out


def _array(z, key: str, n: int) -> np.ndarray:
    return z[key] if key in z.files else np.zeros(n, dtype=np.int64)


def most_foreign_writers(*logs: Path) -> dict:
    """topic -> the most writers of unexpected nodes any reader matched at once (nodes/trust.py)."""
    most: dict[str, int] = {}
    for stats in _stats_files(*logs):
        for topic, count in stats.get("foreign_writers", {}).items():
            most[topic] = max(most.get(topic, 0), int(count))
    return most


def agent_counts(n: int, *logs: Path, key: str) -> list[int]:
    """Per agent, a count the agents' stats files (agent_<i>.json) hold under `key`."""
    out = [0] * n
    for d in logs:
        for i in range(1, n + 1):
            path = d / "stats" / f"agent_{i}.json"
            try:
                out[i - 1] += int(json.loads(path.read_text()).get(key, 0))
            except (OSError, ValueError):
                continue
    return out


def _stats_files(*logs: Path):
    for path in sorted(p for d in logs for p in (d / "stats").glob("*.json")):
        try:
            yield json.loads(path.read_text())
        except (OSError, ValueError):
            continue


def stuck_agents(world, procs) -> str:
    """The log tails of the agents a failed world was still waiting for (its watchdog names
    them: "no command yet from agents [...]"), so that the cause shows in the error itself."""
    found = re.search(r"no command yet from agents \[([\d, ]+)\]", tail(world.log, 40))
    if not found:
        return ""
    waited = {int(x) for x in found.group(1).split(",")}
    shown = [p for p in procs if p.agents and waited & set(p.agents)][:STUCK_SHOWN]
    return "".join(f"\n{p.name} (waited for) ends its log with:\n{tail(p.log)}" for p in shown)
