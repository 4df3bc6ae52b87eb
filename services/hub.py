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
from typing import ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.settings import ServiceSettings
from services.shell import stop_event

__all__ = ["HubSettings", "main"]

log = logging.getLogger("pcsa_link.hub")


class HubSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_HUB_", extra="forbid")
    section: ClassVar[str] = "hub"

    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    tls: Path | None = Field(
        None, description="certificates (DIR/tls of keys init): mutual TLS and access control"
    )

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
    with zenoh.open(zenoh.Config.from_json5(settings.zenoh_config_json())):
        log.info("hub: Zenoh router listening on %s", ", ".join(settings.listen))
        stop.wait()
    log.info("hub: stopped")
    return 0
