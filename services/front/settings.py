"""The pose API front's settings (``PCSA_API_*``, ``[api]`` in a config file)."""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.common.settings import HTTPSettings, TokenSettings, ZenohSettings

__all__ = ["FrontSettings"]


class FrontSettings(ZenohSettings, TokenSettings, HTTPSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_API_", extra="forbid")
    section: ClassVar[str] = "api"

    def tls_identity(self) -> str:
        return "api"

    reuse_port: bool = Field(
        False, description="share the port with other fronts (SO_REUSEPORT): run several"
    )
    query_timeout: float = Field(2.0, gt=0.0, le=60.0, description="s to wait for a shard's answer")
    stale_after: float = Field(
        2.0, gt=0.0, description="wall s without a new estimate: the robot's pose is stale"
    )
