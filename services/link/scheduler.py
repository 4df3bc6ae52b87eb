"""The link's delivery clock: actions due at times on the service clock, run in due order by
one supervised thread. Both bridges schedule their deliveries here; ``/reset`` bumps the
state's generation and whatever was scheduled before it is flushed, never delivered late."""

from __future__ import annotations

import heapq
import logging
import threading
import time
from collections.abc import Callable

from services.link.state import LinkState

log = logging.getLogger("pcsa_link.link")

__all__ = ["Action", "Scheduler"]

Action = Callable[[bytes], None]  # what a delivery does with its (possibly altered) payload


class Scheduler:
    """A heap of (due, order, generation, action, payload) and the thread that runs each
    action at its due time. An action due now with nothing waiting before it runs at once in
    the caller's thread (the perfect link's fast path: no thread hand-off)."""

    def __init__(self, state: LinkState, name: str = "delivery") -> None:
        self.state = state
        self.restarts = 0
        self._heap: list[tuple[float, int, int, Action, bytes]] = []
        self._counter = 0
        self._wake = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=f"link-{name}", daemon=True)
        self._thread.start()
        state.workers[name] = self._thread.is_alive
        state.restarts[name] = lambda: self.restarts

    def schedule(self, due: float, action: Action, payload: bytes, generation: int) -> None:
        with self._wake:
            if not self._heap and due <= self.state.now():
                inline = True
            else:
                inline = False
                self._counter += 1
                heapq.heappush(self._heap, (due, self._counter, generation, action, payload))
                self._wake.notify()
        if inline:
            self._call(action, payload)

    def pending(self) -> int:
        with self._wake:
            return len(self._heap)

    def _call(self, action: Action, payload: bytes) -> None:
        try:
            action(payload)
        except Exception:  # one failed delivery (a closed session, a bad key) is logged
            log.exception("link: a delivery failed")

    def _run(self) -> None:
        """The delivery loop, supervised: an error in it is logged and the loop restarted
        (after a tenth of a second, so a persistent fault cannot spin), never silent."""
        while True:
            try:
                self._deliver()
                return
            except Exception:
                self.restarts += 1
                log.exception("the link's delivery loop failed: restarting it")
                time.sleep(0.1)

    def _deliver(self) -> None:
        while True:
            with self._wake:
                while not self._closing and (not self._heap or self._heap[0][0] > self.state.now()):
                    timeout = self._heap[0][0] - self.state.now() if self._heap else None
                    self._wake.wait(timeout)
                if self._closing:
                    return
                _, _, generation, action, payload = heapq.heappop(self._heap)
            if generation == self.state.generation:  # else scheduled before a /reset: flushed
                self._call(action, payload)

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(timeout=5)
