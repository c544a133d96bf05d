"""Reading rosbag2 MCAP bags (ours or any): topics, raw CDR messages in log-time order, the
run metadata, and recovering a file whose writer was killed before it finished."""
from __future__ import annotations

import heapq
import json
from dataclasses import dataclass
from pathlib import Path

import yaml

from .validate import (DATA_CRC_FAILED, READ_ERRORS, Bag, BagError, check_file, damaged, file_messages, file_records,
                       locate, mcap_reader)
from .writer import RUN_METADATA, write_metadata


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str
    profiles: list
    type_hash: str


def _bag(bag) -> Bag:
    """A checked Bag as given, or the path located (bag/validate.py checks it fully)."""
    return bag if isinstance(bag, Bag) else locate(bag)


def topics(bag) -> dict[str, TopicInfo]:
    """Every topic of the bag (the union over its files), from the summary sections."""
    bag = _bag(bag)
    out = {}
    for f, summary in zip(bag.files, bag.summaries or [check_file(f) for f in bag.files]):
        for ch in summary.channels.values():
            if ch.topic in out:
                continue
            schema = summary.schemas.get(ch.schema_id)
            try:
                profiles = yaml.safe_load(ch.metadata.get("offered_qos_profiles", "[]")) or []
            except yaml.YAMLError:
                raise BagError(f, f"{ch.topic}: offered_qos_profiles is not YAML") from None
            out[ch.topic] = TopicInfo(ch.topic, schema.name if schema is not None else "", profiles,
                                      ch.metadata.get("topic_type_hash", ""))
    return out


def _file_messages(f: Path, topic_names):
    try:
        with open(f, "rb") as fh:
            for schema, channel, msg in file_messages(fh, topic_names, log_time_order=True):
                yield msg.log_time, channel.topic, schema.name if schema is not None else "", msg.data, msg.publish_time
    except READ_ERRORS as exc:
        raise damaged(f, exc) from None


def messages(bag, topic_names=None):
    """(topic, type, data bytes, log_time_ns, publish_time_ns), in log-time order (over all the
    bag's files)."""
    bag = _bag(bag)
    streams = [_file_messages(f, topic_names) for f in bag.files]
    for log_ns, topic, type_name, data, publish_ns in heapq.merge(*streams, key=lambda m: m[0]):
        yield topic, type_name, data, log_ns, publish_ns


def run_metadata(bag) -> tuple[str, dict]:
    """(scenario YAML text, run description) that the recorder stored in the bag."""
    bag = _bag(bag)
    for f in bag.files:
        try:
            with open(f, "rb") as fh:
                records = [rec for rec in mcap_reader(fh).iter_metadata() if rec.name == RUN_METADATA]
        except READ_ERRORS as exc:
            raise damaged(f, exc) from None
        for rec in records:
            try:
                run = json.loads(rec.metadata["run"])
                text = rec.metadata["scenario_yaml"]
            except (KeyError, ValueError):
                raise BagError(f, f"its '{RUN_METADATA}' record lacks a scenario_yaml or a JSON run") from None
            if not isinstance(run, dict):
                raise BagError(f, f"its '{RUN_METADATA}' record's run is not a JSON object")
            return text, run
    raise BagError(bag.path, f"not recorded by ppc-formation (no '{RUN_METADATA}' metadata record)")


@dataclass(frozen=True)
class Recovered:
    messages: int
    topics: int
    cut: str | None  # why reading stopped before the end of the file (None: it was complete)
    skipped: tuple = ()  # byte offsets of the chunks left out: their CRC failed
    orphans: int = 0  # messages left out: the record of their channel was in a chunk left out
    unverified: int = 0  # messages outside chunks left out: the data section's CRC failed


def _summary_of(src) -> object | None:
    """The summary of a complete .mcap whose summary CRC holds (check_file), else None: it
    names every channel, also those whose records were in a chunk that recovery leaves out."""
    try:
        return check_file(Path(src))
    except BagError:
        return None


def recover(src_mcap, dst_dir) -> Recovered:
    """Copy every complete record of a truncated .mcap (its writer was killed) into a new,
    complete bag directory: schemas as recorded, channels with their QoS and type hash, every
    message, our run record. A chunk whose CRC fails is left out and the rest kept (a complete
    file's summary still names the channels whose records were in it). When no message is
    complete, nothing is left at dst_dir."""
    import shutil

    from mcap.records import Channel, Message, Metadata, Schema

    from .writer import BagWriter

    out = BagWriter(Path(dst_dir))
    schemas, channels = {}, {}

    def add_channel(rec) -> None:
        if rec.id in channels or rec.schema_id not in schemas:
            return
        try:
            profiles = yaml.safe_load(rec.metadata.get("offered_qos_profiles", "[]")) or []
        except yaml.YAMLError:
            profiles = []
        sch = schemas[rec.schema_id]
        out.add_topic(rec.topic, sch.name, profiles, rec.metadata.get("topic_type_hash", ""),
                      schema=(sch.encoding, sch.data))
        channels[rec.id] = rec

    n, orphans, cut, skipped, loose = 0, 0, [], [], []
    try:
        summary = _summary_of(src_mcap)
        if summary is not None:
            schemas.update(summary.schemas)
            for ch in summary.channels.values():
                add_channel(ch)
        with open(src_mcap, "rb") as fh:
            for rec, in_chunk in file_records(Path(src_mcap), fh, skipped=skipped, cut=cut):
                if isinstance(rec, Schema):
                    schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Channel):
                    add_channel(rec)
                elif isinstance(rec, Message) and rec.channel_id not in channels:
                    orphans += 1
                elif isinstance(rec, Message) and not in_chunk:
                    loose.append(rec)  # no chunk CRC: written once the data section's CRC is known
                elif isinstance(rec, Message):
                    out.write(channels[rec.channel_id].topic, rec.data, rec.log_time, rec.publish_time)
                    n += 1
                elif isinstance(rec, Metadata) and rec.name == RUN_METADATA:
                    try:
                        out.add_run_metadata(rec.metadata["scenario_yaml"], json.loads(rec.metadata["run"]))
                    except (KeyError, ValueError):
                        pass  # a damaged run record: the messages are still worth having
        unverified = len(loose) if cut and cut[0] == DATA_CRC_FAILED else 0
        for rec in loose[:len(loose) - unverified]:  # a truncated file's: no CRC to check, kept as read
            out.write(channels[rec.channel_id].topic, rec.data, rec.log_time, rec.publish_time)
            n += 1
        out.close()
    except BaseException:
        shutil.rmtree(out.directory, ignore_errors=True)
        raise
    if n == 0:
        shutil.rmtree(out.directory)
    return Recovered(n, len(channels), cut[0] if cut else None, tuple(skipped), orphans, unverified)


__all__ = ["TopicInfo", "Recovered", "topics", "messages", "run_metadata", "recover", "write_metadata"]
