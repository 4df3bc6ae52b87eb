"""The link's delivery clock without Zenoh: deliveries run in due order on the service clock,
a failed one is logged and the next goes through, a /reset flushes what was in flight, and
/healthz tells whether the delivery loop runs."""

import threading

from fastapi.testclient import TestClient

from services.common.processes import wait_until
from services.link.api import create_link_app
from services.link.scheduler import Scheduler
from services.link.settings import LinkSettings
from services.link.state import LinkState


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make():
    clock, settings = Clock(), LinkSettings()
    state = LinkState.from_settings(settings, clock)
    return clock, state, Scheduler(state), TestClient(create_link_app(state, settings))


def test_deliveries_run_in_due_order_when_the_clock_reaches_them():
    clock, state, scheduler, _ = make()
    done, lock = [], threading.Lock()

    def record(payload):
        with lock:
            done.append(payload)

    try:
        scheduler.schedule(2.0, record, b"late", state.generation)
        scheduler.schedule(1.0, record, b"early", state.generation)
        scheduler.schedule(0.0, record, b"now", state.generation)  # waits behind the heap
        wait_until(lambda: done == [b"now"], 5.0, "the one due now")
        assert scheduler.pending() == 2
        clock.t = 1.5
        with scheduler._wake:
            scheduler._wake.notify()
        wait_until(lambda: done == [b"now", b"early"], 5.0, "the one due at 1 s")
        clock.t = 3.0
        with scheduler._wake:
            scheduler._wake.notify()
        wait_until(lambda: done == [b"now", b"early", b"late"], 5.0, "the last")
    finally:
        scheduler.close()


def test_a_failing_delivery_is_logged_and_the_next_goes_through(caplog):
    _, state, scheduler, client = make()
    delivered = []

    def flaky(payload):
        if payload == b"first":
            raise RuntimeError("the session is closing")
        delivered.append(payload)

    try:
        scheduler.schedule(0.0, flaky, b"first", state.generation)  # inline: nothing waits
        assert "a delivery failed" in caplog.text
        scheduler.schedule(0.0, flaky, b"second", state.generation)
        assert delivered == [b"second"]
        assert client.get("/healthz").json() == {
            "status": "ok",
            "workers": [],
            "restarts": {"delivery": 0},
        }
    finally:
        scheduler.close()
    response = client.get("/healthz")  # the loop has stopped: the health says so
    assert response.status_code == 503
    assert response.json()["workers"] == ["delivery"]


def test_what_was_in_flight_before_a_reset_is_flushed_not_delivered_late():
    clock, state, scheduler, client = make()
    done = []
    try:
        scheduler.schedule(1.0, done.append, b"before the reset", state.generation)
        client.post("/reset")
        scheduler.schedule(1.0, done.append, b"after", state.generation)
        clock.t = 2.0
        with scheduler._wake:
            scheduler._wake.notify()
        wait_until(lambda: scheduler.pending() == 0, 5.0, "the heap to empty")
        wait_until(lambda: done == [b"after"], 5.0, "the delivery after the reset")
    finally:
        scheduler.close()
