"""The live view: `run_formation.py --foxglove PORT` streams every topic over the Foxglove
WebSocket protocol. A plain WebSocket client (the `websockets` package, not the SDK) receives
/world/poses as raw CDR and decodes it with the ros2msg schema the server advertised."""
import asyncio
import json
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import CONFIG, ROOT

pytestmark = pytest.mark.ros

WANT = 30  # /world/poses messages to receive
# The bridge advertises a channel when it discovers the topic, so some come after the first
# poses: the client reads until it has WANT poses *and* these channels, or the deadline.
CHANNELS = ("/clock", "/world/poses", "/agent_1/neighbors", "/agent_5/cmd_vel", "/agent_2/edges",
            "/formation/markers")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _client(port: int, deadline: float, launcher):
    import websockets

    while True:  # the bridge starts with the run's nodes
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise
            await asyncio.sleep(0.2)
    channels, received, sub_ids, delivering = {}, [], [], None

    async def subscribe(channel_id):
        sub_ids.append(7 + len(sub_ids))
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_ids[-1], "channelId": channel_id}]}))

    async with ws:
        while (len(received) < WANT or not set(CHANNELS) <= channels.keys()) and time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                # foxglove-sdk's server can refuse a subscription that follows its advertisement at
                # once ("attempted to subscribe to unknown channel", once in a full suite here):
                # a client that hears nothing subscribes again
                if sub_ids and not received:
                    await subscribe(channels["/world/poses"]["id"])
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] == "/world/poses":
                            await subscribe(ch["id"])
            elif frame[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, _log_ns = struct.unpack_from("<IQ", frame, 1)
                assert sid in sub_ids
                delivering = sid if delivering is None else delivering
                if sid != delivering:
                    continue  # the messages of one subscription only, should two have been granted
                if len(received) < WANT:
                    received.append(bytes(frame[13:]))
    return channels, received


def test_live_view_streams_world_poses_over_the_foxglove_websocket(tmp_path):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    port = _free_port()
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "run_formation.py"),
                          str(CONFIG / "pentagon_realtime.yaml"), "--mode", "realtime", "--duration", "4",
                          "--frame-seed", "7", "--no-record", "--no-plots", "--out", str(out), "--foxglove", str(port)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        try:
            channels, received = asyncio.run(_client(port, time.monotonic() + 60, p))
        except OSError:
            channels, received = {}, []
        text, _ = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, text
    assert len(received) == WANT, (len(received), sorted(channels))
    for topic in CHANNELS:
        assert topic in channels, sorted(channels)
        assert channels[topic]["encoding"] == "cdr" and channels[topic]["schemaEncoding"] == "ros2msg"
    ch = channels["/world/poses"]
    assert ch["schemaName"] == "geometry_msgs/msg/PoseArray"
    decode = DecoderFactory().decoder_for("cdr", Schema(id=1, name=ch["schemaName"], encoding="ros2msg",
                                                        data=ch["schema"].encode()))
    z = np.load(out / "trajectory.npz")
    steps = []
    for raw in received:
        msg = decode(raw)
        assert msg.header.frame_id == "world" and len(msg.poses) == 5
        k = int(round((msg.header.stamp.sec + msg.header.stamp.nanosec / 1e9) * 100.0))
        steps.append(k)
        np.testing.assert_allclose([[pp.position.x, pp.position.y] for pp in msg.poses], z["q"][k], atol=1e-12)
    assert steps == sorted(steps) and len(set(steps)) == WANT
