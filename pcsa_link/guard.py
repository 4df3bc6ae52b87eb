"""The one session-and-sequence guard: which of a sender's messages are believed.

Every message carries its sender's session (a number that grows when the sender restarts)
and, per stream, a sequence number. The robot's command gate (``world.robot``) and the
estimator's telemetry streams (``live``) ask this guard before they act on one:

- the first session seen is believed at once; an older one is ``OLDER`` (late, dropped);
- a newer session is ``HELD``: one forged or corrupted message must not restart the
  receiver. It is believed (``RESTART``) when the next message of that session arrives with
  none of the current session between; a message of the current session discards it. The
  held first message itself is never acted on;
- a sequence number more than ``max_jump`` ahead of its stream's last one is ``HELD`` too:
  believed (``CONFIRMED``: the held message is handed back, to be applied before this one)
  when the stream's next message continues from it (seq + 1), discarded by any other;
- everything else is ``ADMIT``: the caller sorts duplicates and late ones by its own rules.

``counts.implausible`` counts the messages held and not confirmed: +1 when one is held, −1
when a held far jump is confirmed (a new session's first message stays counted: it is
dropped even when its session is believed).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = ["Admission", "SessionGuard"]


class Admission(enum.StrEnum):
    ADMIT = "admit"  # the current session, no far jump
    RESTART = "restart"  # a newer session, confirmed by this message: start afresh, then act
    OLDER = "older"  # an older session
    HELD = "held"  # a newer session or a far jump, not believed (yet)
    CONFIRMED = "confirmed"  # continues the held far jump: act on the held one, then this


class Counts(Protocol):
    implausible: int


@dataclass(frozen=True)
class _Held:
    seq: int
    payload: Any


@dataclass
class SessionGuard:
    """One sender's session, and per stream a far jump held for confirmation (data only:
    checkpoints pickle it)."""

    max_jump: int
    session: int | None = None
    _candidate: int | None = None  # a newer session whose first message was held
    _held: dict[str, _Held] = field(default_factory=dict)

    def admit(
        self,
        stream: str,
        session: int,
        seq: int,
        last: int | None,
        counts: Counts,
        payload: Any = None,
    ) -> tuple[Admission, Any]:
        """What to do with message ``seq`` of ``session`` on ``stream``, whose last applied
        number is ``last``; with a ``CONFIRMED``, the held message's ``payload`` too."""
        if self.session is not None and session < self.session:
            return Admission.OLDER, None
        if self.session is None:
            self.session = session
        elif session > self.session:
            if self._candidate != session:
                self._candidate = session
                counts.implausible += 1
                return Admission.HELD, None
            self._candidate = None
            self.session = session
            self._held.clear()
            return Admission.RESTART, None
        else:
            self._candidate = None  # the current session goes on: no restart
        held = self._held.pop(stream, None)
        if held is not None and seq == held.seq + 1:
            counts.implausible -= 1
            return Admission.CONFIRMED, held.payload
        if last is not None and seq - last - 1 > self.max_jump:
            self._held[stream] = _Held(seq, payload)
            counts.implausible += 1
            return Admission.HELD, None
        return Admission.ADMIT, None

    def clear(self) -> None:
        """Forget what is held (a receiver that starts afresh)."""
        self._candidate = None
        self._held.clear()
