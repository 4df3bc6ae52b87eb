"""The live run on Foxglove's WebSocket protocol: a client of our own receives every channel a
recording has, from the `foxglove` service that `pcsa-link up` starts."""

import json
import signal
import struct
import time

import httpx2
import pytest
from websockets.sync.client import connect

from tests.integration.conftest import wait_for
from tests.integration.test_up import answers, stop_up, up

pytestmark = pytest.mark.integration

CHANNELS = {
    "pcsa/r1/robot/odom",
    "pcsa/r1/robot/scan",
    "pcsa/r1/robot/status",
    "pcsa/r1/estimate/pose",
    "pcsa/r1/foxglove/estimate_pose",
    "pcsa/r1/foxglove/truth_pose",
    "pcsa/r1/foxglove/estimate_trajectory",
    "pcsa/r1/foxglove/truth_trajectory",
    "pcsa/r1/foxglove/landmarks",
    "pcsa/r1/foxglove/log",
    "pcsa/_link/uplink/stats",  # the link's counts, once a second
    "pcsa/_link/downlink/stats",
}


def _connect(uri, deadline):
    while True:
        try:
            return connect(uri, subprotocols=["foxglove.sdk.v1"], open_timeout=2)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_a_foxglove_client_receives_every_channel_of_a_recording_live():
    process, log, ports = up("--time-scale", "4")
    try:
        wait_for(answers(process, log, f"http://127.0.0.1:{ports['--api-port']}/readyz"), 60.0,
                 "the stack up")  # fmt: skip
        uri = f"ws://127.0.0.1:{ports['--foxglove-port']}"
        with _connect(uri, time.monotonic() + 20) as ws:
            channels, schemas = {}, {}
            deadline = time.monotonic() + 30
            while not set(channels) >= CHANNELS and time.monotonic() < deadline:
                frame = ws.recv(timeout=5)
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message["op"] == "advertise":
                        for channel in message["channels"]:
                            channels[channel["topic"]] = channel["id"]
                            schemas[channel["topic"]] = (channel["encoding"], channel["schemaName"])
            assert set(channels) >= CHANNELS, sorted(set(CHANNELS) - set(channels))
            assert schemas["pcsa/r1/foxglove/estimate_pose"] == ("json", "foxglove.PoseInFrame")
            assert schemas["pcsa/r1/robot/odom"] == ("json", "pcsa.Odometry")
            assert schemas["pcsa/_link/uplink/stats"] == ("json", "pcsa.LinkStatsMessage")
            wanted = {i: topic for i, topic in enumerate(sorted(CHANNELS), start=1)}
            ws.send(json.dumps({
                "op": "subscribe",
                "subscriptions": [{"id": i, "channelId": channels[t]} for i, t in wanted.items()],
            }))  # fmt: skip
            # a state change for the log channel: the command link cut for 1.5 s (holding)
            outage = httpx2.post(
                f"http://127.0.0.1:{ports['--link-port']}/links/uplink/outage",
                json={"seconds": 1.5},
                timeout=5,
            )
            assert outage.status_code == 200, outage.text
            received = {}
            deadline = time.monotonic() + 60
            while len(received) < len(wanted) and time.monotonic() < deadline:
                frame = ws.recv(timeout=5)
                if isinstance(frame, bytes) and frame[0] == 0x01:  # a message data frame
                    subscription, _stamp = struct.unpack_from("<IQ", frame, 1)
                    topic = wanted[subscription]
                    if topic not in received:  # decoded once: a slow reader gets frames dropped
                        received[topic] = json.loads(frame[13:])
        missing = set(wanted.values()) - set(received)
        assert not missing, f"no message on {sorted(missing)}"
        # signed telemetry arrives as its JSON; the derived messages are Foxglove's types
        assert received["pcsa/r1/robot/odom"]["robot_id"] == "r1"
        assert received["pcsa/r1/foxglove/estimate_pose"]["frame_id"] == "map"
        assert "entities" in received["pcsa/r1/foxglove/landmarks"]
        assert received["pcsa/_link/downlink/stats"]["delivered"] > 0
    finally:
        text = stop_up(process, log, signal.SIGTERM)
    assert "Traceback" not in text, text[-3000:]
