import threading
import time

import pytest

from services.link.client import LinkControl
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.integration


class Receiver:
    def __init__(self, session, key):
        self.samples = []
        self.lock = threading.Lock()
        self.subscriber = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        with self.lock:
            self.samples.append((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    def count(self):
        with self.lock:
            return len(self.samples)


def ready_publisher(session, key):
    publisher = session.declare_publisher(key)
    wait_for(lambda: publisher.matching_status.matching, 10.0, f"a subscriber of {key}")
    return publisher


def test_a_clean_link_carries_commands_up_and_telemetry_down(
    zenoh_client, robot_client, link_service
):
    up = Receiver(robot_client, "pcsa/r1/robot/cmd")
    down = Receiver(zenoh_client, "pcsa/r1/robot/odom")
    cmd = ready_publisher(zenoh_client, "pcsa/r1/robot/cmd")
    odom = ready_publisher(robot_client, "pcsa/r1/robot/odom")
    cmd.put(b'{"seq": 1}')
    odom.put(b'{"seq": 7}')
    wait_for(lambda: up.count() == 1 and down.count() == 1, 5.0, "both messages across")
    assert up.samples[0][2] == b'{"seq": 1}' and down.samples[0][2] == b'{"seq": 7}'
    with LinkControl(link_service.url) as link:
        assert link.stats("uplink")["delivered"] == 1
        assert link.stats("downlink")["sent"] == 1


def test_a_profile_set_through_the_api_is_what_the_messages_experience(
    zenoh_client, robot_client, link_service
):
    up = Receiver(robot_client, "pcsa/r1/robot/cmd")
    cmd = ready_publisher(zenoh_client, "pcsa/r1/robot/cmd")
    with LinkControl(link_service.url) as link:
        link.set(uplink={"delay": {"mean_ms": 100.0}})
        sent = {}
        for i in range(20):
            sent[str(i).encode()] = time.monotonic()
            cmd.put(str(i).encode())
            time.sleep(0.01)  # pacing the sender, not waiting on a result
        wait_for(lambda: up.count() == 20, 10.0, "20 delayed commands")
        latencies = [received - sent[payload] for received, _, payload in up.samples]
        # the configured 100 ms is a floor; the upper bound only rules out a lost delay setting
        assert all(0.095 <= latency < 1.0 for latency in latencies), latencies

        link.set(uplink={"loss": {"kind": "random", "probability": 1.0}})
        for _ in range(10):
            cmd.put(b"lost")
        wait_for(lambda: link.stats("uplink")["dropped"]["loss"] == 10, 5.0, "10 losses counted")
        assert up.count() == 20

        link.set(uplink="perfect")
        with link.outage(seconds=30.0):
            cmd.put(b"during")
            wait_for(lambda: link.stats("uplink")["dropped"]["outage"] == 1, 5.0, "the outage drop")
        cmd.put(b"after")
        wait_for(lambda: up.count() == 21, 5.0, "the command after the outage")
        assert up.samples[-1][2] == b"after"


def test_the_service_stops_cleanly_on_sigterm(link_service):
    assert link_service.stop() == 0


def test_the_radio_model_uses_the_robots_distance_from_the_truth_pose(
    zenoh_client, robot_client, link_service
):
    down = Receiver(zenoh_client, "pcsa/r2/robot/odom")
    odom = ready_publisher(robot_client, "pcsa/r2/robot/odom")
    truth = ready_publisher(robot_client, "pcsa/r2/truth/pose")
    with LinkControl(link_service.url) as link:
        link.set(
            downlink={
                "radio": {"base_station": [0.0, 0.0], "max_range_m": 50.0, "shadowing_sd_db": 0.0}
            }
        )
        truth.put(b'{"x": 120.0, "y": 0.0}')
        truth.put(b"not json at all")  # counted and ignored by the bridge
        wait_for(lambda: _radio_drop_after(odom, link), 5.0, "a radio drop out of range")
        truth.put(b'{"x": 3.0, "y": 4.0}')
        wait_for(lambda: _delivered_after(odom, down), 5.0, "delivery back in range")


def _radio_drop_after(publisher, link):
    publisher.put(b"far")
    return link.stats("downlink")["dropped"]["radio"] > 0


def _delivered_after(publisher, receiver):
    publisher.put(b"near")
    return receiver.count() > 0


def test_reset_flushes_messages_in_flight(zenoh_client, robot_client, link_service):
    up = Receiver(robot_client, "pcsa/r1/robot/cmd")
    cmd = ready_publisher(zenoh_client, "pcsa/r1/robot/cmd")
    with LinkControl(link_service.url) as link:
        link.set(uplink={"delay": {"mean_ms": 1500.0}})
        for _ in range(5):
            cmd.put(b"before the reset")
        wait_for(lambda: link.stats("uplink")["sent"] == 5, 5.0, "5 commands in flight")
        link.reset()
        # the same delay again for a marker sent after the reset: when it arrives, the due
        # time of every command sent before it has passed
        link.set(uplink={"delay": {"mean_ms": 1500.0}})
        cmd.put(b"after the reset")
        wait_for(lambda: up.count() >= 1, 6.0, "the command sent after the reset")
        assert [payload for _, _, payload in up.samples] == [b"after the reset"]


def test_deeply_nested_json_on_the_truth_key_is_counted_not_fatal(
    zenoh_client, robot_client, link_service
):
    truth = ready_publisher(robot_client, "pcsa/r1/truth/pose")
    truth.put(b"[" * 200_000 + b"]" * 200_000)
    up = Receiver(robot_client, "pcsa/r1/robot/cmd")
    cmd = ready_publisher(zenoh_client, "pcsa/r1/robot/cmd")
    cmd.put(b"still forwarding")
    wait_for(lambda: up.count() == 1, 5.0, "a command after the nested truth")
    assert link_service.process.poll() is None
    assert "RecursionError" not in link_service.output()
