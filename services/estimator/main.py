"""``pcsa-link estimator``'s ``main``: the Zenoh session, the telemetry subscribers, the
queryable and membership of a shard, and the HTTP server whose lifespan owns the worker."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from pcsa_link.io import load_scenario
from pcsa_link.motion import warmup
from protocols.keys import UPLINK_KINDS, parse_robot_key, robot_key, truth_key
from services.common.http import serve_http
from services.common.settings import Protocol
from services.common.shell import MalformedLog, Publishers, stop_event
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.exchange import CheckpointExchange
from services.estimator.feeds import RobotFeeds
from services.estimator.queries import serve_queries
from services.estimator.ros2 import RosEstimator
from services.estimator.settings import EstimatorSettings
from services.estimator.shard import FleetMembership, ShardRouter
from services.estimator.snapshot import TrajectoryView
from services.estimator.worker import EstimatorService
from services.security.signing import Signer, Verifier, shard_identity

__all__ = ["main"]

log = logging.getLogger("pcsa_link.estimator")


def main(settings: EstimatorSettings) -> int:
    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    started = time.monotonic()
    warmup.compile_all()  # seconds on a first start, then loaded from numba's disk cache
    log.info("estimator: filter kernels ready in %.1f s", time.monotonic() - started)
    with settings.open_session() as session:
        publishers = Publishers(session)
        router = None
        if settings.shard is not None:
            router = ShardRouter(settings.shard, max_robots=settings.max_robots)
        ros = _ros_face(settings, session, publishers, lambda: service)
        core = EstimatorCore(settings, publish=publishers.put if ros is None else ros.publish)
        if ros is not None:
            ros.malformed = core.malformed  # one count of what was dropped
        service = EstimatorService(core, router)
        exchange = service.exchange = None if router is None else _exchange(session, settings, core)
        membership = None if router is None else FleetMembership(session, router)
        queryable = serve_queries(session, lambda: service.core.snapshots)

        subscribers = _subscribe(session, settings, service, ros)
        log.info(
            "estimator: %s, %d particles, %s association; API on http://%s:%d",
            settings.algorithm,
            settings.particles,
            settings.association,
            settings.host,
            settings.port,
        )
        try:  # the app's lifespan starts the worker, and stops it with a final checkpoint
            serve_http(
                create_app(settings, service),
                settings.host,
                settings.port,
                settings.log_level,
                settings.access_log,
            )
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            if service.feeds is not None:
                service.feeds.close()
            queryable.undeclare()
            if ros is not None:
                ros.close()
            if membership is not None:
                membership.close()
            if exchange is not None:
                exchange.close()
            service.stop()  # a no-op when the lifespan has stopped it
            log.info("estimator: stopped")
    return 0


def _exchange(session: Any, settings: EstimatorSettings, core: EstimatorCore) -> CheckpointExchange:
    """A shard's checkpoints to and from the other shards (``services.estimator.exchange``):
    those they hold fetched first, then each one it writes sent."""
    assert settings.shard is not None and settings.state_dir is not None
    signer = verifier = None
    if settings.keys is not None:
        signer = Signer.load(settings.keys, shard_identity(settings.shard))
        verifier = Verifier.load(settings.keys, "shard-")
    exchange = CheckpointExchange(
        session,
        settings.shard,
        settings.state_dir,
        settings.identity(),
        signer,
        verifier,
        settings.max_robots,
    )
    exchange.fetch()
    core.on_checkpoint = exchange.publish
    return exchange


def _ros_face(
    settings: EstimatorSettings,
    session: Any,
    publishers: Publishers,
    service: Callable[[], EstimatorService],
) -> RosEstimator | None:
    """ROS 2 mode's translator (``services.estimator.ros2``), or None in our protocol."""
    if settings.protocol is not Protocol.ROS2:
        return None
    scenario = load_scenario(settings.scenario)
    return RosEstimator(
        settings.ros_domain,
        str(session.info.zid()),
        scenario.wheelbase,
        scenario.control_period,
        publishers.put,
        session.liveliness().declare_token,
        lambda robot: _trajectory(service(), robot),
        MalformedLog(log),
    )


def _subscribe(
    session: Any, settings: EstimatorSettings, service: EstimatorService, ros: RosEstimator | None
) -> list[Any]:
    """The telemetry subscribers: ours, or ROS 2's translated; and the simulator's truth. A
    shard of ours subscribes to each robot it serves apart (``services.estimator.feeds``), and
    to every robot's session keys (it may take any over)."""

    # one subscriber for a robot's kinds keeps the order in which they arrive (a recorder
    # subscribed to pcsa/** sees the same order, so a replay reproduces the estimates)
    def telemetry(sample: Any) -> None:
        key = str(sample.key_expr)
        if key.rsplit("/", 1)[-1] not in UPLINK_KINDS:  # the operator's share pcsa/*/robot/*
            service.submit(key, sample.payload.to_bytes())

    def ros_telemetry(sample: Any) -> None:
        assert ros is not None
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        ours = ros.on_sample(str(sample.key_expr), sample.payload.to_bytes(), attachment)
        if ours is not None:
            service.submit(*ours)

    def robot(robot_id: str, keys: bool = True) -> list[Any]:
        """``robot_id``'s telemetry (``*``: every robot's), its truth with ``show_truth``."""
        key_expr = robot_key(robot_id, "*")
        feed = telemetry if keys else _without_keys(telemetry)
        made = [
            _advanced_telemetry(session, service, feed, key_expr)
            if settings.miss_detection
            else session.declare_subscriber(key_expr, feed)
        ]
        if settings.show_truth:
            made.append(session.declare_subscriber(truth_key(robot_id), telemetry))
        return made

    if ros is not None:
        made = [session.declare_subscriber(key, ros_telemetry) for key in ros.listen_keys]
        if settings.show_truth:
            made.append(session.declare_subscriber(truth_key("*"), telemetry))
        return made
    if service.router is None:
        return robot("*")
    service.feeds = RobotFeeds(session, service.router, lambda robot_id: robot(robot_id, False))
    return [session.declare_subscriber(robot_key("*", "key"), telemetry)]


def _without_keys(telemetry: Callable[[Any], None]) -> Callable[[Any], None]:
    """A robot's feed: its handshakes come on the shard's subscriber to every robot's."""

    def feed(sample: Any) -> None:
        if not str(sample.key_expr).endswith("/key"):
            telemetry(sample)

    return feed


class _MissCounts:
    """zenoh.ext's sample-miss reports, each turned into its robot's and kind's count: a
    report names the publisher, which each sample's source info ties to its key. Zenoh's id
    objects compare by identity, so publishers are known by their printed id."""

    def __init__(self, service: EstimatorService, telemetry: Callable[[Any], None]) -> None:
        self.service, self.telemetry = service, telemetry
        self.sources: dict[str, tuple[str, str]] = {}  # publisher → (robot, kind)
        self.listener: Any = None

    def on_sample(self, sample: Any) -> None:
        info = sample.source_info
        if info is not None and (source := str(info.source_id)) not in self.sources:
            parsed = parse_robot_key(str(sample.key_expr))
            if parsed is not None and len(self.sources) < 65536:
                robot_id, kind = parsed  # a batched robot's frame lost: its odometry lost
                self.sources[source] = (robot_id, "odom" if kind == "frame" else kind)
        self.telemetry(sample)

    def on_miss(self, miss: Any) -> None:
        known = self.sources.get(str(miss.source))
        if known is not None:
            self.service.submit_missed(*known, miss.nb)


def _advanced_telemetry(
    session: Any, service: EstimatorService, telemetry: Callable[[Any], None], key_expr: str
) -> Any:
    """The telemetry subscriber: zenoh.ext's, whose sample-miss detection reports the samples
    each robot publisher's numbers say were lost (the link passes them on), counted per robot
    and kind beside the filter's own count. No recovery: a lost message stays lost, as the
    filter's own count says; no history (``docs/live.md``, "Zenoh's own counts")."""
    import zenoh.ext

    counts = _MissCounts(service, telemetry)  # kept alive by the subscriber's callback
    subscriber = zenoh.ext.declare_advanced_subscriber(session, key_expr, counts.on_sample)
    counts.listener = subscriber.sample_miss_listener(counts.on_miss)
    return subscriber


def _trajectory(service: EstimatorService, robot: str) -> TrajectoryView:
    snapshot = service.core.snapshots.get(robot)
    return TrajectoryView() if snapshot is None else snapshot.trajectory
