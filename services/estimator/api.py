"""The estimator's HTTP API: routers over the snapshots, a lifespan that owns the worker.

Handlers read only the immutable snapshots the worker publishes (``snapshot.py``) through the
typed dependencies below; none takes a lock or touches a filter.
"""

from __future__ import annotations

import asyncio
import math
import pathlib
import time
from collections.abc import AsyncIterator, Mapping
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal

from fastapi import (
    APIRouter,
    Depends,
    FastAPI,
    Header,
    HTTPException,
    Query,
    Request,
    Response,
)
from fastapi.responses import FileResponse
from fastapi.sse import EventSourceResponse
from fastapi.staticfiles import StaticFiles
from prometheus_client import CollectorRegistry, generate_latest
from pydantic import BaseModel, Field

from protocols.messages import LandmarkMap, PoseEstimate
from services.common.http import PoseFastPath, RobotIdPath, api_app, require_bearer
from services.estimator.core import EstimatorCore
from services.estimator.prometheus import EstimatorCollector
from services.estimator.settings import EstimatorSettings
from services.estimator.snapshot import RobotSnapshot, RobotStats
from services.estimator.worker import EstimatorService, WorkerState

__all__ = ["create_app"]


class Health(BaseModel):
    status: str  # "ok" or the worker's state
    worker: WorkerState
    worker_errors: int
    last_error: str | None = None


class Ready(BaseModel):
    status: str
    robots: list[str]


class RobotSummary(BaseModel):
    robot_id: str
    stamp: float | None


class Trajectory(BaseModel):
    robot_id: str
    kind: Literal["online", "smoothed", "truth"] = Field(
        "online",
        description="online: the estimate served at each time; smoothed: the whole "
        "trajectory as a smoother now re-estimates it (one pose per scan); truth: a simulated "
        "robot's true path (every 5 cm), for comparison",
    )
    algorithm: str
    columns: tuple[str, str, str, str] = ("stamp", "x", "y", "heading")
    poses: list[tuple[float, float, float, float]]


class CheckpointStats(BaseModel):
    """A shard's checkpoint exchange with the others (``services.estimator.exchange``)."""

    sent: int
    accepted: int
    refused: dict[str, int]  # by cause: bad_signature, unknown_key, wrong_signer, older …
    held: int  # robots whose newest checkpoint it holds (and answers a starting shard with)


class ServiceStats(BaseModel):
    robots: list[str]
    malformed: dict[str, int]
    rejected_robots: int
    queue_depth: int
    queue_overflow: int
    worker_errors: int
    unauthenticated: dict[str, int] = {}  # telemetry refused by cause (signed runs)
    link_url: str | None = None  # the link's API, where the live map's controls go
    shard: str | None = None  # this estimator's shard name (None: not sharded)
    shards: list[str] = []  # the shards alive that split the fleet, this one included
    subscribed: list[str] = []  # a shard's robots whose telemetry it receives (its own only)
    history_replies: int = 0  # samples the robots' publishers' caches sent it at takeovers
    checkpoints: CheckpointStats | None = None  # a shard's: sent to, kept from the others


class Identity(BaseModel):
    """What a replay needs to reproduce this estimator's results."""

    scenario: str
    algorithm: str
    particles: int
    seed: int
    association: str


# -- dependencies -------------------------------------------------------------------------
def get_service(request: Request) -> EstimatorService:
    service: EstimatorService = request.app.state.service
    return service


Service = Annotated[EstimatorService, Depends(get_service)]


def get_snapshots(service: Service) -> Mapping[str, RobotSnapshot]:
    return service.core.snapshots  # one read: the mapping of this moment


Snapshots = Annotated[Mapping[str, RobotSnapshot], Depends(get_snapshots)]


def robot_snapshot(robot_id: RobotIdPath, snapshots: Snapshots) -> RobotSnapshot:
    snapshot = snapshots.get(robot_id)
    if snapshot is None or snapshot.pose is None:
        seen = ", ".join(sorted(snapshots)) or "none"
        raise HTTPException(404, f"no estimate for robot {robot_id!r} (seen: {seen})")
    return snapshot


Robot = Annotated[RobotSnapshot, Depends(robot_snapshot)]


def with_age(current: PoseEstimate) -> PoseEstimate:
    """The estimate with ``age``: wall seconds since it was made, as served now."""
    return current.model_copy(update={"age": max(0.0, time.time() - current.wall_time)})


# -- routes -------------------------------------------------------------------------------
health = APIRouter(tags=["health"])
UNAVAILABLE: dict[int | str, dict[str, Any]] = {
    503: {"description": "the worker does not run, or no estimate is fresh (the reason given)"}
}


@health.get("/healthz", responses=UNAVAILABLE)
def healthz(service: Service, response: Response) -> Health:
    """200 while the filter worker runs; 503 if it has not started, has stopped or died."""
    state = service.state
    if state is not WorkerState.RUNNING:
        response.status_code = 503
    return Health(
        status="ok" if state is WorkerState.RUNNING else f"worker {state}",
        worker=state,
        worker_errors=service.worker_errors,
        last_error=service.last_error,
    )


@health.get("/readyz", responses=UNAVAILABLE)
def readyz(service: Service, snapshots: Snapshots, response: Response) -> Ready:
    """200 once the worker runs and some robot has an estimate made from telemetry applied
    within ``stale_after`` seconds; 503 with the reason otherwise."""
    now, limit = time.time(), service.core.settings.stale_after
    ages = {r: now - s.pose.wall_time for r, s in snapshots.items() if s.pose is not None}
    fresh = sorted(r for r, age in ages.items() if age <= limit)
    if service.state is not WorkerState.RUNNING:
        response.status_code = 503
        return Ready(status=f"worker {service.state}", robots=fresh)
    if not fresh:
        response.status_code = 503
        if not ages:
            return Ready(status="waiting for telemetry", robots=[])
        stale = ", ".join(f"{r} ({age:.1f} s)" for r, age in sorted(ages.items()))
        return Ready(status=f"stale: no telemetry applied within {limit:g} s: {stale}", robots=[])
    return Ready(status="ready", robots=fresh)


def require_reader(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """401 unless the request carries the estimator's read token (none configured: open)."""
    require_bearer(request, authorization, "this estimator's API needs its token")


READERS = [Depends(require_reader)]
UNAUTHORISED: dict[int | str, dict[str, Any]] = {401: {"description": "a token is needed"}}

robots = APIRouter(
    tags=["robots"],
    dependencies=READERS,
    responses={404: {"description": "no estimate for that robot (yet)"}, **UNAUTHORISED},
)


@robots.get("/robots")
def list_robots(snapshots: Snapshots) -> list[RobotSummary]:
    return [
        RobotSummary(robot_id=rid, stamp=s.pose.stamp if s.pose else None)
        for rid, s in sorted(snapshots.items())
    ]


@robots.get("/robots/{robot_id}/pose", response_model=PoseEstimate)
def pose(robot: Robot) -> Response:
    """Served by ``PoseFastPath`` before the app when the robot has an estimate (the same
    bytes, ``RobotSnapshot.served_pose``); here for the rest: a 401, a 404, the schema."""
    return Response(robot.served_pose(time.time()), media_type="application/json")


@robots.get(
    "/robots/{robot_id}/pose/stream",
    response_class=EventSourceResponse,
    dependencies=[Depends(robot_snapshot)],  # an unknown robot gets its 404 before the stream
)
async def pose_stream(
    robot_id: RobotIdPath,
    service: Service,
    max_events: Annotated[int | None, Query(ge=1, description="stop after this many")] = None,
) -> AsyncIterator[PoseEstimate]:
    seen, sent = -1, 0
    while max_events is None or sent < max_events:
        snapshot = service.core.snapshots.get(robot_id)
        if snapshot is not None and snapshot.version != seen and snapshot.pose is not None:
            seen = snapshot.version
            sent += 1
            yield with_age(snapshot.pose)
        await asyncio.sleep(0.05)


@robots.get("/robots/{robot_id}/map")
def landmark_map(robot: Robot) -> LandmarkMap:
    if robot.landmarks is not None:
        return robot.landmarks
    assert robot.pose is not None
    return LandmarkMap(
        robot_id=robot.robot_id,
        stamp=robot.pose.stamp,
        wall_time=robot.pose.wall_time,
        landmarks=[],
    )


@robots.get(
    "/robots/{robot_id}/trajectory",
    responses={404: {"description": "no such robot, or no smoothed trajectory (a filter)"}},
)
def trajectory(
    robot: Robot,
    since: Annotated[float, Query(ge=0.0, description="telemetry time, s")] = 0.0,
    max_points: Annotated[int, Query(ge=1, le=1_000_000)] = 10_000,
    kind: Annotated[
        Literal["online", "smoothed", "truth"],
        Query(
            description="online estimates, the smoother's whole trajectory (isam2), or a "
            "simulated robot's true path"
        ),
    ] = "online",
) -> Trajectory:
    algorithm = robot.stats.algorithm
    if kind == "smoothed":
        if robot.smoothed is None and not robot.stats.smoothed:
            raise HTTPException(
                404,
                f"{algorithm} is a filter: it never revises its past, so there is no smoothed "
                "trajectory (run the estimator with --algorithm isam2 for one)",
            )
        source: Any = robot.smoothed or ()
    elif kind == "truth":
        if robot.truth is None:
            raise HTTPException(
                404, f"no true path of {robot.robot_id!r}: only a simulated robot publishes one"
            )
        source = robot.truth
    else:
        source = robot.trajectory
    poses = [p for p in source if p[0] >= since]
    if len(poses) > max_points:  # evenly thinned, keeping the last
        step = math.ceil(len(poses) / max_points)
        poses = poses[::-1][::step][::-1]
    return Trajectory(robot_id=robot.robot_id, kind=kind, algorithm=algorithm, poses=poses)


class Particles(BaseModel):
    robot_id: str
    algorithm: str
    columns: tuple[str, str, str, str] = ("x", "y", "heading", "weight")
    particles: list[tuple[float, float, float, float]]


@robots.get(
    "/robots/{robot_id}/particles",
    responses={404: {"description": "no such robot, or no particles (a Gaussian estimator)"}},
)
def particles(robot: Robot) -> Particles:
    """The particle filter's particles after its last scan (x, y, heading, normalised weight)."""
    algorithm = robot.stats.algorithm
    if robot.particles is None:
        if robot.stats.particles == 1:
            raise HTTPException(
                404,
                f"{algorithm} has no particles: its uncertainty is the pose covariance "
                "(GET /robots/{id}/pose)",
            )
        return Particles(robot_id=robot.robot_id, algorithm=algorithm, particles=[])
    return Particles(robot_id=robot.robot_id, algorithm=algorithm, particles=list(robot.particles))


@robots.get("/robots/{robot_id}/stats")
def robot_stats(robot: Robot) -> RobotStats:
    return robot.stats


service_routes = APIRouter(tags=["service"], dependencies=READERS, responses=UNAUTHORISED)


@service_routes.get("/stats")
def stats(service: Service, snapshots: Snapshots) -> ServiceStats:
    core = service.core
    return ServiceStats(
        robots=sorted(snapshots),
        malformed=dict(core.malformed.counts),
        rejected_robots=core.rejected_robots,
        queue_depth=service.queue.qsize(),
        queue_overflow=service.overflow,
        worker_errors=service.worker_errors,
        unauthenticated=dict(core.unauthenticated),
        link_url=core.settings.link_url,
        shard=core.settings.shard,
        shards=[] if service.router is None else sorted(service.router.live()),
        subscribed=[] if service.feeds is None else sorted(service.feeds.open),
        history_replies=0 if service.feeds is None else service.feeds.history_replies,
        checkpoints=(
            None
            if service.exchange is None
            else CheckpointStats.model_validate(service.exchange.stats())
        ),
    )


@service_routes.get("/config")
def config(service: Service) -> Identity:
    """What a replay needs to reproduce this estimator's results."""
    return Identity.model_validate(service.core.settings.identity())


@service_routes.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
def metrics(request: Request) -> Response:
    """Prometheus text format."""
    body = generate_latest(request.app.state.registry)
    return Response(body, media_type="text/plain; version=0.0.4")


# -- the app ------------------------------------------------------------------------------
def create_app(settings: EstimatorSettings, service: EstimatorService | None = None) -> FastAPI:
    """The HTTP API over ``service`` (a fresh one when none is given). The app's lifespan owns
    the worker: it starts it when the server starts and stops it (final checkpoint) when the
    server stops."""
    if service is None:
        service = EstimatorService(EstimatorCore(settings))

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        owner = service.state is WorkerState.NOT_STARTED  # stop only what this app started
        service.start()
        try:
            yield
        finally:
            if owner:
                await asyncio.to_thread(service.stop)

    app = api_app(
        title="pcsa-link estimator",
        description="Pose and landmark map of each robot, estimated by "
        f"{settings.algorithm} with {settings.particles} particles.",
        lifespan=lifespan,
    )
    app.state.service = service
    app.state.token = settings.token  # for reads; /healthz and /readyz stay open
    app.state.registry = CollectorRegistry()
    app.state.registry.register(EstimatorCollector(service))
    for router in (health, robots, service_routes):
        app.include_router(router)
    add_live_page(app)

    def served(robot_id: str, now: float) -> bytes | None:
        snapshot = service.core.snapshots.get(robot_id)
        return None if snapshot is None else snapshot.served_pose(now)

    app.add_middleware(PoseFastPath, served=served, token=settings.token)
    return app


STATIC = pathlib.Path(__file__).with_name("static")


def add_live_page(app: FastAPI) -> None:
    """The live map at ``/`` (``static/``: HTML, script and style from this package, nothing
    from a CDN). The page is public; the data it reads needs the read token if one is set."""

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def live_page() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")
