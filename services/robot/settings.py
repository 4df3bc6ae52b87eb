"""The robot simulator's settings (``PCSA_ROBOT_*``, ``[robot]`` in a config file)."""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field, FilePath, model_validator
from pydantic_settings import SettingsConfigDict

from pcsa_link.world.fleet import fleet_ids
from protocols.messages import RobotId
from services.common.settings import (
    ClockSettings,
    Protocol,
    ProtocolSettings,
    ScenarioName,
    SignedSettings,
    check_ros2_clocks,
)
from services.security.signing import robot_identity

__all__ = ["RobotSettings"]


class RobotSettings(ClockSettings, ProtocolSettings, SignedSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_ROBOT_", extra="forbid")
    section: ClassVar[str] = "robot"

    def tls_identity(self) -> str:
        return robot_identity(self.robot_id)

    robot_id: RobotId = "r1"
    robots: int = Field(
        1, ge=1, le=1024, description="simulate a fleet r1…rN in this process (1: robot_id only)"
    )
    scenario: ScenarioName = "bailey-webmap"
    seed: int = Field(0, ge=0)
    time_scale: float = Field(1.0, gt=0.0, le=100.0, description="simulated s per wall s")
    command_timeout: float = Field(0.5, gt=0.0, description="wall s")
    comms_lost_after: float = Field(3.0, gt=0.0, description="wall s")
    brake_decel: float = Field(60.0, gt=0.0, description="m/s²")
    max_speed: float = Field(5.0, gt=0.0, description="m/s")
    status_rate: float = Field(5.0, gt=0.0, le=100.0, description="status messages per wall s")
    telemetry_history: int = Field(
        200,  # 5 s of odometry at 1×: about 2 MB per robot held in the robot's process
        ge=0,
        le=100_000,
        description="samples of each telemetry key kept for a late subscriber and for an "
        "estimator shard taking the robot over (zenoh.ext's advanced publisher, with "
        "sample-miss detection and publisher detection; 0: plain publishers, which shards "
        "cannot find or take over from)",
    )
    batch: bool = Field(
        False,
        description="one authenticated frame per control period (pcsa/{id}/robot/frame) "
        "carrying that period's odometry, scan and status, instead of a message each",
    )
    key_lifetime: float = Field(
        3600.0,
        gt=0.0,
        le=3600.0,
        description="wall s a telemetry session key is used before a new one (and at every "
        "start): at most an hour",
    )
    play: FilePath | None = Field(
        None,
        description="play this recording (FILE.mcap, one robot's: `import mrclam` writes them) "
        "as the live robot it holds, at time_scale, instead of simulating one",
    )

    @model_validator(mode="after")
    def _timers(self) -> RobotSettings:
        if self.comms_lost_after < self.command_timeout:
            raise ValueError("comms_lost_after must be ≥ command_timeout")
        if self.play is not None and self.robots > 1:
            raise ValueError("play: a recording plays one robot; give robots = 1")
        check_ros2_clocks(self.protocol, self.clock_offset_bound)
        if self.protocol is Protocol.ROS2 and self.batch:
            raise ValueError("batch: frames are our protocol's (protocol = pcsa)")
        if self.protocol is Protocol.ROS2 and self.play is not None:
            raise ValueError("play: recordings play in our protocol only (protocol = pcsa)")
        return self

    def robot_ids(self) -> list[str]:
        return fleet_ids(self.robots) if self.robots > 1 else [self.robot_id]
