"""A shard's answers over Zenoh: ``pcsa/{id}/estimate/api/{what}`` for the robots it serves.

The same handlers as the HTTP API (``services.estimator.api``) over the same snapshots, so a
query's answer is the HTTP response's body: a reply with the JSON for a 200, an error reply
``{"status": code, "detail": …}`` for the rest. A shard that does not serve the robot does not
reply at all, so the front (``services.front.main``) hears from the owner only.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal

from fastapi import HTTPException
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocols.keys import QUERIES, estimate_query_key, robot_id_of
from services.estimator import api
from services.estimator.snapshot import RobotSnapshot

__all__ = ["TrajectoryQuery", "answer", "serve_queries"]

log = logging.getLogger("pcsa_link.estimator")


class TrajectoryQuery(BaseModel):
    """``…/trajectory``'s parameters, checked as the HTTP route checks them."""

    model_config = ConfigDict(extra="forbid")

    since: float = Field(0.0, ge=0.0)
    max_points: int = Field(10_000, ge=1, le=1_000_000)
    kind: Literal["online", "smoothed", "truth"] = "online"


def answer(
    snapshots: Mapping[str, RobotSnapshot], robot_id: str, what: str, parameters: dict[str, str]
) -> tuple[int, bytes] | None:
    """(status, JSON body) of ``GET /robots/{robot_id}/{what}?parameters``; None when this
    shard does not serve the robot."""
    if robot_id not in snapshots:
        return None
    try:
        robot = api.robot_snapshot(robot_id, snapshots)
        if parameters and what != "trajectory":
            raise ValueError(f"{what} takes no parameters, got {', '.join(parameters)}")
        result: BaseModel
        if what == "pose":  # the same bytes as the route's (RobotSnapshot.served_pose)
            body = robot.served_pose(time.time())
            assert body is not None  # robot_snapshot: the robot has an estimate
            return 200, body
        if what == "map":
            result = api.landmark_map(robot)
        elif what == "trajectory":
            query = TrajectoryQuery.model_validate(parameters)
            result = api.trajectory(robot, query.since, query.max_points, query.kind)
        elif what == "stats":
            result = api.robot_stats(robot)
        elif what == "particles":
            result = api.particles(robot)
        else:
            return 404, _error(404, f"no such query {what!r} (one of {', '.join(QUERIES)})")
    except HTTPException as error:
        return error.status_code, _error(error.status_code, error.detail)
    except (ValidationError, ValueError) as error:
        return 422, _error(422, str(error))
    return 200, result.model_dump_json().encode()


def _error(status: int, detail: Any) -> bytes:
    return json.dumps({"status": status, "detail": detail}).encode()


def serve_queries(session: Any, snapshots: Callable[[], Mapping[str, RobotSnapshot]]) -> Any:
    """The queryable on ``pcsa/*/estimate/api/*``; undeclare it at exit."""

    def on_query(query: Any) -> None:
        key = str(query.key_expr)
        robot_id, what = robot_id_of(key), key.rsplit("/", 1)[-1]
        if robot_id is None:
            return
        try:
            result = answer(snapshots(), robot_id, what, dict(query.parameters))
        except Exception:  # one bad query must not end the queryable
            log.exception("answering %s failed", key)
            result = 500, _error(500, "the shard failed to answer")
        if result is None:
            return
        status, body = result
        if status == 200:
            query.reply(key, body)
        else:
            query.reply_err(body)

    return session.declare_queryable(estimate_query_key("*", "*"), on_query)
