"""``pcsa-link hub``: a Zenoh router on loopback for the other services to connect to.

There is no pip-installable ``zenohd``; a Python session in ``mode: "router"`` serves instead.
With ``--tls DIR/tls`` it listens on ``tls/`` endpoints with mutual TLS and access control:
each certificate's identity may publish and subscribe only its own keys
(``services.transport``).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.settings import ServiceSettings
from services.shell import stop_event, wait_for_stop

__all__ = ["HubSettings", "main"]

log = logging.getLogger("pcsa_link.hub")


class HubSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_HUB_", extra="forbid")
    section: ClassVar[str] = "hub"

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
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
            from services.transport import router_config

            return json.dumps(router_config(self.listen, self.tls))
        return json.dumps(
            {
                "mode": "router",
                "listen": {"endpoints": self.listen},
                "scouting": {"multicast": {"enabled": False}},
            }
        )


def main(settings: HubSettings) -> int:
    import zenoh

    stop = stop_event()
    config = settings.zenoh_config_object()
    listen = json.loads(config.get_json("listen/endpoints"))
    with zenoh.open(config):
        log.info("hub: Zenoh router listening on %s", listen)
        wait_for_stop(stop)
    log.info("hub: stopped")
    return 0
