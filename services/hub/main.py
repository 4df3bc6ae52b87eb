"""``pcsa-link hub``: a Zenoh router on loopback for the other services to connect to.

There is no pip-installable ``zenohd``; a Python session in ``mode: "router"`` serves instead.
With ``--tls DIR/tls`` it listens on ``tls/`` endpoints with mutual TLS and access control:
each certificate's identity may publish and subscribe only its own keys
(``services.security.tls``).
"""

from __future__ import annotations

import json
import logging

from services.common.shell import stop_event, wait_for_stop
from services.hub.settings import HubSettings

__all__ = ["main"]

log = logging.getLogger("pcsa_link.hub")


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
