"""The link emulator's control API: routers over ``LinkState`` (``state.py``), typed
dependencies, the token. ``create_link_app(state, settings)``; the endpoints are listed in the
package's docstring."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, Field, ValidationError
from starlette.middleware.cors import CORSMiddleware

from pcsa_link.radio.emulator import LinkEmulator
from pcsa_link.radio.profile import LinkProfile, preset
from services.common.http import RobotIdPath, api_app, require_bearer
from services.link.state import Direction, LinkState

if TYPE_CHECKING:
    from services.link.settings import LinkSettings

__all__ = ["OutageRequest", "create_link_app"]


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
robot_reading = APIRouter(tags=["links of one robot"])
robot_changing = APIRouter(
    tags=["links of one robot"],
    dependencies=[Depends(require_token)],
    responses={409: {"description": "too many robots with a profile of their own"}},
)


# a robot's links live under /robots/{robot}/links/…: no path of them can be read as one of
# the direction's (/links/{robot}/{direction} would also match /links/uplink/outage)


MAX_ROBOT_PROFILES = 1024  # robots × directions with a profile of their own


def _emulator(state: LinkState, direction: Direction, robot: str | None) -> LinkEmulator:
    """The emulator a state change acts on: the shared one, or the robot's own (made from the
    shared profile on its first change; a 409 past ``MAX_ROBOT_PROFILES`` of them)."""
    new = robot is not None and (robot, direction) not in state.robot_emulators
    if new and len(state.robot_emulators) >= MAX_ROBOT_PROFILES:
        raise HTTPException(
            409,
            f"{MAX_ROBOT_PROFILES} robot profiles already: DELETE one, or POST /reset",
        )
    emulator = state.emulator(direction, robot, create=True)
    assert emulator is not None
    return emulator


def _in_force(state: LinkState, direction: Direction, robot: str | None) -> LinkEmulator:
    return state.emulator(direction, robot) or state.emulators[direction]


@reading.get("/links")
def links(state: State) -> dict[Direction, LinkProfile]:
    """The shared profile of each direction (what every robot without its own meets)."""
    with state.lock:
        return {d: e.profile for d, e in state.emulators.items()}


@robot_reading.get("/robots")
def robot_links(state: State) -> dict[str, dict[Direction, LinkProfile]]:
    """The robots with a profile of their own, and those profiles."""
    with state.lock:
        out: dict[str, dict[Direction, LinkProfile]] = {}
        for (robot, direction), emulator in sorted(state.robot_emulators.items()):
            out.setdefault(robot, {})[direction] = emulator.profile
        return out


@reading.get("/links/{direction}")
def get_link(direction: Direction, state: State) -> LinkProfile:
    return _get(state, direction, None)


@robot_reading.get("/robots/{robot}/links/{direction}")
def get_robot_link(robot: RobotIdPath, direction: Direction, state: State) -> LinkProfile:
    """The profile in force for ``robot``: its own, or the shared one."""
    return _get(state, direction, robot)


def _get(state: LinkState, direction: Direction, robot: str | None) -> LinkProfile:
    with state.lock:
        return _in_force(state, direction, robot).profile


@changing.put("/links/{direction}")
def put_link(direction: Direction, profile: LinkProfile, state: State) -> LinkProfile:
    return _put(state, direction, None, profile)


@robot_changing.put("/robots/{robot}/links/{direction}")
def put_robot_link(
    robot: RobotIdPath, direction: Direction, profile: LinkProfile, state: State
) -> LinkProfile:
    """Give ``robot`` a profile of its own in ``direction``: only its messages meet it."""
    return _put(state, direction, robot, profile)


def _put(
    state: LinkState, direction: Direction, robot: str | None, profile: LinkProfile
) -> LinkProfile:
    with state.lock:
        _emulator(state, direction, robot).set_profile(profile)
        return profile


@changing.patch("/links/{direction}")
def patch_link(direction: Direction, changes: dict[str, Any], state: State) -> LinkProfile:
    return _patch(state, direction, None, changes)


@robot_changing.patch("/robots/{robot}/links/{direction}")
def patch_robot_link(
    robot: RobotIdPath, direction: Direction, changes: dict[str, Any], state: State
) -> LinkProfile:
    """Merge fields into the profile in force for ``robot``, which becomes its own."""
    return _patch(state, direction, robot, changes)


def _patch(
    state: LinkState, direction: Direction, robot: str | None, changes: dict[str, Any]
) -> LinkProfile:
    with state.lock:
        current = _in_force(state, direction, robot).profile
        profile = _validated(_merge(current.model_dump(mode="json"), changes))
        _emulator(state, direction, robot).set_profile(profile)
        return profile


@robot_changing.delete(
    "/robots/{robot}/links/{direction}", responses={404: {"description": "none of its own"}}
)
def delete_robot_link(robot: RobotIdPath, direction: Direction, state: State) -> LinkProfile:
    """``robot`` back on the shared profile (404 if it had none of its own)."""
    with state.lock:
        if state.robot_emulators.pop((robot, direction), None) is None:
            raise HTTPException(404, f"robot {robot!r} has no {direction} profile of its own")
        for slot in [k for k in state.kind_emulators if k[:2] == (robot, direction)]:
            del state.kind_emulators[slot]
        return state.emulators[direction].profile


@changing.post("/links/{direction}/outage")
def start_outage(direction: Direction, request: OutageRequest, state: State) -> OutageWindow:
    return _start_outage(state, direction, None, request)


@robot_changing.post("/robots/{robot}/links/{direction}/outage")
def start_robot_outage(
    robot: RobotIdPath, direction: Direction, request: OutageRequest, state: State
) -> OutageWindow:
    """Cut ``robot``'s link alone (it gets a profile of its own if it had none)."""
    return _start_outage(state, direction, robot, request)


def _start_outage(
    state: LinkState, direction: Direction, robot: str | None, request: OutageRequest
) -> OutageWindow:
    with state.lock:
        emulator = _emulator(state, direction, robot)
        start = state.now()
        end = start + request.seconds
        # windows already over can never drop a message again: kept out of the bound
        outages = [(s, e) for s, e in emulator.profile.outages if e > start]
        changed = {**emulator.profile.model_dump(mode="json"), "outages": [*outages, (start, end)]}
        emulator.set_profile(_validated(changed))
        return OutageWindow(start=start, end=end)


@changing.delete("/links/{direction}/outage")
def end_outage(direction: Direction, state: State) -> OutagesEnded:
    return _end_outage(state, direction, None)


@robot_changing.delete("/robots/{robot}/links/{direction}/outage")
def end_robot_outage(robot: RobotIdPath, direction: Direction, state: State) -> OutagesEnded:
    return _end_outage(state, direction, robot)


def _end_outage(state: LinkState, direction: Direction, robot: str | None) -> OutagesEnded:
    with state.lock:
        emulator = state.emulator(direction, robot)
        if emulator is None:
            return OutagesEnded(ended=0)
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
    return _outage_now(state, direction, None)


@robot_reading.get("/robots/{robot}/links/{direction}/outage")
def robot_outage_now(robot: RobotIdPath, direction: Direction, state: State) -> OutageState:
    return _outage_now(state, direction, robot)


def _outage_now(state: LinkState, direction: Direction, robot: str | None) -> OutageState:
    with state.lock:
        now = state.now()
        outages = _in_force(state, direction, robot).profile.outages
        ends = [e for s, e in outages if s <= now < e]
    return OutageState(active=bool(ends), remaining=max(ends, default=now) - now)


@reading.get("/links/{direction}/stats")
def link_stats(direction: Direction, state: State) -> dict[str, Any]:
    """The shared emulator's counts; messages of a kind with its own profile under
    ``kinds``; robots with their own profile are counted in their own stats."""
    return _stats(state, direction, None)


@robot_reading.get(
    "/robots/{robot}/links/{direction}/stats", responses={404: {"description": "shared"}}
)
def robot_link_stats(robot: RobotIdPath, direction: Direction, state: State) -> dict[str, Any]:
    """The counts of ``robot``'s own emulator (404 while it shares the direction's)."""
    return _stats(state, direction, robot)


def _stats(state: LinkState, direction: Direction, robot: str | None) -> dict[str, Any]:
    with state.lock:
        now = state.now()
        emulator = state.emulator(direction, robot)
        if emulator is None:
            raise HTTPException(
                404,
                f"robot {robot!r} shares the {direction} emulator with the fleet: "
                f"GET /links/{direction}/stats",
            )
        stats = emulator.stats.to_dict(emulator.queue_depth(now))
        stats["kinds"] = {
            kind: e.stats.to_dict(e.queue_depth(now))
            for (r, d, kind), e in state.kind_emulators.items()
            if d == direction and r == (robot or "")
        }
        return stats


class RouteView(BaseModel):
    index: int
    spec: str  # DIRECTION[:PROFILE]=KEYEXPR
    direction: Direction
    key_expr: str
    simulation: bool  # never impaired
    profile: LinkProfile | None  # the route's own profile (None: it meets its direction's)
    counts: dict[str, int]


routes = APIRouter(tags=["routes"])
routes_changing = APIRouter(tags=["routes"], dependencies=[Depends(require_token)])


@routes.get("/routes")
def list_routes(state: State) -> list[RouteView]:
    """What crosses between the two networks, with counts (empty on one hub)."""
    with state.lock:
        return [
            RouteView(
                index=i,
                spec=route.spec,
                direction=route.direction,
                key_expr=route.key_expr,
                simulation=route.simulation,
                profile=own.profile if (own := state.route_emulators.get(i)) else None,
                counts=dataclasses.asdict(state.route_counts[i]),
            )
            for i, route in enumerate(state.routes)
        ]


def _route_index(state: LinkState, index: int) -> int:
    if not 0 <= index < len(state.routes):
        raise HTTPException(404, f"no route {index}: GET /routes lists {len(state.routes)}")
    if state.routes[index].simulation:
        raise HTTPException(409, f"route {index} is simulation-only: it is never impaired")
    return index


@routes_changing.put(
    "/routes/{index}/profile",
    responses={404: {"description": "no such route"}, 409: {"description": "simulation"}},
)
def put_route_profile(index: int, profile: LinkProfile, state: State) -> LinkProfile:
    """Give route ``index`` a profile of its own: only its messages meet it."""
    with state.lock:
        emulator = state.route_emulators.get(_route_index(state, index))
        if emulator is None:
            emulator = state.route_emulators[index] = LinkEmulator(profile)
        else:
            emulator.set_profile(profile)
        return profile


@routes_changing.delete("/routes/{index}/profile", responses={404: {"description": "none"}})
def delete_route_profile(index: int, state: State) -> LinkProfile:
    """Route ``index`` back on its direction's profile (404 if it had none of its own)."""
    with state.lock:
        if state.route_emulators.pop(_route_index(state, index), None) is None:
            raise HTTPException(404, f"route {index} has no profile of its own")
        return state.emulators[state.routes[index].direction].profile


@changing.post("/reset")
def reset(state: State) -> dict[Direction, LinkProfile]:
    """Both directions back to "perfect", every robot back on them, stats cleared."""
    with state.lock:
        for emulator in state.emulators.values():
            emulator.set_profile(preset("perfect"))
            emulator.reset()
        state.robot_emulators.clear()
        state.kind_emulators.clear()
        state.route_emulators.clear()
        state.generation += 1  # messages in flight are flushed
        return {d: e.profile for d, e in state.emulators.items()}


def create_link_app(state: LinkState, settings: LinkSettings) -> FastAPI:
    app = api_app(
        title="pcsa-link link emulator",
        description="Impairment profiles of the simulated wireless link, per direction.",
    )
    app.state.link, app.state.settings, app.state.token = state, settings, settings.token
    for router in (
        health,
        reading,
        changing,
        robot_reading,
        robot_changing,
        routes,
        routes_changing,
    ):
        app.include_router(router)
    if settings.cors_origins:  # a page from these origins (the live map) may call the API
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "PUT", "PATCH", "POST", "DELETE"],
            allow_headers=["authorization", "content-type"],
        )
    return app
