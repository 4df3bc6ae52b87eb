"""Our messages as ROS 2 messages and back (``rosbags``' message classes).

- ``cmd_vel`` is a ``Twist``: forward speed ``linear.x`` and turn rate ``angular.z``. Our
  simulated robot is a bicycle, so it steers ``G = asin(ω·B/V)`` (``steer_for``), clipped to
  its largest angle; at V = 0 it cannot turn and keeps its wheels straight.
- ``odom`` is a ``nav_msgs/Odometry``: the robot's dead-reckoned pose from its own measured
  controls, and its measured speed and turn rate with their covariance. The estimator reads
  the twist and the stamp: a period is the time since the previous message.
- ``landmarks`` is our ``pcsa_link_msgs/LandmarkScan`` (an unknown id is −1).
- The estimate is a ``PoseWithCovarianceStamped``, the map a ``MarkerArray`` (a sphere per
  landmark, 2σ across, orange where the gate calls it a suspect), the path a ``Path``.
- The robot's state is a ``DiagnosticArray`` (OK driving, WARN holding: braking or stopped,
  ERROR for a comms-lost or e-stop latch), and ``estop`` a ``std_msgs/Bool``.

Stamps: ``builtin_interfaces/Time`` from our seconds (the robot's telemetry time).
Covariances: ROS's 6×6 over (x, y, z, roll, pitch, yaw), row-major; ours fill (x, y, yaw) and
the rest is marked unknown with a variance of 1e6, as REP 105 robots do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from protocols.messages import (
    GroundTruth,
    LandmarkMap,
    LandmarkScan,
    Observation,
    PoseEstimate,
    RobotState,
    RobotStatus,
)
from services.ros2.wire import ros_class

__all__ = [
    "COUNTERS",
    "UNKNOWN_VARIANCE",
    "diagnostics_from_status",
    "markers_from_map",
    "odometry_message",
    "path_message",
    "planar_of",
    "pose_message",
    "scan_from_ros",
    "scan_message",
    "seconds_of",
    "status_from_diagnostics",
    "steer_for",
    "time_of",
    "truth_message",
    "twist_message",
    "twist_of",
]

UNKNOWN_VARIANCE = 1e6  # z, roll and pitch of a planar robot
_XYYAW = (0, 1, 5)  # where x, y and yaw sit in ROS's 6×6


def time_of(seconds: float) -> Any:
    """``builtin_interfaces/Time`` of ``seconds`` (≥ 0), to the nanosecond."""
    total = round(seconds * 1e9)
    return ros_class("builtin_interfaces/msg/Time")(sec=total // 10**9, nanosec=total % 10**9)


def seconds_of(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _header(seconds: float, frame: str) -> Any:
    return ros_class("std_msgs/msg/Header")(stamp=time_of(seconds), frame_id=frame)


def _vector(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return ros_class("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def _pose(x: float, y: float, heading: float) -> Any:
    point = ros_class("geometry_msgs/msg/Point")(x=x, y=y, z=0.0)
    half = 0.5 * heading
    turn = ros_class("geometry_msgs/msg/Quaternion")(
        x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)
    )
    return ros_class("geometry_msgs/msg/Pose")(position=point, orientation=turn)


def _covariance6(planar: Sequence[Sequence[float]]) -> Any:
    """ROS's 6×6 (a float64[36]) with ``planar`` (3×3 over x, y, yaw) in its place."""
    out = np.diag([UNKNOWN_VARIANCE] * 6)
    for i, row in enumerate(_XYYAW):
        for j, column in enumerate(_XYYAW):
            out[row, column] = planar[i][j]
    return out.reshape(36)


def twist_message(speed: float, turn_rate: float) -> Any:
    return ros_class("geometry_msgs/msg/Twist")(
        linear=_vector(x=speed), angular=_vector(z=turn_rate)
    )


def twist_of(twist: Any) -> tuple[float, float]:
    """(forward speed, turn rate); a ValueError names a field that is not finite."""
    speed, turn = float(twist.linear.x), float(twist.angular.z)
    if not (math.isfinite(speed) and math.isfinite(turn)):
        raise ValueError(f"a Twist must be finite, got linear.x={speed}, angular.z={turn}")
    return speed, turn


def steer_for(speed: float, turn_rate: float, wheelbase: float, max_steer: float) -> float:
    """The bicycle's steering angle that turns at ``turn_rate`` at ``speed`` (its heading
    changes at V·sin(G)/B), within ±``max_steer``; straight when it stands still."""
    if speed == 0.0:
        return 0.0
    ratio = turn_rate * wheelbase / speed
    return max(-max_steer, min(max_steer, math.asin(max(-1.0, min(1.0, ratio)))))


def odometry_message(
    seconds: float,
    frames: tuple[str, str],
    pose: tuple[float, float, float],
    pose_covariance: Sequence[Sequence[float]],
    speed: float,
    turn_rate: float,
    twist_variances: tuple[float, float],
) -> Any:
    """``nav_msgs/Odometry``: ``frames`` = (odom frame, base frame)."""
    odom, base = frames
    with_cov = ros_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(*pose), covariance=_covariance6(pose_covariance)
    )
    v, w = twist_variances
    planar = [[v, 0.0, 0.0], [0.0, UNKNOWN_VARIANCE, 0.0], [0.0, 0.0, w]]
    twist = ros_class("geometry_msgs/msg/TwistWithCovariance")(
        twist=twist_message(speed, turn_rate), covariance=_covariance6(planar)
    )
    return ros_class("nav_msgs/msg/Odometry")(
        header=_header(seconds, odom), child_frame_id=base, pose=with_cov, twist=twist
    )


def scan_message(scan: LandmarkScan, frame: str) -> Any:
    observation = ros_class("pcsa_link_msgs/msg/LandmarkObservation")
    seen = [
        observation(
            landmark_id=-1 if o.landmark_id is None else o.landmark_id,
            range=o.range,
            bearing=o.bearing,
        )
        for o in scan.observations
    ]
    return ros_class("pcsa_link_msgs/msg/LandmarkScan")(
        header=_header(scan.stamp, frame), seq=scan.seq, observations=seen
    )


def scan_from_ros(
    message: Any, robot_id: str, session: int, seq: int | None = None
) -> LandmarkScan:
    """Our ``LandmarkScan``, numbered ``seq`` (the attachment's) or else by the message's own
    ``seq`` (validated: a bad number, range or bearing is a ValueError)."""
    return LandmarkScan(
        robot_id=robot_id,
        session=session,
        seq=int(message.seq) if seq is None else seq,
        stamp=seconds_of(message.header.stamp),
        observations=[
            Observation(
                landmark_id=None if o.landmark_id < 0 else int(o.landmark_id),
                range=float(o.range),
                bearing=float(o.bearing),
            )
            for o in message.observations
        ],
    )


def pose_message(pose: PoseEstimate, frame: str) -> Any:
    with_cov = ros_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(pose.x, pose.y, pose.heading), covariance=_covariance6(pose.covariance)
    )
    return ros_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=_header(pose.stamp, frame), pose=with_cov
    )


def planar_of(pose: Any) -> tuple[float, float, float]:
    """(x, y, heading) of a ``geometry_msgs/Pose`` turned about z only."""
    q = pose.orientation
    return float(pose.position.x), float(pose.position.y), 2.0 * math.atan2(q.z, q.w)


def truth_message(truth: GroundTruth, frame: str) -> Any:
    """The simulator's true pose as a ``geometry_msgs/PoseStamped`` (for a recording)."""
    return ros_class("geometry_msgs/msg/PoseStamped")(
        header=_header(truth.stamp, frame), pose=_pose(truth.x, truth.y, truth.heading)
    )


def path_message(poses: Sequence[Sequence[float]], seconds: float, frame: str) -> Any:
    """``nav_msgs/Path`` of (t, x, y, heading) rows."""
    stamped = ros_class("geometry_msgs/msg/PoseStamped")
    return ros_class("nav_msgs/msg/Path")(
        header=_header(seconds, frame),
        poses=[stamped(header=_header(t, frame), pose=_pose(x, y, h)) for t, x, y, h in poses],
    )


def markers_from_map(landmarks: LandmarkMap, frame: str) -> Any:
    """One sphere per landmark (``ns`` "landmarks", ``id`` its id), 2σ across each axis."""
    marker, colour = ros_class("visualization_msgs/msg/Marker"), ros_class("std_msgs/msg/ColorRGBA")
    duration = ros_class("builtin_interfaces/msg/Duration")
    suspects = {s.landmark_id for s in landmarks.suspect_landmarks}
    made = []
    for lm in landmarks.landmarks:
        sx, sy = (4.0 * math.sqrt(max(lm.covariance[i][i], 0.0)) for i in (0, 1))
        tint = (
            colour(r=1.0, g=0.5, b=0.05, a=1.0)
            if lm.id in suspects
            else colour(r=0.84, g=0.15, b=0.16, a=1.0)
        )
        made.append(
            marker(
                header=_header(landmarks.stamp, frame),
                ns="landmarks",
                id=lm.id,
                type=marker.SPHERE,
                action=marker.ADD,
                pose=_pose(lm.x, lm.y, 0.0),
                scale=_vector(max(sx, 0.05), max(sy, 0.05), 0.05),
                color=tint,
                lifetime=duration(sec=0, nanosec=0),
                frame_locked=False,
                points=[],
                colors=[],
                texture_resource="",
                texture=ros_class("sensor_msgs/msg/CompressedImage")(
                    header=_header(0.0, ""), format="", data=_empty_bytes()
                ),
                uv_coordinates=[],
                text="",
                mesh_resource="",
                mesh_file=ros_class("visualization_msgs/msg/MeshFile")(
                    filename="", data=_empty_bytes()
                ),
                mesh_use_embedded_materials=False,
            )
        )
    return ros_class("visualization_msgs/msg/MarkerArray")(markers=made)


def _empty_bytes() -> Any:
    return np.zeros(0, dtype=np.uint8)


_LEVEL = {RobotState.DRIVING: 0, RobotState.HOLDING: 1}  # a latch (comms lost, e-stop): 2
# the status's counters, each a key-value pair of the DiagnosticStatus
COUNTERS = ("commands_received", "commands_applied", "dropped_duplicate",
            "dropped_out_of_order", "dropped_stale", "dropped_latched", "dropped_implausible",
            "dropped_unauthenticated", "dropped_unsynced", "commands_undecided",
            "malformed")  # fmt: skip


def diagnostics_from_status(status: RobotStatus, seconds: float) -> Any:
    """One ``DiagnosticStatus`` named ``<robot>/safety``: its level from the state, the
    state as the message, and the counters as key-value pairs."""
    pair = ros_class("diagnostic_msgs/msg/KeyValue")
    values = {
        "state": status.state.value,
        **{name: getattr(status, name) for name in COUNTERS},
        "link_quality": f"{status.link_quality:.3f}",
        "last_cmd_seq": "" if status.last_cmd_seq is None else status.last_cmd_seq,
    }
    entry = ros_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=_LEVEL.get(status.state, 2),
        name=f"{status.robot_id}/safety",
        message=status.state.value,
        hardware_id=status.robot_id,
        values=[pair(key=k, value=str(v)) for k, v in values.items()],
    )
    return ros_class("diagnostic_msgs/msg/DiagnosticArray")(
        header=_header(seconds, ""), status=[entry]
    )


def status_from_diagnostics(message: Any, robot_id: str, wall: float) -> RobotStatus:
    """Our ``RobotStatus`` from the robot's ``DiagnosticArray`` (its ``<robot>/safety``
    entry; a ValueError if there is none or its values do not parse). It carries no clock
    echo: in ROS 2 mode the clocks are bounded by ``clock_offset_bound``."""
    entry = next((e for e in message.status if e.name == f"{robot_id}/safety"), None)
    if entry is None:
        raise ValueError(f"no {robot_id}/safety entry in the DiagnosticArray")
    values = {kv.key: kv.value for kv in entry.values}
    try:
        # a counter it lacks (an older robot's, another driver's) reads as 0
        counts = {name: int(values.get(name, 0)) for name in COUNTERS}
        last = values.get("last_cmd_seq", "")
        return RobotStatus(
            robot_id=robot_id,
            session=0,
            seq=0,
            stamp=seconds_of(message.header.stamp),
            wall_time=wall,
            state=RobotState(values["state"]),
            last_cmd_seq=int(last) if last else None,
            link_quality=float(values["link_quality"]),
            **counts,
        )
    except KeyError as missing:
        raise ValueError(f"the DiagnosticArray's {robot_id}/safety lacks {missing}") from None
