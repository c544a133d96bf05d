#!/usr/bin/env python3
"""Measure and print (never assert) every speed figure of docs/performance.md.

Offline: the continuous pentagon, the sampled method at n = 5, 100 and 1000, and the agent's
command for 4 neighbours. With ROS (default): the 2-process ping-pong, the lockstep pentagon
without and with recording (its bag's counts checked exactly), the step in round trips, the
same with the pentagon's 5 agents in one process, the paper's pentagon 20 s at 1 kHz (also
grouped so), real time at 100 Hz (SCHED_FIFO 50, its default where allowed, and normal
scheduling), the lockstep pentagon with its control loop under SCHED_FIFO, and lockstep at
n = 5, 20, 50 and 100 (3D, generated) with one process per agent and grouped, also under
SCHED_FIFO. As root with `ip` and `nft`: the lockstep pentagon over 3 emulated hosts, lossless
and at 5 % loss, and the ping-pong across two namespaces; the highest real-time rate
sustained for the pentagon, unrecorded and recorded, and for n = 20 grouped. The kinematic plants
against MuJoCo (holonomic and differential-drive pentagon), offline and in lockstep.

This machine is shared and noisy: compare ratios measured in one run (docs/performance.md).
The pentagon's goal figures (the step in round trips, the recording slow-down), by default,
with its 5 agents in one process and under SCHED_FIFO, are the medians of `--pairs` rounds
(default 3) of ping-pong, unrecorded and recorded run, each ratio taken within its round;
every round's values are printed too.
"""
import argparse
import statistics
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.runtime import scheduling
from ppc_formation_ros.core.scenario import load_scenario, random_formation_scenario
from ppc_formation_ros.core.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent


FAILED: list[str] = []  # parts that failed but did not stop the benchmark (exit 1 at the end)


class RunFailed(RuntimeError):
    """A ROS run of the benchmark did not complete (its launcher's last lines)."""


def say(label: str, value, unit: str = "") -> None:
    text = f"{value:12.4g}" if isinstance(value, (int, float)) else f"{value!s:>12}"
    print(f"{label:<72} {text} {unit}".rstrip(), flush=True)


def offline(repeat: int) -> None:
    pent = load_scenario(ROOT / "config" / "pentagon.yaml")
    walls, calls = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = simulate(pent)
        calls.append(time.perf_counter() - t0)
        walls.append(r.meta["wall_time_s"])
    say(f"offline continuous pentagon 20 s: integration wall, best of {repeat}", min(walls), "s")
    say(f"offline continuous pentagon 20 s: whole simulate() call, best of {repeat}", min(calls), "s")
    cases = (("n=5 2D (pentagon)", pent.with_overrides(method="sampled", duration=5.0)),
             ("n=100 3D", random_formation_scenario(100, 3, seed=1, duration=1.0)),
             ("n=1000 3D", random_formation_scenario(1000, 3, seed=1, duration=0.5, check_rigidity=False)))
    for label, sc in cases:
        best = max(r.meta["steps"] / r.meta["wall_time_s"] for r in (simulate(sc) for _ in range(repeat)))
        say(f"offline sampled {label}, 1 kHz: steps/s, best of {repeat}", best)
    agent_command()


def agent_command() -> None:
    """AgentController.command for the pentagon's agent with 4 neighbours, and the codecs."""
    from ppc_formation_msgs_py import raw
    from ppc_formation_ros.core.controller import AgentController, AgentSpec
    from ppc_formation_ros.core.rotations import local_measurements

    sc = load_scenario(ROOT / "config" / "pentagon.yaml")
    agent = int(np.argmax(sc.formation.degrees)) + 1
    spec = AgentSpec.from_scenario(sc, agent)
    nb = sc.formation.neighbors(agent)
    rel = local_measurements(sc.q0, np.broadcast_to(np.eye(2), (sc.n, 2, 2)), agent, nb)
    ctrl = AgentController(spec)
    ctrl.command(0.0, rel)  # Algorithm 1
    codec = raw.NeighborsCodec(f"agent_{agent}", nb, 2)
    data = codec.encode(5_000_000, rel)
    rows = codec.decode(data)[1]
    twist = raw.TwistCodec(f"agent_{agent}", 2)
    n = 20000
    # the first period's measurement at t = 1 ms: every edge inside its funnel, as in a healthy
    # run (at t = 0.5 s these rows leave 3 of the 4 funnels, where the gain skips its log)
    t = 1e-3
    assert not any(ctrl.step(t, rows).outside)
    for label, fn in ((f"agent command, {len(nb)} neighbours inside their funnels (AgentController.command)",
                       lambda: ctrl.command(t, rows)),
                      (f"agent step on floats, {len(nb)} neighbours inside their funnels (AgentController.step, "
                       "what the node runs)", lambda: ctrl.step(t, rows)),
                      ("measurement decode + validate (raw.NeighborsCodec.decode)", lambda: codec.decode(data)),
                      ("measurement encode (raw.NeighborsCodec.encode)", lambda: codec.encode(5_000_000, rel)),
                      ("command encode (raw.TwistCodec.encode)", lambda: twist.encode(5_000_000, (0.1, 0.2)))):
        say(label, min(timeit.repeat(fn, number=n, repeat=3)) / n * 1e6, "us")


def generated(n: int, tmp: Path) -> Path:
    from ppc_formation_ros.core.generate import GeneratorOptions, generate

    text, _, _ = generate(n, 3, seed=1, opt=GeneratorOptions(duration=1.0))
    path = tmp / f"generated_{n}.yaml"
    path.write_text(text)
    return path


def lockstep(sc, **kw):
    """One lockstep launcher run of `sc`: (steps/s, the bag's counts exact or None, the summary
    with `whole_run_s`: the launcher's whole call, start-up and end included, what a user waits for)."""
    from ppc_formation_ros.launcher import run_formation

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_formation(sc, "lockstep", Path(tmp), plots=False, report=lambda m: None,
                            timeout_s=300.0 + 3.0 * sc.n, **kw)  # 100 processes take minutes to start here
        if res.exit_code != 0:
            raise RunFailed("the ROS run failed:\n" + "\n".join(m[:300] for m in res.messages[-5:]))
        whole = time.perf_counter() - t0
        counts = _bag_check(Path(tmp) / "bag", sc) if kw.get("record") else None
        return res.summary["steps"] / res.summary["wall_time_s"], counts, dict(res.summary, whole_run_s=whole)


def plants(duration: float, with_ros: bool = True) -> None:
    """Steps/s of the kinematic plants against MuJoCo, offline (sampled, 1 kHz) and in lockstep
    through ROS (one process per agent), each pair measured back to back in this run."""
    import importlib.util

    if importlib.util.find_spec("mujoco") is None:
        say("plants: kinematic against MuJoCo", "skipped: the Python package mujoco is not installed")
        return
    from ppc_formation_ros.plants import make_plant

    pairs = (("holonomic pentagon", "pentagon.yaml", "pentagon_mujoco.yaml"),
             ("differential-drive pentagon", "pentagon_unicycle.yaml", "pentagon_unicycle_mujoco.yaml"))
    for label, kin_cfg, mj_cfg in pairs:
        kin, mj = (load_scenario(ROOT / "config" / c).with_overrides(method="sampled", duration=duration)
                   for c in (kin_cfg, mj_cfg))
        off = [simulate(sc, make_plant(sc)).meta for sc in (kin, mj)]
        rates = [m["steps"] / m["wall_time_s"] for m in off]
        say(f"offline {label} {duration:g} s at {kin.rate_hz:g} Hz: steps/s kinematic / MuJoCo",
            f"{rates[0]:.0f} / {rates[1]:.0f}")
        say("  MuJoCo's slow-down offline (kinematic / MuJoCo)", rates[0] / rates[1])
        if not with_ros:
            continue
        ros_rates = [lockstep(sc)[0] for sc in (kin, mj)]
        say(f"lockstep {label} {duration:g} s: steps/s kinematic / MuJoCo",
            f"{ros_rates[0]:.0f} / {ros_rates[1]:.0f}")
        say("  MuJoCo's slow-down in lockstep (kinematic / MuJoCo)", ros_rates[0] / ros_rates[1])


def ros(args) -> None:
    from ppc_formation_ros.tools.pingpong import round_trips

    pent = load_scenario(ROOT / "config" / "pentagon.yaml").with_overrides(method="sampled", duration=args.ros_duration)

    def pairs(**kw) -> dict:
        """The goal figures of the lockstep pentagon (docs/performance.md), from `args.pairs` rounds of a
        ping-pong (at normal priority), then the pentagon unrecorded, then recorded, back to back:
        one run moves by 10-20 % on this machine, so each ratio is taken within its round and the
        median of the rounds is reported, with every round's values."""
        rounds = []
        for _ in range(args.pairs):
            rtt = round_trips(2000)
            plain, _, s_plain = lockstep(pent, **kw)
            rec, exact, s_rec = lockstep(pent, record=True, **kw)
            rounds.append(dict(rtt=rtt["median_us"], p99=rtt["p99_us"], plain=plain, rec=rec, exact=exact,
                               trips=(1e6 / plain) / rtt["median_us"], slow=plain / rec,
                               whole=s_plain["whole_run_s"], whole_rec=s_rec["whole_run_s"]))
        out = {k: statistics.median(r[k] for r in rounds) for k in rounds[0] if k != "exact"}
        out["exact"] = all(r["exact"] for r in rounds)
        say(f"  {len(rounds)} rounds: ping-pong us / steps/s unrecorded / recorded",
            "; ".join(f"{r['rtt']:.0f} / {r['plain']:.0f} / {r['rec']:.0f}" for r in rounds))
        return out

    base = pairs()
    say(f"ping-pong round trip, 2 processes: median (median of {args.pairs} rounds)", base["rtt"], "us")
    say("ping-pong round trip, 2 processes: p99 (median of the rounds)", base["p99"], "us")
    plain, rec = base["plain"], base["rec"]
    say("lockstep pentagon n=5 (6 processes): steps/s (median of the rounds)", plain)
    say("lockstep step / ping-pong round trip (goal <= 3), median of the rounds' ratios", base["trips"])
    say("lockstep pentagon + recorder: steps/s (median of the rounds)", rec)
    say("recording slow-down: steps/s without / with (goal <= 1.3), median of the rounds' ratios", base["slow"])
    say("recorded bag: every topic's count exact (every round)", "yes" if base["exact"] else "NO")
    say(f"lockstep pentagon {pent.duration:g} s: whole run (start-up and end included), unrecorded",
        base["whole"], "s")
    say(f"lockstep pentagon {pent.duration:g} s: whole run (start-up and end included), recorded",
        base["whole_rec"], "s")
    one, _, s_one = lockstep(pent, single_process=True)
    one_rec, one_exact, s_one_rec = lockstep(pent, record=True, single_process=True)
    say("lockstep pentagon, every node in one process (--single-process): steps/s", one)
    say("  its step / ping-pong round trip (the rounds' median)", (1e6 / one) / base["rtt"])
    say("  speed-up over one process per node", one / plain)
    say("  + recorder (in the same process): steps/s", one_rec)
    say("  recording slow-down: steps/s without / with", one / one_rec)
    say("  recorded bag: every topic's count exact", "yes" if one_exact else "NO")
    say(f"  whole run {pent.duration:g} s, unrecorded / recorded", f"{s_one['whole_run_s']:.2f} / "
        f"{s_one_rec['whole_run_s']:.2f}", "s")
    say(f"lockstep pentagon, its {pent.n} agents in one process (--agents-per-process {pent.n}; 2 processes)", "")
    grouped = pairs(agents_per_process=pent.n)
    say("  steps/s (median of the rounds)", grouped["plain"])
    say("  its step / ping-pong round trip, median of the rounds' ratios", grouped["trips"])
    say("  speed-up over one process per agent (medians)", grouped["plain"] / plain)
    say("  + recorder: steps/s (median of the rounds)", grouped["rec"])
    say("  recording slow-down: steps/s without / with, median of the rounds' ratios", grouped["slow"])
    say("  recorded bag: every topic's count exact (every round)", "yes" if grouped["exact"] else "NO")
    rt = scheduling.DEFAULT_PRIORITY
    rt_refused = scheduling.refusal(rt)
    if rt_refused:
        say("lockstep pentagon under SCHED_FIFO", f"skipped: {rt_refused}")
    else:
        say(f"lockstep pentagon, control loop under SCHED_FIFO {rt} (--rt-priority {rt})", "")
        fifo = pairs(rt_priority=rt)
        say("  steps/s (median of the rounds)", fifo["plain"])
        say("  its step / ping-pong round trip (the ping-pong at normal priority), median of the rounds' ratios",
            fifo["trips"])
        say("  speed-up over normal scheduling (medians)", fifo["plain"] / plain)
        say("  + recorder (at the same priority): steps/s (median of the rounds)", fifo["rec"])
        say("  recording slow-down: steps/s without / with, median of the rounds' ratios", fifo["slow"])
        say("  recorded bag: every topic's count exact (every round)", "yes" if fifo["exact"] else "NO")
    if not args.quick:
        paper = load_scenario(ROOT / "config" / "pentagon.yaml").with_overrides(method="sampled")
        _, _, s = lockstep(paper)
        say("paper's pentagon 20 s at 1 kHz, lockstep: real-time factor (goal >= 1.5)", s["real_time_factor"])
        say("paper's pentagon 20 s at 1 kHz, lockstep: whole run, unrecorded", s["whole_run_s"], "s")
        _, _, s = lockstep(paper, single_process=True)
        say("paper's pentagon 20 s at 1 kHz, lockstep, one process: real-time factor (goal >= 1.5)",
            s["real_time_factor"])
        say("paper's pentagon 20 s at 1 kHz, lockstep, one process: whole run, unrecorded", s["whole_run_s"], "s")
        _, _, s = lockstep(paper, agents_per_process=paper.n)
        say(f"paper's pentagon 20 s at 1 kHz, lockstep, its agents in one process (--agents-per-process {paper.n}): "
            "real-time factor (goal >= 1.5)", s["real_time_factor"])
        if not rt_refused:
            _, _, s = lockstep(paper, rt_priority=rt)
            say(f"paper's pentagon 20 s at 1 kHz, lockstep, SCHED_FIFO {rt}: real-time factor (goal >= 1.5)",
                s["real_time_factor"])
        realtime()
        realtime(rt_priority=0)
        realtime(single_process=True)
        sustained(args.sustained_duration)
    plants(args.ros_duration)
    hosts(pent, plain)
    sizes = args.sizes
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            sc = load_scenario(generated(n, Path(tmp))).with_overrides(duration=args.scale_duration)
            for per, prio in ((1, 0), (10, 0), ("all", 0), *(((1, rt), (10, rt)) if not rt_refused else ())):
                if per == 10 and n <= 5:
                    continue
                t0 = time.perf_counter()
                layout = {1: "one process per agent", 10: "10 agents per process", "all": "every node in one process"}
                label = f"lockstep n={n} 3D, {layout[per]}" + (f", SCHED_FIFO {prio}" if prio else "")
                kw = dict(single_process=True) if per == "all" else dict(agents_per_process=per)
                kw["rt_priority"] = prio
                try:
                    rate, _, _ = lockstep(sc, **kw)
                except RunFailed as err:  # reported, and the other sizes are still measured
                    FAILED.append(label)
                    say(f"{label}: steps/s (run {time.perf_counter() - t0:.0f} s)", "FAILED")
                    print(err, flush=True)
                    continue
                say(f"{label}: steps/s (run {time.perf_counter() - t0:.0f} s)", rate)


def hosts(pent, one_host_rate: float) -> None:
    """Lockstep over 3 emulated hosts (UDP, SUBNET discovery, the lossy-link profile), without
    and with 5 % loss: trajectories checked against the offline oracle."""
    from ppc_formation_ros.launcher import run_formation
    from ppc_formation_ros.launcher.hosts import missing_requirements

    missing = missing_requirements(5.0)
    if missing:
        say("lockstep over 3 emulated hosts", f"skipped: {missing}")
        return
    oracle = simulate(pent).q
    rates = {}
    for loss in (0.0, 5.0):
        with tempfile.TemporaryDirectory() as tmp:
            res = run_formation(pent, "lockstep", Path(tmp), plots=False, report=lambda m: None, hosts=3,
                                loss_pct=loss)
            if res.exit_code != 0:  # reported, and the figures after it are still measured
                FAILED.append("hosts")
                say(f"lockstep pentagon over 3 hosts, {loss:g} % loss", "FAILED")
                print("\n".join(res.messages[-5:]), flush=True)
                return
            err = float(np.max(np.abs(np.load(Path(tmp) / "trajectory.npz")["q"] - oracle)))
            s = res.summary
            rates[loss] = s["steps"] / s["wall_time_s"]
            say(f"lockstep pentagon over 3 hosts, {loss:g} % loss: real-time factor", s["real_time_factor"])
            say(f"lockstep pentagon over 3 hosts, {loss:g} % loss: max |q - offline oracle|", err, "m")
            if loss:
                sent = sum(h["udp_packets"] for h in s["network"])
                say("  UDP packets the loss rules dropped", 100.0 * s["udp_packets_dropped"] / max(sent, 1), "%")
    say("lockstep: one host (loopback UDP) / 3 hosts (UDP) steps/s", one_host_rate / rates[0.0])
    say("lockstep over 3 hosts: lossless / 5 % loss steps/s", rates[0.0] / rates[5.0])


def realtime(single_process: bool = False, rt_priority: int | None = None) -> None:
    """Real time at 100 Hz: by default (SCHED_FIFO 50 where allowed), or at `rt_priority`."""
    from ppc_formation_ros.launcher import run_formation

    sc = load_scenario(ROOT / "config" / "pentagon_realtime.yaml").with_overrides(method="sampled", duration=5.0)
    with tempfile.TemporaryDirectory() as tmp:
        res = run_formation(sc, "realtime", Path(tmp), plots=False, report=lambda m: None,
                            single_process=single_process, rt_priority=rt_priority)
        if res.exit_code != 0:
            raise SystemExit("the real-time run failed:\n" + "\n".join(res.messages[-5:]))
        fifo = res.summary["rt_priority"]
        how = (", one process" if single_process else "") + (f", SCHED_FIFO {fifo}" if fifo else ", normal scheduling")
        say(f"real time 100 Hz{how}: measurement->command latency p50", res.summary["latency_p50_ms"], "ms")
        say(f"real time 100 Hz{how}: measurement->command latency p99 (goal <= 2)", res.summary["latency_p99_ms"],
            "ms")


SUSTAINED_RATES = (100.0, 250.0, 500.0, 1000.0)


def sustained(duration: float) -> None:
    """The highest real-time rate sustained (p99 latency under one period, under 1 % of the steps
    unanswered, over `duration` s, the loop never lost) for the pentagon, unrecorded and recorded,
    and n = 20 grouped (10 agents per process); the rates of SUSTAINED_RATES tried upwards, each
    forced past its warm-up."""
    from ppc_formation_ros.launcher import run_formation

    pent = load_scenario(ROOT / "config" / "pentagon_realtime.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        n20 = load_scenario(generated(20, Path(tmp)))
        for label, sc, kw in (("pentagon n=5, unrecorded", pent, {}), ("pentagon n=5, recorded", pent, {"record": True}),
                              ("n=20 3D, 10 agents per process", n20, {"agents_per_process": 10})):
            best, rows = None, []
            for rate in SUSTAINED_RATES:
                run = sc.with_overrides(method="sampled", rate_hz=rate, duration=duration)
                res = run_formation(run, "realtime", Path(tmp) / f"{label}_{rate:g}", plots=False, force=True,
                                    report=lambda m: None, **kw)
                s = res.summary or {}
                p99 = s.get("latency_p99_ms") or float("inf")
                unanswered = sum(s.get("unanswered_steps", [])) / max(1, run.steps * run.n)
                held = res.exit_code == 0 and p99 < 1e3 / rate and unanswered < 0.01
                rows.append(f"{rate:g} Hz: exit {res.exit_code}, p99 {p99:.3g} ms, {unanswered:.1%} unanswered")
                if not held:
                    break
                best = rate
            say(f"real time {label}: highest rate sustained over {duration:g} s (goal: 1 kHz unrecorded, 500 Hz "
                "recorded)", f"{best:g}" if best else "none", "Hz")
            say("  tried", "; ".join(rows))


def _bag_check(bag: Path, sc) -> bool:
    """Every topic's count in the bag's metadata equals what the run published."""
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    got = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    from ppc_formation_ros.launcher.parameters import clock_steps

    want = {"/clock": len(clock_steps(sc.steps, sc.rate_hz, "lockstep")), "/world/poses": sc.steps + 1}
    for i in range(1, sc.n + 1):
        want.update({f"/agent_{i}/neighbors": sc.steps, f"/agent_{i}/cmd_vel": sc.steps, f"/agent_{i}/edges": sc.steps})
    return all(got.get(k) == v for k, v in want.items())


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--no-ros", action="store_true", help="offline figures only")
    p.add_argument("--quick", action="store_true", help="skip the 20 s paper run and the real-time run")
    p.add_argument("--ros-duration", type=float, default=3.0, help="simulated seconds of the pentagon runs")
    p.add_argument("--pairs", type=int, default=3, help="rounds of ping-pong, unrecorded and recorded pentagon "
                   "behind each goal figure of the lockstep pentagon (the median is reported)")
    p.add_argument("--sizes", type=int, nargs="*", default=[5, 20, 50, 100], help="lockstep n (3D, generated)")
    p.add_argument("--scale-duration", type=float, default=0.3, help="simulated seconds of the scaling runs")
    p.add_argument("--sustained-duration", type=float, default=20.0,
                   help="simulated seconds of each real-time run of the highest-sustained-rate search")
    p.add_argument("--sustained-only", action="store_true", help="only the highest sustained real-time rates")
    p.add_argument("--plants-only", action="store_true", help="only the kinematic plants against MuJoCo")
    args = p.parse_args(argv)
    if (args.repeat < 1 or args.pairs < 1 or args.ros_duration <= 0 or args.scale_duration <= 0
            or any(n < 4 for n in args.sizes)):
        p.error("--repeat and --pairs >= 1, durations > 0 and sizes >= 4")
    if args.sustained_only:
        sustained(args.sustained_duration)
        return cli.EXIT_OK
    if args.plants_only:
        plants(args.ros_duration, with_ros=not args.no_ros)
        return cli.EXIT_OK
    offline(args.repeat)
    if not args.no_ros:
        try:
            ros(args)
        except RunFailed as err:  # a pentagon run: the figures after it depend on it
            print(f"benchmark: {err}", flush=True)
            return cli.EXIT_FAILED
    if FAILED:
        print(f"benchmark: these parts failed (see above): {', '.join(FAILED)}", flush=True)
        return cli.EXIT_FAILED
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
