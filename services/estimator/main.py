"""``pcsa-link estimator``'s ``main``: the Zenoh session, the telemetry subscribers, the
queryable and membership of a shard, and the HTTP server whose lifespan owns the worker."""

from __future__ import annotations

import logging
import time
from typing import Any

from pcsa_link.motion import warmup
from protocols.keys import robot_key, truth_key
from services.common.http import serve_http
from services.common.shell import Publishers, stop_event
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.queries import serve_queries
from services.estimator.settings import EstimatorSettings
from services.estimator.shard import FleetMembership, ShardRouter
from services.estimator.worker import EstimatorService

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
        def telemetry(sample: Any) -> None:
            key = str(sample.key_expr)
            if not key.endswith("/cmd"):  # the operator's commands share pcsa/*/robot/*
                service.submit(key, sample.payload.to_bytes())

        subscribers: list[Any] = [
            session.declare_subscriber(pattern, telemetry)
            for pattern in [
                robot_key("*", "*"),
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
