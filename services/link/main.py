"""``pcsa-link link``'s ``main``: a session on each network, the radio between them, the
stats publisher and the control API in one process."""

from __future__ import annotations

import logging
import threading
import time
from contextlib import ExitStack

from services.common.http import serve_http
from services.common.shell import stop_event
from services.link.api import create_link_app
from services.link.radio import open_bridge
from services.link.settings import LinkSettings
from services.link.state import LinkState
from services.link.stats import publish_stats

__all__ = ["main"]

log = logging.getLogger("pcsa_link.link")


def main(settings: LinkSettings) -> int:
    """Run the bridge and the control API until SIGINT or SIGTERM."""
    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    state = LinkState.from_settings(settings, time.monotonic)
    with ExitStack() as stack:
        bridge, close = open_bridge(settings, state)  # a radio between two networks
        stack.callback(close)
        session = bridge.sessions["ground"]
        for route in state.routes:
            log.info("link: route %s", route.spec)
        stats_stop = threading.Event()
        stats = threading.Thread(
            target=publish_stats, args=(session, state, stats_stop), name="link-stats", daemon=True
        )
        stats.start()
        log.info(
            "link: ground %s, robot %s; uplink %s, downlink %s; control API on http://%s:%d",
            ", ".join(settings.ground_connect),
            ", ".join(settings.robot_connect),
            settings.uplink,
            settings.downlink,
            settings.host,
            settings.port,
        )
        try:
            serve_http(
                create_link_app(state, settings),
                settings.host,
                settings.port,
                settings.log_level,
                settings.access_log,
            )  # returns on SIGINT / SIGTERM
        finally:
            stats_stop.set()
            stats.join(timeout=5)
    log.info("link: stopped")
    return 0
