"""Per-session telemetry keys: an HMAC tag on every message, under a key agreed in a signed
handshake, in place of an Ed25519 signature per message.

At every start (a new session) and every ``lifetime`` (an hour) after, the robot makes a fresh
32-byte key (``secrets``: the one random draw here that must not be seeded), seals it to the
estimators' X25519 public key ``telemetry.pub`` with HPKE (RFC 9180 base mode: DHKEM(X25519,
HKDF-SHA256), HKDF-SHA256, ChaCha20-Poly1305; ``cryptography``'s own), and publishes a
``SessionKey`` message carrying it, signed with its Ed25519 key, on ``pcsa/{id}/robot/key``
once a second (for a lossy link, and an estimator that starts late). Its odometry, scans and
status are then framed ``MAC1`` (``protocols.envelope``) with HMAC-SHA256 under that key.

The estimator (``SessionKeys``) takes a handshake only if the robot's own Ed25519 key signed it,
opens the key with its private ``telemetry.key`` (the HPKE info binds robot, session and key id:
a sealed key moved into another handshake does not open) and keeps the last ``KEEP`` keys per
robot (the one in use and the one before a rotation, for what is still in flight). A tag under
a key it does not hold is ``unknown_session``; a wrong tag is ``bad_signature``.

Who can forge a robot's telemetry: whoever holds its Ed25519 key, as before, and whoever holds
``telemetry.key``, that is every estimator. The link, the hubs and anyone else on the network
cannot: the key crosses them sealed (docs/security.md). A message still signed with Ed25519
(a played recording's, a robot whose key directory has no ``telemetry.pub``) is verified as
before.

Commands take the same scheme the other way (``COMMANDS``): the teleop makes a key per robot it
drives, seals it to that robot's own X25519 key ``commands-{id}.pub``, signs the handshake with
the operator's Ed25519 key and sends it on ``pcsa/{id}/robot/cmdkey``; the robot opens it with
its ``commands-{id}.key`` and lists the key ids it holds in its status, and the teleop tags its
commands only once the robot's status lists its key (signed until then: no command waits on a
lost handshake). Who can forge a command to a robot: whoever holds an operator key, as
before, and the robot itself; the link and the hubs cannot.
"""

from __future__ import annotations

import base64
import hmac
import logging
import math
import secrets
from collections import OrderedDict
from pathlib import Path

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hpke, serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey

from protocols.codec import DecodeError, decode, encode
from protocols.envelope import EnvelopeError, frame_mac, split
from protocols.messages import SessionKey
from services.security.files import write_key_pair
from services.security.signing import Rejected, Signer, Verifier, robot_identity

__all__ = [
    "COMMANDS",
    "KEEP",
    "TELEMETRY",
    "WRAP",
    "SessionKeys",
    "SessionSealer",
    "command_keys_name",
    "load_opener",
    "load_recipient",
    "make_wrap_keys",
]

WRAP = "telemetry"  # telemetry.key (X25519, the estimators'), telemetry.pub (the robots')
TELEMETRY, COMMANDS = "telemetry", "commands"  # what a key is for: bound into its sealing
SUITE = hpke.Suite(hpke.KEM.X25519, hpke.KDF.HKDF_SHA256, hpke.AEAD.CHACHA20_POLY1305)
KEY_BYTES = 32
KEEP = 2  # telemetry keys held per robot (the one in use and the one before a rotation)
REPEAT = 1.0  # s between repeats of a handshake (a lossy link; a receiver that starts late)
log = logging.getLogger("pcsa_link.security")


def _info(purpose: str, robot_id: str, session: int, key_id: str) -> bytes:
    return f"pcsa-link {purpose} key v1|{robot_id}|{session}|{key_id}".encode()


def command_keys_name(robot_id: str) -> str:
    """The stem of robot ``robot_id``'s X25519 key pair: the teleop seals its command keys to
    the ``.pub``, the robot opens them with the ``.key``."""
    return f"{COMMANDS}-{robot_id}"


def make_wrap_keys(directory: Path, name: str = WRAP) -> list[Path]:
    """An X25519 key pair ``name`` (the estimators' by default), unless there is one; the
    files made."""
    private, public = directory / f"{name}.key", directory / f"{name}.pub"
    if private.exists():
        return []
    return write_key_pair(private, public, X25519PrivateKey.generate())


def load_recipient(directory: Path, name: str = WRAP) -> X25519PublicKey | None:
    """``{name}.pub``: what keys are sealed to (by default ``telemetry.pub``, what a robot
    seals its telemetry keys to); None if the directory has none."""
    path = directory / f"{name}.pub"
    if not path.exists():
        return None
    key = serialization.load_pem_public_key(path.read_bytes())
    if not isinstance(key, X25519PublicKey):
        raise ValueError(f"keys: {path} is not an X25519 public key")
    return key


def load_opener(directory: Path, name: str = WRAP) -> X25519PrivateKey | None:
    """``{name}.key``: what sealed keys are opened with (by default ``telemetry.key``, what an
    estimator opens the robots' keys with); None if none."""
    path = directory / f"{name}.key"
    if not path.exists():
        return None
    key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    if not isinstance(key, X25519PrivateKey):
        raise ValueError(f"keys: {path} is not an X25519 private key")
    return key


class SessionSealer:
    """The sender's side: its current key, the signed handshake that carries it, and the tag
    on each message. ``rotate_if_due(now)`` makes a new key once ``lifetime`` has passed. The
    robot's telemetry (``TELEMETRY``: signed by the robot, sealed to the estimators) or the
    teleop's commands to robot ``robot_id`` (``COMMANDS``: signed by the operator, sealed to
    that robot); ``session`` is the sender's."""

    def __init__(
        self,
        signer: Signer,
        recipient: X25519PublicKey,
        robot_id: str,
        session: int,
        now: float,
        lifetime: float = 3600.0,
        purpose: str = TELEMETRY,
    ) -> None:
        if lifetime <= 0:
            raise ValueError("lifetime: must be positive")
        self.signer, self.recipient, self.purpose = signer, recipient, purpose
        self.robot_id, self.session, self.lifetime = robot_id, session, lifetime
        self.epoch = -1
        self.handshake = b""
        self.key_id = ""
        self._key = b""
        self._made = now
        self._sent = -math.inf
        self.rotate(now)

    def rotate(self, now: float) -> None:
        self.epoch += 1
        key_id = f"{self.robot_id}.{self.session}.{self.epoch}"
        if self.purpose != TELEMETRY:
            key_id = f"{self.purpose}.{key_id}"
        key = secrets.token_bytes(KEY_BYTES)
        info = _info(self.purpose, self.robot_id, self.session, key_id)
        sealed = SUITE.encrypt(key, self.recipient, info)
        message = SessionKey(
            robot_id=self.robot_id,
            session=self.session,
            seq=self.epoch,
            stamp=now,
            key_id=key_id,
            sealed=base64.b64encode(sealed).decode("ascii"),
        )
        self.handshake = self.signer.seal(encode(message))
        self.key_id, self._key, self._made = key_id, key, now

    def rotate_if_due(self, now: float) -> bool:
        if now - self._made < self.lifetime:
            return False
        self.rotate(now)
        return True

    def due(self, wall: float, now: float | None = None) -> bytes | None:
        """The handshake when it is to be sent, else None: the first time asked, after a
        rotation (made here once due at wall time ``wall``), and once every ``REPEAT`` s of
        ``now`` (a monotonic clock; the wall clock if not given)."""
        now = wall if now is None else now
        if self.rotate_if_due(wall):
            log.info("%s key of %s rotated to %s", self.purpose, self.robot_id, self.key_id)
        elif now - self._sent < REPEAT:
            return None
        self._sent = now
        return self.handshake

    def seal(self, message: bytes) -> bytes:
        tag = hmac.digest(self._key, message, "sha256")
        return frame_mac(self.key_id, tag, message)


class SessionKeys:
    """The receiver's side: the keys from the handshakes, and the check of a tag (or, for a
    message still signed, of its signature). The estimator's of the robots' telemetry
    (``TELEMETRY``: a robot's handshake must be signed by that robot), or a robot's of the
    commands sent to it (``COMMANDS``: signed by any operator key ``signers`` trusts; the
    identity a tag vouches for is the handshake's signer)."""

    def __init__(
        self,
        signers: Verifier,
        opener: X25519PrivateKey | None,
        purpose: str = TELEMETRY,
        keep: int = KEEP,
    ) -> None:
        self.signers, self.opener, self.purpose, self.keep = signers, opener, purpose, keep
        # robot → key id → (key, the handshake it came in, its signer), the newest last (a
        # repeat of a handshake costs a comparison, not a verification)
        self._keys: dict[str, OrderedDict[str, tuple[bytes, bytes, str]]] = {}

    def accept(self, robot_id: str, payload: bytes) -> str | None:
        """A handshake heard on ``robot_id``'s key topic: the key id it makes usable, None for
        a repeat of one held; ``Rejected`` if it may not be trusted."""
        try:
            sealed = split(payload)
            claimed = decode(payload, SessionKey)  # unverified: only to spot a repeat
        except (EnvelopeError, DecodeError) as error:
            raise Rejected("malformed", f"a handshake: {error}") from None
        held = self._keys.get(robot_id, OrderedDict()).get(claimed.key_id)
        if held is not None and hmac.compare_digest(held[1], payload):
            return None
        if sealed is None or sealed.mac:
            raise Rejected("unsigned", "a handshake must be signed with a key trusted here")
        signer, _ = self.signers.open(payload)
        if claimed.robot_id != robot_id or (
            self.purpose == TELEMETRY and signer != robot_identity(robot_id)
        ):
            raise Rejected("wrong_key", f"{signer!r} signed a handshake of {robot_id!r}")
        if self.opener is None:
            raise Rejected("unknown_session", f"no private key here to open {self.purpose} keys")
        try:
            key = SUITE.decrypt(
                base64.b64decode(claimed.sealed, validate=True),
                self.opener,
                _info(self.purpose, robot_id, claimed.session, claimed.key_id),
            )
        except (InvalidTag, ValueError) as error:
            detail = f"the key of {claimed.key_id!r} does not open: {type(error).__name__}"
            raise Rejected("bad_signature", detail) from None
        if len(key) != KEY_BYTES:
            raise Rejected("malformed", f"a key of {len(key)} bytes")
        keys = self._keys.setdefault(robot_id, OrderedDict())
        keys[claimed.key_id] = (key, payload, signer)
        while len(keys) > self.keep:
            keys.popitem(last=False)
        return claimed.key_id

    def open(self, robot_id: str, payload: bytes) -> tuple[str, bytes]:
        """(the identity vouching, the message bytes) of a payload whose tag or signature
        checks; ``Rejected`` with its cause otherwise."""
        try:
            sealed = split(payload)
        except EnvelopeError as error:
            raise Rejected("bad_signature", str(error)) from None
        if sealed is None or not sealed.mac:
            return self.signers.open(payload)
        held = self._keys.get(robot_id, OrderedDict()).get(sealed.key_id)
        if held is None:
            raise Rejected("unknown_session", f"no key {sealed.key_id!r} of {robot_id!r} yet")
        if not hmac.compare_digest(hmac.digest(held[0], sealed.message, "sha256"), sealed.proof):
            raise Rejected("bad_signature", f"the tag under {sealed.key_id!r} does not check")
        return held[2], sealed.message

    def known(self, robot_id: str) -> list[str]:
        return list(self._keys.get(robot_id, ()))
