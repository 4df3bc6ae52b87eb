"""``pcsa-link estimator``: the SLAM estimator service and its HTTP API (default 127.0.0.1:8000).

Consumes the ground side of the downlink (``pcsa/*/ground/odom`` and ``…/scan``), runs one
filter per robot id seen (FastSLAM 2.0, PCSA, GFA … as configured; ``pcsa_link.live`` tracks
sequence numbers: lost, late and duplicate telemetry is counted and a gap in odometry is
bridged) and serves:

    GET /healthz                      200 while the filter worker runs (503 otherwise)
    GET /readyz                       503 until the worker runs and some robot has an estimate
    GET /robots                       the robots seen
    GET /robots/{id}/pose             pose, covariance, stamp and age
    GET /robots/{id}/pose/stream      the poses as server-sent events
    GET /robots/{id}/map              landmarks: id, mean, covariance
    GET /robots/{id}/trajectory       estimated poses over time (?since=, ?max_points=)
    GET /robots/{id}/stats            algorithm, particles, N_eff, update latency, messages
    GET /stats                        service-wide: malformed payloads by kind, queue, shards
    GET /config                       the settings a replay needs
    GET /metrics                      Prometheus text format
    GET /openapi.json                 the OpenAPI document

It answers the same questions over Zenoh (``pcsa/{id}/estimate/api/{pose,map,trajectory,
stats,particles}``, ``queries.py``) for the pose API front (``pcsa-link api``). With
``--shard NAME`` it serves a share of a fleet beside other shards and takes over a dead
shard's robots (``shard.py``).

The package, one responsibility per module:

    settings.py    EstimatorSettings (PCSA_ESTIMATOR_*, [estimator])
    core.py        the decode-and-filter loop (replay and ``bench record`` drive it too)
    snapshot.py    the immutable per-robot snapshot handlers read, and the response models
    tracks.py      one robot on the worker's side, and its stats
    checkpoint.py  each robot's filter written to ``state_dir`` and read back
    shard.py       the shards' split of the fleet (liveliness), backlogs, takeover
    queries.py     the Zenoh queryable answering for the robots served here
    worker.py      the queue and the supervised worker thread behind Zenoh's callbacks
    api.py         the routers, their typed dependencies, and the lifespan owning the worker
    metrics.py     the Prometheus collector
"""

from __future__ import annotations

import logging
import time
from typing import Any

from pcsa_link import kernels
from protocols.keys import ground_key, truth_key
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.estimator.tracks import RobotTrack
from services.estimator.worker import EstimatorService

__all__ = [
    "EstimatorCore",
    "EstimatorService",
    "EstimatorSettings",
    "RobotTrack",
    "create_app",
    "main",
]

log = logging.getLogger("pcsa_link.estimator")


def main(settings: EstimatorSettings) -> int:
    from services.shell import Publishers, serve_http, stop_event

    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    started = time.monotonic()
    kernels.compile_all()  # seconds on a first start, then loaded from numba's disk cache
    log.info("estimator: filter kernels ready in %.1f s", time.monotonic() - started)
    from services.estimator.queries import serve_queries
    from services.estimator.shard import FleetMembership, ShardRouter

    with settings.open_session() as session:
        publishers = Publishers(session)
        router = None
        if settings.shard is not None:
            router = ShardRouter(
                settings.shard,
                settings.backlog_seconds,
                max_robots=settings.max_robots,
                max_bytes=settings.queue_bytes,
            )
        service = EstimatorService(EstimatorCore(settings, publish=publishers.put), router)
        membership = (
            None if router is None else FleetMembership(session, router, settings.shard_warmup)
        )
        queryable = serve_queries(session, lambda: service.core.snapshots)
        # one subscriber for both kinds keeps the order in which they arrive (a recorder
        # subscribed to pcsa/** sees the same order, so a replay reproduces the estimates)
        subscribers: list[Any] = [
            session.declare_subscriber(
                pattern, lambda s: service.submit(str(s.key_expr), s.payload.to_bytes())
            )
            for pattern in [
                ground_key("*", "*"),
                *([truth_key("*")] if settings.show_truth else []),
            ]
        ]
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
            queryable.undeclare()
            if membership is not None:
                membership.close()
            service.stop()  # a no-op when the lifespan has stopped it
            log.info("estimator: stopped")
    return 0
