"""The whole live system over real Zenoh on loopback: link, robot, teleop, estimator processes
(the safety tests in ROS 2 mode too: ``PROTOCOLS``).

The course is ``yard-loop`` (about 150 m, 49 simulated seconds) at 4× real time, the
estimator runs PCSA-FastSLAM 2.0 with 50 particles. Stated error bounds (docs/live.md):
position error of every served estimate ≤ 1.5 m on a clean link, ≤ 3 m with 30 % bursty
downlink loss (our filter's mean error on this course is about 0.2 m; the bounds leave room
for an unlucky seed, not for a broken filter, which drifts by tens of metres).
"""

import itertools
import math
import os
import signal
import time

import httpx2
import pytest
import zenoh

from protocols.codec import decode
from protocols.keys import estimate_key, robot_key, teleop_key, truth_key
from protocols.messages import Odometry
from services.bench.chaos_cases import garbage_payloads
from services.link.client import LinkControl
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.integration

COURSE_WALL_SECONDS = 49.0 / 4.0
# the safety tests run in both protocols: ours, and ROS 2 mode's Twists and diagnostics
PROTOCOLS = ["pcsa", "ros2"]


def follow(stack, timeout):
    """Poll the pose until the course is done; (pose, true pose) pairs matched by stamp."""
    poses = []
    deadline = time.monotonic() + timeout
    while True:
        status = stack.observer.last(teleop_key("r1"))
        if status is not None and status.done:
            break
        assert time.monotonic() < deadline, "the course was not done in time"
        assert all(stack.alive().values()), stack.alive()
        response = stack.get("/robots/r1/pose")
        if response.status_code == 200:
            poses.append(response.json())
        time.sleep(0.1)  # the sampling period of this check
    truth = {round(m.stamp, 6): m for _, m in stack.observer.get(truth_key("r1"))}
    pairs = [(p, truth[round(p["stamp"], 6)]) for p in poses if round(p["stamp"], 6) in truth]
    assert len(pairs) > 0.5 * len(poses) > 10, (len(pairs), len(poses))
    return pairs


def errors(pairs):
    return [math.hypot(p["x"] - t.x, p["y"] - t.y) for p, t in pairs]


def test_clean_link_course_completes_and_the_estimate_stays_within_bound(stack):
    s = stack()
    s.drive()
    pairs = follow(s, COURSE_WALL_SECONDS + 30)
    errs = errors(pairs)
    assert max(errs) <= 1.5, max(errs)
    final = s.observer.last(truth_key("r1"))
    assert math.hypot(final.x, final.y) < 3.0  # back at the start: the lap is closed
    stats = s.get("/robots/r1/stats").json()
    assert stats["messages"]["odom"]["lost"] == 0
    assert stats["algorithm"] == "pcsa-fastslam2"
    landmarks = s.get("/robots/r1/map").json()["landmarks"]
    assert len(landmarks) == 16  # every landmark of the yard was seen and mapped
    trajectory = s.get("/robots/r1/trajectory?max_points=100").json()["poses"]
    assert 50 <= len(trajectory) <= 100
    assert all(a[0] < b[0] for a, b in itertools.pairwise(trajectory))


def test_course_completes_over_20_percent_uplink_loss_and_100_ms_latency(stack):
    # at 2× real time, 100 ms of wall-clock latency is 200 ms of simulated control delay
    s = stack(time_scale=2.0)
    with LinkControl(s.link_url) as link:
        link.set(
            uplink={"loss": {"kind": "random", "probability": 0.2}, "delay": {"mean_ms": 100.0}}
        )
        s.drive()
        follow(s, 2 * COURSE_WALL_SECONDS + 40)
        uplink = link.stats("uplink")
    assert 0.15 < uplink["dropped"]["loss"] / uplink["sent"] < 0.25
    assert uplink["latency_ms"]["p50"] >= 99.0
    status = s.observer.last(robot_key("r1", "status"))
    assert status.dropped_stale == 0


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_uplink_outage_stops_the_robot_within_the_timeout_and_it_resumes(stack, protocol):
    timeout = 0.5
    s = stack(teleop_args=["--no-auto-rearm"], protocol=protocol)
    s.drive()
    with LinkControl(s.link_url) as link:
        wait_for(lambda: link.stats("uplink")["delivered"] > 200, 10.0, "commands flowing")

        def state():
            return s.observer.last(robot_key("r1", "status")).state

        start = time.monotonic()
        with link.outage(2.0, "uplink"):
            wait_for(lambda: s.speed() == 0.0, 5.0, "the robot to stop")
            truths = s.observer.get(truth_key("r1"))
            stopped_at = next(t for t, m in truths if t >= start and m.speed == 0.0)
            # measured from the last command the link delivered, not from the HTTP call
            delivered = [t for t, _ in s.observer.get(robot_key("r1", "cmd")) if t <= stopped_at]
            last_command = max(delivered)
            assert last_command >= start - 0.1  # commands flowed until the outage began
            assert stopped_at - last_command <= timeout + 0.1, stopped_at - last_command
            wait_for(lambda: state() == "holding", 2.0, "status holding")
            # 2 s < comms_lost_after (3 s): when the link returns the robot drives on
            wait_for(lambda: s.speed() > 1.0, 5.0, "the robot to drive again")
            assert time.monotonic() - start >= 1.9
        # a silence longer than comms_lost_after latches: no driving without a re-arm
        with link.outage(4.0, "uplink"):
            wait_for(lambda: state() == "comms_lost", 6.0, "status comms_lost")
            delivered = link.stats("uplink")["delivered"]
            wait_for(
                lambda: link.stats("uplink")["delivered"] > delivered + 40,
                5.0,
                "the outage to end and commands to flow again",
            )
        latched = s.observer.last(robot_key("r1", "status")).dropped_latched
        wait_for(
            lambda: s.observer.last(robot_key("r1", "status")).dropped_latched > latched + 20,
            5.0,
            "commands dropped as latched",
        )
        assert state() == "comms_lost"
        assert s.speed() == 0.0


def test_bursty_downlink_loss_estimator_keeps_serving_counts_and_stays_bounded(stack):
    s = stack(estimator_args=["--miss-detection"])  # zenoh.ext's counts too
    with LinkControl(s.link_url) as link:
        # Gilbert–Elliott: bad-state share p/(p+r) = 0.3, mean burst 1/r = 5 messages
        link.set(downlink={"loss": {"kind": "gilbert-elliott", "p": 0.0857, "r": 0.2}, "seed": 3})
        s.drive()
        pairs = follow(s, COURSE_WALL_SECONDS + 40)
        downlink = link.stats("downlink")
        link.set(downlink="perfect")  # a clean link again: the counts settle

        def agree():  # zenoh.ext's count of what the link lost, from its publishers' numbers
            counts = s.get("/robots/r1/stats").json()["messages"]
            return all(counts[k]["zenoh_missed"] == counts[k]["lost"] > 0 for k in counts)

        try:
            wait_for(agree, 15.0, "zenoh.ext's missed samples to agree with the lost messages")
        except TimeoutError:
            raise AssertionError(s.get("/robots/r1/stats").json()["messages"]) from None
    assert 0.2 < downlink["dropped"]["loss"] / downlink["sent"] < 0.4
    errs = errors(pairs)
    assert all(math.isfinite(e) for e in errs)
    assert max(errs) <= 3.0, max(errs)
    stats = s.get("/robots/r1/stats").json()
    odom = stats["messages"]["odom"]
    assert 0.2 < odom["lost"] / (odom["lost"] + odom["applied"]) < 0.4
    assert odom["lost"] > 0
    assert stats["bridged_steps"] == odom["lost"]  # every gap short: bridged message by message
    assert stats["messages"]["scan"]["lost"] > 0


def test_a_late_subscriber_gets_the_robots_recent_telemetry_from_its_cache_across_the_link(
    stack, zenoh_client
):
    """zenoh.ext's history: the robot's publisher keeps its last samples; a subscriber that
    starts late on the ground asks for them, and the link carries the query and the replies."""
    import zenoh.ext

    s = stack()
    s.drive()  # the robot starts with it

    def received():
        stats = s.get("/robots/r1/stats")
        return stats.json()["messages"]["odom"]["received"] if stats.status_code == 200 else 0

    wait_for(lambda: received() > 600, 30.0, "600 odometry messages estimated")
    latest = received()
    got = []
    subscriber = zenoh.ext.declare_advanced_subscriber(
        zenoh_client,
        robot_key("r1", "odom"),
        lambda sample: got.append(decode(sample.payload.to_bytes(), Odometry).seq),
        history=zenoh.ext.HistoryConfig(max_samples=200),
    )
    try:  # the cache's last 200, published before the subscriber asked: most before `latest`
        wait_for(lambda: len({q for q in got if q < latest}) >= 150, 10.0, "older samples")
    except TimeoutError:
        raise AssertionError((latest, sorted(set(got))[:10], len(got))) from None
    finally:
        subscriber.undeclare()
    older = sorted({q for q in got if q < latest})
    assert older[-1] - older[0] < 200  # the recent ones, not the run's whole past


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_duplicated_and_reordered_commands_are_never_applied_twice_or_out_of_order(stack, protocol):
    s = stack(protocol=protocol)
    with LinkControl(s.link_url) as link:
        link.set(
            uplink={
                "duplicate": 0.5,
                "reorder": {"probability": 0.3, "gap": 2},
                "delay": {"mean_ms": 30.0},
            }
        )
        s.drive()
        wait_for(
            lambda: (
                (st := s.observer.last(robot_key("r1", "status"))) is not None
                and st.dropped_duplicate > 50
                and st.dropped_out_of_order > 20
                and len(_applied_seqs(s)) > 100
            ),
            30.0,
            "duplicates and reordered commands to reach the robot, and 100 periods driven",
        )
        uplink = link.stats("uplink")
    assert uplink["duplicated"] > 0 and uplink["reordered"] > 0
    seqs = _applied_seqs(s)
    assert len(seqs) > 100
    assert all(a <= b for a, b in itertools.pairwise(seqs)), "a command went backwards"
    status = s.observer.last(robot_key("r1", "status"))
    teleop = s.observer.last(teleop_key("r1"))
    assert status.commands_applied <= teleop.commands_sent


def _applied_seqs(s):
    """The command in effect in each control period the simulator reported, in order."""
    return [m.cmd_seq for _, m in s.observer.get(truth_key("r1")) if m.cmd_seq is not None]


def _garbage():
    return garbage_payloads("r1")


def test_malformed_payloads_on_every_key_are_counted_dropped_and_nothing_falls_over(
    stack, zenoh_client
):
    s = stack()
    s.drive()
    keys = [  # on the ground network (the robot's side: bench chaos)
        robot_key("r1", "cmd"),
        robot_key("r1", "odom"),
        robot_key("r1", "scan"),
        robot_key("r1", "status"),
        truth_key("r1"),
        teleop_key("r1"),
        estimate_key("r1", "pose"),
        estimate_key("r1", "map"),
    ]
    # BLOCK: a flood from one client must not be thinned by Zenoh's default drop policy on
    # the way, so that every garbage payload reaches a service and must be counted there
    publishers = [
        zenoh_client.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
        for k in keys
    ]
    wait_for(lambda: all(p.matching_status.matching for p in publishers[:5]), 10.0, "subscribers")
    for _ in range(3):
        for publisher in publishers:
            for payload in _garbage():
                publisher.put(payload)

    def refused(kind):  # malformed, or (signed runs) refused before decoding: unsigned
        stats = s.get("/stats").json()["malformed"]
        return sum(n for k, n in stats.items() if k.split(" ")[0] == kind)

    expected = 3 * (len(_garbage()) - 1)  # signed runs refuse them all as unsigned

    def counted():
        status = s.observer.last(robot_key("r1", "status"))
        return refused("odom") >= expected and refused("scan") > 0 and status.malformed > 0

    # every odometry garbage payload is counted, once the estimator has worked through them
    wait_for(counted, 20.0, "every malformed odometry payload to be counted")
    truths_before = len(s.observer.get(truth_key("r1")))
    wait_for(lambda: len(s.observer.get(truth_key("r1"))) > truths_before + 40, 10.0, "truth")
    assert all(s.alive().values()), s.alive()
    assert s.get("/healthz").status_code == 200
    assert httpx2.get(f"{s.link_url}/healthz").status_code == 200
    pose = s.get("/robots/r1/pose").json()
    assert all(math.isfinite(pose[k]) for k in ("x", "y", "heading"))
    assert s.observer.last(robot_key("r1", "status")).state == "driving"
    teleop_before = s.observer.last(teleop_key("r1")).seq
    wait_for(lambda: s.observer.last(teleop_key("r1")).seq > teleop_before, 5.0, "teleop alive")


def test_killing_and_restarting_the_estimator_leaves_the_robot_unaffected(stack):
    s = stack()
    s.drive()
    wait_for(lambda: s.get("/readyz").status_code == 200, 10.0, "the estimator ready")
    estimator = s.services["estimator"].process
    os.kill(estimator.pid, signal.SIGKILL)
    estimator.wait(timeout=10)
    killed_at = time.monotonic()

    def truth_after_a_second():
        return any(t > killed_at + 1.0 for t, _ in s.observer.get(truth_key("r1")))

    wait_for(truth_after_a_second, 10.0, "a second of driving with no estimator")
    moving = [m.speed for t, m in s.observer.get(truth_key("r1")) if killed_at < t <= killed_at + 1]
    assert len(moving) > 20 and min(moving) > 1.0
    assert s.observer.last(robot_key("r1", "status")).state == "driving"
    s.start_estimator(wait=True)
    wait_for(lambda: s.get("/readyz").status_code == 200, 15.0, "the restarted estimator ready")
    pose = s.get("/robots/r1/pose").json()
    assert pose["age"] < 1.0
    stats = s.get("/robots/r1/stats").json()
    assert stats["joined_mid_run"] is True
    assert s.speed() > 1.0


def test_autopilot_can_drive_from_the_estimate_instead_of_the_truth(stack):
    s = stack(teleop_args=["--pose-source", "estimate"])
    s.drive()
    pairs = follow(s, COURSE_WALL_SECONDS + 40)
    final = s.observer.last(truth_key("r1"))
    assert math.hypot(final.x, final.y) < 5.0  # the lap closed on the estimate alone
    assert max(errors(pairs)) <= 1.5


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_the_autopilot_of_up_rearms_after_comms_lost_once_the_link_is_back(stack, protocol):
    s = stack(teleop_args=["--auto-rearm"], protocol=protocol)
    s.drive()
    with LinkControl(s.link_url) as link:
        wait_for(lambda: link.stats("uplink")["delivered"] > 200, 10.0, "commands flowing")
        with link.outage(4.0, "uplink"):
            wait_for(
                lambda: s.observer.last(robot_key("r1", "status")).state == "comms_lost",
                6.0,
                "status comms_lost",
            )
            assert s.speed() == 0.0
        # the outage is over (the block ended it): the re-armed robot drives again
        wait_for(lambda: s.speed() > 1.0, 5.0, "the robot to drive after the re-arm")
    wait_for(  # the status, 5 a second, follows
        lambda: s.observer.last(robot_key("r1", "status")).state == "driving",
        2.0,
        "status driving",
    )
    # docs/live.md says the re-arm is logged: both ends of it are
    wait_for(lambda: "r1 re-armed: " in s.services["teleop"].output(), 2.0, "the re-arm log")
    assert "reports comms lost: re-arming it" in s.services["teleop"].output()


def test_a_killed_estimator_with_a_state_dir_resumes_its_filter(stack, tmp_path):
    # in real time: the restart's gap in odometry (a few seconds) is bridged with the first
    # control after it, which at 4× would stand for four times as much unseen driving
    s = stack(
        time_scale=1.0,
        estimator_args=["--state-dir", str(tmp_path), "--checkpoint-every", "0.5"],
    )
    s.drive()
    wait_for(lambda: (tmp_path / "robots" / "r1.ckpt").exists(), 10.0, "a checkpoint")
    wait_for(lambda: s.get("/robots/r1/pose").json()["stamp"] > 4.0, 10.0, "4 s filtered")
    os.kill(s.services["estimator"].process.pid, signal.SIGKILL)
    s.services["estimator"].process.wait(timeout=10)
    s.start_estimator(wait=True)
    wait_for(lambda: s.get("/readyz").status_code == 200, 15.0, "the restarted estimator ready")
    stats = s.get("/robots/r1/stats").json()
    assert stats["restored"] is True and stats["joined_mid_run"] is False
    assert stats["messages"]["odom"]["lost"] > 0  # the downtime, bridged
    pose = s.get("/robots/r1/pose").json()
    # the truth never crosses the link, so it is here before the estimate of the same stamp
    truth = {round(m.stamp, 6): m for _, m in s.observer.get(truth_key("r1"))}
    true = truth[round(pose["stamp"], 6)]
    error = math.hypot(pose["x"] - true.x, pose["y"] - true.y)
    print(f"resumed estimate {error:.2f} m from the truth, {math.hypot(true.x, true.y):.1f} m "
          "from the start")  # fmt: skip
    assert error < 5.0
    assert error < 0.5 * math.hypot(true.x, true.y)  # far better than starting over
