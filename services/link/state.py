"""The link's own state: both directions' emulators (shared, per robot, per message kind),
their lock, the service clock and the health of its workers. The bridge reads it for every
message; the control API (``api.py``) changes it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

from pcsa_link.radio.emulator import LinkEmulator
from pcsa_link.radio.profile import LinkProfile, preset
from services.link.routes import Direction, Route, parse_route
from services.link.settings import LinkSettings

__all__ = ["Direction", "LinkState", "RouteCounts"]


@dataclass
class RouteCounts:
    """What one route carried (``GET /routes``)."""

    samples: int = 0  # arrived on the near side
    delivered: int = 0  # published on the far side (a duplicate counts twice)
    dropped: int = 0  # lost on the way (outage, radio, loss, a full rate-limit queue)
    queries: int = 0  # queries that arrived on the near side
    replies: int = 0  # replies delivered back to them
    tokens: int = 0  # liveliness tokens mirrored on the far side now
    tokens_expired: int = 0  # mirrored tokens undeclared because the radio missed the lease


class LinkState:
    """Both directions' emulators, their lock and the service clock (seconds since start).

    Every robot's messages meet the direction's emulator (one shared radio channel) unless
    the robot has its own profile for that direction (``/robots/{robot}/links/{direction}``): then
    they meet the robot's own emulator, and no other robot is affected."""

    def __init__(
        self,
        uplink: LinkProfile,
        downlink: LinkProfile,
        clock: Callable[[], float],
        routes: tuple[Route, ...] = (),
    ) -> None:
        self.emulators = {
            Direction.UPLINK: LinkEmulator(uplink),
            Direction.DOWNLINK: LinkEmulator(downlink),
        }
        self.robot_emulators: dict[tuple[str, Direction], LinkEmulator] = {}
        # (robot or "" for the shared one, direction, kind) → a kind's own emulator
        self.kind_emulators: dict[tuple[str, Direction, str], LinkEmulator] = {}
        # between two networks: the routes, their counts, the profiles some have of their own
        self.routes = routes
        self.route_counts = [RouteCounts() for _ in routes]
        self.route_emulators: dict[int, LinkEmulator] = {
            i: LinkEmulator(preset(r.profile)) for i, r in enumerate(routes) if r.profile
        }
        self.lock = threading.Lock()
        # bumped by /reset: deliveries scheduled before it are dropped, not delivered late
        self.generation = 0
        # the service's background workers, by name: each says whether it is running
        self.workers: dict[str, Callable[[], bool]] = {}  # name → running?
        self.restarts: dict[str, Callable[[], int]] = {}  # name → times restarted
        self._clock = clock
        self._start = clock()

    def emulator(
        self, direction: Direction, robot: str | None = None, create: bool = False
    ) -> LinkEmulator | None:
        """The emulator ``robot``'s messages meet in ``direction`` before kinds (the shared
        one when ``robot`` is None); ``create``: make the robot its own, starting from the
        shared profile. None: the robot has none of its own. Call with the lock held."""
        if robot is None:
            return self.emulators[direction]
        own = self.robot_emulators.get((robot, direction))
        if own is None and create:
            shared = self.emulators[direction].profile
            own = self.robot_emulators[(robot, direction)] = LinkEmulator(shared)
        return own

    def emulator_for(self, direction: Direction, kind: str, robot: str = "") -> LinkEmulator:
        """The emulator a message of ``kind`` from ``robot`` meets: its kind's own if the
        profile in force has one for that kind, else the robot's own or the shared one.
        Call with the lock held."""
        own = self.robot_emulators.get((robot, direction)) if robot else None
        main = own or self.emulators[direction]
        profile = main.profile.kinds.get(kind)
        if profile is None:
            return main
        slot = (robot if own else "", direction, kind)
        emulator = self.kind_emulators.get(slot)
        if emulator is None:
            emulator = self.kind_emulators[slot] = LinkEmulator(profile)
        elif emulator.profile != profile:
            emulator.set_profile(profile)
        return emulator

    def route_emulator(self, index: int, kind: str, robot: str) -> LinkEmulator:
        """The emulator a message on route ``index`` meets: the route's own profile if it
        has one, else as ``emulator_for``. Call with the lock held."""
        own = self.route_emulators.get(index)
        return own or self.emulator_for(self.routes[index].direction, kind, robot)

    def now(self) -> float:
        return self._clock() - self._start

    @classmethod
    def from_settings(cls, settings: LinkSettings, clock: Callable[[], float]) -> LinkState:
        routes = tuple(parse_route(spec) for spec in settings.routes())
        return cls(preset(settings.uplink), preset(settings.downlink), clock, routes)
