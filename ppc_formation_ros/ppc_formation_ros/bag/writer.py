"""Writing a rosbag2 bag directory: `<name>_0.mcap` plus a version 9 `metadata.yaml`.

The .mcap is what rosbag2_storage_mcap writes: profile `ros2`, chunked with message indexes and
a Statistics record, schemas `ros2msg`, channels `cdr` with `offered_qos_profiles` and
`topic_type_hash` metadata, and message data the CDR bytes exactly as received.
`flush()` finishes the current chunk, so a hard kill loses at most what came after the last
flush; `recover()` turns such a truncated file back into a complete bag.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from .qos_yaml import profiles_yaml
from .schema import ros2msg_schema

RUN_METADATA = "ppc_formation"  # an MCAP metadata record: the scenario and the run description


@dataclass
class _Topic:
    name: str
    type: str
    channel: int
    profiles: list
    type_hash: str
    count: int = 0


@dataclass
class BagWriter:
    directory: Path
    chunk_size: int = 256 * 1024
    topics: dict = field(default_factory=dict)

    def __post_init__(self):
        self.directory = Path(self.directory)
        self.directory.mkdir(parents=True, exist_ok=False)
        self.name = self.directory.name
        self.path = self.directory / f"{self.name}_0.mcap"
        self._fh = open(self.path, "wb")
        self._w = Writer(self._fh, chunk_size=self.chunk_size, compression=CompressionType.NONE)
        self._w.start(profile="ros2", library="ppc_formation")
        self._schemas: dict[str, int] = {}
        self.start_ns = None
        self.end_ns = None
        self.count = 0
        self.custom_data: dict[str, str] = {}

    def add_topic(self, name: str, type_name: str, profiles: list[dict], type_hash: str = "",
                  schema: tuple[str, bytes] | None = None) -> None:
        """schema: (encoding, data) to copy as recorded (recovery); default: ros2msg from the
        installed .msg files."""
        if name in self.topics:
            return
        if type_name not in self._schemas:
            encoding, data = schema if schema is not None else ("ros2msg", ros2msg_schema(type_name).encode())
            self._schemas[type_name] = self._w.register_schema(name=type_name, encoding=encoding, data=data)
        ch = self._w.register_channel(topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
                                      metadata={"offered_qos_profiles": profiles_yaml(profiles),
                                                "topic_type_hash": type_hash})
        self.topics[name] = _Topic(name, type_name, ch, profiles, type_hash)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        t = self.topics[topic]
        self._w.add_message(channel_id=t.channel, log_time=log_time_ns, data=data,
                            publish_time=publish_time_ns, sequence=t.count)
        t.count += 1
        self.count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def add_run_metadata(self, scenario_yaml: str, run: dict) -> None:
        self._w.add_metadata(RUN_METADATA, {"scenario_yaml": scenario_yaml, "run": json.dumps(run)})
        self.custom_data = {"ppc_formation.run": json.dumps(run)}

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.finish()
        self._fh.close()
        write_metadata(self.directory, self.path.name, self.topics.values(), self.start_ns, self.end_ns,
                       self.count, self.custom_data)


def write_metadata(directory: Path, file_name: str, topics, start_ns, end_ns, count, custom_data=None) -> None:
    start = int(start_ns or 0)
    duration = int((end_ns or 0) - start) if count else 0
    info = {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": int(count),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                "offered_qos_profiles": t.profiles, "type_description_hash": t.type_hash},
             "message_count": int(t.count)} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": int(count)}],
        "custom_data": dict(custom_data or {}),
        "ros_distro": "jazzy",
    }
    (Path(directory) / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info},
                                                                   sort_keys=False))
