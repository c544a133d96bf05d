"""What is in a bag (ours or any), as `ros2 bag info` tells it: files, duration, topics with
their types, message counts and QoS, and our run record if it has one (scripts/bag_info.py)."""
from __future__ import annotations

from . import reader
from .validate import Bag, has_run_record, statistics


def _qos(profiles: list) -> str:
    if not profiles:
        return "-"
    p = profiles[0]
    return f"{p.get('reliability', '?')}, {p.get('durability', '?')}"


def _size(n: int) -> str:
    return f"{n / 2 ** 20:.1f} MiB" if n >= 2 ** 20 else f"{n / 2 ** 10:.1f} KiB"


def info_lines(bag: Bag) -> list[str]:
    st = statistics(bag)
    tops = reader.topics(bag)
    size = sum(f.stat().st_size for f in bag.files)
    files = ", ".join(f.name for f in bag.files)
    head = f"bag:       {bag.path} ({len(bag.files)} file{'s' if len(bag.files) != 1 else ''}: {files}; {_size(size)}"
    if bag.info is not None:
        head += f"; metadata.yaml version {bag.info.get('version', '?')}, ros_distro {bag.info.get('ros_distro', '?')}"
    lines = [head + ")"]
    if has_run_record(bag):
        _, run = reader.run_metadata(bag)
        lines.append("recorded:  by ppc-formation: " + ", ".join(f"{k} {v}" for k, v in run.items()))
    else:
        lines.append("recorded:  not by ppc-formation (no run record): replay works, plot_run.py does not")
    total = sum(st.counts.values())
    if st.start_ns is None:
        lines.append("duration:  0 s (no messages)")
    else:
        lines.append(f"duration:  {(st.end_ns - st.start_ns) / 1e9:.9f} s (log time {st.start_ns / 1e9:.9f} s "
                     f"to {st.end_ns / 1e9:.9f} s)")
    lines.append(f"messages:  {total}")
    lines.append(f"topics:    {len(tops)}")
    wn = max([len("topic")] + [len(t) for t in tops])
    wt = max([len("type")] + [len(t.type) for t in tops.values()])
    lines.append(f"  {'topic':<{wn}}  {'type':<{wt}}  {'count':>8}  QoS")
    for name in sorted(tops):
        t = tops[name]
        lines.append(f"  {name:<{wn}}  {t.type:<{wt}}  {st.counts.get(name, 0):>8}  {_qos(t.profiles)}")
    return lines


def lost_line(lost: dict, history: int | None = None) -> str:
    """One line for the messages a recording lacks ({topic: count}, from the writers' sequence
    numbers: nodes/recorder.py), as the recorder logs it and the launcher fails a run with it;
    `history`, the writers' depth, when it is known."""
    shown = ", ".join(f"{t} {n}" for t, n in list(lost.items())[:4]) + (", ..." if len(lost) > 4 else "")
    depth = f" ({history} samples)" if history else ""
    return (f"the bag lacks {sum(lost.values())} messages on {len(lost)} topics ({shown}): their writers no "
            f"longer held them, as the recorder had fallen more than their history{depth} behind")
