"""The live Foxglove bridge in-process (no Zenoh, no server): channels as a recording has them,
bounded, malformed input counted."""

import foxglove

from protocols.codec import encode
from protocols.messages import GroundTruth
from services.recording.foxglove import FoxgloveBridge
from tests.services.test_estimator_api import telemetry


def truth(robot_id, k):
    return GroundTruth(
        robot_id=robot_id, session=1, seq=k, stamp=0.1 * (k + 1), wall_time=1.0,
        x=0.5 * k, y=0.0, heading=0.0, speed=3.0, steer=0.0,
    )  # fmt: skip


def test_the_bridge_makes_a_recordings_channels_and_counts_what_it_drops():
    bridge = FoxgloveBridge(context=foxglove.Context())
    _, messages = telemetry(20)
    for i, (key, payload) in enumerate(messages):
        bridge.on_message(key, payload, 1_000 + i)
    for k in range(5):
        bridge.on_message("pcsa/r1/truth/pose", encode(truth("r1", k)), 2_000_000_000 * (k + 1))
    assert {"pcsa/r1/robot/odom", "pcsa/r1/robot/scan"} <= set(bridge.channels)
    assert {"pcsa/r1/foxglove/truth_pose", "pcsa/r1/foxglove/truth_trajectory"} <= set(
        bridge.channels
    )
    assert bridge.channels["pcsa/r1/robot/odom"].schema_name() == "pcsa.Odometry"
    before = bridge.logged
    bridge.on_message("pcsa/r1/robot/odom", b"{not json", 5)
    bridge.on_message("pcsa/_recorder/stats", b"{}", 6)  # no message type: not a channel
    assert bridge.logged == before and bridge.malformed.counts == {"odom": 1}


def test_a_publisher_inventing_robots_cannot_grow_the_bridge_without_bound():
    bridge = FoxgloveBridge(context=foxglove.Context(), max_channels=6)
    for n in range(50):
        bridge.on_message(f"pcsa/x{n}/truth/pose", encode(truth(f"x{n}", 0)), 1_000)
    assert len(bridge.channels) == 6
    assert bridge.malformed.counts["channel"] >= 44
