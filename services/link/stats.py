"""The link's counts on Zenoh: each direction's ``LinkStatsMessage`` on
``pcsa/_link/{direction}/stats`` once a second (the recorder records them, Foxglove shows
them)."""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

from protocols.codec import encode
from protocols.keys import link_stats_key
from protocols.messages import LinkStatsMessage
from services.link.state import LinkState

log = logging.getLogger("pcsa_link.link")

__all__ = ["publish_stats"]


def publish_stats(session: Any, state: LinkState, stop: threading.Event) -> None:
    """Each direction's counts on ``pcsa/_link/{direction}/stats`` once a second (the
    recorder records them, Foxglove shows them)."""

    publishers = {d: session.declare_publisher(link_stats_key(d)) for d in state.emulators}
    while not stop.wait(1.0):
        with state.lock:
            now = state.now()
            counts = {d: e.stats.to_dict(e.queue_depth(now)) for d, e in state.emulators.items()}
        for direction, data in counts.items():
            try:
                publishers[direction].put(_stats_message(direction, data))
            except Exception:  # one bad count must not end the stats for good
                log.exception("link: could not publish the %s stats", direction)


def _stats_message(direction: str, data: dict[str, Any]) -> bytes:

    latency = {  # no delivery yet: no percentile (None, not NaN, on the wire)
        k: v if v is not None and math.isfinite(v) else None for k, v in data["latency_ms"].items()
    }
    return encode(
        LinkStatsMessage.model_validate({**data, "latency_ms": latency, "direction": direction})
    )
