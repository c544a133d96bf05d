"""Helpers for tests that run the real multi-process ROS system."""
from __future__ import annotations

import collections
import functools
import itertools
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.launcher import run_formation


def _run(config: str, mode: str, overrides: tuple, out: str, agents_per_process: int = 1,
         single_process: bool = False):
    kw = dict(overrides)
    if "controller" in kw:
        kw["law"] = kw.pop("controller")
    sc = load_scenario(CONFIG / config).with_overrides(method="sampled", **kw)
    res = run_formation(sc, mode, Path(out), plots=False, agents_per_process=agents_per_process,
                        single_process=single_process)
    assert res.exit_code == 0, "\n".join(res.messages)
    assert not lingering_readers(Path(out)), lingering_readers(Path(out))
    z = np.load(Path(out) / "trajectory.npz")
    return sc, res.summary, {k: z[k] for k in z.files}


def lingering_readers(out: Path) -> list[str]:
    """The agents' warnings that a reader of theirs was still there at their end timeout: an
    agent ends only once its readers have left, so each such line is a run that ended that
    many seconds late (30 s when a viewer stays)."""
    return [line for log in sorted((out / "logs").glob("agent*.log"))
            for line in log.read_text().splitlines() if "a reader was still there" in line]


def spin_for(executor, seconds: float, step_s: float = 0.01) -> None:
    """Run `executor`'s callbacks for `seconds` of wall time."""
    stop = time.monotonic() + seconds
    while time.monotonic() < stop:
        executor.spin_once(timeout_sec=step_s)


_cached = functools.lru_cache(maxsize=None)(_run)


def ros_run_again(tmp_root: Path, config: str, mode: str = "lockstep", **overrides):
    """`ros_run` without its cache: a new run each call, in a directory of its own (for a test
    retried after a real-time scheduling stall, which must not get the stalled run back, nor
    read its logs: the nodes append to theirs)."""
    base = ros_run_dir(tmp_root, config, mode, 1, False, **overrides)
    out = next(d for k in itertools.count() if not (d := base.with_name(f"{base.name}_{k}")).exists())
    return _run(config, mode, tuple(sorted(overrides.items())), str(out))


def ros_run(tmp_root: Path, config: str, mode: str = "lockstep", agents_per_process: int = 1,
            single_process: bool = False, **overrides):
    """Run (once per pytest process for the same arguments) and return (scenario, summary, npz arrays).
    `agents_per_process` > 1 groups the agent nodes (still one node each, on their own topics):
    the same trajectory (tests/test_scale.py checks it), faster on few cores.
    `single_process` runs every node in one process (tests/test_single_process.py)."""
    key = tuple(sorted(overrides.items()))
    out = ros_run_dir(tmp_root, config, mode, agents_per_process, single_process, **overrides)
    return _cached(config, mode, key, str(out), agents_per_process, single_process)


def prefetch(tmp_root: Path, specs, workers: int = 2) -> None:
    """Run `ros_run(tmp_root, config, **kw)` for every (config, kw) of `specs`, `workers` at a
    time, so that the tests' own ros_run calls find them done. A lockstep run keeps about one
    core busy (its steps are a chain of round trips), so two at once on 2 cores take little
    longer than one. A run that fails is left to its test, whose call runs it again and reports."""
    from concurrent.futures import ThreadPoolExecutor

    def one(spec):
        config, kw = spec
        try:
            ros_run(tmp_root, config, **kw)
        except Exception:  # its test runs it again and reports the failure itself
            pass

    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(one, specs))


def ros_run_dir(tmp_root: Path, config: str, mode: str = "lockstep", agents_per_process: int = 1,
                single_process: bool = False, **overrides) -> Path:
    """The run directory `ros_run` uses for these arguments."""
    key = tuple(sorted(overrides.items()))
    layout = "one" if single_process else f"k{agents_per_process}"
    return tmp_root / (f"{Path(config).stem}_{mode}_{layout}_" + "_".join(f"{k}{v}" for k, v in key))


def expected_counts(n: int, steps: int, rate_hz: float = 1000.0) -> dict:
    """Messages a complete recorded lockstep run of `steps` steps holds, per topic."""
    from ppc_formation_ros.launcher.parameters import clock_steps

    c = {"/clock": len(clock_steps(steps, rate_hz)), "/world/poses": steps + 1}
    for i in range(1, n + 1):
        c.update({f"/agent_{i}/neighbors": steps, f"/agent_{i}/cmd_vel": steps, f"/agent_{i}/edges": steps})
    return c


def bag_metadata(bag: Path) -> tuple[dict, dict]:
    """(the rosbag2_bagfile_information of bag/metadata.yaml, {topic: message_count} from it):
    what the recorder wrote beside the .mcap, read as plain YAML."""
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return meta, {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}


def bag_counts(bag: Path) -> collections.Counter:
    """Messages per topic, each deserialized by rosbags (an independent reader)."""
    from rosbags.highlevel import AnyReader

    counts = collections.Counter()
    with AnyReader([bag]) as r:
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
    return counts


def run_in_thread(**kw):
    """Start `run_formation(**kw)` in a thread (silent unless `report` is given); returns
    (thread, box) with box["r"] its result."""
    box = {}
    kw.setdefault("report", lambda m: None)
    t = threading.Thread(target=lambda: box.setdefault("r", run_formation(**kw)))
    t.start()
    return t, box


def wait_for(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def started_at(out: Path):
    """The wall time (time.time()) at which the world of the run in `out` took its first step,
    from its log; None before."""
    log = out / "logs" / "world.log"
    text = log.read_text(errors="replace") if log.exists() else ""
    hit = re.search(r"\[(\d+\.\d+)\] \[world\]: all endpoints matched", text)
    return float(hit.group(1)) if hit else None


def run_processes(out: Path) -> dict:
    """{pid: its command-line arguments (bytes)} of every live node process of the run in `out`
    (each is given out/params.yaml)."""
    return processes_with(str(out / "params.yaml"))


def processes_with(*args: str) -> dict:
    """{pid: its command-line arguments (bytes)} of every live process that has each of `args`
    among its arguments."""
    keys = [a.encode() for a in args]
    found = {}
    for pid in Path("/proc").iterdir():
        if not pid.name.isdigit():
            continue
        try:
            cmd = (pid / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if all(k in cmd for k in keys):
            found[int(pid.name)] = cmd
    return found


def per_thread(pid: int, read) -> dict:
    """{thread name: [read(its /proc/PID/task/TID directory) for each thread of that name]} of a
    live process; a thread that ends meanwhile is left out."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            out.setdefault(name, []).append(read(task))
        except OSError:
            continue
    return out


def interrupted_run(out: Path, *args) -> tuple[int, str]:
    """The CLI's 60 s recorded pentagon with `args`, sent SIGINT (Ctrl-C) at its first progress
    line: (exit code, everything it printed)."""
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"), str(CONFIG / "pentagon.yaml"),
                          "--duration", "60", "--out", str(out), "--no-plots", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if "[world] t =" in p.stdout.readline():
            break
    p.send_signal(signal.SIGINT)
    text, _ = p.communicate(timeout=90)
    return p.returncode, text


def bag_payloads(bag, topic_names) -> dict:
    """Per topic, the raw payloads in log-time order (every topic named, if empty)."""
    from ppc_formation_ros.bag import reader

    per = {t: [] for t in topic_names}
    for topic, _, data, _, _ in reader.messages(bag, list(topic_names)):
        per[topic].append(bytes(data))
    return per


def replay_into_fresh_agents(run_dir: Path, sc, inputs: list, last_stamp_ns: int, rate: float, tmp: Path) -> dict:
    """The recorded `inputs` of the run in `run_dir` replayed (scripts/replay_bag.py at `rate`) into
    fresh agent processes started from the run's own params.yaml, their commands recorded by a
    recorder of this call until the last agent's command of `last_stamp_ns`: {cmd topic: payloads}
    of what the fresh agents sent, in order."""
    import yaml

    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.processes import start_process, stop_all

    outputs = [f"/agent_{i}/cmd_vel" for i in range(1, sc.n + 1)]
    params = tmp / "rec.yaml"
    params.write_text(yaml.safe_dump({"/recorder": {"ros__parameters": {
        # the recorder subscribes to the inputs only once its command subscriptions are matched,
        # and the player waits for that: the first command is recorded too
        "output": str(tmp / "commands"), "expect_topics": outputs, "world_topics": inputs,
        "end_topic": outputs[-1], "end_stamp_ns": last_stamp_ns, "quiet_period": 1.0, "use_sim_time": True}}}))
    with unique_domain() as domain:
        env = isolated_env(domain)
        procs = [start_process(f"agent_{i}", "ppc_formation_ros.nodes.agent",
                               ["-r", f"__ns:=/agent_{i}", "--params-file", str(run_dir / "params.yaml"),
                                # only this call's recorder listens (the run's params also count the run's)
                                "-p", "cmd_subscribers:=1", "-p", "edges_subscribers:=0"], env, tmp)
                 for i in range(1, sc.n + 1)]
        rec = start_process("recorder", "ppc_formation_ros.nodes.recorder", ["--params-file", str(params)], env, tmp)
        procs.append(rec)
        try:
            play = subprocess.run([sys.executable, str(ROOT / "scripts" / "replay_bag.py"), str(run_dir / "bag"),
                                   "--rate", repr(rate), "--topics", *inputs, "--wait-for-subscribers", "2"],
                                  env=env, capture_output=True, text=True, timeout=180)
            assert play.returncode == 0, play.stdout + play.stderr
            rec.popen.wait(timeout=60)
        finally:
            stop_all(procs, lambda m: None)
    assert rec.returncode == 0, (tmp / "recorder.log").read_text()
    return bag_payloads(tmp / "commands", outputs)

