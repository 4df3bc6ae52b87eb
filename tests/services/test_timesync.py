"""The robot's and the teleop's nodes across two clocks, in one process: commands and statuses
carried with a delay each way, the robot's clock shifted, no Zenoh (the real processes are in
tests/integration/test_clocks.py)."""

import heapq
import logging

import pytest

from protocols.codec import decode
from protocols.messages import RobotStatus, TeleopStatus
from services.common.shell import WallClock
from services.common.timesync import PeerClock
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.teleop.drivers import Drive, ScriptedDriver
from services.teleop.node import LinkQuality, TeleopNode
from services.teleop.settings import TeleopSettings

START = 1.7e9


def drive(theta, up, down, seconds, max_age=0.5, robot_prior=None):
    """A scripted teleop (3 m/s throughout) and one robot whose clock reads true + theta;
    ``up``/``down``: the one-way delays in s (numbers, or functions of the seconds since
    the start). Returns both nodes and the last teleop
    progress message."""
    teleop = TeleopNode(
        TeleopSettings(
            scenario="yard-loop", mode="scripted", insecure=True, max_age=max_age, status_rate=5.0
        ),
        ScriptedDriver([(0.0, Drive(3.0, 0.0)), (1e9, Drive(0.0, 0.0))]),
        session_id=7,
        start=0.0,
    )
    robot = RobotNode(
        RobotSettings(scenario="yard-loop", insecure=True, clock_offset_bound=robot_prior),
        session_id=5,
    )
    queue = []  # (true delivery time, order, side, payload)
    period, progress = robot.period, None
    order = 0
    up_at = up if callable(up) else lambda _: up
    down_at = down if callable(down) else lambda _: down
    for k in range(int(seconds / period)):
        t = START + k * period
        while queue and queue[0][0] <= t:
            when, _, side, payload = heapq.heappop(queue)
            if side == "robot":
                robot.on_command(payload, when + theta)
            else:
                teleop.on_status(payload, when)
        for key, payload in teleop.tick(k * period, t):
            if key.endswith("/cmd"):
                heapq.heappush(queue, (t + up_at(t - START), order := order + 1, "robot", payload))
            else:
                progress = decode(payload, TeleopStatus)
        robot.step(t + theta)
        if k % 8 == 0:
            payload = robot.status(t + theta)
            heapq.heappush(queue, (t + down_at(t - START), order := order + 1, "teleop", payload))
    return teleop, robot, progress


@pytest.mark.parametrize("theta", [2.0, -2.0, 60.0, -60.0])
def test_a_robot_whose_clock_is_not_the_operators_drives_and_both_sides_know_the_offset(theta):
    _, robot, progress = drive(theta, up=0.15, down=0.02, seconds=6.0)
    counts = robot.gate.counts
    assert counts.stale == 0 and counts.applied > 0.9 * counts.received
    assert counts.unsynced <= 12  # only those before the first echo came back (~0.3 s)
    status = decode(robot.status(START + 6.0 + theta), RobotStatus)
    # what NTP's argument allows: within half the asymmetry (65 ms here) of the truth
    assert abs(status.clock_offset - theta) <= (0.15 - 0.02) / 2 + 0.005
    assert status.clock_uncertainty >= abs(status.clock_offset - theta)
    assert abs(progress.clock_offset - theta) <= (0.15 - 0.02) / 2 + 0.005
    assert progress.link_quality > 0.95 and progress.link_cause is None
    assert status.uplink_delay_p50 == pytest.approx(0.15 - (status.clock_offset - theta), abs=1e-3)


def test_a_robot_that_applies_nothing_is_reported_with_the_cause():
    # 300 ms each way with max_age 0.25: every command is provably stale
    # (undecided: the bounds allow 0 to 0.6 s, the estimate says 0.3 s, older than max_age)
    _, robot, progress = drive(2.0, up=0.3, down=0.3, seconds=6.0, max_age=0.25)
    assert robot.gate.counts.applied == 0 and robot.gate.counts.undecided == 0
    assert progress.link_quality == 0.0 and progress.link_cause == "stale"


def test_a_delay_added_mid_run_beyond_max_age_is_refused_both_ways():
    def late(after):
        return lambda t: 0.02 if t < 3.0 else after

    _, robot, progress = drive(-2.0, up=late(0.8), down=late(1.5), seconds=6.0)
    counts = robot.gate.counts
    assert counts.stale > 0.9 * (counts.received - counts.applied) > 50  # provably stale
    assert progress.statuses_stale >= 5  # the robot's statuses, 1.5 s late: not acted on


def test_without_a_prior_commands_wait_for_an_echo_and_with_one_they_do_not():
    _, unsynced, _ = drive(2.0, up=0.05, down=0.05, seconds=1.0)
    assert unsynced.gate.counts.unsynced > 0
    _, prior, _ = drive(0.0, up=0.05, down=0.05, seconds=1.0, robot_prior=0.01)
    assert prior.gate.counts.unsynced == 0 and prior.gate.counts.applied > 0


def test_an_echo_of_a_stamp_the_robot_never_sent_teaches_nothing():
    clock = PeerClock(logging.getLogger("test"), "robot r1", here_is_robot=True)
    clock.sent(100.0)
    clock.arrival(101.0, 99.0, (55.0, 98.0))  # 55.0: never ours
    assert not clock.sync.synchronised(101.0)
    clock.arrival(101.1, 99.1, (100.0, 98.0))
    assert clock.sync.synchronised(101.1)


def test_large_offsets_are_logged_once_plainly(caplog):
    caplog.set_level(logging.INFO)
    drive(2.0, up=0.02, down=0.02, seconds=3.0)
    lines = [r.getMessage() for r in caplog.records if "ahead of the operator's" in r.getMessage()]
    assert len(lines) == 2  # once by the robot, once by the teleop
    assert all(
        line.startswith("robot r1's clock is 2.00 s ahead of the operator's") for line in lines
    )


def test_link_quality_counts_the_commands_between_two_echoes():
    quality = LinkQuality(window=5.0)
    for seq in range(100):
        quality.sent(1000.0 + seq * 0.025, seq)

    def status(echo_seq, applied, **drops):
        return RobotStatus(
            robot_id="r1", session=1, seq=0, stamp=0.0, wall_time=2000.0, state="driving",
            commands_received=applied + sum(drops.values()), commands_applied=applied,
            cmd_stamp=1000.0 + echo_seq * 0.025, link_quality=1.0,
            **{f"dropped_{k}": v for k, v in drops.items()},
        )  # fmt: skip

    quality.update(status(10, 10), 1000.3, 12)
    quality.update(status(50, 30, stale=10), 1001.3, 52)
    assert quality.share == pytest.approx(20 / 40) and quality.cause is None
    quality.update(status(90, 32, stale=10, latched=36), 1002.3, 92)
    assert quality.share == pytest.approx(22 / 80) and quality.cause == "latched"


def test_the_wall_clock_shift_and_drift_are_what_was_asked():
    clock = WallClock(shift=2.0, drift_ppm=100.0)
    reading = clock()
    assert clock.error(reading) == pytest.approx(2.0, abs=1e-3)
    assert clock.error(reading + 1000.0) == pytest.approx(2.0 + 0.1, abs=1e-3)  # 100 ppm


def test_the_robot_keeps_the_clock_of_the_session_it_obeys():
    from protocols.codec import encode
    from protocols.messages import MotionCommand

    node = RobotNode(
        RobotSettings(scenario="yard-loop", insecure=True, clock_offset_bound=0.0), session_id=5
    )

    def offer(session, seq, now):
        command = MotionCommand(
            robot_id="r1", session=session, seq=seq, stamp=now, speed=1.0, steer=0.0
        )
        return node.on_command(encode(command), now)

    assert offer(10, 0, 100.0) == "applied"  # the first session is believed at once
    for k, session in enumerate((20, 30, 40, 50, 60)):  # one command each: never confirmed
        assert offer(session, 0, 100.1 + k / 10) == "implausible"
    assert 10 in node.clocks and len(node.clocks) == 4
    assert node.gate.session == 10
