"""What ``pcsa-link up`` runs: each service's ``pcsa-link`` arguments, in start order.

One robot: the two networks' hubs (the ground's, ``hub``, and the robot's, ``robot-hub``), the
link (the only path between them), estimator (its API and live map on ``api_port``), the
optional recorder and Foxglove server, robot, teleop. The robot simulator joins the robot hub
alone, every other service the ground hub. A fleet (``--robots N``) runs in the same processes: one
simulator hosts every robot, one teleop drives them all, one link carries them. With
``--shards K`` (K > 1) the fleet is split among K estimator shards (``estimator-1`` …, their
own APIs and live maps on ``api_port + 10 + i``) sharing one state directory, and the pose
API front (``api``; ``--fronts F`` processes sharing the port) answers on ``api_port`` for
every robot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic_settings import BaseSettings

from protocols.keys import shard_names
from services.bringup.play import played_profile, played_recordings
from services.bringup.settings import UpSettings
from services.common.cli import child_settings, settings_arguments
from services.common.settings import Protocol
from services.estimator.settings import EstimatorSettings
from services.front.settings import FrontSettings
from services.hub.settings import HubSettings
from services.link.settings import LinkSettings
from services.recording.settings import FoxgloveSettings, RecorderSettings
from services.robot.settings import RobotSettings
from services.teleop.settings import TeleopSettings

__all__ = ["RESTARTABLE", "children", "restartable", "service_commands"]


# the robot and the operator do not depend on them (a shard is "estimator-K", a front "api…")
RESTARTABLE = ("estimator", "recorder", "foxglove", "api")
# ROS 2 mode on one machine: the robot's and the operator's clocks are this machine's, so they
# agree; a ROS 2 message has no echo to learn an offset from (check_ros2_clocks)
ROS2_CLOCK_BOUND = 0.1


def restartable(name: str) -> bool:
    return name.split("-")[0] in RESTARTABLE


def service_commands(
    settings: UpSettings, state_dir: Path | None = None, keys: Path | None = None
) -> list[tuple[str, list[str]]]:
    """(name, pcsa-link arguments) of each service, in start order."""
    return [
        (name, [command, *settings_arguments(child)])
        for name, command, child in children(settings, state_dir, keys)
    ]


def children(
    settings: UpSettings, state_dir: Path | None = None, keys: Path | None = None
) -> list[tuple[str, str, BaseSettings]]:
    """(name, subcommand, settings) of each service, in start order: each child's settings
    object, built from ``up``'s (``child_settings`` checks every field name and value)."""
    key_dir = keys or settings.keys
    secure = not settings.insecure and key_dir is not None
    security: dict[str, Any] = {"keys": key_dir} if secure else {"insecure": True}
    # secure: mutual TLS to each hub, which lets each certificate use only its own keys
    scheme = "tls" if secure else "tcp"
    hub = f"{scheme}/127.0.0.1:{settings.hub_port}"
    robot_hub = f"{scheme}/127.0.0.1:{settings.robot_hub_port}"
    tls = Path(str(key_dir)) / "tls" if secure else None
    with_tls: dict[str, Any] = {"zenoh_tls": tls} if tls else {}
    connect: dict[str, Any] = {"zenoh_connect": [hub], **with_tls}
    common, speaking = _common(settings)
    teleop = child_settings(
        TeleopSettings,
        **common,
        **speaking,
        time_scale=settings.time_scale,
        **({"loops": settings.loops} if settings.loops else {}),
        **security,
        **connect,
        auto_rearm=settings.auto_rearm,
        **({"exit_when_done": True} if settings.exit_when_done else {}),
        **({"signed_commands": True} if settings.signed_commands else {}),
    )
    robot = child_settings(
        RobotSettings,
        **common,
        **speaking,
        time_scale=settings.time_scale,
        seed=settings.seed,
        **({"batch": True} if settings.batch else {}),
        **({"clock_shift": settings.robot_clock_shift} if settings.robot_clock_shift else {}),
        **security,
        zenoh_connect=[robot_hub],
        **with_tls,
    )
    state = state_dir or settings.state_dir
    checkpoints = {"state_dir": state} if state is not None else {}
    hubs = {
        network: child_settings(
            HubSettings, listen=[endpoint], network=network, **({"tls": tls} if tls else {})
        )
        for network, endpoint in (("ground", hub), ("robot", robot_hub))
    }
    sides: dict[str, Any] = {"ground_connect": [hub], "robot_connect": [robot_hub]}
    if tls:
        sides.update(ground_tls=tls, robot_tls=tls)
    estimating = {**checkpoints, **security, **connect, **speaking}
    robots: list[tuple[str, str, BaseSettings]]
    if settings.play is not None:  # real robots' recordings: no simulator, no teleop
        played = played_recordings(settings.play)
        profile = played_profile(played, settings.robot_profile)
        estimating.update(robot_profile=profile, max_robots=max(16, len(played)))
        robots = [
            (f"robot-{rid}", "robot", child_settings(
                RobotSettings, robot_id=rid, play=path, time_scale=settings.time_scale,
                **security, zenoh_connect=[robot_hub], **with_tls,
            ))
            for rid, path in played
        ]  # fmt: skip
    else:
        robots = [("robot", "robot", robot)]
        if settings.teleop != "none":
            robots.append(("teleop", "teleop", teleop))
        if settings.robot_profile is not None:  # the simulator's bicycle, other models
            estimating["robot_profile"] = settings.robot_profile
    return [
        ("hub", "hub", hubs["ground"]),
        ("robot-hub", "hub", hubs["robot"]),
        ("link", "link", _link(settings, sides)),
        *_estimators(settings, estimating),
        *_fronts(settings, connect),
        *_recorders(settings, connect),
        *robots,
    ]


def _common(settings: UpSettings) -> tuple[dict[str, Any], dict[str, Any]]:
    """What the robot and the teleop share (their robots, course and clocks' bound), and
    what every protocol-speaking child takes in ROS 2 mode."""
    fleet = {"robots": settings.robots} if settings.robots > 1 else {}
    common: dict[str, Any] = {"robot_id": settings.robot_id, "scenario": settings.scenario,
                              **fleet}  # fmt: skip
    ros = settings.protocol is Protocol.ROS2
    speaking = {"protocol": settings.protocol, "ros_domain": settings.ros_domain} if ros else {}
    if settings.clock_offset_bound is not None:
        common["clock_offset_bound"] = settings.clock_offset_bound
    elif ros:  # one machine's clock (ROS2_CLOCK_BOUND)
        common["clock_offset_bound"] = ROS2_CLOCK_BOUND
    return common, speaking


def _recorders(
    settings: UpSettings, connect: dict[str, Any]
) -> list[tuple[str, str, BaseSettings]]:
    """The recorder (with ``--record``) and the Foxglove server (unless its port is 0)."""
    made: list[tuple[str, str, BaseSettings]] = []
    if settings.record is not None:
        recorder = child_settings(
            RecorderSettings,
            output=settings.record,
            **connect,
            # where it reads the settings a replay needs
            estimator_url=f"http://127.0.0.1:{_estimator_port(settings)}",
            link_url=f"http://127.0.0.1:{settings.link_port}",
            **_common(settings)[1],  # in ROS 2 mode a rosbag2 bag of the domain's topics
        )
        made.append(("recorder", "record", recorder))
    if settings.foxglove_port:
        foxglove = child_settings(
            FoxgloveSettings, host=settings.host, port=settings.foxglove_port, **connect
        )
        made.append(("foxglove", "foxglove", foxglove))
    return made


def _link(settings: UpSettings, sides: dict[str, Any]) -> BaseSettings:
    # the estimator's live map may call the link API from the browser, by either name
    local = settings.host in ("127.0.0.1", "localhost")
    hosts = ["127.0.0.1", "localhost"] if local else [settings.host]
    return child_settings(
        LinkSettings,
        host=settings.host,
        port=settings.link_port,
        uplink=settings.uplink,
        downlink=settings.downlink,
        cors_origins=[f"http://{h}:{settings.api_port}" for h in hosts],
        **_common(settings)[1],  # in ROS 2 mode it carries the domain's topics and graph
        **sides,
    )  # fmt: skip


def _estimator_port(settings: UpSettings) -> int:
    return settings.api_port if settings.shards == 1 else settings.shard_port(0)


def _estimators(settings: UpSettings, extra: dict[str, Any]) -> list[tuple[str, str, BaseSettings]]:
    """One estimator on ``api_port``, or K shards on ports of their own."""
    fleet: dict[str, Any] = {"max_robots": max(16, settings.robots)}
    if settings.robots > 1:  # a pose every 2nd odometry between scans: 20 Hz at 1×
        fleet["estimate_period"] = 0.05
    if settings.shards == 1:
        return [
            ("estimator", "estimator", _estimator(settings, settings.api_port, {**fleet, **extra}))
        ]
    out = []
    for i, name in enumerate(shard_names(settings.shards)):
        own = dict(extra)
        if own.get("state_dir") is not None:  # no disk shared: checkpoints go over Zenoh
            own["state_dir"] = Path(own["state_dir"]) / name
        shard = _estimator(settings, settings.shard_port(i), {**fleet, "shard": name, **own})
        out.append((name, "estimator", shard))
    return out


def _fronts(settings: UpSettings, connect: dict[str, Any]) -> list[tuple[str, str, BaseSettings]]:
    """The pose API front(s) on ``api_port``, when the estimators are sharded."""
    if settings.shards == 1:
        return []
    shared = {"reuse_port": True} if settings.fronts > 1 else {}
    front = child_settings(
        FrontSettings, host=settings.host, port=settings.api_port, **shared, **connect
    )
    return [("api" if i == 0 else f"api-{i + 1}", "api", front) for i in range(settings.fronts)]


def _estimator(settings: UpSettings, port: int, extra: dict[str, Any]) -> BaseSettings:
    return child_settings(
        EstimatorSettings,
        host=settings.host,
        port=port,
        scenario=settings.scenario,
        algorithm=settings.algorithm,
        particles=settings.particles,
        seed=settings.seed,
        link_url=f"http://{settings.host}:{settings.link_port}",
        show_truth=True,  # the simulator's true path on the live map
        **extra,
    )
