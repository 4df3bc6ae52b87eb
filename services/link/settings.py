"""The link's settings (``PCSA_LINK_*``, ``[link]`` in a config file)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, ClassVar

from pydantic import AfterValidator, Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.common.settings import (
    HTTPSettings,
    LinkPresetName,
    Protocol,
    ProtocolSettings,
    ServiceSettings,
    TokenSettings,
    open_zenoh,
    zenoh_client_config,
)
from services.link.routes import DEFAULT_ROUTES, parse_route, ros2_routes

__all__ = ["SIDES", "LinkSettings"]

SIDES = ("ground", "robot")


def _route(spec: str) -> str:
    parse_route(spec)  # a ValueError naming what is wrong
    return spec


RouteSpec = Annotated[str, AfterValidator(_route)]


class LinkSettings(ProtocolSettings, ServiceSettings, TokenSettings, HTTPSettings):
    """The link service's configuration (see ``services.common.settings``): ``PCSA_LINK_*``.

    The link is a radio between two Zenoh networks, the ground's (``--ground-connect``) and
    the robot's (``--robot-connect``): the only path between them, for any application,
    every key unchanged, along the ``--route`` key expressions (``routes.py``), and with
    ``--protocol ros2`` along ROS 2 mode's too (``ros2_routes`` of ``--ros-domain``)."""

    model_config = SettingsConfigDict(env_prefix="PCSA_LINK_", extra="forbid")
    section: ClassVar[str] = "link"

    port: int = Field(8001, ge=1, le=65535, description="port of the control API")
    uplink: LinkPresetName = "perfect"
    downlink: LinkPresetName = "perfect"
    cors_origins: list[str] = Field(
        default_factory=list,
        description="web origins whose pages may call this API (the estimator's live map)",
    )
    ground_connect: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"],
        description="the ground network's Zenoh endpoints (its router: up's hub)",
    )
    robot_connect: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7448"],
        description="the robot network's Zenoh endpoints (its router: up's robot hub)",
    )
    ground_tls: Path | None = Field(
        None, description="certificates (DIR/tls of keys init) for the ground network's router"
    )
    robot_tls: Path | None = Field(
        None, description="certificates (DIR/tls of keys init) for the robot network's router"
    )
    ground_config: Path | None = Field(
        None,
        description="a Zenoh client config file for the ground side (your own certificates); "
        "--ground-connect, when given, replaces its endpoints",
    )
    robot_config: Path | None = Field(
        None,
        description="a Zenoh client config file for the robot side; --robot-connect replaces "
        "its endpoints",
    )
    route: list[RouteSpec] = Field(
        default_factory=lambda: list(DEFAULT_ROUTES),
        description="DIRECTION[:PROFILE]=KEYEXPR: what crosses between the two networks "
        "(uplink: ground → robot, downlink: robot → ground; PROFILE a preset of the route's "
        "own, or simulation: never impaired)",
    )
    liveliness_lease: float = Field(
        10.0,
        gt=0.0,
        le=3600.0,
        description="s a mirrored liveliness token outlives the radio's silence",
    )
    query_timeout: float = Field(
        10.0, gt=0.0, le=600.0, description="s a query forwarded across waits for replies"
    )
    zenoh_wait: float = Field(
        60.0, ge=0.0, description="s to keep trying to reach each router at start-up"
    )

    @model_validator(mode="after")
    def _sides(self) -> LinkSettings:
        for side in SIDES:
            config = getattr(self, f"{side}_config")
            if config is not None:
                if not config.is_file():
                    raise ValueError(f"{side}_config: {str(config)!r} is not a file")
                if getattr(self, f"{side}_tls") is not None:
                    raise ValueError(f"{side}_config: give a config file or --{side}-tls")
            elif not getattr(self, f"{side}_connect"):
                raise ValueError(f"{side}_connect: give the {side} network's endpoints")
        return self

    def routes(self) -> list[str]:
        """What crosses: ``route``, and in ROS 2 mode the ROS domain's topics and graph."""
        extra = ros2_routes(self.ros_domain) if self.protocol is Protocol.ROS2 else ()
        return [*self.route, *(spec for spec in extra if spec not in self.route)]

    def side_config(self, side: str) -> Any:
        """The Zenoh config of the link's session on ``side`` (``ground`` or ``robot``)."""
        import zenoh

        endpoints = getattr(self, f"{side}_connect")
        path = getattr(self, f"{side}_config")
        if path is None:
            return zenoh.Config.from_json5(
                zenoh_client_config(
                    "client", endpoints, tls=getattr(self, f"{side}_tls"), identity="link"
                )
            )
        config = zenoh.Config.from_file(str(path))
        if f"{side}_connect" in self.model_fields_set:  # given: the file's give way
            config.insert_json5("connect/endpoints", json.dumps(endpoints))
        return config

    def open_side(self, side: str) -> Any:
        """The link's session on ``side``, retried for ``zenoh_wait`` s; then the error names
        ``{side}_connect`` and its endpoints."""
        endpoints = getattr(self, f"{side}_connect")
        path = getattr(self, f"{side}_config")
        if path is not None and f"{side}_connect" not in self.model_fields_set:
            endpoints = [f"the endpoints of {path}"]  # the file's own
        return open_zenoh(
            lambda: self.side_config(side), f"{side}_connect", endpoints, self.zenoh_wait
        )
