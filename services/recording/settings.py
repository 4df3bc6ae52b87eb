"""The recorder's and the Foxglove server's settings (``PCSA_RECORDER_*``, ``PCSA_FOXGLOVE_*``)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import SettingsConfigDict

from protocols.ros2 import TOPICS, topic_pattern
from services.common.settings import Protocol, ProtocolSettings, ZenohSettings, read_secret

__all__ = ["FoxgloveSettings", "RecorderSettings"]


class RecorderSettings(ProtocolSettings, ZenohSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_RECORDER_", extra="forbid")
    section: ClassVar[str] = "recorder"

    def tls_identity(self) -> str:
        return "recorder"

    output: Path = Field(Path("recordings"), description="directory of the files")
    name: str = Field("pcsa-{time}", description="file name; {time} and {index} are filled in")
    keys: list[str] | None = Field(
        None,
        description="key expressions to record (default: pcsa/**; in ROS 2 mode every "
        "robot's topics in the ROS domain, and the simulator's truth, pcsa/*/truth/pose)",
    )
    chunk_size: int = Field(256 * 1024, ge=1024, description="bytes per chunk")
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    flush_every: float = Field(1.0, gt=0.0, le=60.0, description="s between flushes")
    rotate_bytes: int | None = Field(None, ge=1 << 20, description="new file beyond this size")
    rotate_seconds: float | None = Field(None, gt=0.0, description="new file after this long")
    foxglove: bool = Field(True, description="write the Foxglove channels too")
    trajectory_every: float = Field(1.0, gt=0.0, description="s between trajectory messages")
    estimator_url: str | None = Field(None, description="to record the estimator's settings")
    # the estimator's read token, if it has one: PCSA_RECORDER_ESTIMATOR_TOKEN or the file
    estimator_token: SecretStr | None = Field(None, json_schema_extra={"cli": False})
    estimator_token_file: Path | None = Field(
        None, description="the estimator's read token, from this file (for its /config)"
    )
    link_url: str | None = Field(None, description="to record the link profiles")

    @model_validator(mode="after")
    def _ros2(self) -> RecorderSettings:
        if self.protocol is Protocol.ROS2 and self.compression == "lz4":
            raise ValueError(
                "compression: a ROS 2 recording is a rosbag2 bag, which rosbags writes with "
                "zstd or none; lz4 is not available there"
            )
        return self

    def rotation_due(self, size: int, age: float) -> bool:
        """Whether a file (or bag) of ``size`` bytes, open ``age`` s, is to be closed."""
        too_big = self.rotate_bytes is not None and size >= self.rotate_bytes
        too_old = self.rotate_seconds is not None and age >= self.rotate_seconds
        return too_big or too_old

    def recorded_keys(self) -> list[str]:
        """The key expressions this recorder subscribes to."""
        if self.keys is not None:
            return self.keys
        if self.protocol is Protocol.ROS2:  # what the access rules let a recorder read
            return [*(topic_pattern(self.ros_domain, "*", role) for role in TOPICS),
                    "pcsa/*/truth/pose"]  # fmt: skip
        return ["pcsa/**"]

    @model_validator(mode="after")
    def _read_token_file(self) -> RecorderSettings:
        if self.estimator_token_file is not None:
            self.estimator_token = read_secret("estimator_token_file", self.estimator_token_file)
        return self


class FoxgloveSettings(ZenohSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_FOXGLOVE_", extra="forbid")
    section: ClassVar[str] = "foxglove"

    host: str = Field("127.0.0.1", description="where the Foxglove WebSocket server listens")
    port: int = Field(8765, ge=0, le=65535, description="its port (0: any free one)")
    keys: list[str] = Field(default_factory=lambda: ["pcsa/**"])
    trajectory_every: float = Field(1.0, gt=0.0, description="s between trajectory messages")
