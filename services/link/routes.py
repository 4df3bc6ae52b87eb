"""What crosses the link between two Zenoh networks: routes, each a direction and a key
expression, written ``DIRECTION[:PROFILE]=KEYEXPR`` (``--route``, repeatable, or
``route = [...]`` under ``[link]``).

``uplink`` carries from the ground network to the robot network, ``downlink`` the other way.
``PROFILE``, when given, is a link preset the route meets on its own (``uplink:wifi-edge=…``), or
``simulation``: a route the emulator never impairs, for what only a simulator has (its ground
truth). A key crosses unchanged: what is published on ``KEYEXPR`` on one side is published on
the same key on the other."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pcsa_link.radio.profile import preset
from protocols.keys import DOWNLINK_KINDS, UPLINK_KINDS, history_key, robot_key, truth_key
from protocols.ros2 import graph_key, topic_pattern

__all__ = [
    "DEFAULT_ROUTES",
    "ROS2_DOWNLINK",
    "ROS2_UPLINK",
    "SIMULATION",
    "Direction",
    "Route",
    "check_key_expr",
    "parse_route",
    "ros2_routes",
]

SIMULATION = "simulation"


class Direction(enum.StrEnum):
    UPLINK = "uplink"  # ground → robot: commands
    DOWNLINK = "downlink"  # robot → ground: telemetry


# our own stack's keys (protocols.keys), one key on both sides; for the telemetry, also its
# publishers' history and heartbeats down, and a subscriber's queries for them up
DEFAULT_ROUTES = (
    *(f"uplink={robot_key('*', kind)}" for kind in UPLINK_KINDS),
    *(f"downlink={robot_key('*', kind)}" for kind in DOWNLINK_KINDS),
    *(f"downlink={history_key('*', kind)}" for kind in DOWNLINK_KINDS),
    *(f"uplink={history_key('*', kind)}" for kind in DOWNLINK_KINDS),
    f"downlink:{SIMULATION}={truth_key('*')}",
)


ROS2_UPLINK = ("cmd", "estop")  # ROS 2 mode's topics (protocols.ros2.TOPICS) each way
ROS2_DOWNLINK = ("odom", "scan", "status")


def ros2_routes(domain: int) -> tuple[str, ...]:
    """ROS 2 mode's routes (``up --protocol ros2``): the robots' topics of ``domain`` on
    ``rmw_zenoh``'s keys, the simulator's truth as in ours, and the ROS graph's liveliness
    tokens both ways, so each side's ``ros2 node list`` sees the other's nodes."""
    return (
        *(f"uplink={topic_pattern(domain, '*', role)}" for role in ROS2_UPLINK),
        *(f"downlink={topic_pattern(domain, '*', role)}" for role in ROS2_DOWNLINK),
        f"downlink:{SIMULATION}={truth_key('*')}",
        f"uplink={graph_key(domain)}",
        f"downlink={graph_key(domain)}",
    )


@dataclass(frozen=True)
class Route:
    direction: Direction
    key_expr: str
    profile: str | None = None  # a preset the route meets on its own, from the start
    simulation: bool = False  # never impaired (a simulator's ground truth)

    @property
    def spec(self) -> str:
        tag = SIMULATION if self.simulation else self.profile
        return f"{self.direction}{':' + tag if tag else ''}={self.key_expr}"


def check_key_expr(key_expr: str) -> str:
    """``key_expr`` if Zenoh accepts it as a key expression, else a ValueError with Zenoh's
    reason (what it does not accept: empty chunks, a leading or trailing ``/``, ``#``, ``?``…)."""
    import zenoh

    try:
        zenoh.KeyExpr(key_expr)
    except zenoh.ZError as error:
        reason = str(error).split(" at ", 1)[0]
        raise ValueError(f"{key_expr!r} is not a Zenoh key expression: {reason}") from None
    return key_expr


def parse_route(spec: str) -> Route:
    """A route from ``DIRECTION[:PROFILE]=KEYEXPR``; a ValueError naming what is wrong."""
    head, sep, key_expr = spec.partition("=")
    if not sep or not key_expr:
        raise ValueError(f"route {spec!r}: write DIRECTION[:PROFILE]=KEYEXPR")
    name, _, tag = head.partition(":")
    try:
        direction = Direction(name.strip())
    except ValueError:
        raise ValueError(
            f"route {spec!r}: unknown direction {name!r} (uplink: ground → robot, "
            "downlink: robot → ground)"
        ) from None
    try:
        key_expr = check_key_expr(key_expr.strip())
    except ValueError as error:
        raise ValueError(f"route {spec!r}: {error}") from None
    if not tag:
        return Route(direction, key_expr)
    if tag == SIMULATION:
        return Route(direction, key_expr, simulation=True)
    try:
        preset(tag)
    except ValueError as error:
        raise ValueError(f"route {spec!r}: {error}") from None
    return Route(direction, key_expr, profile=tag)
