"""Every bag tool handed broken, foreign and empty bags: exit 2 with one line naming the file,
no traceback, nothing written (recover_bag.py: exit 1 when there is nothing to recover).
A bag written by rosbags replays through scripts/replay_bag.py; check.py's exit codes.

The bags are tiny and built here: a good one with the project's writer (flushed every few
messages, as the recorder does), broken copies of it, an empty one, and a foreign one
written by rosbags' own rosbag2 writer."""
import contextlib
import io
import os
import re
import runpy
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import CONFIG, ROOT
from ppc_formation_ros.cli import common as cli

N_GOOD, FLUSH_EVERY, N_FOREIGN = 20, 5, 50
FOREIGN_TOPIC = "/foreign/talk"


def _profile():
    from ppc_formation_ros.bag.qos_yaml import INFINITE

    return {"history": "unknown", "depth": 0, "reliability": "reliable", "durability": "volatile",
            "deadline": INFINITE, "lifespan": INFINITE, "liveliness": "automatic",
            "liveliness_lease_duration": INFINITE, "avoid_ros_namespace_conventions": False}


def _write_foreign(path: Path, n: int):
    """A bag by another tool: rosbags' rosbag2 writer, MCAP storage, a topic of its own."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    string = ts.types["std_msgs/msg/String"]
    zero = QosTime(sec=0, nsec=0)
    qos = Qos(QosHistory.KEEP_LAST, 100, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
              QosLiveliness.AUTOMATIC, zero, False)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(FOREIGN_TOPIC, "std_msgs/msg/String", typestore=ts, offered_qos_profiles=[qos])
        for k in range(n):
            w.write(conn, 5 * 10 ** 9 + k * 10 ** 7, ts.serialize_cdr(string(data=f"message {k}"), "std_msgs/msg/String"))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """name -> a path to hand a tool."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from ppc_formation_ros.bag.writer import BagWriter

    root = tmp_path_factory.mktemp("bags")
    run = dict(scenario="pentagon", law="ppc", mode="lockstep", rate_hz=1000.0, duration=1.0,
               disturbance_scale=1.0, frame_seed=0, n_agents=5, dimension=2)
    good = BagWriter(root / "good")  # a chunk per flush()
    good.add_topic("/chatter", "std_msgs/msg/String", [_profile()])
    good.add_run_metadata((CONFIG / "pentagon.yaml").read_text(), run)
    for k in range(N_GOOD):
        good.write("/chatter", serialize_message(String(data=f"hello {k}")), 10 ** 9 + k * 10 ** 7, k)
        if k % FLUSH_EVERY == FLUSH_EVERY - 1:
            good.flush()
    good.close()
    empty = BagWriter(root / "empty")  # one of ours, valid, no message
    empty.add_topic("/world/poses", "geometry_msgs/msg/PoseArray", [_profile()])
    empty.add_run_metadata((CONFIG / "pentagon.yaml").read_text(), run)
    empty.close()
    _write_foreign(root / "foreign", 7)

    mcap = root / "good" / "good_0.mcap"
    meta = root / "good" / "metadata.yaml"

    def variant(name, mcap_bytes=None, meta_text=None):
        d = root / name
        d.mkdir()
        if mcap_bytes is not None:
            (d / "good_0.mcap").write_bytes(mcap_bytes)
        if meta_text is not None:
            (d / "metadata.yaml").write_text(meta_text)
        return d

    data = mcap.read_bytes()
    paths = {
        "missing": root / "no_such_bag",
        "no .mcap": variant("no_mcap", meta_text=None),
        "not MCAP": variant("not_mcap", b"this is a text file, not MCAP\n" * 10, meta.read_text()),
        "not MCAP (bare file)": root / "not_mcap" / "good_0.mcap",
        "truncated": variant("truncated", data[: int(len(data) * 0.7)], meta.read_text()),
        "no metadata.yaml": variant("no_metadata", data),
        "garbled metadata.yaml": variant("garbled", data, "rosbag2_bagfile_information: {version: [9\n"),
        "metadata.yaml not rosbag2": variant("not_rosbag2", data, "hello: world\n"),
        "metadata.yaml lists a missing file": variant("lost_file", None, meta.read_text()),
        "sqlite3 bag": variant("sqlite3", None, None),
        "sqlite3 storage": variant("sqlite3_meta", data, meta.read_text().replace("storage_identifier: mcap",
                                                                                 "storage_identifier: sqlite3")),
        "damaged summary": variant("damaged_summary", _damaged(data, len(data) - 300), meta.read_text()),
        "damaged chunk": variant("damaged_chunk", _damaged(data, _second_chunk(mcap)), meta.read_text()),
        "changed byte": variant("changed_byte", data.replace(b"hello 7", b"HELLO 7"), meta.read_text()),
        "empty": root / "empty",
        "foreign": root / "foreign",
        "good": root / "good",
    }
    (paths["sqlite3 bag"] / "good_0.db3").write_bytes(b"SQLite format 3\0")
    (paths["no .mcap"] / "README.txt").write_text("not a bag\n")
    return root, paths


#: the broken inputs every tool refuses, and what its one line must say
BROKEN = {
    "missing": "no such file",
    "no .mcap": "no .mcap",
    "not MCAP": "not an MCAP file",
    "not MCAP (bare file)": "not an MCAP file",
    "truncated": "recover_bag.py",
    "no metadata.yaml": "no metadata.yaml",
    "garbled metadata.yaml": "invalid YAML",
    "metadata.yaml not rosbag2": "not rosbag2 metadata",
    "metadata.yaml lists a missing file": "lists good_0.mcap",
    "sqlite3 bag": "a sqlite3 bag; convert it with `ros2 bag convert`",
    "sqlite3 storage": "storage 'sqlite3': only MCAP bags are read here",
    "damaged summary": "damaged MCAP",
}
#: what each tool needs beyond a readable bag
NEEDS = {
    "plot_run.py": {"empty": "no messages on /world/poses", "foreign": "not recorded by ppc-formation"},
    "replay_bag.py": {"empty": "no messages"},
    "bag_info.py": {},
}
#: the damage recovery is for, and what it cannot start from
RECOVER_OK = ("truncated", "no metadata.yaml", "garbled metadata.yaml", "metadata.yaml not rosbag2", "good", "foreign")
RECOVER_BAD = ("missing", "no .mcap", "not MCAP", "not MCAP (bare file)")


def _second_chunk(mcap: Path) -> int:
    """Where the file's second chunk's records start (its header is 40 bytes and a compression name)."""
    from mcap.reader import make_reader

    with open(mcap, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    return chunks[1].chunk_start_offset + 60


def _damaged(data: bytes, at: int) -> bytes:
    """The bytes with 100 of them overwritten at `at`: the magic at both ends intact."""
    return data[:at] + b"\xff" * 100 + data[at + 100:]


def _args(script, bag, out):
    if script == "plot_run.py":
        return [bag, "--out", out]
    if script == "recover_bag.py":
        return [bag, out]
    return [bag]


def tool(script, *args):
    """Run a script in this process as `python scripts/<script> ARGS` does (its __main__ block,
    through cli.run_main): (exit code, stdout, stderr). An exception that escaped would fail
    the test with its traceback."""
    path = ROOT / "scripts" / script
    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = [str(path), *map(str, args)]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exc:
            runpy.run_path(str(path), run_name="__main__")
    finally:
        sys.argv = argv
    return exc.value.code, out.getvalue(), err.getvalue()


def tree(root: Path) -> dict:
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def assert_refused(code, err, expected_code, bag, says):
    lines = err.strip().splitlines()
    assert code == expected_code, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("error: ") and says in lines[0], lines[0]
    assert str(bag) in lines[0] or Path(bag).name in lines[0], lines[0]


# replaying the foreign bag starts ROS: test_replay_of_a_bag_written_by_rosbags_...
CASES = [(s, c) for s in NEEDS for c in [*BROKEN, "empty", "foreign"] if (s, c) != ("replay_bag.py", "foreign")]


@pytest.mark.parametrize("script,case", CASES)
def test_every_bag_tool_refuses_a_broken_bag_in_one_line(script, case, bags, tmp_path):
    root, paths = bags
    says = BROKEN.get(case) or NEEDS[script].get(case)
    out = tmp_path / "out"
    before = tree(root), tree(tmp_path)
    code, stdout, err = tool(script, *_args(script, paths[case], out))
    if says is None:  # a readable bag this tool has all it needs from
        assert code == 0 and err == "", err
        assert FOREIGN_TOPIC in stdout or "/world/poses" in stdout, stdout
        return
    assert_refused(code, err, cli.EXIT_BAD_INPUT, paths[case] if case != "missing" else "no_such_bag", says)
    assert stdout == ""
    assert (tree(root), tree(tmp_path)) == before  # nothing written
    assert not out.exists()


@pytest.mark.parametrize("case", RECOVER_BAD + ("out exists",))
def test_recover_refuses_what_is_not_mcap(case, bags, tmp_path):
    root, paths = bags
    out = tmp_path / "recovered"
    if case == "out exists":
        out.mkdir()
    before = tree(root), tree(tmp_path)
    code, stdout, err = tool("recover_bag.py", paths["good" if case == "out exists" else case], out)
    says = "already exists" if case == "out exists" else BROKEN[case]
    assert_refused(code, err, cli.EXIT_BAD_INPUT, out if case == "out exists" else
                   (paths[case] if case != "missing" else "no_such_bag"), says)
    assert (tree(root), tree(tmp_path)) == before and stdout == ""


@pytest.mark.parametrize("case", ["empty", "header only"])
def test_recover_with_nothing_to_recover_exits_1_and_writes_nothing(case, bags, tmp_path):
    root, paths = bags
    bag = paths["empty"]
    if case == "header only":  # killed before its first flush
        bag = tmp_path / "header_only.mcap"
        bag.write_bytes((paths["good"] / "good_0.mcap").read_bytes()[:60])
    out = tmp_path / "recovered"
    code, stdout, err = tool("recover_bag.py", bag, out)
    assert_refused(code, err, cli.EXIT_FAILED, bag, "nothing to recover")
    assert not out.exists() and stdout == ""


@pytest.mark.parametrize("case", RECOVER_OK)
def test_recover_rebuilds_what_rosbags_reads(case, bags, tmp_path):
    """A copy cut short keeps every chunk flushed before the cut; the rest rebuild whole, a
    foreign bag with its own schemas."""
    from rosbags.highlevel import AnyReader

    _, paths = bags
    out = tmp_path / "recovered"
    code, stdout, err = tool("recover_bag.py", paths[case], out)
    assert code == 0 and err == "", err
    with AnyReader([out]) as r:
        got = [(c.topic, r.deserialize(raw, c.msgtype).data) for c, _, raw in r.messages()]
    if case == "foreign":
        assert got == [(FOREIGN_TOPIC, f"message {k}") for k in range(7)]
        return
    n = N_GOOD if case != "truncated" else len(got)
    assert got == [("/chatter", f"hello {k}") for k in range(n)]
    if case == "truncated":
        assert 0 < n < N_GOOD and n % FLUSH_EVERY == 0 and f"recovered {n} messages" in stdout
    else:
        assert "the file was complete" in stdout


def test_bag_info_lists_a_foreign_bag_and_an_empty_one(bags):
    _, paths = bags
    code, stdout, err = tool("bag_info.py", paths["foreign"])
    assert code == 0, err
    row = [line for line in stdout.splitlines() if FOREIGN_TOPIC in line]
    assert len(row) == 1 and row[0].split()[1:4] == ["std_msgs/msg/String", "7", "reliable,"], stdout
    assert "not by ppc-formation" in stdout and "duration:  0.060000000 s" in stdout
    code, stdout, err = tool("bag_info.py", paths["good"])
    assert code == 0 and "by ppc-formation: scenario pentagon" in stdout and f"messages:  {N_GOOD}" in stdout
    code, stdout, err = tool("bag_info.py", paths["empty"])
    assert code == 0 and "messages:  0" in stdout and "no messages" in stdout


def test_bag_info_check_reads_every_message_of_a_sound_bag_and_says_what_it_verified(bags):
    """--check reads every message (ours, another tool's, an empty bag) and says how many, and
    how many chunks carried a CRC to check: our writer puts one on every chunk, rosbags' writer
    on none (0 means "none" in MCAP), which --check must not pass off as checked."""
    from ppc_formation_ros.bag.validate import check_messages, open_bag

    _, paths = bags
    for case, n in (("good", N_GOOD), ("foreign", 7), ("empty", 0)):
        chunks = sum(len(s.chunk_indexes) for s in open_bag(paths[case]).summaries)
        crc = chunks if case != "foreign" else 0
        code, stdout, err = tool("bag_info.py", paths[case], "--check")
        assert code == 0 and err == "", (case, err)
        assert stdout.splitlines()[-1] == (
            f"check:     {n} messages read; "
            + (f"{crc} of {chunks} chunks carry a CRC and it holds" if chunks else
               "no chunks")
            + "; the counts are the summary's"), (case, stdout)
        assert case != "good" or chunks > 1, chunks
    said = []  # a progress line at every chance (every_s=0): the count so far and where in which file
    assert check_messages(open_bag(paths["good"]), progress=said.append, every_s=0.0).messages == N_GOOD
    assert said == [f"check:     {k} messages read (in good_0.mcap, 1 file)" for k in range(1, N_GOOD + 1)], said


def test_a_byte_changed_inside_a_message_is_refused_not_read_as_data(bags, tmp_path):
    """One message's payload changed in a copy, every record length intact (the mcap package
    checks no CRC by default): every read checks each chunk's CRC, so the messages are refused
    in one line, bag_info (the summary only, as `ros2 bag info`) lists the bag but --check refuses
    it, and recovery keeps every chunk but the changed one, each message as recorded, and says
    which it left out."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.bag.validate import BagError, open_bag

    _, paths = bags
    bag = paths["changed byte"]
    assert b"HELLO 7" in (bag / "good_0.mcap").read_bytes()  # the case under test
    with pytest.raises(BagError, match="damaged MCAP .*crc validation failed in Chunk"):
        list(reader.messages(open_bag(bag)))
    code, stdout, err = tool("bag_info.py", bag)
    assert code == 0 and f"messages:  {N_GOOD}" in stdout, err
    code, stdout, err = tool("bag_info.py", bag, "--check")
    assert_refused(code, err, cli.EXIT_BAD_INPUT, bag / "good_0.mcap", "crc validation failed")
    out = tmp_path / "recovered"
    code, stdout, err = tool("recover_bag.py", bag, out)
    second = _second_chunk(bag / "good_0.mcap") - 60  # where the chunk holding "hello 7" starts
    assert code == 0 and f"left out 1 chunk whose CRC failed (at byte {second})" in stdout, stdout + err
    got = [deserialize_message(d, String).data for _, _, d, _, _ in reader.messages(open_bag(out))]
    kept = [k for k in range(N_GOOD) if k // FLUSH_EVERY != 1]  # "hello 7" is in the second chunk
    assert got == [f"hello {k}" for k in kept], got


def test_a_byte_changed_in_an_unchunked_file_is_refused_by_the_data_section_crc(tmp_path):
    """Without chunk indexes, mcap's seeking reader falls back to a linear one that checks no
    CRC at all; the bag tools read such a file with the data section's CRC checked, so a
    changed byte is refused, not read back as data (by reader.messages and by --check)."""
    from mcap.writer import Writer

    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.bag.validate import BagError, open_bag

    f = tmp_path / "flat.mcap"
    with open(f, "wb") as fh:
        w = Writer(fh, use_chunking=False, enable_data_crcs=True)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for k in range(10):
            w.add_message(cid, log_time=k, publish_time=k, data=f"hello {k}".encode())
        w.finish()
    assert len(list(reader.messages(open_bag(f)))) == 10 and not open_bag(f).summaries[0].chunk_indexes
    f.write_bytes(f.read_bytes().replace(b"hello 7", b"HELLO 7"))
    with pytest.raises(BagError, match="damaged MCAP .*crc validation failed in DataEnd"):
        list(reader.messages(open_bag(f)))
    code, stdout, err = tool("bag_info.py", f, "--check")
    assert_refused(code, err, cli.EXIT_BAD_INPUT, f, "crc validation failed in DataEnd")
    code, stdout, err = tool("recover_bag.py", f, tmp_path / "recovered")  # its messages are all unverified
    assert code == cli.EXIT_FAILED and "left out 10 messages outside chunks, as the data section's CRC failed" in err, err
    assert not (tmp_path / "recovered").exists()


def _chunk_starts(mcap: Path) -> list:
    from mcap.reader import make_reader

    with open(mcap, "rb") as fh:
        return sorted(c.chunk_start_offset for c in make_reader(fh).get_summary().chunk_indexes)


def test_recovery_keeps_every_chunk_whose_crc_holds_whatever_else_is_damaged(bags, tmp_path):
    """Three kinds of damage recovery must see through, none of them read back as data:
    - the first chunk changed: the schema and channel records are in it (mcap's writer puts
      them in the chunk open when they were registered), so every later message would be left
      out as of no channel: the complete file's summary names the channels;
    - a chunk header whose data length was damaged: reading that chunk would run into the next
      one and read its records as loose ones, with no CRC check: reading goes on where the
      chunk's record length says it ends;
    - a changed byte in a later chunk on top of that: left out too."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.bag.validate import open_bag

    root, paths = bags
    good = paths["good"] / "good_0.mcap"
    starts = _chunk_starts(good)
    assert len(starts) == N_GOOD // FLUSH_EVERY, starts

    def recovered(name, data):
        d = tmp_path / name
        d.mkdir()
        (d / "good_0.mcap").write_bytes(data)
        out = tmp_path / f"{name}_out"
        code, stdout, err = tool("recover_bag.py", d, out)
        assert code == 0 and err == "", err
        got = [deserialize_message(m, String).data for _, _, m, _, _ in reader.messages(open_bag(out))]
        return got, stdout

    data = good.read_bytes()
    got, said = recovered("first", data.replace(b"hello 1", b"HELLO 1", 1))
    assert got == [f"hello {k}" for k in range(FLUSH_EVERY, N_GOOD)], got
    assert f"left out 1 chunk whose CRC failed (at byte {starts[0]})" in said, said
    length_at = starts[1] + 1 + 8 + 8 + 8 + 8 + 4 + 4  # opcode, length, times, size, CRC, compression "": records_length
    wrong = bytearray(data)
    wrong[length_at:length_at + 8] = (int.from_bytes(data[length_at:length_at + 8], "little") + 50).to_bytes(8, "little")
    got, said = recovered("length", bytes(wrong).replace(b"hello 12", b"HELLO 12"))
    assert got == [f"hello {k}" for k in range(N_GOOD) if k // FLUSH_EVERY in (0, 3)], got
    assert f"left out 2 chunks whose CRC failed (at byte {starts[1]}, {starts[2]})" in said, said


def test_a_changed_summary_is_refused_by_its_crc(bags):
    """mcap's readers never check the footer's summary CRC: a topic renamed in the summary was
    listed by bag_info, passed --check, and replay would have published on it."""
    _, paths = bags
    data = (paths["good"] / "good_0.mcap").read_bytes()
    at = data.rindex(b"/chatter")  # the summary's channel record
    d = paths["good"].parent / "renamed_in_summary"
    d.mkdir()
    (d / "good_0.mcap").write_bytes(data[:at] + b"/chatteR" + data[at + 8:])
    (d / "metadata.yaml").write_text((paths["good"] / "metadata.yaml").read_text())
    for script in ("bag_info.py", "replay_bag.py"):
        code, _, err = tool(script, d)
        assert_refused(code, err, cli.EXIT_BAD_INPUT, d / "good_0.mcap", "summary section's CRC fails")


def test_a_damaged_compressed_chunk_is_one_line_and_recovered_around(tmp_path):
    """Damaged zstd bytes (mcap's default compression; zstd raises ZstdError) are one line from
    every bag tool, never a traceback, and recovery leaves that chunk out."""
    from mcap.writer import CompressionType, Writer

    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.bag.validate import BagError, open_bag

    f = tmp_path / "zstd.mcap"
    with open(f, "wb") as fh:
        w = Writer(fh, chunk_size=200, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        cid = w.register_channel("/chatter", "cdr", w.register_schema("std_msgs/msg/String", "ros2msg", b"string data"))
        for k in range(40):
            w.add_message(cid, log_time=k, publish_time=k, data=f"hello {k} ".encode() * 20)
        w.finish()
    starts = _chunk_starts(f)
    data = bytearray(f.read_bytes())
    data[starts[1] + 80:starts[1] + 90] = b"\xff" * 10  # inside its compressed records
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match="damaged MCAP"):
        list(reader.messages(open_bag(f)))
    out = tmp_path / "recovered"
    code, stdout, err = tool("recover_bag.py", f, out)
    assert code == 0 and err == "" and f"left out 1 chunk whose CRC failed (at byte {starts[1]})" in stdout, stdout + err
    assert 0 < len(list(reader.messages(open_bag(out)))) < 40


def test_a_reader_that_leaves_the_pipe_ends_a_tool_quietly_with_141():
    """`bag_info.py BAG --check | head`: the reader goes, the next write fails with EPIPE, and
    the tool ends as SIGPIPE would end it (141), with no traceback (cli.run_main)."""
    code = ("from ppc_formation_ros.cli import common as cli\n"
            "def main():\n"
            "    for k in range(100000):\n"
            "        print('a line of output', k, flush=True)\n"
            "    return 0\n"
            "cli.run_main(main)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.read(100)
    p.stdout.close()  # as `head` does once it has its lines
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == "", err
    # output still buffered when main() returns (a shell's stdout, PYTHONUNBUFFERED unset): its
    # flush at the interpreter's exit said "Exception ignored ... BrokenPipeError", exit 120
    code = ("import sys\n"
            "from ppc_formation_ros.cli import common as cli\n"
            "def main():\n"
            "    print('check:     the last line')\n"
            "    sys.stdin.readline()  # until the reader has gone\n"
            "    return 0\n"
            "cli.run_main(main)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env)
    p.stdout.close()
    p.stdin.write(b"go\n")
    p.stdin.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == "", err


def test_check_messages_names_a_topic_whose_count_differs_from_the_statistics(bags):
    """A file whose Statistics record says one more message than it holds (its summary
    rewritten, say) is refused by --check, naming the topic and both counts."""
    from ppc_formation_ros.bag.validate import BagError, check_messages, open_bag

    _, paths = bags
    bag = open_bag(paths["good"])
    stats = bag.summaries[0].statistics
    cid = next(iter(stats.channel_message_counts))
    stats.channel_message_counts[cid] += 1
    with pytest.raises(BagError, match=rf"/chatter {N_GOOD} \(says {N_GOOD + 1}\)"):
        check_messages(bag)


def test_replay_names_topics_it_does_not_have(bags):
    _, paths = bags
    code, _, err = tool("replay_bag.py", paths["good"], "--topics", "/nope")
    assert_refused(code, err, cli.EXIT_BAD_INPUT, paths["good"], "no topic /nope")


@pytest.mark.parametrize("script", list(NEEDS) + ["recover_bag.py"])
def test_as_a_process_a_broken_bag_is_one_line_and_exit_2(script, bags, tmp_path):
    root, paths = bags
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *map(str, _args(script, paths["not MCAP"], out))],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "not an MCAP file" in r.stderr, r.stderr
    assert r.stdout == "" and not out.exists()


@pytest.mark.ros
def test_replay_of_a_bag_written_by_rosbags_delivers_every_message(tmp_path):
    """Another tool's bag, a topic of its own (std_msgs/String, reliable, transient local):
    replay_bag.py publishes every message, in order, with the recorded QoS."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from ppc_formation_ros.launcher.environment import isolated_process_env

    bag = tmp_path / "foreign"
    _write_foreign(bag, N_FOREIGN)
    got = []
    with isolated_process_env():
        ctx = Context()
        ctx.init()
        node = rclpy.create_node("listener", context=ctx)
        try:
            # transient local: it only matches a publisher that offers it (the recorded QoS)
            node.create_subscription(String, FOREIGN_TOPIC, lambda m: got.append(m.data), QoSProfile(
                depth=N_FOREIGN, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            play = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "replay_bag.py"), str(bag),
                                     "--rate", "2", "--wait-for-subscribers", "1"],
                                    env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and (play.poll() is None or len(got) < N_FOREIGN):
                ex.spin_once(timeout_sec=0.05)
                if play.poll() is not None and play.returncode != 0:
                    break
            stdout, stderr = play.communicate(timeout=30)
        finally:
            node.destroy_node()
            ctx.try_shutdown()
    assert play.returncode == 0, stdout + stderr
    assert f"replayed {N_FOREIGN} messages on 1 topics" in stdout, stdout
    assert got == [f"message {k}" for k in range(N_FOREIGN)]


def _check(rate):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(CONFIG / "pentagon.yaml"),
                           "--rate", rate], capture_output=True, text=True, timeout=120)


def test_check_exits_0_when_feasible_and_1_when_infeasible_and_says_missing_fixes_in_words():
    ok = _check("1000")
    assert ok.returncode == 0 and "FEASIBLE" in ok.stdout and "INFEASIBLE" not in ok.stdout, ok.stdout + ok.stderr
    bad = _check("1e-9")
    assert bad.returncode == 1 and "INFEASIBLE" in bad.stdout and bad.stderr == "", bad.stdout + bad.stderr
    report = bad.stdout[bad.stdout.index("feasibility of"):]
    assert not re.search(r"(?<![\w(])inf(?![\w)])", report), report  # names rho_inf, width(inf) aside
    assert "no rho_inf below rho0 = 1 is wide enough" in report and "needs rate > " in report


def test_a_bag_split_over_two_files_is_read_in_log_time_order(tmp_path):
    """rosbag2 splits long recordings; both files count and their messages interleave by log_time."""
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import String

    from ppc_formation_ros.bag import reader
    from ppc_formation_ros.bag.validate import open_bag
    from ppc_formation_ros.bag.writer import BagWriter, write_metadata

    parts = []
    for part, times in enumerate(([1, 3, 5], [2, 4, 6, 8])):
        w = BagWriter(tmp_path / f"part{part}")
        w.add_topic("/chatter", "std_msgs/msg/String", [_profile()])
        for t in times:
            w.write("/chatter", serialize_message(String(data=str(t))), t, t)
        w.close()
        parts.append(w)
    bag = tmp_path / "split"
    bag.mkdir()
    for w in parts:
        w.path.rename(bag / w.path.name)
    write_metadata(bag, parts[0].path.name, parts[0].topics.values(), 1, 8, 7)
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["relative_file_paths"].append(parts[1].path.name)
    meta.write_text(yaml.safe_dump(doc))
    got = [deserialize_message(d, String).data for _, _, d, _, _ in reader.messages(open_bag(bag))]
    assert got == ["1", "2", "3", "4", "5", "6", "8"]
    code, stdout, err = tool("bag_info.py", bag)
    assert code == 0 and "messages:  7" in stdout and "(2 files:" in stdout, stdout + err


def test_replay_takes_any_bags_qos_profiles_jazzy_humble_or_partial():
    """Jazzy's rosbag2 writes offered_qos_profiles with policy names, Humble's with their enum
    numbers, and a hand-made bag may leave keys out: each becomes a profile (a KeyError after
    rclpy.init before, for the last two)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, ReliabilityPolicy

    from ppc_formation_ros.bag.qos_yaml import REPLAY_DEPTH, rclpy_profile

    jazzy = dict(history="keep_last", depth=7, reliability="best_effort", durability="transient_local",
                 deadline={"sec": 1, "nsec": 0}, lifespan={"sec": 9223372036, "nsec": 854775807},
                 liveliness="automatic", liveliness_lease_duration={"sec": 9223372036, "nsec": 854775807},
                 avoid_ros_namespace_conventions=False)
    humble = dict(jazzy, history=3, depth=0, reliability=2, durability=1, liveliness=1)
    for d in (jazzy, humble):
        q = rclpy_profile(d)
        assert (q.reliability, q.durability, q.liveliness) == (
            ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL, LivelinessPolicy.AUTOMATIC)
        assert q.deadline.nanoseconds == 10 ** 9
    assert (rclpy_profile(jazzy).history, rclpy_profile(jazzy).depth) == (HistoryPolicy.KEEP_LAST, 7)
    assert rclpy_profile(humble).depth == REPLAY_DEPTH  # history unknown: as rosbag2 replays it
    bare = rclpy_profile({"depth": "x", "reliability": 99, "deadline": "never"})
    assert (bare.reliability, bare.durability, bare.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, REPLAY_DEPTH)


def test_a_damaged_chunk_is_one_line_to_replay_and_recovered_around_it(bags, tmp_path):
    """A chunk in the middle whose record lengths are garbage, the file's ends intact (the mcap
    package raises OverflowError on it): replay refuses it in one line (its CRC fails before its
    records are parsed), and recovery keeps every message of the other chunks."""
    from rosbags.highlevel import AnyReader

    _, paths = bags
    code, stdout, err = tool("replay_bag.py", paths["damaged chunk"])
    assert_refused(code, err, cli.EXIT_BAD_INPUT, paths["damaged chunk"] / "good_0.mcap", "damaged MCAP")
    out = tmp_path / "recovered"
    code, stdout, err = tool("recover_bag.py", paths["damaged chunk"], out)
    assert code == 0 and err == "", err
    with AnyReader([out]) as r:
        got = [r.deserialize(raw, c.msgtype).data for c, _, raw in r.messages()]
    assert got == [f"hello {k}" for k in range(N_GOOD) if k // FLUSH_EVERY != 1], got  # all but the second chunk
    assert "left out 1 chunk whose CRC failed" in stdout, stdout


@pytest.mark.parametrize("steps, says", [([0, 1, 1, 2], "/world/poses has repeated stamps"),
                                         ([0, 1, 3, 4], "stamps are not the steps t_k = k / 1000 Hz (lost messages?)")])
def test_plot_run_refuses_poses_that_are_not_every_step_once(tmp_path, steps, says):
    """Figures computed from a bag are the run's only if /world/poses holds each step once: a
    bag with a repeated or a missing step is refused in one line, and nothing is plotted."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from ppc_formation_msgs_py import convert, frames
    from ppc_formation_ros.bag.writer import BagWriter
    from ppc_formation_ros.core.scenario import load_scenario

    sc = load_scenario(CONFIG / "pentagon.yaml")
    run = dict(scenario="pentagon", law="ppc", mode="lockstep", rate_hz=1000.0, duration=1.0,
               disturbance_scale=1.0, frame_seed=0, n_agents=5, dimension=2)
    bag = BagWriter(tmp_path / "bag")
    bag.add_topic("/world/poses", "geometry_msgs/msg/PoseArray", [_profile()])
    bag.add_run_metadata((CONFIG / "pentagon.yaml").read_text(), run)
    for k in steps:
        msg = convert.poses_to_msg(convert.ns_to_stamp(k * 1_000_000), frames.WORLD, sc.formation.q_star,
                                   [np.eye(2)] * sc.n)
        bag.write("/world/poses", serialize_message(msg), k * 1_000_000, k)
    bag.close()
    out = tmp_path / "plots"
    code, stdout, err = tool("plot_run.py", tmp_path / "bag", "--out", out)
    assert_refused(code, err, cli.EXIT_BAD_INPUT, tmp_path / "bag", says)
    assert not out.exists()
