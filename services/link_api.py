"""The link emulator's state and control API: ``LinkState``, routers over it, typed
dependencies, the token.

``create_link_app(state, settings)`` is re-exported by ``services.link``, which documents the
endpoints.
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, Field, ValidationError

from pcsa_link.link import LinkEmulator
from pcsa_link.link_profile import LinkProfile, preset
from services.shell import api_app, require_bearer

if TYPE_CHECKING:
    from services.link import LinkSettings

__all__ = ["Direction", "LinkState", "OutageRequest", "create_link_app"]


class Direction(enum.StrEnum):
    UPLINK = "uplink"  # ground → robot: commands
    DOWNLINK = "downlink"  # robot → ground: telemetry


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


class OutageRequest(BaseModel):
    seconds: float = Field(gt=0.0, le=86_400.0)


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


class OutageState(BaseModel):
    active: bool  # the direction drops every message now
    remaining: float  # s until the current outage ends (0 when none)


# -- dependencies -------------------------------------------------------------------------
def get_state(request: Request) -> LinkState:
    state: LinkState = request.app.state.link
    return state


State = Annotated[LinkState, Depends(get_state)]


def require_token(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """401 unless the request carries the configured token (none configured: open)."""
    require_bearer(request, authorization, "this request changes the link")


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


@reading.get("/links/{direction}/outage")
def outage_now(direction: Direction, state: State) -> OutageState:
    """Whether an outage is on now, and for how long still (a page cannot read the service's
    clock the outage windows are in)."""
    with state.lock:
        now = state.now()
        ends = [e for s, e in state.emulators[direction].profile.outages if s <= now < e]
    return OutageState(active=bool(ends), remaining=max(ends, default=now) - now)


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
    app.state.link, app.state.settings, app.state.token = state, settings, settings.token
    for router in (health, reading, changing):
        app.include_router(router)
    if settings.cors_origins:  # a page from these origins (the live map) may call the API
        from starlette.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "PUT", "PATCH", "POST", "DELETE"],
            allow_headers=["authorization", "content-type"],
        )
    return app
