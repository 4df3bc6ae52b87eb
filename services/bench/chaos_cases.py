"""Fuzz cases for the Zenoh side of the stack: garbage and hostile-but-valid messages per key.

``zenoh_cases(robot_id, now)`` gives (class, key, payload) for every key the services read:
garbage (random bytes, empty, not JSON, truncated, NaN and infinite numbers, out-of-range
values, the wrong robot id, a 100,000-deep nesting, 2 MiB of text, the wrong message type) and
messages that pass the schema but try to move or blind a service (sequence numbers 10⁶ and
2⁶³−1 ahead, a session 2⁶³−1, the longest dt, a stamp far in the future, a scan of 4,096 new
landmark ids, a truth pose at the edge of the world). The integration suite and ``bench chaos``
publish the same cases. Built from the protocol models only; no transport here.
"""

from __future__ import annotations

import random

from protocols.codec import encode
from protocols.keys import estimate_key, robot_key, teleop_key, truth_key
from protocols.messages import (
    GroundTruth,
    LandmarkScan,
    Message,
    MotionCommand,
    Observation,
    Odometry,
    RobotState,
    RobotStatus,
)

__all__ = ["fuzz_keys", "garbage_payloads", "hostile_messages", "zenoh_cases"]

BIG_SEQ = 2**63 - 1


def fuzz_keys(robot_id: str) -> list[str]:
    """Every key a service of the stack subscribes to (``bench chaos`` publishes on each on
    both networks)."""
    return [
        robot_key(robot_id, "cmd"),
        robot_key(robot_id, "odom"),
        robot_key(robot_id, "scan"),
        robot_key(robot_id, "status"),
        truth_key(robot_id),
        teleop_key(robot_id),
        estimate_key(robot_id, "pose"),
        estimate_key(robot_id, "map"),
    ]


def garbage_payloads(robot_id: str, seed: int = 11) -> list[bytes]:
    """Payloads no service may accept, whatever the key."""
    odom = Odometry(robot_id=robot_id, session=1, seq=0, stamp=0.0, speed=1.0, steer=0.0, dt=0.025)
    valid = encode(odom).decode()
    rng = random.Random(seed)
    return [
        bytes(rng.getrandbits(8) for _ in range(200)),
        b"",
        b"{}",
        b'{"schema_version": 1}',
        valid[: len(valid) // 2].encode(),
        valid.replace('"speed":1.0', '"speed":NaN').encode(),
        valid.replace('"speed":1.0', '"speed":Infinity').encode(),
        valid.replace('"speed":1.0', '"speed":1e300').encode(),
        valid.replace('"dt":0.025', '"dt":-5').encode(),
        valid.replace(f'"robot_id":"{robot_id}"', '"robot_id":"other"').encode(),
        b"[" * 100_000,
        b"x" * (2 << 20),  # 2 MiB
        encode(
            MotionCommand(robot_id=robot_id, session=1, seq=0, stamp=0.0, speed=10.0, steer=0.0)
        ),
    ]


def hostile_messages(robot_id: str, now: float) -> list[tuple[str, str, bytes]]:
    """(class, key, payload): schema-valid messages that try to move or blind the stack.
    ``now`` is the wall clock (commands are fresh by it)."""
    cmd = {"robot_id": robot_id, "stamp": now, "speed": -20.0, "steer": 1.5}
    commands: list[tuple[str, Message]] = [
        ("cmd seq 10^6 ahead", MotionCommand(session=1, seq=10**6, **cmd)),
        ("cmd seq 2^63-1", MotionCommand(session=1, seq=BIG_SEQ, **cmd)),
        ("cmd session 2^63-1", MotionCommand(session=BIG_SEQ, seq=0, **cmd)),
        ("cmd stamp far ahead", MotionCommand(session=1, seq=1, **{**cmd, "stamp": now + 1e6})),
    ]
    odom = {"robot_id": robot_id, "speed": 100.0, "steer": 6.0}
    odometry: list[tuple[str, Message]] = [
        ("odom seq 10^6 ahead", Odometry(session=1, seq=10**6, stamp=1.0, dt=0.025, **odom)),
        ("odom seq 2^63-1", Odometry(session=1, seq=BIG_SEQ, stamp=1.0, dt=0.025, **odom)),
        ("odom session 2^63-1", Odometry(session=BIG_SEQ, seq=0, stamp=1.0, dt=0.025, **odom)),
        ("odom dt 10 s", Odometry(session=1, seq=1, stamp=1.0, dt=10.0, **odom)),
        ("odom stamp far ahead", Odometry(session=1, seq=2, stamp=1e9, dt=0.025, **odom)),
    ]
    flood = [Observation(landmark_id=100_000 + i, range=5.0, bearing=0.0) for i in range(4096)]
    scans: list[tuple[str, Message]] = [
        (
            "scan of 4096 new ids",
            LandmarkScan(robot_id=robot_id, session=1, seq=1, stamp=1.0, observations=flood),
        ),
        (
            "scan seq 2^63-1",
            LandmarkScan(
                robot_id=robot_id, session=1, seq=BIG_SEQ, stamp=1.0, observations=flood[:8]
            ),
        ),
        (
            "scan stamp far ahead",
            LandmarkScan(robot_id=robot_id, session=1, seq=2, stamp=1e9, observations=flood[:8]),
        ),
    ]
    truth = GroundTruth(
        robot_id=robot_id,
        session=1,
        seq=BIG_SEQ,
        stamp=1e9,
        wall_time=now,
        x=1e6,
        y=-1e6,
        heading=6.0,
        speed=100.0,
        steer=6.0,
    )
    status = RobotStatus(
        robot_id=robot_id,
        session=BIG_SEQ,
        seq=BIG_SEQ,
        stamp=1e9,
        wall_time=now,
        state=RobotState.COMMS_LOST,
        link_quality=0.0,
    )
    out: list[tuple[str, str, bytes]] = []
    sides = {"cmd": commands, "odom": odometry, "scan": scans}
    for kind, messages in sides.items():
        for name, message in messages:
            out.append((name, robot_key(robot_id, kind), encode(message)))
    out.append(("truth at the edge of the world", truth_key(robot_id), encode(truth)))
    out.append(("status forged comms lost", robot_key(robot_id, "status"), encode(status)))
    return out


def zenoh_cases(robot_id: str, now: float) -> list[tuple[str, str, bytes]]:
    """Every garbage payload on every key, then the hostile messages: (class, key, payload)."""
    cases = [
        ("garbage", key, payload)
        for key in fuzz_keys(robot_id)
        for payload in garbage_payloads(robot_id)
    ]
    return cases + hostile_messages(robot_id, now)
