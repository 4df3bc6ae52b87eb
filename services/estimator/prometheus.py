"""``GET /metrics``: the estimator's Prometheus metrics, read from the snapshots."""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from services.estimator.worker import EstimatorService

__all__ = ["EstimatorCollector"]


class EstimatorCollector(Collector):
    def __init__(self, service: EstimatorService) -> None:
        self.service = service

    def collect(self) -> Iterator[Metric]:
        core = self.service.core
        messages = CounterMetricFamily(
            "pcsa_estimator_messages",
            "Telemetry messages by robot, kind and outcome",
            labels=["robot", "kind", "outcome"],
        )
        ess = GaugeMetricFamily(
            "pcsa_estimator_effective_sample_size", "N_eff of the latest estimate", labels=["robot"]
        )
        age = GaugeMetricFamily(
            "pcsa_estimator_estimate_stamp_seconds",
            "Telemetry time of the estimate",
            labels=["robot"],
        )
        update = GaugeMetricFamily(
            "pcsa_estimator_update_latency_p99_seconds",
            "p99 of filter update time",
            labels=["robot"],
        )
        for robot_id, snapshot in sorted(core.snapshots.items()):
            for kind, counts in snapshot.stats.messages.items():
                for outcome, value in counts.model_dump().items():
                    messages.add_metric([robot_id, kind, outcome], value)
            if snapshot.pose is not None:
                ess.add_metric([robot_id], snapshot.pose.effective_sample_size)
                age.add_metric([robot_id], snapshot.pose.stamp)
            if snapshot.update_p99_seconds is not None:
                update.add_metric([robot_id], snapshot.update_p99_seconds)
        malformed = CounterMetricFamily(
            "pcsa_estimator_malformed", "Payloads dropped as malformed", labels=["kind"]
        )
        for kind, count in sorted(dict(core.malformed.counts).items()):
            malformed.add_metric([kind], count)
        depth = GaugeMetricFamily("pcsa_estimator_queue_depth", "Messages waiting for the filter")
        depth.add_metric([], self.service.queue.qsize())
        overflow = CounterMetricFamily(
            "pcsa_estimator_queue_overflow", "Messages dropped because the queue was full"
        )
        overflow.add_metric([], self.service.overflow)
        errors = CounterMetricFamily(
            "pcsa_estimator_worker_errors", "Messages whose processing raised (skipped)"
        )
        errors.add_metric([], self.service.worker_errors)
        yield from (messages, ess, age, update, malformed, depth, overflow, errors)
