"""``pcsa-link link``: the wireless link emulator's control API (Toxiproxy-shaped).

``create_link_app(state, settings)`` serves, by default on 127.0.0.1:8001:

    GET  /healthz                          alive
    GET  /links                            both directions' profiles
    GET  /links/{direction}                one profile (direction: uplink | downlink)
    PUT  /links/{direction}                replace it (a LinkProfile as JSON)
    PATCH /links/{direction}               merge fields into it
    POST /links/{direction}/outage         {"seconds": s}: drop everything for s seconds
    DELETE /links/{direction}/outage       end running outages now
    GET  /links/{direction}/stats          sent, delivered, dropped by cause, latency …
    POST /reset                            both directions back to "perfect", stats cleared

Changes take effect on the next message. A bad profile gets a 422 naming the field. When a
token is configured (``PCSA_LINK_TOKEN`` or ``--token-file``, never on the command line), a
request that changes state without ``Authorization: Bearer <token>``
gets a 401. The Zenoh bridge that applies the profiles to messages arrives with issue 4's
service work; the state and API here are what it will drive.
"""

from __future__ import annotations

import enum
import heapq
import hmac
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ClassVar

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, Field, SecretStr, ValidationError, model_validator
from pydantic_settings import SettingsConfigDict

from pcsa_link.link import LinkEmulator
from pcsa_link.link_profile import LinkProfile, preset
from protocols.keys import (
    DOWNLINK_KINDS,
    UPLINK_KINDS,
    ground_key,
    parse_side_key,
    robot_key,
    truth_key,
)
from services.settings import LinkPresetName, ZenohSettings
from services.shell import Publishers, api_app

log = logging.getLogger("pcsa_link.link")

__all__ = [
    "Direction",
    "LinkBridge",
    "LinkSettings",
    "LinkState",
    "OutageRequest",
    "create_link_app",
    "main",
]


class Direction(enum.StrEnum):
    UPLINK = "uplink"  # ground → robot: commands
    DOWNLINK = "downlink"  # robot → ground: telemetry


class LinkSettings(ZenohSettings):
    """The link service's configuration (see ``services.settings``): ``PCSA_LINK_*``."""

    model_config = SettingsConfigDict(env_prefix="PCSA_LINK_", extra="forbid")
    section: ClassVar[str] = "link"

    host: str = "127.0.0.1"
    port: int = Field(8001, ge=1, le=65535)
    # a secret is never a command-line option (other users can read a process's arguments):
    # PCSA_LINK_TOKEN, the config file, or --token-file
    token: SecretStr | None = Field(None, json_schema_extra={"cli": False})
    token_file: Path | None = Field(
        None, description="read the control token from this file (or set PCSA_LINK_TOKEN)"
    )
    uplink: LinkPresetName = "perfect"
    downlink: LinkPresetName = "perfect"
    log_level: str = "info"
    access_log: bool = Field(False, description="log every HTTP request")

    @model_validator(mode="after")
    def _read_token_file(self) -> LinkSettings:
        if self.token_file is not None:
            try:
                text = self.token_file.read_text().strip()
            except OSError as error:
                raise ValueError(f"token_file {self.token_file}: {error.strerror}") from None
            if not text:
                raise ValueError(f"token_file {self.token_file} is empty")
            self.token = SecretStr(text)
        return self


class OutageRequest(BaseModel):
    seconds: float = Field(gt=0.0, le=86_400.0)


class LinkState:
    """Both directions' emulators, their lock and the service clock (seconds since start)."""

    def __init__(
        self, uplink: LinkProfile, downlink: LinkProfile, clock: Callable[[], float]
    ) -> None:
        self.emulators = {
            Direction.UPLINK: LinkEmulator(uplink),
            Direction.DOWNLINK: LinkEmulator(downlink),
        }
        self.kind_emulators: dict[tuple[Direction, str], LinkEmulator] = {}
        self.lock = threading.Lock()
        # bumped by /reset: deliveries scheduled before it are dropped, not delivered late
        self.generation = 0
        # the service's background workers, by name: each says whether it is running
        self.workers: dict[str, Callable[[], bool]] = {}  # name → running?
        self.restarts: dict[str, Callable[[], int]] = {}  # name → times restarted
        self._clock = clock
        self._start = clock()

    def emulator_for(self, direction: Direction, kind: str) -> LinkEmulator:
        """The emulator a message of ``kind`` meets: its own if the direction's profile has
        one for that kind, else the direction's. Call with the lock held."""
        main = self.emulators[direction]
        profile = main.profile.kinds.get(kind)
        if profile is None:
            return main
        emulator = self.kind_emulators.get((direction, kind))
        if emulator is None:
            emulator = self.kind_emulators[(direction, kind)] = LinkEmulator(profile)
        elif emulator.profile != profile:
            emulator.set_profile(profile)
        return emulator

    def now(self) -> float:
        return self._clock() - self._start

    @classmethod
    def from_settings(cls, settings: LinkSettings, clock: Callable[[], float]) -> LinkState:
        return cls(preset(settings.uplink), preset(settings.downlink), clock)


def _validated(data: dict[str, Any]) -> LinkProfile:
    """``data`` as a profile, or the 422 naming what is wrong with it."""
    try:
        return LinkProfile.model_validate(data)
    except ValidationError as error:
        raise RequestValidationError(
            error.errors(include_url=False, include_context=False)
        ) from None


def _merge(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


class LinkHealth(BaseModel):
    status: str
    workers: list[str] = []  # the background workers that stopped
    restarts: dict[str, int] = {}  # how often each supervised worker was restarted


class OutageWindow(BaseModel):
    start: float  # service clock, s
    end: float


class OutagesEnded(BaseModel):
    ended: int


# -- dependencies -------------------------------------------------------------------------
def get_state(request: Request) -> LinkState:
    state: LinkState = request.app.state.link
    return state


State = Annotated[LinkState, Depends(get_state)]


def require_token(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """401 unless the request carries the configured token (none configured: open)."""
    secret = request.app.state.settings.token
    if secret is None:
        return
    token = secret.get_secret_value()
    # compared in constant time: the reply's timing says nothing of the token
    if not hmac.compare_digest((authorization or "").encode(), f"Bearer {token}".encode()):
        raise HTTPException(
            401,
            "this request changes the link: send Authorization: Bearer <token>",
            headers={"WWW-Authenticate": 'Bearer realm="pcsa-link link"'},
        )


# -- routes -------------------------------------------------------------------------------
health = APIRouter(tags=["health"])


@health.get("/healthz", responses={503: {"description": "a background worker stopped"}})
def healthz(state: State, response: Response) -> LinkHealth:
    """ok while every background worker runs; 503 naming the ones that stopped."""
    stopped = sorted(name for name, running in state.workers.items() if not running())
    restarts = {name: count() for name, count in state.restarts.items()}
    if stopped:
        response.status_code = 503
        return LinkHealth(status="worker stopped", workers=stopped, restarts=restarts)
    return LinkHealth(status="ok", restarts=restarts)


reading = APIRouter(tags=["links"])
changing = APIRouter(tags=["links"], dependencies=[Depends(require_token)])


@reading.get("/links")
def links(state: State) -> dict[Direction, LinkProfile]:
    with state.lock:
        return {d: e.profile for d, e in state.emulators.items()}


@reading.get("/links/{direction}")
def get_link(direction: Direction, state: State) -> LinkProfile:
    with state.lock:
        return state.emulators[direction].profile


@changing.put("/links/{direction}")
def put_link(direction: Direction, profile: LinkProfile, state: State) -> LinkProfile:
    with state.lock:
        state.emulators[direction].set_profile(profile)
        return profile


@changing.patch("/links/{direction}")
def patch_link(direction: Direction, changes: dict[str, Any], state: State) -> LinkProfile:
    with state.lock:
        emulator = state.emulators[direction]
        profile = _validated(_merge(emulator.profile.model_dump(mode="json"), changes))
        emulator.set_profile(profile)
        return profile


@changing.post("/links/{direction}/outage")
def start_outage(direction: Direction, request: OutageRequest, state: State) -> OutageWindow:
    with state.lock:
        emulator = state.emulators[direction]
        start = state.now()
        end = start + request.seconds
        # windows already over can never drop a message again: kept out of the bound
        outages = [(s, e) for s, e in emulator.profile.outages if e > start]
        changed = {**emulator.profile.model_dump(mode="json"), "outages": [*outages, (start, end)]}
        emulator.set_profile(_validated(changed))
        return OutageWindow(start=start, end=end)


@changing.delete("/links/{direction}/outage")
def end_outage(direction: Direction, state: State) -> OutagesEnded:
    with state.lock:
        emulator = state.emulators[direction]
        now = state.now()
        kept = [(s, min(e, now)) for s, e in emulator.profile.outages if s < now]
        kept = [(s, e) for s, e in kept if e > s]
        ended = sum(1 for _, e in emulator.profile.outages if e > now)
        emulator.set_profile(emulator.profile.model_copy(update={"outages": kept}))
        return OutagesEnded(ended=ended)


@reading.get("/links/{direction}/stats")
def link_stats(direction: Direction, state: State) -> dict[str, Any]:
    """The direction's counts; messages of a kind with its own profile under ``kinds``."""
    with state.lock:
        now = state.now()
        emulator = state.emulators[direction]
        stats = emulator.stats.to_dict(emulator.queue_depth(now))
        stats["kinds"] = {
            kind: e.stats.to_dict(e.queue_depth(now))
            for (d, kind), e in state.kind_emulators.items()
            if d == direction
        }
        return stats


@changing.post("/reset")
def reset(state: State) -> dict[Direction, LinkProfile]:
    with state.lock:
        for emulator in state.emulators.values():
            emulator.set_profile(preset("perfect"))
            emulator.reset()
        state.kind_emulators.clear()
        state.generation += 1  # messages in flight are flushed
        return {d: e.profile for d, e in state.emulators.items()}


def create_link_app(state: LinkState, settings: LinkSettings) -> FastAPI:
    app = api_app(
        title="pcsa-link link emulator",
        description="Impairment profiles of the simulated wireless link, per direction.",
    )
    app.state.link, app.state.settings = state, settings
    for router in (health, reading, changing):
        app.include_router(router)
    return app


class LinkBridge:
    """Carries messages across the emulated link over Zenoh.

    Uplink: ``pcsa/*/ground/cmd`` → ``pcsa/{id}/robot/cmd``; downlink:
    ``pcsa/*/robot/{odom,scan,status}`` → ``pcsa/{id}/ground/…``. Each arriving message goes
    through its direction's emulator at the service clock's time; its deliveries wait in a
    heap and a scheduler thread publishes each at its due time. The robot's distance from the
    base station, for the radio model, comes from ``pcsa/{id}/truth/pose`` (a JSON object
    with numeric ``x`` and ``y``; anything else there is counted and ignored).
    """

    def __init__(self, session: Any, state: LinkState) -> None:
        self.session = session
        self.state = state
        self.malformed_truth = 0
        self._positions: dict[str, tuple[float, float]] = {}
        self._publishers = Publishers(session)
        self._heap: list[tuple[float, int, int, str, bytes]] = []  # due, order, generation, …
        self._counter = 0
        self._wake = threading.Condition()
        self._closing = False
        self._subscribers = (
            [
                session.declare_subscriber(ground_key("*", kind), self._on_message)
                for kind in UPLINK_KINDS
            ]
            + [
                session.declare_subscriber(robot_key("*", kind), self._on_message)
                for kind in DOWNLINK_KINDS
            ]
            + [session.declare_subscriber(truth_key("*"), self._on_truth)]
        )
        self.delivery_restarts = 0
        self._thread = threading.Thread(target=self._run, name="link-scheduler", daemon=True)
        self._thread.start()
        state.workers["delivery"] = self._thread.is_alive
        state.restarts["delivery"] = lambda: self.delivery_restarts

    def _on_truth(self, sample: Any) -> None:
        parsed = str(sample.key_expr).split("/")
        try:
            data = json.loads(sample.payload.to_bytes())
            x, y = float(data["x"]), float(data["y"])
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError("not finite")
        except (ValueError, KeyError, TypeError, RecursionError):  # deep nesting included
            self.malformed_truth += 1
            return
        self._positions[parsed[1]] = (x, y)

    def _on_message(self, sample: Any) -> None:
        parsed = parse_side_key(str(sample.key_expr))
        if parsed is None:
            return
        robot_id, side, kind = parsed
        direction = Direction.UPLINK if side == "ground" else Direction.DOWNLINK
        target = robot_key(robot_id, kind) if side == "ground" else ground_key(robot_id, kind)
        payload = sample.payload.to_bytes()
        with self.state.lock:
            now = self.state.now()
            emulator = self.state.emulator_for(direction, kind)
            distance = self._distance(robot_id, emulator.profile)
            deliveries = emulator.submit(now, payload, distance)
            generation = self.state.generation
        if not deliveries:
            return
        with self._wake:
            for delivery in deliveries:
                self._counter += 1
                entry = (delivery.time, self._counter, generation, target, delivery.payload)
                heapq.heappush(self._heap, entry)
            self._wake.notify()

    def _distance(self, robot_id: str, profile: LinkProfile) -> float | None:
        if profile.radio is None or robot_id not in self._positions:
            return None
        x, y = self._positions[robot_id]
        bx, by = profile.radio.base_station
        return math.hypot(x - bx, y - by)

    def _run(self) -> None:
        """The delivery loop, supervised: an error in it is logged and the loop restarted
        (after a tenth of a second, so a persistent fault cannot spin), never silent."""
        while True:
            try:
                self._deliver()
                return
            except Exception:
                self.delivery_restarts += 1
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
                _, _, generation, key, payload = heapq.heappop(self._heap)
            if generation != self.state.generation:
                continue  # scheduled before a /reset: flushed
            self._publishers.put(key, payload)

    def pending(self) -> int:
        with self._wake:
            return len(self._heap)

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(timeout=5)
        for subscriber in self._subscribers:
            subscriber.undeclare()


def main(settings: LinkSettings) -> int:
    """Run the bridge and the control API until SIGINT or SIGTERM."""
    from services.shell import serve_http, stop_event

    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    state = LinkState.from_settings(settings, time.monotonic)
    with settings.open_session() as session:
        bridge = LinkBridge(session, state)
        log.info(
            "link: uplink %s, downlink %s; control API on http://%s:%d",
            settings.uplink,
            settings.downlink,
            settings.host,
            settings.port,
        )
        try:
            serve_http(
                create_link_app(state, settings),
                settings.host,
                settings.port,
                settings.log_level,
                settings.access_log,
            )  # returns on SIGINT / SIGTERM
        finally:
            bridge.close()
            log.info("link: stopped")
    return 0
