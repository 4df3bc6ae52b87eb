"""The core behind a queue and one worker thread: Zenoh callbacks never wait for the filter.

The worker is supervised: a message whose processing raises is logged with its key, counted
(``worker_errors``) and skipped, and the worker goes on with the next. ``state`` says whether
it has started, runs, has stopped or has died, and ``/healthz`` and ``/readyz`` report it as
it is (a worker that never started is not alive).
"""

from __future__ import annotations

import enum
import logging
import queue
import threading
import time

from protocols.keys import parse_robot_key
from services.estimator.core import EstimatorCore
from services.estimator.exchange import CheckpointExchange
from services.estimator.feeds import RobotFeeds
from services.estimator.shard import ShardRouter

__all__ = ["EstimatorService", "WorkerState"]

log = logging.getLogger("pcsa_link.estimator")


class WorkerState(enum.StrEnum):
    NOT_STARTED = "not started"
    RUNNING = "running"
    STOPPED = "stopped"
    DIED = "died"


REBALANCE = ("", b"")  # on the queue: the shards alive, or the robots known, changed
MISSED = "@missed/"  # on the queue: MISSED + "{robot}/{kind}", the count zenoh.ext reported


class EstimatorService:
    """``router``: a shard's (``services.estimator.shard``): only the robots it serves reach
    the worker; one taken over resumes from its checkpoint and its publishers' history first.
    ``feeds``: the shard's subscribers, one per robot it serves (``services.estimator.feeds``;
    None: one subscriber reaches every robot, as ROS 2 mode's does)."""

    def __init__(
        self,
        core: EstimatorCore,
        router: ShardRouter | None = None,
        feeds: RobotFeeds | None = None,
    ) -> None:
        self.core = core
        self.router = router
        self.feeds = feeds
        if router is not None:
            router.on_change = lambda: self.queue.put(REBALANCE)
        self.queue: queue.Queue[tuple[str, bytes] | None] = queue.Queue(core.settings.queue_limit)
        self.overflow = 0  # messages dropped: the queue was full (in messages or in bytes)
        self.queued_bytes = 0
        self._bytes_lock = threading.Lock()
        self.worker_errors = 0
        self.exchange: CheckpointExchange | None = None  # a shard's, for its stats
        self.last_error: str | None = None
        self._state = WorkerState.NOT_STARTED
        self._thread = threading.Thread(target=self._run, name="estimator", daemon=True)

    @property
    def state(self) -> WorkerState:
        if self._state is WorkerState.RUNNING and not self._thread.is_alive():
            return WorkerState.DIED
        return self._state

    @property
    def alive(self) -> bool:
        return self.state is WorkerState.RUNNING

    def start(self) -> None:
        if self._state is WorkerState.NOT_STARTED:
            self._state = WorkerState.RUNNING
            self._thread.start()

    def submit(self, key: str, payload: bytes) -> None:
        """Queue one message for the worker; dropped (counted) past either bound of the queue,
        so a flood of large messages cannot take more than ``queue_bytes`` of memory."""
        if self.router is not None and not self.router.route(key):
            return  # another shard's robot
        with self._bytes_lock:
            if self.queued_bytes + len(payload) > self.core.settings.queue_bytes:
                self.overflow += 1
                return
            self.queued_bytes += len(payload)
        try:
            self.queue.put_nowait((key, payload))
        except queue.Full:
            with self._bytes_lock:
                self.queued_bytes -= len(payload)
                self.overflow += 1

    def submit_missed(self, robot_id: str, kind: str, count: int) -> None:
        """Samples of a robot's telemetry that zenoh.ext's sample-miss detection reported
        lost: counted on its track (the worker's), beside the filter's own count."""
        if self.router is None or self.router.owns(robot_id):
            self.queue.put((f"{MISSED}{robot_id}/{kind}", str(count).encode()))

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            try:
                if item is None:
                    self._state = WorkerState.STOPPED
                    return
                self._step(*item)
                with self._bytes_lock:
                    self.queued_bytes -= len(item[1])
            finally:
                self.queue.task_done()

    def _step(self, key: str, payload: bytes) -> None:
        try:
            if (key, payload) == REBALANCE:
                self._rebalance()
                return
            if key.startswith(MISSED):
                robot_id, kind = key.removeprefix(MISSED).split("/")
                track = self.core.robots.get(robot_id)
                if track is not None:
                    track.zenoh_missed[kind] = track.zenoh_missed.get(kind, 0) + int(payload)
                return
            self._take_over(key)
            self.core.process(key, payload)
            self.core.checkpoint()
        except Exception as error:  # one message must not stop the estimator
            self.worker_errors += 1
            self.last_error = f"{type(error).__name__}: {error}"
            log.exception(
                "processing a message on %s failed (%d so far); skipped", key, self.worker_errors
            )

    def _take_over(self, key: str) -> None:
        """A robot this shard serves but has no track of yet, whose telemetry reaches every
        shard (ROS 2 mode: no feeds, no publisher caches): resumed from its checkpoint, the
        gap since bridged."""
        if self.router is None:
            return
        parsed = parse_robot_key(key)
        if parsed is None or parsed[0] in self.core.robots or parsed[1] == "key":
            return  # a session key's handshake reaches every shard, for any robot
        self.core.replay(parsed[0], [], self._taken_from(parsed[0]))

    def _taken_from(self, robot_id: str) -> str | None:
        assert self.router is not None
        previous = self.router.previous_owner(robot_id)
        return previous if previous not in (None, self.router.name) else None

    def _rebalance(self) -> None:
        """The robots that are no longer this shard's handed over; each one that has become
        its own taken over: its feed opened, then resumed from its checkpoint and from what
        its publishers still hold."""
        assert self.router is not None
        for robot_id in list(self.core.robots):
            if not self.router.owns(robot_id):
                self.core.release(robot_id)
        if self.feeds is None:
            return
        opened = self.feeds.sync(self.router.served())
        for robot_id, history in self.feeds.history(opened).items():
            if robot_id not in self.core.robots:
                self.core.replay(robot_id, history, self._taken_from(robot_id))

    def wait_idle(self, timeout: float) -> bool:
        """True once every queued message has been processed (for tests and replay)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.queue.unfinished_tasks == 0:
                return True
            time.sleep(0.005)
        return False

    def stop(self, timeout: float = 10.0) -> None:
        """Process what is queued, stop the worker, then write the final checkpoint; if the
        worker does not stop within ``timeout`` no checkpoint is written (it would race the
        filter), and the last periodic one stands."""
        if self._thread.is_alive():
            self.queue.put(None)
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning(
                    "the filter worker did not stop within %.0f s: no final checkpoint", timeout
                )
                return
        try:
            self.core.checkpoint(force=True)
        except OSError as error:  # the last periodic checkpoint stands
            log.error("the final checkpoint could not be written: %s", error)
