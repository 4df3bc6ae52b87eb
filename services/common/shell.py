"""What every service shell shares: a clean stop on SIGINT and SIGTERM, rate-limited logs of
malformed input, paced loops."""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = [
    "MalformedLog",
    "Publishers",
    "WallClock",
    "sleep_until",
    "stop_event",
]


STOP_GRACE = 15.0  # s a service may take to stop cleanly before it exits regardless


def _exit_now() -> None:
    """The clean stop took longer than ``STOP_GRACE`` (a Zenoh session waiting for a hub that
    is gone, say): exit now rather than outlive whatever stopped us."""
    os.write(2, f"stop took over {STOP_GRACE:g} s: exiting now\n".encode())
    os._exit(1)


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM, whose handlers replace the default ones (which would
    end the process before its Zenoh session and files are closed). uvicorn restores these
    handlers and re-raises the signal after its own graceful shutdown; they then just set the
    event. A service that has not stopped ``STOP_GRACE`` seconds after the first signal exits
    at once. Call it from the main thread."""
    stop = threading.Event()

    def handle(_signum: int, _frame: object) -> None:
        if not stop.is_set():  # the first stop signal starts the grace period
            timer = threading.Timer(STOP_GRACE, _exit_now)
            timer.daemon = True
            timer.start()
            # and the kernel's own backstop, in case a native call holds the interpreter
            # so that the timer cannot run: SIGALRM's default action ends the process
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.alarm(math.ceil(STOP_GRACE) + 5)
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, handle)
    return stop


def wait_for_stop(stop: threading.Event) -> None:
    """Block the main thread until ``stop`` is set, in short timed waits: a stop signal
    delivered to one of Zenoh's or Foxglove's native threads does not interrupt an untimed
    wait, and Python runs its handler only when the main thread is back in the interpreter
    (seen in CI: a service still running 30 s after its SIGTERM)."""
    while not stop.wait(0.2):
        pass


class MalformedLog:
    """Counts payloads dropped as malformed, per kind, and logs them at most once per
    ``interval`` seconds per kind (a flood of garbage does not flood the log)."""

    def __init__(self, log: logging.Logger, interval: float = 10.0) -> None:
        self.counts: dict[str, int] = {}
        self._log = log
        self._interval = interval
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def drop(self, kind: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            count = self.counts[kind] = self.counts.get(kind, 0) + 1
            if now - self._last.get(kind, -math.inf) < self._interval:
                return
            self._last[kind] = now
        self._log.warning("dropped malformed %s (%d so far): %s", kind, count, reason)

    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())


class WallClock:
    """This process's wall clock (Unix seconds), ``shift`` seconds ahead and running
    ``drift_ppm`` parts per million fast (zero: ``time.time()``). Tests and drills shift a
    process's clock here, in Python: libfaketime at the C library breaks Zenoh's threads."""

    def __init__(self, shift: float = 0.0, drift_ppm: float = 0.0) -> None:
        self.shift, self.drift = shift, drift_ppm * 1e-6
        self._origin = time.time()

    def __call__(self) -> float:
        now = time.time()
        return now + self.shift + (now - self._origin) * self.drift

    def error(self, reading: float) -> float:
        """How far this clock's ``reading`` is from the true time (its shift and drift)."""
        true = self._origin + (reading - self.shift - self._origin) / (1.0 + self.drift)
        return reading - true


def sleep_until(deadline: float, stop: threading.Event) -> bool:
    """Wait until monotonic ``deadline`` or a stop; True if stopped."""
    return stop.wait(max(0.0, deadline - time.monotonic()))


MISS_HEARTBEAT = 1.0  # s: a publisher with history announces its last sample this often


class Publishers:
    """One Zenoh publisher per key, declared on first use: ``publishers.put(key, payload)``.

    ``history`` (> 0): the keys ``advanced(key)`` picks get ``zenoh.ext``'s advanced
    publisher instead, which keeps its last ``history`` samples for a late subscriber to ask
    for, numbers its samples so a subscriber's sample-miss detection reports a gap, and
    announces its last sample once a second while it publishes (a loss at the end of a burst
    is reported too). Never for commands: a command recovered late is a stale command."""

    def __init__(
        self,
        session: Any,
        history: int = 0,
        advanced: Callable[[str], bool] = lambda key: True,
    ) -> None:
        self._session = session
        self._publishers: dict[str, Any] = {}
        self.history, self._advanced = history, advanced

    def _declare(self, key: str) -> Any:
        if self.history <= 0 or not self._advanced(key):
            return self._session.declare_publisher(key)
        import zenoh.ext

        return zenoh.ext.declare_advanced_publisher(
            self._session,
            key,
            cache=zenoh.ext.CacheConfig(max_samples=self.history),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(
                heartbeat=None, sporadic_heartbeat=MISS_HEARTBEAT
            ),
            publisher_detection=True,
        )

    def put(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self._declare(key)
        if attachment is None:
            publisher.put(payload)
        else:
            publisher.put(payload, attachment=attachment)
