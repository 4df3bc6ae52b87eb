"""What the estimator believes of a robot's telemetry: the session-key handshakes, the tags and
signatures checked, and the messages that came before their key did, held back until it comes.

A robot's first messages under a new key can reach the estimator before the handshake that
carries the key (the link may lose or delay it; the estimator may start while the robot runs).
Such a message is held back, at most ``PENDING`` per robot and for at most ``PENDING_ROBOTS``
robots, and applied once the handshake comes; one pushed out of a full queue is refused
(``unknown_session``), counted and logged.
Refusals are counted by cause in ``refused`` (the estimator's ``/stats`` → ``unauthenticated``).
"""

from __future__ import annotations

from collections import deque

from services.common.shell import MalformedLog
from services.security.sessions import SessionKeys
from services.security.signing import Rejected, robot_identity

__all__ = ["PENDING", "PENDING_ROBOTS", "TelemetryTrust"]

PENDING = 256  # messages held per robot for a key not heard yet: 5 s of odometry at 1×
PENDING_ROBOTS = 256  # robots with messages held: invented ones cannot grow it without bound


class TelemetryTrust:
    def __init__(self, keys: SessionKeys, malformed: MalformedLog) -> None:
        self.keys = keys
        self.malformed = malformed
        self.refused: dict[str, int] = {}
        self._pending: dict[str, deque[tuple[str, bytes]]] = {}

    def admit(self, robot_id: str, kind: str, payload: bytes) -> list[tuple[str, bytes]]:
        """The messages of ``robot_id`` to act on now, as (kind, message bytes): this one once
        its tag or signature checks; for a new handshake, those held back for its key."""
        if kind == "key":
            try:
                key_id = self.keys.accept(robot_id, payload)
            except Rejected as rejected:
                self._refuse(kind, rejected)
                return []
            return [] if key_id is None else self._release(robot_id)
        opened = self._open(robot_id, kind, payload)
        return [] if opened is None else [(kind, opened)]

    def _open(self, robot_id: str, kind: str, payload: bytes, hold: bool = True) -> bytes | None:
        try:
            identity, message = self.keys.open(robot_id, payload)
            if identity != robot_identity(robot_id):
                raise Rejected("wrong_key", f"{identity!r} signed telemetry of {robot_id!r}")
        except Rejected as rejected:
            if rejected.cause == "unknown_session" and hold:
                self._hold(robot_id, kind, payload, rejected)
            else:
                self._refuse(kind, rejected)
            return None
        return message

    def _hold(self, robot_id: str, kind: str, payload: bytes, rejected: Rejected) -> None:
        pending = self._pending.get(robot_id)
        if pending is None:
            if len(self._pending) >= PENDING_ROBOTS:
                self._refuse(kind, rejected)
                return
            pending = self._pending[robot_id] = deque()
        if len(pending) >= PENDING:
            old_kind, _ = pending.popleft()
            self._refuse(old_kind, rejected)
        pending.append((kind, payload))

    def _release(self, robot_id: str) -> list[tuple[str, bytes]]:
        held = self._pending.pop(robot_id, deque())
        out = []
        for kind, payload in held:  # in the order they came; a newer unknown key's stay held
            opened = self._open(robot_id, kind, payload)
            if opened is not None:
                out.append((kind, opened))
        return out

    def held(self) -> int:
        return sum(len(p) for p in self._pending.values())

    def _refuse(self, kind: str, rejected: Rejected) -> None:
        self.refused[rejected.cause] = self.refused.get(rejected.cause, 0) + 1
        self.malformed.drop(f"{kind} ({rejected.cause})", str(rejected))
