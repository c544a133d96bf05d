"""Subscriptions that no executor services, taken in batches: the recorder's way to hear every topic.

An executor wakes its thread for every message, and on this kind of machine each wake-up runs
with cold caches (docs/performance.md): a recorder of the 1 kHz pentagon hears 16 messages a
step, and woken 16 times a step it cost more CPU than the world. Here the subscriptions live
on a second node of the same context that is never added to an executor. Fast DDS receives,
acknowledges and keeps their samples (KEEP_ALL queues) until `drain()` takes them all.

`drain()` returns every message taken, in the order of receipt across topics (DDS's received
timestamp; each topic keeps its own order), each with its source timestamp: what rosbag2
records as publish_time, which an EventsExecutor callback cannot get (docs/bags.md), and its
writer's publication sequence number, whose gaps are messages lost (nodes/recorder.py).
"""
from __future__ import annotations

import heapq
from typing import NamedTuple

import rclpy
from rclpy.node import Node


class Taken(NamedTuple):
    received_ns: int  # DDS receive time (wall clock)
    topic: str
    data: bytes  # the CDR bytes as received
    source_ns: int  # DDS source timestamp (the writer's wall clock at publication)
    seq: int  # the writer's publication sequence number (1, 2, ... per writer)


class Tap:
    def __init__(self, owner: Node, name: str):
        # its own arguments only: the owner's parameter file names the owner
        self.node = rclpy.create_node(name, namespace=owner.get_namespace(), context=owner.context,
                                      use_global_arguments=False, start_parameter_services=False,
                                      enable_rosout=False)  # it never logs: one endpoint less per tap
        self.subs = {}

    def subscribe(self, msg_type, topic: str, qos):
        sub = self.node.create_subscription(msg_type, topic, _never_called, qos, raw=True)
        self.subs[topic] = sub
        return sub

    def drain(self) -> list[Taken]:
        batches = []
        for topic, sub in self.subs.items():
            got = []
            with sub.handle:
                take, msg_type = sub.handle.take_message, sub.msg_type
                while (item := take(msg_type, True)) is not None:
                    data, info = item
                    got.append(Taken(info["received_timestamp"], topic, data, info["source_timestamp"],
                                     info["publication_sequence_number"]))
            if got:
                batches.append(got)
        if len(batches) == 1:
            return batches[0]
        return list(heapq.merge(*batches, key=_received))

    def destroy(self) -> None:
        self.node.destroy_node()


def _received(t: Taken) -> int:
    return t.received_ns


def _never_called(_msg) -> None:  # the tap's node is never spun
    raise AssertionError("a Tap subscription was serviced by an executor")
