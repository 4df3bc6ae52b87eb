"""What ``pcsa-link up`` runs: each service's ``pcsa-link`` arguments, in start order.

One robot: hub, link, estimator (its API and live map on ``api_port``), the optional recorder
and Foxglove server, robot, teleop. A fleet (``--robots N``) runs in the same processes: one
simulator hosts every robot, one teleop drives them all, one link carries them. With
``--shards K`` (K > 1) the fleet is split among K estimator shards (``estimator-1`` …, their
own APIs and live maps on ``api_port + 10 + i``) sharing one state directory, and the pose
API front (``api``; ``--fronts F`` processes sharing the port) answers on ``api_port`` for
every robot.
"""

from __future__ import annotations

from pathlib import Path

from services.bringup.settings import UpSettings

__all__ = ["RESTARTABLE", "restartable", "service_commands", "shard_port"]


# the robot and the operator do not depend on them (a shard is "estimator-K", a front "api…")
RESTARTABLE = ("estimator", "recorder", "foxglove", "api")


def restartable(name: str) -> bool:
    return name.split("-")[0] in RESTARTABLE


def shard_port(settings: UpSettings, index: int) -> int:
    """The HTTP port of estimator shard ``index`` (from 0) when the fleet is sharded."""
    return settings.api_port + 10 + index


def service_commands(
    settings: UpSettings, state_dir: Path | None = None, keys: Path | None = None
) -> list[tuple[str, list[str]]]:
    """(name, pcsa-link arguments) of each service, in start order."""
    key_dir = keys or settings.keys
    secure = not settings.insecure and key_dir is not None
    security = ["--keys", str(key_dir)] if secure else ["--insecure"]
    state = state_dir or settings.state_dir
    checkpoints = ["--state-dir", str(state)] if state is not None else []
    # secure: mutual TLS to the hub, which lets each certificate use only its own keys
    hub = f"{'tls' if secure else 'tcp'}/127.0.0.1:{settings.hub_port}"
    tls = ["--zenoh-tls", str(Path(str(key_dir)) / "tls")] if secure else []
    connect = ["--zenoh-connect", hub, *tls]
    common = ["--robot-id", settings.robot_id, "--scenario", settings.scenario]
    if settings.robots > 1:
        common += ["--robots", str(settings.robots)]
    scale = ["--time-scale", str(settings.time_scale)]
    loops = ["--loops", str(settings.loops)] if settings.loops else []
    teleop = ["teleop", *common, *scale, *loops, *security, *connect]
    teleop.append("--auto-rearm" if settings.auto_rearm else "--no-auto-rearm")
    if settings.exit_when_done:
        teleop.append("--exit-when-done")
    estimators = _estimators(settings, [*checkpoints, *security, *connect])
    recorder = []
    if settings.record is not None:
        recorder = [
            (
                "recorder",
                [
                    "record",
                    "--output",
                    str(settings.record),
                    *connect,
                    "--estimator-url",  # where it reads the settings a replay needs
                    f"http://127.0.0.1:{_estimator_port(settings)}",
                    "--link-url",
                    f"http://127.0.0.1:{settings.link_port}",
                ],
            )
        ]
    if settings.foxglove_port:
        port = ["--host", settings.host, "--port", str(settings.foxglove_port)]
        recorder.append(("foxglove", ["foxglove", *port, *connect]))
    return [
        ("hub", ["hub", "--listen", hub, *(["--tls", tls[1]] if tls else [])]),
        ("link", _link_command(settings, connect)),
        *estimators,
        *_fronts(settings, connect),
        *recorder,
        ("robot", ["robot", *common, *scale, "--seed", str(settings.seed), *security, *connect]),
        ("teleop", teleop),
    ]


def _link_command(settings: UpSettings, connect: list[str]) -> list[str]:
    # the estimator's live map may call the link API from the browser, by either name
    local = settings.host in ("127.0.0.1", "localhost")
    hosts = ["127.0.0.1", "localhost"] if local else [settings.host]
    page = [w for h in hosts for w in ("--cors-origins", f"http://{h}:{settings.api_port}")]
    return [
        "link",
        "--host",
        settings.host,
        "--port",
        str(settings.link_port),
        "--uplink",
        settings.uplink,
        "--downlink",
        settings.downlink,
        *page,
        *connect,
    ]


def _estimator_port(settings: UpSettings) -> int:
    return settings.api_port if settings.shards == 1 else shard_port(settings, 0)


def _estimators(settings: UpSettings, extra: list[str]) -> list[tuple[str, list[str]]]:
    """One estimator on ``api_port``, or K shards on ports of their own."""
    fleet = ["--max-robots", str(max(16, settings.robots))]
    if settings.robots > 1:  # a pose every 2nd odometry between scans: 20 Hz at 1×
        fleet += ["--estimate-period", "0.05"]
    if settings.shards == 1:
        return [("estimator", _estimator_command(settings, settings.api_port, [*fleet, *extra]))]
    return [
        (
            f"estimator-{i + 1}",
            _estimator_command(
                settings,
                shard_port(settings, i),
                [*fleet, "--shard", f"estimator-{i + 1}", *extra],
            ),
        )
        for i in range(settings.shards)
    ]


def _fronts(settings: UpSettings, connect: list[str]) -> list[tuple[str, list[str]]]:
    """The pose API front(s) on ``api_port``, when the estimators are sharded."""
    if settings.shards == 1:
        return []
    shared = ["--reuse-port"] if settings.fronts > 1 else []
    command = ["api", "--host", settings.host, "--port", str(settings.api_port), *shared]
    return [
        ("api" if i == 0 else f"api-{i + 1}", [*command, *connect]) for i in range(settings.fronts)
    ]


def _estimator_command(settings: UpSettings, port: int, extra: list[str]) -> list[str]:
    return [
        "estimator",
        "--host",
        settings.host,
        "--port",
        str(port),
        "--scenario",
        settings.scenario,
        "--algorithm",
        str(settings.algorithm),
        "--particles",
        str(settings.particles),
        "--seed",
        str(settings.seed),
        "--link-url",
        f"http://{settings.host}:{settings.link_port}",
        "--show-truth",  # the simulator's true path on the live map
        *extra,
    ]
