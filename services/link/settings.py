"""The link's settings (``PCSA_LINK_*``, ``[link]`` in a config file)."""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.common.settings import HTTPSettings, LinkPresetName, TokenSettings, ZenohSettings

__all__ = ["LinkSettings"]


class LinkSettings(ZenohSettings, TokenSettings, HTTPSettings):
    """The link service's configuration (see ``services.common.settings``): ``PCSA_LINK_*``."""

    model_config = SettingsConfigDict(env_prefix="PCSA_LINK_", extra="forbid")
    section: ClassVar[str] = "link"

    def tls_identity(self) -> str:
        return "link"

    port: int = Field(8001, ge=1, le=65535, description="port of the control API")
    uplink: LinkPresetName = "perfect"
    downlink: LinkPresetName = "perfect"
    cors_origins: list[str] = Field(
        default_factory=list,
        description="web origins whose pages may call this API (the estimator's live map)",
    )
