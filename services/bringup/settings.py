"""`pcsa-link up`'s own settings (``PCSA_UP_*``, ``[up]`` in a config file). What it passes on
to a child takes its bounds from that child's field (``field_like``), so ``up`` accepts exactly
what the child does."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from pcsa_link.algorithms import SLAMAlgorithm, estimator_models
from pcsa_link.io import load_profile, load_scenario
from protocols.messages import RobotId
from services.common.settings import (
    LinkPresetName,
    Protocol,
    ScenarioName,
    ServiceSettings,
    field_like,
)
from services.estimator.settings import EstimatorSettings
from services.link.settings import LinkSettings
from services.recording.settings import FoxgloveSettings
from services.robot.settings import RobotSettings
from services.teleop.settings import TeleopSettings

__all__ = ["PORT_FIELDS", "UpSettings", "port_field"]


# the setting that places each service's port; an estimator shard's is api_port + 10 + i
PORT_FIELDS = {
    "hub": "hub_port",
    "robot-hub": "robot_hub_port",
    "link": "link_port",
    "estimator": "api_port",
    "api": "api_port",
    "foxglove": "foxglove_port",
}


def port_field(service: str) -> str:
    """The setting that moves ``service``'s port (a shard's: ``api_port``)."""
    return PORT_FIELDS.get(service, "api_port")


class UpSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_UP_", extra="forbid")
    section: ClassVar[str] = "up"

    robot_id: RobotId = "r1"
    robots: int = field_like(  # the simulator's bound (the teleop's is the same: tested)
        RobotSettings, "robots", description="a fleet r1…rN, each from its own start on the course"
    )
    shards: int = Field(
        1,
        ge=1,
        le=16,
        description="estimator shards splitting the fleet (>1: the pose API "
        "front on api_port, the shards on api_port+10+i)",
    )
    fronts: int = Field(1, ge=1, le=16, description="pose API front processes (with --shards)")
    scenario: ScenarioName = "bailey-webmap"
    algorithm: SLAMAlgorithm = field_like(EstimatorSettings, "algorithm")
    particles: int = field_like(EstimatorSettings, "particles")
    seed: int = field_like(
        RobotSettings, "seed", description="the simulator's and the filters' seed"
    )
    uplink: LinkPresetName = "perfect"  # commands
    downlink: LinkPresetName = "perfect"  # telemetry
    time_scale: float = field_like(RobotSettings, "time_scale")
    loops: int | None = field_like(TeleopSettings, "loops")
    host: str = Field("127.0.0.1", description="address the HTTP APIs bind to")
    api_port: int = field_like(EstimatorSettings, "port", description="estimator API")
    link_port: int = field_like(LinkSettings, "port", description="link control API")
    hub_port: int = Field(
        7447, ge=1, le=65535, description="the ground network's Zenoh hub on 127.0.0.1"
    )
    robot_hub_port: int = Field(
        7448, ge=1, le=65535, description="the robot network's Zenoh hub on 127.0.0.1"
    )
    foxglove_port: int = Field(
        field_like(FoxgloveSettings, "port").default,
        ge=0,  # 0: no Foxglove server
        le=65535,
        description="Foxglove WebSocket server of the live run (0: none)",
    )
    auto_rearm: bool = field_like(
        TeleopSettings,
        "auto_rearm",
        default=True,
        description="the autopilot re-arms after comms lost",
    )
    clock_offset_bound: float | None = field_like(
        RobotSettings,
        "clock_offset_bound",
        description="the robot's and the operator's clocks are known to agree within this "
        "many s (unset: each learns the other's from the echoes, docs/live.md)",
    )
    robot_clock_shift: float = field_like(
        RobotSettings,
        "clock_shift",
        description="drills: run the simulated robot's clock S s ahead of the operator's",
    )
    exit_when_done: bool = Field(
        False, description="stop the stack when the course (or every played recording) is done"
    )
    play: Path | None = Field(
        None,
        description="real robots instead of the simulator: a directory of one-robot recordings "
        "(`pcsa-link import mrclam … --output-dir DIR`) or one such file, each played as its "
        "robot at time_scale, the estimator on the profile they carry; no teleop",
    )

    protocol: Protocol = field_like(RobotSettings, "protocol")
    ros_domain: int = field_like(RobotSettings, "ros_domain")
    batch: bool = field_like(RobotSettings, "batch")
    signed_commands: bool = field_like(TeleopSettings, "signed_commands")
    teleop: Literal["autopilot", "none"] = Field(
        "autopilot",
        description="none: start no teleop and leave the driving to any publisher the access "
        "control admits (an operator certificate from keys init; in ROS 2 mode a Twist on "
        "/<robot>/cmd_vel)",
    )
    robot_profile: str | None = field_like(
        EstimatorSettings,
        "robot_profile",
        description="the estimators' models from a robot profile (a name in profiles/, a "
        "TOML/JSON file, inline JSON) in place of the scenario's: a bicycle's on the "
        "simulator; with play, in place of the profile the recordings carry",
    )

    @field_validator("play")
    @classmethod
    def _recordings(cls, value: Path | None) -> Path | None:
        if value is not None and not (value.is_file() or any(value.glob("*.mcap"))):
            raise ValueError(f"{value} is neither a recording nor a directory holding .mcap files")
        return value

    @model_validator(mode="after")
    def _ros2_fits(self) -> UpSettings:
        if self.protocol is Protocol.ROS2 and self.play is not None:
            raise ValueError("play: recordings play in our protocol only (protocol = pcsa)")
        return self

    @model_validator(mode="after")
    def _done_needs_a_course(self) -> UpSettings:
        """The course is the teleop's: with none, nothing would ever end the stack."""
        if self.exit_when_done and self.teleop == "none" and self.play is None:
            raise ValueError(
                "exit_when_done: with teleop = none nobody drives the course, so it is never "
                "done; leave out one of the two"
            )
        return self

    def shard_port(self, index: int) -> int:
        """The HTTP port of estimator shard ``index`` (from 0) when the fleet is sharded."""
        return self.api_port + 10 + index

    def listening_ports(self) -> dict[str, int]:
        """Every TCP port the stack listens on, by the service that listens there."""
        sharded = {f"estimator-{i + 1}": self.shard_port(i) for i in range(self.shards)}
        return {
            "hub": self.hub_port,
            "robot-hub": self.robot_hub_port,
            "link": self.link_port,
            "api" if self.shards > 1 else "estimator": self.api_port,
            **({"foxglove": self.foxglove_port} if self.foxglove_port else {}),
            **(sharded if self.shards > 1 else {}),
        }

    @model_validator(mode="after")
    def _ports_distinct(self) -> UpSettings:
        """Two services on one port: the second could never start, so the stack stops here."""
        taken: dict[int, str] = {}
        for service, port in self.listening_ports().items():
            name = port_field(service)
            if service not in PORT_FIELDS:  # a shard
                name += f" (+{port - self.api_port}: {service})"
            if port > 65535:
                raise ValueError(f"{name}: port {port} is past 65535; choose a lower api_port")
            if port in taken:
                raise ValueError(
                    f"{name}: port {port} is {taken[port]}'s too; every service of the stack "
                    f"needs a port of its own (with --shards K the shards take api_port + 10 "
                    f"to api_port + 9 + K)"
                )
            taken[port] = name
        return self

    @model_validator(mode="after")
    def _profile_fits(self) -> UpSettings:
        """A profile the simulator cannot feed (a differential-drive robot's) stops here."""
        if self.robot_profile is not None and self.play is None:
            estimator_models(load_scenario(self.scenario), load_profile(self.robot_profile))
        return self

    record: Path | None = Field(None, description="record every message into MCAP files here")
    state_dir: Path | None = Field(
        None, description="estimator checkpoints (default: a temporary directory of this run)"
    )
    keys: Path | None = Field(
        None, description="signing keys (pcsa-link keys init); default: fresh ones for this run"
    )
    insecure: bool = Field(False, description="no signatures: anyone on the hub can drive")
    max_restarts: int = Field(
        5, ge=0, le=100, description="restarts of the estimator or recorder within a minute"
    )
