"""Recording to real rosbag2 MCAP bags, read back by two independent readers (rosbags and
mcap_ros2), figures from the bag alone, and what survives SIGINT and SIGKILL."""
import collections
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from conftest import CONFIG, ROOT
from ppc_formation_ros.core.metrics import SUMMARY_KEYS
from ros_helpers import (bag_counts, bag_metadata, bag_payloads, expected_counts, interrupted_run,
                         replay_into_fresh_agents, run_in_thread, run_processes, started_at, wait_for)

pytestmark = pytest.mark.ros

N_STEPS = 1000


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A recorded lockstep pentagon run (1 s at 1 kHz) in rotated frames."""
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation

    out = tmp_path_factory.mktemp("recorded")
    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=N_STEPS / 1000.0,
                                                                frame_seed=4)
    res = run_formation(sc, "lockstep", out, plots=False, record=True)
    assert res.exit_code == 0, res.messages
    return sc, out, res.summary


def test_rosbags_reads_every_message_with_the_bags_own_schemas(recorded):
    from rosbags.highlevel import AnyReader

    sc, out, summary = recorded
    assert summary["bag_lost_messages"] == {}  # the recorder counted no gap in any writer's numbers
    counts = collections.Counter()
    with AnyReader([out / "bag"]) as r:  # no default typestore: the definitions come from the bag
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
    meta, in_meta = bag_metadata(out / "bag")
    for topic, n in expected_counts(sc.n, N_STEPS).items():
        assert counts[topic] == n == in_meta[topic], topic
    assert meta["message_count"] == sum(counts.values()) and meta["version"] == 9
    assert meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"


def test_every_chunk_of_a_recorded_bag_carries_a_crc_that_holds(recorded):
    """The bag tools refuse a chunk whose CRC fails (bag/validate.mcap_reader), and a CRC of 0
    means "none": every chunk the recorder wrote has one, and bag_info --check reads the whole
    bag with them, its counts the summary's."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from ppc_formation_ros.bag.validate import check_messages, open_bag

    _, out, _ = recorded
    bag = open_bag(out)
    chunks = [c for s in bag.summaries for c in s.chunk_indexes]
    with open(bag.files[0], "rb") as fh:
        crcs = [r.uncompressed_crc for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 1 and len(crcs) == len(chunks) and all(crcs), (len(chunks), crcs[:10])
    checked = check_messages(bag)
    assert checked.messages == sum(bag_counts(out / "bag").values())  # rosbags' count, independent
    assert checked.chunks == checked.chunks_with_crc == len(chunks) and checked.files_with_statistics == 1


def test_log_time_is_each_steps_sim_time_and_publish_time_the_source_timestamp(recorded):
    """docs/bags.md "Times": a message of lockstep step k is logged at t_k, or at the /clock
    tick it was received after (the recorder's own sim clock: /clock at 100 Hz and the stamps),
    never before its stamp; publish_time is the writer's wall clock at publication, so it
    never goes back on a topic of one writer and lies within the run."""
    from mcap.reader import make_reader
    from ppc_formation_msgs_py.raw import stamp_ns

    _, out, _ = recorded
    started = (out / "params.yaml").stat().st_mtime_ns  # written by the launcher before any node starts
    last_publish = {}
    seen = collections.Counter()
    late = []  # log_time - header stamp, ns
    with open(out / "bag" / "bag_0.mcap", "rb") as fh:
        for _, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            topic = channel.topic
            if topic == "/clock" or topic.startswith(("/agent_", "/world/")):
                late.append(msg.log_time - stamp_ns(msg.data))
                seen[topic] += 1
                assert msg.publish_time >= last_publish.get(topic, 0), topic  # one writer per topic
                last_publish[topic] = msg.publish_time
            assert started < msg.publish_time < time.time_ns(), topic
    assert seen["/agent_2/edges"] == N_STEPS and seen["/world/poses"] == N_STEPS + 1
    late = np.array(late)
    assert late.min() >= 0
    assert np.mean(late == 0) > 0.9 and np.mean(late <= 10_000_000) > 0.99, np.unique(late, return_counts=True)


def test_mcap_ros2_decodes_every_message_and_poses_equal_the_trajectory(recorded):
    from mcap_ros2.reader import read_ros2_messages

    sc, out, _ = recorded
    counts = collections.Counter()
    poses = []
    for m in read_ros2_messages(str(out / "bag" / "bag_0.mcap")):
        counts[m.channel.topic] += 1
        if m.channel.topic == "/world/poses":
            poses.append([[p.position.x, p.position.y] for p in m.ros_msg.poses])
        if m.channel.topic == "/agent_3/neighbors":
            assert m.ros_msg.header.frame_id == "agent_3"
    for topic, n in expected_counts(sc.n, N_STEPS).items():
        assert counts[topic] == n, topic
    z = np.load(out / "trajectory.npz")
    np.testing.assert_allclose(np.array(poses), z["q"], atol=1e-12, rtol=0)


def test_channels_carry_qos_and_type_hash_and_match_metadata(recorded):
    from ppc_formation_ros.bag import reader

    _, out, _ = recorded
    info = reader.topics(out / "bag")
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for t in meta["topics_with_message_count"]:
        tm = t["topic_metadata"]
        ch = info[tm["name"]]
        assert ch.profiles == tm["offered_qos_profiles"] and ch.profiles
        assert ch.type == tm["type"] and ch.type_hash == tm["type_description_hash"]
        assert ch.type_hash.startswith("RIHS01_")
    assert info["/agent_1/cmd_vel"].profiles[0]["reliability"] == "reliable"


def test_plot_run_from_the_bag_alone_reproduces_the_live_summary(recorded, tmp_path):
    _, out, live = recorded
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "plot_run.py"), str(out), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert tuple(s) == SUMMARY_KEYS
    for key in SUMMARY_KEYS:
        if key in ("wall_time_s", "real_time_factor"):
            continue  # from the bag's wall-clock stamps, not the world's own timer
        if isinstance(live[key], float):
            assert s[key] == pytest.approx(live[key], abs=1e-12), key
        else:
            assert s[key] == live[key], key
    for png in ("edge_errors", "trajectories", "error_norm"):
        assert (tmp_path / "plots" / f"{png}.png").exists()


def test_sigint_to_the_launcher_leaves_a_complete_bag(tmp_path):
    out = tmp_path / "run"
    code, text = interrupted_run(out)
    assert code == 130, text
    _, in_meta = bag_metadata(out / "bag")
    counts = bag_counts(out / "bag")
    assert {t: c for t, c in counts.items()} == {t: c for t, c in in_meta.items() if c}
    k = counts["/agent_1/neighbors"]
    assert k > 100
    # what was published up to the stop: one measurement, command and edge view per agent per
    # step (the last measurement may be unanswered), one pose per step and /clock at its 100 Hz
    # of sim time. The recorder is stopped last, once the others' readers acknowledged all they
    # sent (nodes/spin.py): before, one run's bag lacked an agent's last 24 measurements but
    # held its commands answering them
    from ppc_formation_ros.launcher.parameters import clock_steps

    for i in range(1, 6):
        assert abs(counts[f"/agent_{i}/neighbors"] - k) <= 1
        assert 0 <= counts[f"/agent_{i}/neighbors"] - counts[f"/agent_{i}/cmd_vel"] <= 1, i
    assert abs(counts["/world/poses"] - k) <= 1
    assert abs(counts["/clock"] - len(clock_steps(counts["/world/poses"] - 1, 1000.0))) <= 1


def test_sigkill_of_the_recorder_keeps_what_was_flushed(tmp_path):
    """Killed hard, the recorder leaves an .mcap without its summary; `bag/reader.recover` (and
    scripts/recover_bag.py) turns every complete chunk, up to the last flush, into a bag."""
    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.launcher import run_formation

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=60.0)
    import threading

    result = {}
    t = threading.Thread(target=lambda: result.setdefault("r", run_formation(sc, "lockstep", tmp_path / "run", plots=False,
                                                                             record=True, report=lambda m: None)))
    t.start()
    log = tmp_path / "run" / "logs" / "world.log"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (log.exists() and "starting" in log.read_text()):
        time.sleep(0.2)
    time.sleep(3.0)  # let it record a few flush periods (1 s each)
    pid = int(subprocess.run(["pgrep", "-f", f"nodes.recorder.*{tmp_path}"], capture_output=True, text=True).stdout.split()[0])
    subprocess.run(["kill", "-9", str(pid)])
    t.join(timeout=120)
    assert result["r"].exit_code == 1  # the launcher reports the recorder's death
    mcap = tmp_path / "run" / "bag" / "bag_0.mcap"
    assert not (tmp_path / "run" / "bag" / "metadata.yaml").exists()
    n = reader.recover(mcap, tmp_path / "recovered").messages
    assert n > 1000
    counts = bag_counts(tmp_path / "recovered")
    assert sum(counts.values()) == n and counts["/agent_1/cmd_vel"] > 100


def test_a_stalled_recorder_names_what_its_bag_lacks_and_fails_the_run(tmp_path):
    """Stopped (SIGSTOP) for a second while the lockstep run goes on, the recorder falls more
    than the writers' history (100 samples) behind: the bag lacks those messages. The recorder
    counts them from the writers' sequence numbers, exactly, and the run fails with their topics."""
    from ppc_formation_ros.core.scenario import load_scenario

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=4.0)
    out = tmp_path / "run"
    t, box = run_in_thread(sc=sc, mode="lockstep", out=out, plots=False, record=True)
    wait_for(lambda: started_at(out) is not None or not t.is_alive(), 120, "the run's first step")
    pid = next(p for p, cmd in run_processes(out).items() if b"ppc_formation_ros.nodes.recorder" in cmd)
    os.kill(pid, signal.SIGSTOP)
    time.sleep(1.0)
    os.kill(pid, signal.SIGCONT)
    t.join(timeout=180)
    res = box["r"]
    assert res.exit_code == 1 and any("the bag lacks" in m for m in res.messages), res.messages
    lost = res.summary["bag_lost_messages"]
    assert sum(lost.values()) > 100 * 5, lost  # a second at hundreds of steps a second, on every agent's topics
    _, counts = bag_metadata(out / "bag")
    for topic, n in expected_counts(sc.n, sc.steps).items():
        assert counts[topic] + lost.get(topic, 0) == n, (topic, counts[topic], lost.get(topic))


def test_replay_round_trip_gives_byte_identicalbag_payloads(recorded, tmp_path):
    """Replaying a bag while a second recorder records it gives, per topic, the same payloads
    in the same order."""
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain
    from ppc_formation_ros.launcher.processes import start_process as _start, stop_all

    sc, out, _ = recorded
    bag = out / "bag"
    replayed = sorted(expected_counts(sc.n, N_STEPS))
    last_pose = max(int(round(k / 1000.0 * 1e9)) for k in range(N_STEPS + 1))
    params = tmp_path / "rec.yaml"
    params.write_text(yaml.safe_dump({"/recorder": {"ros__parameters": {
        "output": str(tmp_path / "again"), "expect_topics": replayed, "world_topics": [""],
        "end_stamp_ns": last_pose, "use_sim_time": True}}}))
    with unique_domain() as domain:
        env = isolated_env(domain)
        rec = _start("recorder", "ppc_formation_ros.nodes.recorder", ["--params-file", str(params)], env, tmp_path)
        try:
            play = subprocess.run([sys.executable, str(ROOT / "scripts" / "replay_bag.py"), str(bag), "--rate", "0.5",
                                   "--topics", *replayed, "--wait-for-subscribers", "1"],
                                  env=env, capture_output=True, text=True, timeout=180)
            assert play.returncode == 0, play.stdout + play.stderr
            rec.popen.wait(timeout=60)  # it stops by itself after the last pose
        finally:
            stop_all([rec], lambda m: None)
    assert rec.returncode == 0, (tmp_path / "recorder.log").read_text()

    a, b = bag_payloads(bag, replayed), bag_payloads(tmp_path / "again", replayed)
    for topic in replayed:
        assert len(b[topic]) == len(a[topic]), topic
        assert b[topic] == a[topic], topic


# real time on a shared 2-core machine: one retry for a scheduling stall (pytest-rerunfailures)
@pytest.mark.flaky(reruns=1)
def test_fresh_agents_fed_from_the_bag_reproduce_every_recorded_command(recorded, tmp_path):
    """Controller regression: the recorded measurements, replayed into fresh agent processes
    (with the run's own params.yaml), give back every recorded cmd_vel byte for byte."""
    sc, out, _ = recorded
    inputs = [f"/agent_{i}/neighbors" for i in range(1, sc.n + 1)]
    if sc.leader is not None:
        inputs.append(f"/agent_{sc.leader}/feedforward")
    again = replay_into_fresh_agents(out, sc, inputs, int(round((N_STEPS - 1) / 1000.0 * 1e9)), 0.2, tmp_path)
    recorded_cmds = bag_payloads(out / "bag", list(again))
    for topic in again:
        assert len(recorded_cmds[topic]) == N_STEPS and again[topic] == recorded_cmds[topic], topic


def test_replay_shows_progress_and_stops_cleanly_on_ctrl_c(recorded):
    from ppc_formation_ros.launcher.environment import isolated_env, unique_domain

    _, out, _ = recorded
    with unique_domain() as domain:
        p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "replay_bag.py"), str(out), "--rate", "0.1",
                              "--clock", "50"], env=isolated_env(domain), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
        first = p.stdout.readline()  # a progress line after 2 s of playing
        p.send_signal(signal.SIGINT)
        rest, _ = p.communicate(timeout=30)
    assert "[replay] bag time" in first, first + rest
    assert p.returncode == 130 and "replay interrupted" in rest, rest
