"""The link's Zenoh bridge with an in-memory session: a failed delivery is logged and the
next one goes through; /healthz tells whether the delivery loop runs."""

from fastapi.testclient import TestClient

from services.link.api import create_link_app
from services.link.bridge import LinkBridge
from services.link.settings import LinkSettings
from services.link.state import LinkState
from tests.integration.conftest import wait_for


class Payload:
    def __init__(self, data):
        self.data = data

    def to_bytes(self):
        return self.data


class Sample:
    def __init__(self, key, payload):
        self.key_expr, self.payload = key, Payload(payload)


class FlakyPublisher:
    """Fails on its first put (as a closing Zenoh session can), then delivers."""

    def __init__(self, key, delivered):
        self.key, self.delivered, self.failures = key, delivered, 1

    def put(self, payload):
        if self.failures:
            self.failures -= 1
            raise RuntimeError("the session is closing")
        self.delivered.append((self.key, payload))


class Session:
    def __init__(self):
        self.callbacks = {}
        self.delivered = []

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return self

    def undeclare(self):
        pass

    def declare_publisher(self, key):
        return FlakyPublisher(key, self.delivered)

    def send(self, key, payload):
        pattern = key.replace("/r1/", "/*/")
        self.callbacks[pattern](Sample(key, payload))


def test_a_failing_delivery_is_logged_and_the_loop_goes_on(caplog):
    settings = LinkSettings()
    state = LinkState.from_settings(settings, lambda: 0.0)
    session = Session()
    bridge = LinkBridge(session, state)
    client = TestClient(create_link_app(state, settings))
    try:
        session.send("pcsa/r1/ground/cmd", b"first")  # its publish fails
        wait_for(lambda: "a delivery failed" in caplog.text, 5.0, "the failure logged")
        session.send("pcsa/r1/ground/cmd", b"second")
        wait_for(lambda: session.delivered == [("pcsa/r1/robot/cmd", b"second")], 5.0, "delivery")
        assert client.get("/healthz").json() == {
            "status": "ok",
            "workers": [],
            "restarts": {"delivery": 0},
        }
    finally:
        bridge.close()
    response = client.get("/healthz")  # the loop has stopped: the health says so
    assert response.status_code == 503
    assert response.json() == {
        "status": "worker stopped",
        "workers": ["delivery"],
        "restarts": {"delivery": 0},
    }
