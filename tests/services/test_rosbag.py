"""ROS 2 recordings (``services.recording.rosbag``) without a Zenoh network: what the sink
writes, read back by ``rosbags``' own readers; what it refuses; and how a replay rebuilds the
samples a bag does not keep whole."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh.ext
from pydantic import ValidationError
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from protocols.codec import encode
from protocols.keys import parse_truth_key, truth_key
from protocols.messages import GroundTruth
from protocols.ros2 import TOPICS, topic_key, type_name_of
from services.recording.rosbag import (
    BagMessage,
    RosbagSink,
    SampleRebuilder,
    bag_metadata,
    is_rosbag,
    read_bag,
)
from services.recording.settings import RecorderSettings
from services.ros2.wire import Attachment

ODOM = topic_key(0, "r1", "odom", TOPICS["odom"].type)
SCAN = topic_key(0, "r1", "landmarks", TOPICS["scan"].type)


def _attachment(seq: int) -> bytes:
    return zenoh.ext.z_serialize(
        (zenoh.ext.Int64(seq), zenoh.ext.Int64(0), b"\x07" * 16)
    ).to_bytes()


def _odometry(theirs, stamp: float) -> bytes:
    t = theirs.types
    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)

    message = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=int(stamp), nanosec=0), frame_id="odom"
        ),
        child_frame_id="r1/base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.zeros(36),
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36),
        ),
    )
    return bytes(theirs.serialize_cdr(message, "nav_msgs/msg/Odometry"))


def _settings(tmp_path, **extra) -> RecorderSettings:
    return RecorderSettings(**{"output": tmp_path, "name": "bag", "protocol": "ros2", **extra})


def test_a_bag_holds_the_topics_and_the_truth_and_rosbags_reads_it_whole(tmp_path, theirs):
    sink = RosbagSink(_settings(tmp_path), {"estimator": {"algorithm": "fastslam2"}})
    sink.open()
    for seq in range(1, 6):
        sink.write(ODOM, _odometry(theirs, seq), seq * 10**9, _attachment(seq))
    truth = GroundTruth(robot_id="r1", session=1, seq=0, stamp=2.5, wall_time=1e9, x=3.0,
                        y=-1.0, heading=0.5, speed=1.0, steer=0.0)  # fmt: skip
    sink.write(truth_key("r1"), encode(truth), 6 * 10**9, None)
    sink.close()
    bag = tmp_path / "bag"
    assert is_rosbag(bag) and is_rosbag(bag / "bag.mcap") and sink.messages == 6
    # rosbags learns every type from the bag itself, from a store without ours
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        got = [(c.topic, reader.deserialize(d, c.msgtype)) for c, _, d in reader.messages()]
    assert [topic for topic, _ in got] == ["/r1/odom"] * 5 + ["/r1/truth/pose"]
    assert got[0][1].pose.pose.position.x == 1.0 and got[4][1].header.stamp.sec == 5
    pose = got[5][1]
    assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == (2, 500_000_000)
    assert (pose.pose.position.x, pose.pose.position.y) == (3.0, -1.0)
    assert bag_metadata(bag)["estimator"] == {"algorithm": "fastslam2"}
    assert bag_metadata(bag / "bag.mcap")["recording"] == {"part": "0"}
    assert [m.topic for m in read_bag(bag)] == [topic for topic, _ in got]


def test_what_rmw_zenoh_would_not_take_is_counted_and_not_recorded(tmp_path, theirs):
    sink = RosbagSink(_settings(tmp_path), {})
    good = _odometry(theirs, 1)
    sink.write(ODOM, good, 1, None)  # no attachment
    sink.write(ODOM, good, 2, b"\x01\x02")  # not an attachment
    sink.write(ODOM, good[:-8], 3, _attachment(1))  # cut short
    sink.write("0/r1/odom/not_a_type/RIHS01_0", good, 4, _attachment(1))  # no DDS type name
    sink.write("0/r1/x/foo_msgs::msg::dds_::Bar_/RIHS01_0", good, 5, _attachment(1))  # unknown
    sink.write(truth_key("r1"), b"{", 6, None)  # truth that is not JSON
    sink.write(ODOM, good, 7, _attachment(1))
    sink.close()
    assert sink.messages == 1 and sum(sink.malformed.counts.values()) == 6


def test_a_ros2_recorder_records_every_robot_s_topics_and_refuses_lz4(tmp_path):
    keys = _settings(tmp_path, ros_domain=7).recorded_keys()
    assert "7/*/odom/nav_msgs::msg::dds_::Odometry_/*" in keys and "pcsa/*/truth/pose" in keys
    assert len(keys) == len(TOPICS) + 1
    assert RecorderSettings().recorded_keys() == ["pcsa/**"]
    with pytest.raises(ValidationError, match="compression"):
        _settings(tmp_path, compression="lz4")


def test_key_names_parse_back():
    assert type_name_of(TOPICS["odom"].type.dds_name) == "nav_msgs/msg/Odometry"
    assert type_name_of("nav_msgs::msg::Odometry_") is None
    assert type_name_of("a::msg::dds_::_") is None
    assert parse_truth_key(truth_key("r7")) == "r7"
    assert parse_truth_key("pcsa/r7/robot/odom") is None
    assert parse_truth_key("pcsa/r 7/truth/pose") is None


def _bag_message(topic: str) -> BagMessage:
    return BagMessage(topic, "x", 0, b"")


def test_a_replay_infers_the_sequence_numbers_a_bag_does_not_keep():
    rebuild = SampleRebuilder(0, 0.025)

    def seq_of(topic, stamp):
        made = rebuild.sample(_bag_message(topic), stamp)
        assert made is not None
        return Attachment.decode(made[2]).seq

    assert seq_of("/r1/odom", 1.000) == 1  # rmw_zenoh's first
    assert seq_of("/r1/odom", 1.025) == 2
    assert seq_of("/r1/odom", 1.100) == 5  # two lost before the recorder: a gap of two
    assert seq_of("/r1/odom", 1.090) == 6  # late: one on, no gap invented
    assert [seq_of("/r1/landmarks", s) for s in (1.0, 2.0, 5.0)] == [1, 2, 3]  # one by one
    assert seq_of("/r2/odom", 9.0) == 1  # each robot its own
    assert rebuild.sample(_bag_message("/r1/cmd_vel"), 1.0) is None
    key, _, _ = rebuild.sample(_bag_message("/r2/odom"), 9.025)
    assert key == topic_key(0, "r2", "odom", TOPICS["odom"].type)


def test_a_replay_puts_each_robot_s_telemetry_back_in_the_order_it_was_sent(monkeypatch):
    import services.recording.rosbag as rosbag

    stamps = {}
    monkeypatch.setattr(rosbag, "stamp_of", lambda m: stamps[id(m)])
    monkeypatch.setattr(rosbag, "REORDER_WINDOW", 4)
    monkeypatch.setattr(rosbag, "RESTART_GAP", 1.0)

    def made(topic, stamp):
        message = BagMessage(topic, "x", 0, b"")
        stamps[id(message)] = stamp
        return message

    heard = [
        made("/r1/odom", 1.0),
        made("/r1/landmarks", 1.2),  # heard before its odometry …
        made("/r1/odom", 1.2),
        made("/r1/odom", 1.4),
        made("/r1/landmarks", 1.0),  # … and one heard after the next odometry
        made("/r1/truth/pose", 0.0),  # passes through at once
        made("/r2/odom", 1.0),  # another robot's: its own order
        made("/r1/odom", 1.6),
        made("/r1/odom", 1.8),
        made("/r1/odom", 0.025),  # the robot restarted: what was held goes first
        made("/r1/landmarks", 0.025),
    ]
    out = [(m.topic, s) for m, s in rosbag.in_robot_order(heard)]
    assert [o for o in out if o[0] == "/r1/truth/pose"] == [("/r1/truth/pose", None)]
    robot1 = [(topic.rsplit("/", 1)[-1], s) for topic, s in out if topic.startswith("/r1/o")
              or topic.startswith("/r1/l")]  # fmt: skip
    assert robot1 == [
        ("odom", 1.0), ("landmarks", 1.0), ("odom", 1.2), ("landmarks", 1.2), ("odom", 1.4),
        ("odom", 1.6), ("odom", 1.8), ("odom", 0.025), ("landmarks", 0.025),
    ]  # fmt: skip
    assert ("/r2/odom", 1.0) in out and len(out) == len(heard)
    # the window bounds what is held: with 4, the first odometry is let go by the fifth
    assert out.index(("/r1/odom", 1.0)) < out.index(("/r1/truth/pose", None))


def test_the_recording_parts_metadata_is_json_in_custom_data(tmp_path):
    sink = RosbagSink(_settings(tmp_path, name="part{index}"), {"link": {"a": "1"}})
    sink.open()
    sink.close()
    text = (tmp_path / "part0" / "metadata.yaml").read_text()
    assert "custom_data" in text and "pcsa-link.link" in text
    assert bag_metadata(tmp_path / "part0")["link"] == {"a": "1"}


def test_a_rotated_recording_is_one_whole_bag_per_part(tmp_path, theirs):
    sink = RosbagSink(_settings(tmp_path, rotate_seconds=1e-9), {})
    sink.write(ODOM, _odometry(theirs, 1), 1, _attachment(1))
    sink.maybe_rotate()  # older than a nanosecond: the bag is closed whole
    sink.write(ODOM, _odometry(theirs, 2), 2, _attachment(2))
    sink.close()
    assert [p.name for p in sink.files] == ["bag", "bag-1"]
    for part in sink.files:
        assert [m.topic for m in read_bag(part)] == ["/r1/odom"]
    assert bag_metadata(sink.files[1])["recording"] == {"part": "1"}


def test_a_hostile_bag_is_replayed_with_what_is_wrong_counted_not_fatal(tmp_path, theirs):
    """A bag made by rosbags' own writer, not ours: a topic no ROS name can carry, odometry
    on a landmarks topic and on the truth's, stamps far ahead and negative."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from services.estimator.settings import EstimatorSettings
    from services.recording.rosbag import replay_rosbag

    with Writer(tmp_path / "hostile", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic in ["/r 1/odom", "/odom", "/r1/odom", "/r1/landmarks", "/r1/truth/pose"]:
            connection = writer.add_connection(topic, "nav_msgs/msg/Odometry", typestore=theirs)
            for index, sec in enumerate([1, 2**31 - 1, -5, 3]):
                writer.write(connection, index + 1, _odometry(theirs, sec))
    settings = EstimatorSettings(insecure=True, protocol="ros2", publish_estimates=False)
    result = replay_rosbag(tmp_path / "hostile", settings).summary()
    odometry = result["robots"]["r1"]["stats"]["messages"]["odom"]
    assert odometry["received"] == 3 and odometry["applied"] == 1  # the far and the negative
    assert odometry["implausible"] == 2  # stamps refused as the core refuses them live
    assert result["robots"]["r1"]["compared_with_truth"] == 0  # no PoseStamped truth in it
