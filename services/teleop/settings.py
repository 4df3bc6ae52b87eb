"""The teleop's settings (``PCSA_TELEOP_*``, ``[teleop]`` in a config file)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from pcsa_link.world.fleet import fleet_ids
from protocols.messages import RobotId
from services.common.settings import (
    ClockSettings,
    ProtocolSettings,
    ScenarioName,
    SignedSettings,
    check_ros2_clocks,
)

__all__ = ["TeleopSettings"]


class TeleopSettings(ClockSettings, ProtocolSettings, SignedSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_TELEOP_", extra="forbid")
    section: ClassVar[str] = "teleop"

    def tls_identity(self) -> str:
        return "operator"

    robot_id: RobotId = "r1"
    robots: int = Field(
        1, ge=1, le=1024, description="drive a fleet r1…rN by autopilot (1: robot_id only)"
    )
    scenario: ScenarioName = "bailey-webmap"
    mode: Literal["autopilot", "scripted", "keyboard"] = "autopilot"
    pose_source: Literal["truth", "estimate"] = "truth"
    script: Path | None = None
    time_scale: float = Field(1.0, gt=0.0, le=100.0)
    loops: int | None = Field(None, ge=1, description="override the scenario's loop count")
    max_age: float = Field(0.5, gt=0.0, le=10.0, description="commands older are stale, s")
    auto_rearm: bool = False
    exit_when_done: bool = False
    status_rate: float = Field(5.0, gt=0.0, le=100.0)
    report_every: float = Field(5.0, gt=0.0, description="s between link-quality log lines")
    signed_commands: bool = Field(
        False,
        description="sign every command with the operator's Ed25519 key instead of tagging it "
        "under a command key the robot holds: each command in a recording then proves its "
        "operator, for a signature and a verification per command (docs/security.md)",
    )
    key_lifetime: float = Field(
        3600.0,
        gt=0.0,
        le=3600.0,
        description="wall s a command key is used before a new one (and at every start): at "
        "most an hour",
    )

    @model_validator(mode="after")
    def _fleet_by_autopilot(self) -> TeleopSettings:
        if self.robots > 1 and self.mode != "autopilot":
            raise ValueError(f"robots: a fleet is driven by the autopilot, not in {self.mode} mode")
        check_ros2_clocks(self.protocol, self.clock_offset_bound)
        return self

    def robot_ids(self) -> list[str]:
        return fleet_ids(self.robots) if self.robots > 1 else [self.robot_id]
