import math

import numpy as np
import pytest

from pcsa_link.io import load_scenario
from pcsa_link.world.robot import CommandGate, SafetyConfig, SafetyState, SimulatedRobot, Verdict


def offer(gate, now, seq, *, stamp=None, session=1, speed=3.0, steer=0.0, **kw):
    return gate.offer(
        now,
        session=session,
        seq=seq,
        stamp=now if stamp is None else stamp,
        speed=speed,
        steer=steer,
        max_age=kw.pop("max_age", 0.5),
        **kw,
    )


def test_commands_apply_in_order_and_duplicates_and_late_ones_are_dropped():
    gate = CommandGate()
    assert offer(gate, 0.0, 0) is Verdict.APPLIED
    assert offer(gate, 0.1, 2) is Verdict.APPLIED
    assert offer(gate, 0.1, 2) is Verdict.DUPLICATE
    assert offer(gate, 0.2, 1) is Verdict.OUT_OF_ORDER
    assert offer(gate, 0.2, 1) is Verdict.DUPLICATE
    assert offer(gate, 0.3, 3) is Verdict.APPLIED
    assert (gate.counts.applied, gate.counts.duplicate, gate.counts.out_of_order) == (3, 2, 1)
    assert gate.last_seq == 3


def test_duplicates_are_told_apart_over_the_last_history_numbers_only():
    gate = CommandGate(SafetyConfig(history=4))
    for seq in range(6):
        assert offer(gate, 0.01 * seq, seq) is Verdict.APPLIED
    assert offer(gate, 0.1, 5) is Verdict.DUPLICATE  # among the last 4: 2, 3, 4, 5
    assert offer(gate, 0.1, 1) is Verdict.OUT_OF_ORDER  # forgotten: not a duplicate any more
    assert offer(gate, 0.1, 1) is Verdict.DUPLICATE  # remembered again (2 forgotten)
    assert offer(gate, 0.1, 2) is Verdict.OUT_OF_ORDER  # the last 4 now: 4, 5, 1, 2
    assert offer(gate, 0.1, 6, estop=True) is Verdict.ESTOP  # 5, 1, 2, 6
    assert offer(gate, 0.1, 6, estop=True) is Verdict.ESTOP  # unsigned: obeyed, kept once
    assert offer(gate, 0.1, 5) is Verdict.DUPLICATE  # so 5 is still among the last 4


def test_stale_command_is_dropped():
    gate = CommandGate()
    assert offer(gate, 10.0, 0, stamp=9.4, max_age=0.5) is Verdict.STALE
    assert gate.state is SafetyState.HOLDING
    assert gate.target(10.0) is None


def test_timeout_brakes_then_comms_lost_latches_until_rearm():
    gate = CommandGate(SafetyConfig(command_timeout=0.5, comms_lost_after=3.0))
    assert offer(gate, 0.0, 0, speed=2.0, steer=0.1) is Verdict.APPLIED
    assert gate.target(0.49) == (2.0, 0.1)
    assert gate.target(0.51) is None
    assert gate.state is SafetyState.HOLDING
    assert offer(gate, 1.0, 1) is Verdict.APPLIED  # holding recovers on its own
    assert gate.target(1.2) is not None
    assert gate.target(4.1) is None
    assert gate.state is SafetyState.COMMS_LOST
    assert offer(gate, 4.2, 2) is Verdict.LATCHED
    assert gate.target(4.2) is None
    assert offer(gate, 4.3, 3, rearm=True) is Verdict.APPLIED
    assert gate.state is SafetyState.DRIVING


def test_estop_latches_whatever_its_order_and_needs_a_rearm():
    gate = CommandGate()
    offer(gate, 0.0, 5)
    assert offer(gate, 0.1, 1, estop=True, stamp=-10.0) is Verdict.ESTOP  # old, out of order
    assert gate.state is SafetyState.ESTOP
    assert gate.target(0.1) is None
    assert offer(gate, 0.2, 6) is Verdict.LATCHED
    assert offer(gate, 0.3, 7, rearm=True, estop=True) is Verdict.ESTOP
    assert offer(gate, 0.4, 8, rearm=True) is Verdict.APPLIED


def test_a_release_outside_the_commands_clears_a_latch_and_holds():
    gate = CommandGate(SafetyConfig(command_timeout=0.5, comms_lost_after=3.0))
    assert gate.release(0.0) is False  # nothing latched: nothing to release
    offer(gate, 0.0, 0)
    offer(gate, 0.1, 1, estop=True)
    assert gate.release(10.0) is True
    assert gate.state is SafetyState.HOLDING and gate.target(10.0) is None  # holds, not drives
    assert offer(gate, 10.1, 2) is Verdict.APPLIED  # the command stream goes on
    assert gate.target(10.2) == (3.0, 0.0)
    gate.release(10.3)  # not latched now: changes nothing
    assert gate.state is SafetyState.DRIVING
    quiet = CommandGate(SafetyConfig(command_timeout=0.5, comms_lost_after=3.0))
    offer(quiet, 0.0, 0, estop=True)
    quiet.release(20.0)  # no command follows: the comms-lost timer runs from the release
    assert quiet.target(22.9) is None and quiet.state is SafetyState.HOLDING
    assert quiet.target(23.1) is None and quiet.state is SafetyState.COMMS_LOST


def test_a_restarted_sender_session_starts_sequence_numbers_afresh():
    gate = CommandGate()
    offer(gate, 0.0, 100, session=1)
    assert offer(gate, 0.1, 0, session=2) is Verdict.IMPLAUSIBLE  # until a second confirms it
    assert offer(gate, 0.15, 1, session=2) is Verdict.APPLIED
    assert offer(gate, 0.2, 101, session=1) is Verdict.OUT_OF_ORDER


def test_future_stamp_earns_no_extra_time_and_speed_is_clipped():
    gate = CommandGate(SafetyConfig(max_speed=4.0))
    offer(gate, 0.0, 0, stamp=100.0, speed=50.0)
    assert gate.target(0.4) == (4.0, 0.0)
    assert gate.target(0.6) is None


def test_link_quality_counts_arrivals_in_the_window():
    gate = CommandGate()
    for i in range(20):
        offer(gate, i * 0.05, i)
    assert gate.link_quality(0.96, expected_rate=40.0) == pytest.approx(20 / 40)
    assert gate.link_quality(5.0, expected_rate=40.0) == 0.0


def test_bad_safety_config_names_the_field():
    with pytest.raises(ValueError, match="comms_lost_after"):
        SafetyConfig(command_timeout=1.0, comms_lost_after=0.5)
    with pytest.raises(ValueError, match="brake_decel"):
        SafetyConfig(brake_decel=0.0)


def test_robot_brakes_to_rest_within_the_decel_limit_and_respects_steering_limits():
    scenario = load_scenario("bailey-webmap")
    robot = SimulatedRobot(scenario, np.random.default_rng(0))
    for _ in range(40):
        robot.step((3.0, 2.0), 0.025, brake_decel=60.0)
    assert robot.speed == pytest.approx(3.0)
    assert abs(robot.steer) <= scenario.max_steer + 1e-12
    steps = 0
    while robot.speed > 0:
        robot.step(None, 0.025, brake_decel=60.0)
        steps += 1
    assert steps == math.ceil(3.0 / (60.0 * 0.025))
    still = robot.pose.copy()
    robot.step(None, 0.025, brake_decel=60.0)
    np.testing.assert_array_equal(robot.pose, still)


def test_robot_sensors_are_seeded_and_noisy_about_the_truth():
    scenario = load_scenario("bailey-webmap")
    runs = []
    for _ in range(2):
        robot = SimulatedRobot(scenario, np.random.default_rng(3))
        robot.step((3.0, 0.0), 0.025, 60.0)
        runs.append((robot.odometry(), robot.scan()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1][1], runs[1][1][1])
    robot = SimulatedRobot(scenario, np.random.default_rng(4))
    robot.step((3.0, 0.0), 0.025, 60.0)
    speeds = np.array([robot.odometry()[0] for _ in range(4000)])
    assert abs(speeds.mean() - robot.speed) < 5 * scenario.speed_noise / math.sqrt(4000)
    assert speeds.std() == pytest.approx(scenario.speed_noise, rel=0.05)


def test_one_forged_command_can_neither_take_over_nor_blind_the_robot():
    """A sequence number far ahead, or a new session, is held until the next command continues
    from it; the real sender's commands go on being obeyed meanwhile."""
    gate = CommandGate()
    for seq in range(5):
        assert offer(gate, 10.0 + 0.025 * seq, seq) is Verdict.APPLIED
    assert offer(gate, 10.2, 10**6, speed=-5.0) is Verdict.IMPLAUSIBLE
    assert offer(gate, 10.2, 2**63 - 1) is Verdict.IMPLAUSIBLE
    assert offer(gate, 10.2, 3, session=2**63 - 1) is Verdict.IMPLAUSIBLE
    for seq in range(5, 10):  # the real teleop, undisturbed
        assert offer(gate, 10.2 + 0.025 * seq, seq) is Verdict.APPLIED
    assert gate.speed == 3.0 and gate.session == 1 and gate.last_seq == 9
    assert gate.counts.implausible == 3
    # a real jump (the link dropped 1,000 commands) is believed once the next one follows it
    assert offer(gate, 11.0, 1010) is Verdict.IMPLAUSIBLE
    assert offer(gate, 11.0, 1011) is Verdict.APPLIED
    # and a restarted teleop (a new session from 0) once its second command comes
    assert offer(gate, 11.1, 0, session=2) is Verdict.IMPLAUSIBLE
    assert offer(gate, 11.1, 1, session=2) is Verdict.APPLIED
    assert gate.session == 2
