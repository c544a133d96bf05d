"""Reading rosbag2 MCAP bags (ours or any): topics, raw CDR messages in log-time order, the
run metadata, and recovering a file whose writer was killed before it finished."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from .writer import RUN_METADATA, write_metadata


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str
    profiles: list
    type_hash: str


def mcap_path(bag) -> Path:
    """The .mcap of a bag directory (or the path itself if it is a .mcap file)."""
    bag = Path(bag)
    if bag.is_dir():
        meta = bag / "metadata.yaml"
        if meta.exists():
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            return bag / info["relative_file_paths"][0]
        found = sorted(bag.glob("*.mcap"))
        if not found:
            raise FileNotFoundError(f"no .mcap in {bag}")
        return found[0]
    return bag


def topics(bag) -> dict[str, TopicInfo]:
    with open(mcap_path(bag), "rb") as fh:
        summary = make_reader(fh).get_summary()
    out = {}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        profiles = yaml.safe_load(ch.metadata.get("offered_qos_profiles", "[]")) or []
        out[ch.topic] = TopicInfo(ch.topic, schema.name, profiles, ch.metadata.get("topic_type_hash", ""))
    return out


def messages(bag, topic_names=None):
    """(topic, type, data bytes, log_time_ns, publish_time_ns), in log-time order."""
    with open(mcap_path(bag), "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, msg in reader.iter_messages(topics=topic_names, log_time_order=True):
            yield channel.topic, schema.name, msg.data, msg.log_time, msg.publish_time


def run_metadata(bag) -> tuple[str, dict]:
    """(scenario YAML text, run description) that the recorder stored in the bag."""
    with open(mcap_path(bag), "rb") as fh:
        for rec in make_reader(fh).iter_metadata():
            if rec.name == RUN_METADATA:
                return rec.metadata["scenario_yaml"], json.loads(rec.metadata["run"])
    raise KeyError(f"{bag}: no '{RUN_METADATA}' metadata record (not recorded by ppc-formation?)")


def recover(src_mcap, dst_dir) -> int:
    """Copy every complete record of a truncated .mcap (its writer was killed) into a new,
    complete bag directory; returns the number of messages recovered."""
    from mcap.records import Channel, Message, Metadata, Schema

    from .writer import BagWriter

    out = BagWriter(Path(dst_dir))
    schemas, channels = {}, {}
    n = 0
    with open(src_mcap, "rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    profiles = yaml.safe_load(rec.metadata.get("offered_qos_profiles", "[]")) or []
                    out.add_topic(rec.topic, schemas[rec.schema_id].name, profiles,
                                  rec.metadata.get("topic_type_hash", ""))
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    out.write(channels[rec.channel_id].topic, rec.data, rec.log_time, rec.publish_time)
                    n += 1
                elif isinstance(rec, Metadata) and rec.name == RUN_METADATA:
                    out.add_run_metadata(rec.metadata["scenario_yaml"], json.loads(rec.metadata["run"]))
        except Exception:  # the truncated tail: everything before it was copied
            pass
    out.close()
    return n


__all__ = ["TopicInfo", "mcap_path", "topics", "messages", "run_metadata", "recover", "write_metadata"]
