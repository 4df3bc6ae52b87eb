"""The hub's settings (``PCSA_HUB_*``, ``[hub]`` in a config file)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.common.settings import ServiceSettings
from services.security.tls import router_config

__all__ = ["HubSettings"]


class HubSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_HUB_", extra="forbid")
    section: ClassVar[str] = "hub"

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    network: Literal["ground", "robot"] = Field(
        "ground",
        description="whose hub (with --tls): the ground network's admits every identity but "
        "the robots', the robot network's the robots and the link",
    )
    tls: Path | None = Field(
        None, description="certificates (DIR/tls of keys init): mutual TLS and access control"
    )
    zenoh_config: Path | None = Field(
        None,
        description="a Zenoh router config file instead of --listen and --tls (DIR/zenohd.json5 "
        "of keys init: the file the official zenohd takes with -c)",
    )

    @model_validator(mode="after")
    def _one_source(self) -> HubSettings:
        if self.zenoh_config is not None:
            if self.tls is not None:
                raise ValueError("zenoh_config: give either a config file or --tls, not both")
            if not self.zenoh_config.is_file():
                raise ValueError(f"zenoh_config: {str(self.zenoh_config)!r} is not a file")
        return self

    def zenoh_config_object(self) -> Any:
        import zenoh

        if self.zenoh_config is not None:
            return zenoh.Config.from_file(str(self.zenoh_config))
        return zenoh.Config.from_json5(self.zenoh_config_json())

    def zenoh_config_json(self) -> str:
        if self.tls is not None:
            return json.dumps(router_config(self.listen, self.tls, network=self.network))
        return json.dumps(
            {
                "mode": "router",
                "listen": {"endpoints": self.listen},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
