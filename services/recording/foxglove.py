"""``pcsa-link foxglove``: the live run on a Foxglove WebSocket server (``ws://127.0.0.1:8765``).

Subscribes to ``keys`` on the hub (``pcsa/**``, as the observer identity) and logs onto a
Foxglove SDK server the channels a recording has (``recorder.py``): one per message key with
its message's JSON Schema (``pcsa.Odometry`` …, signed messages as their JSON), and the
derived Foxglove channels (``foxglove_channels.py``: poses, trajectories, landmarks, the
robot's state changes), with the same schemas, so Foxglove shows the live run with the layout
of a recording. Open Foxglove, "Open connection", Foxglove WebSocket, ``ws://127.0.0.1:8765``.
A malformed message is counted and dropped.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any

from protocols.codec import DecodeError, decode, model_for_key, schema_name
from protocols.envelope import split
from services.common.shell import MalformedLog, stop_event, wait_for_stop
from services.recording.foxglove_channels import FoxgloveDerivation, schema_of
from services.recording.settings import FoxgloveSettings

__all__ = ["SUBPROTOCOL", "FoxgloveBridge", "answers_foxglove", "main"]

SUBPROTOCOL = "foxglove.sdk.v1"  # the WebSocket subprotocol the Foxglove SDK's server speaks

log = logging.getLogger("pcsa_link.foxglove")


def answers_foxglove(port: int, host: str = "127.0.0.1", timeout: float = 1.0) -> bool:
    """A Foxglove server on ``port`` completes a WebSocket handshake and says who it is now (a
    condition for ``wait_until``). A bare TCP probe would do, but the server logs every
    connection that is not a WebSocket as an ERROR ("handshake failed")."""
    from websockets.exceptions import WebSocketException
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    uri = f"ws://{host}:{port}"
    try:
        with connect(uri, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=timeout) as ws:
            return '"serverInfo"' in str(ws.recv(timeout=timeout))
    except (OSError, TimeoutError, WebSocketException):
        return False


class FoxgloveBridge:
    """Our messages onto Foxglove channels, made on first use, at most ``max_channels`` (a
    publisher inventing robot ids cannot grow this process without bound: the messages of
    a channel past the cap are counted and dropped)."""

    def __init__(
        self, trajectory_every: float = 1.0, context: Any = None, max_channels: int = 1024
    ) -> None:
        self.context = context
        self.max_channels = max_channels
        self.channels: dict[str, Any] = {}
        self.malformed = MalformedLog(log)
        self.logged = 0
        self._derivation = FoxgloveDerivation(trajectory_every)
        self._lock = threading.Lock()

    def _channel(self, topic: str, name: str, schema: dict[str, Any]) -> Any:
        channel = self.channels.get(topic)
        if channel is None:
            if len(self.channels) >= self.max_channels:
                self.malformed.drop("channel", f"{topic}: past {self.max_channels} channels")
                return None
            import foxglove

            definition = foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            channel = self.channels[topic] = foxglove.Channel(
                topic, schema=definition, message_encoding="json", context=self.context
            )
        return channel

    def on_message(self, key: str, payload: bytes, log_time: int) -> None:
        with self._lock:  # Zenoh calls back from several threads
            self._on_message(key, payload, log_time)

    def _on_message(self, key: str, payload: bytes, log_time: int) -> None:
        model = model_for_key(key)
        if model is None:
            return  # a key of no message type (a query's, the recorder's stats)
        try:
            message = decode(payload, model)
        except DecodeError as error:
            self.malformed.drop(key.rsplit("/", 1)[-1], str(error))
            return
        framed = split(payload)
        data = payload if framed is None else framed.message
        channel = self._channel(key, schema_name(model), model.model_json_schema())
        if channel is None:
            return  # past the cap: neither it nor what it would derive
        channel.log(data, log_time=log_time)
        self.logged += 1
        for topic, derived in self._derivation.derive(key, message, log_time):
            name, schema = schema_of(derived)
            channel = self._channel(topic, name, schema)
            if channel is not None:
                channel.log(derived.model_dump_json().encode(), log_time=log_time)
                self.logged += 1


def main(settings: FoxgloveSettings) -> int:
    import foxglove

    stop = stop_event()
    bridge = FoxgloveBridge(settings.trajectory_every)
    server = foxglove.start_server(
        name="pcsa-link", host=settings.host, port=settings.port, context=bridge.context
    )
    log.info("foxglove: WebSocket server on ws://%s:%d", settings.host, server.port)
    with settings.open_session() as session:
        subscribers = [
            session.declare_subscriber(
                pattern,
                lambda sample: bridge.on_message(
                    str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()
                ),
            )
            for pattern in settings.keys
        ]
        wait_for_stop(stop)
        for subscriber in subscribers:
            subscriber.undeclare()
    server.stop()
    log.info("foxglove: stopped after %d messages", bridge.logged)
    return 0
