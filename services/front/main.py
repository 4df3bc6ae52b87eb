"""``pcsa-link api``: the pose API front, scaling apart from the filters (default 127.0.0.1:8000).

It holds no filter. It subscribes to every robot's estimates (``pcsa/*/estimate/pose``) and
serves the newest pose of each from memory, and it answers the rest for any robot by asking,
over Zenoh, whichever estimator shard serves that robot (``pcsa/{id}/estimate/api/{what}``,
``services.estimator.queries``: the shard's own HTTP handlers, so the answers are the same):

    GET /healthz                     alive
    GET /readyz                      503 until some robot's estimate is fresh
    GET /robots                      every robot with an estimate (from any shard)
    GET /robots/{id}/pose            its newest estimate, with its age
    GET /robots/{id}/map             asked of its shard, as are …/trajectory (?since=,
    GET /robots/{id}/stats           ?max_points=, ?kind=) and …/particles
    GET /shards                      the estimator shards alive (their liveliness tokens)

Several fronts can serve one port (``--reuse-port``: the kernel spreads the connections over
them), each with its own Zenoh session. With a read token set (``PCSA_API_TOKEN``), every
robot route needs ``Authorization: Bearer <token>``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel

from protocols.codec import DecodeError, decode
from protocols.keys import SHARDS, estimate_key, estimate_query_key, robot_id_of, shard_key
from protocols.messages import PoseEstimate
from services.common.http import (
    NO_AGE,
    PoseFastPath,
    RobotIdPath,
    api_app,
    pose_with_age,
    require_bearer,
    serve_http,
)
from services.common.shell import stop_event
from services.front.settings import FrontSettings

__all__ = ["PoseCache", "create_front_app", "main"]

log = logging.getLogger("pcsa_link.front")


class PoseCache:
    """Each robot's newest estimate as it came (JSON), for the pose route to serve as it is."""

    def __init__(self) -> None:
        self.poses: dict[str, tuple[PoseEstimate, bytes]] = {}
        self.malformed = 0
        self._lock = threading.Lock()

    def offer(self, key: str, payload: bytes) -> None:
        robot_id = robot_id_of(key)
        try:
            pose = decode(payload, PoseEstimate)
            if pose.robot_id != robot_id or not payload.endswith(NO_AGE):
                raise DecodeError(f"not an estimate of {robot_id!r} as the estimator sends it")
        except DecodeError:
            with self._lock:
                self.malformed += 1
            return
        with self._lock:
            current = self.poses.get(pose.robot_id)
            # two shards may serve a robot for a moment around a handover: keep the newest
            if current is None or current[0].stamp <= pose.stamp:
                self.poses[pose.robot_id] = (pose, payload)

    def served(self, robot_id: str, now: float) -> bytes | None:
        """The JSON of ``GET /robots/{id}/pose``: the estimate with its age spliced in."""
        entry = self.poses.get(robot_id)
        if entry is None:
            return None
        pose, payload = entry
        return pose_with_age(payload, pose.wall_time, now)


def _shard_error(payload: bytes) -> tuple[int, Any]:
    """(status, detail) of a shard's error reply; a reply not of that shape is a 502 saying
    so (a broken or foreign queryable must not make the front fail with a 500)."""
    try:
        error = json.loads(payload)
        status, detail = int(error["status"]), error["detail"]
        if not 400 <= status <= 599:
            raise ValueError(f"status {status}")
    except (ValueError, KeyError, TypeError, RecursionError):
        return 502, "the shard serving this robot answered with a malformed error"
    return status, detail


class RobotSummary(BaseModel):
    robot_id: str
    stamp: float | None


class Ready(BaseModel):
    status: str
    robots: list[str]


def require_read_token(
    request: Request, authorization: Annotated[str | None, Header()] = None
) -> None:
    require_bearer(request, authorization, "reading estimates")


class Front:
    """The front's Zenoh side: the pose cache and the queries to the shards."""

    def __init__(self, session: Any, settings: FrontSettings) -> None:
        self.session = session
        self.settings = settings
        self.cache = PoseCache()
        self.subscriber = session.declare_subscriber(
            estimate_key("*", "pose"),
            lambda s: self.cache.offer(str(s.key_expr), s.payload.to_bytes()),
        )

    def ask(self, robot_id: str, what: str, parameters: str) -> Response:
        """The owning shard's answer, as the HTTP response; 404 when no shard answers."""
        selector = estimate_query_key(robot_id, what) + (f"?{parameters}" if parameters else "")
        for reply in self.session.get(selector, timeout=self.settings.query_timeout):
            if reply.ok is not None:
                return Response(reply.ok.payload.to_bytes(), media_type="application/json")
            status, detail = _shard_error(reply.err.payload.to_bytes())
            raise HTTPException(status, detail)
        raise HTTPException(
            404, f"no estimator shard serves robot {robot_id!r} (GET /robots lists those served)"
        )

    def shards(self) -> list[str]:
        replies = self.session.liveliness().get(shard_key("*"), timeout=1.0)
        names = [str(r.ok.key_expr).removeprefix(SHARDS + "/") for r in replies if r.ok]
        return sorted(names)

    def close(self) -> None:
        self.subscriber.undeclare()


def get_front(request: Request) -> Front:
    front: Front = request.app.state.front
    return front


FrontDep = Annotated[Front, Depends(get_front)]


health = APIRouter(tags=["health"])
robots = APIRouter(tags=["robots"], dependencies=[Depends(require_read_token)])


@health.get("/healthz")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@health.get("/readyz", responses={503: {"description": "no fresh estimate yet"}})
def readyz(front: FrontDep, response: Response) -> Ready:
    now = time.time()
    fresh = sorted(
        rid
        for rid, (pose, _) in front.cache.poses.items()
        if now - pose.wall_time <= front.settings.stale_after
    )
    if not fresh:
        response.status_code = 503
        return Ready(status="waiting for estimates", robots=[])
    return Ready(status="ready", robots=fresh)


@robots.get("/robots")
def list_robots(front: FrontDep) -> list[RobotSummary]:
    return [
        RobotSummary(robot_id=rid, stamp=pose.stamp)
        for rid, (pose, _) in sorted(front.cache.poses.items())
    ]


@robots.get("/robots/{robot_id}/pose", response_model=PoseEstimate)
async def pose(robot_id: RobotIdPath, front: FrontDep) -> Response:
    body = front.cache.served(robot_id, time.time())
    if body is None:
        seen = ", ".join(sorted(front.cache.poses)) or "none"
        raise HTTPException(404, f"no estimate for robot {robot_id!r} (seen: {seen})")
    return Response(body, media_type="application/json")


@robots.get("/robots/{robot_id}/map", responses={404: {"description": "no shard serves it"}})
def landmark_map(robot_id: RobotIdPath, front: FrontDep) -> Response:
    return front.ask(robot_id, "map", "")


@robots.get("/robots/{robot_id}/stats", responses={404: {"description": "no shard serves it"}})
def robot_stats(robot_id: RobotIdPath, front: FrontDep) -> Response:
    return front.ask(robot_id, "stats", "")


@robots.get("/robots/{robot_id}/particles", responses={404: {"description": "none, or no shard"}})
def particles(robot_id: RobotIdPath, front: FrontDep) -> Response:
    return front.ask(robot_id, "particles", "")


@robots.get("/robots/{robot_id}/trajectory", responses={404: {"description": "none, or no shard"}})
def trajectory(
    robot_id: RobotIdPath,
    front: FrontDep,
    since: Annotated[float, Query(ge=0.0)] = 0.0,
    max_points: Annotated[int, Query(ge=1, le=1_000_000)] = 10_000,
    kind: Annotated[str, Query(pattern="^(online|smoothed|truth)$")] = "online",
) -> Response:
    return front.ask(robot_id, "trajectory", f"since={since};max_points={max_points};kind={kind}")


@robots.get("/shards")
def shards(front: FrontDep) -> list[str]:
    """The estimator shards alive (none listed: estimators run unsharded, or none runs)."""
    return front.shards()


def create_front_app(front: Front) -> FastAPI:
    app = api_app(
        title="pcsa-link pose API",
        description="Every robot's pose from the estimates; the rest asked of its shard.",
    )
    app.state.front, app.state.token = front, front.settings.token
    for router in (health, robots):
        app.include_router(router)
    app.add_middleware(PoseFastPath, served=front.cache.served, token=front.settings.token)
    return app


def main(settings: FrontSettings) -> int:

    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    with settings.open_session() as session:
        front = Front(session, settings)
        log.info("pose API front on http://%s:%d", settings.host, settings.port)
        try:
            serve_http(
                create_front_app(front),
                settings.host,
                settings.port,
                settings.log_level,
                settings.access_log,
                reuse_port=settings.reuse_port,
            )
        finally:
            front.close()
            log.info("front: stopped")
    return 0
