"""Signed commands and telemetry: Ed25519 keys, signing, verification, ``pcsa-link keys``.

A key directory (``pcsa-link keys init DIR``) holds one key pair per identity:

    operator.key / operator.pub      signs motion commands (the teleop)
    robot-{id}.key / robot-{id}.pub  signs the robot's telemetry (odometry, scans)
    tls/                             the CA and a certificate per service (services.transport)
    zenohd.json5                     a Zenoh router config using them (mutual TLS, access
                                     control): ``zenohd -c`` or ``pcsa-link hub --zenoh-config``

Private keys are PKCS#8 PEM files readable by their owner only (0600), the directory 0700;
public keys are raw 32-byte Ed25519 keys in PEM. A key id is the file's stem; rotating a key
is adding ``operator-2.key`` (say) beside the old one: verifiers trust every ``operator*.pub``
of their directory, so the old one can be removed once no sender uses it.

``Signer.seal(message_bytes)`` frames the codec's bytes in a ``protocols.envelope``;
``Verifier.open(payload)`` returns the key id and the message bytes, or raises
``Rejected`` with its cause: ``unsigned``, ``unknown_key``, ``bad_signature`` (a forgery, or a
message the link corrupted).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from protocols.envelope import EnvelopeError, frame, split

__all__ = ["Rejected", "Signer", "Verifier", "add_keys_parser", "init_keys", "write_file"]

OPERATOR = "operator"


def robot_identity(robot_id: str) -> str:
    return f"robot-{robot_id}"


class Rejected(ValueError):
    """A payload that may not be trusted; ``cause`` says why."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause


@dataclass(frozen=True)
class Signer:
    key_id: str
    key: Ed25519PrivateKey

    @classmethod
    def load(cls, directory: Path, identity: str) -> Signer:
        path = directory / f"{identity}.key"
        try:
            key = serialization.load_pem_private_key(path.read_bytes(), password=None)
        except (OSError, ValueError) as error:
            raise ValueError(f"keys: cannot read the signing key {path}: {error}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ValueError(f"keys: {path} is not an Ed25519 key")
        return cls(identity, key)

    def seal(self, message: bytes) -> bytes:
        return frame(self.key_id, self.key.sign(message), message)


@dataclass(frozen=True)
class Verifier:
    keys: dict[str, Ed25519PublicKey]  # key id → public key

    @classmethod
    def load(cls, directory: Path, prefix: str) -> Verifier:
        """Every ``{prefix}*.pub`` of ``directory``: the identities trusted for one role."""
        keys = {}
        for path in sorted(directory.glob(f"{prefix}*.pub")):
            key = serialization.load_pem_public_key(path.read_bytes())
            if isinstance(key, Ed25519PublicKey):
                keys[path.stem] = key
        if not keys:
            raise ValueError(f"keys: no {prefix}*.pub in {directory} (pcsa-link keys init)")
        return cls(keys)

    def open(self, payload: bytes) -> tuple[str, bytes]:
        """(key id, message bytes) of a payload whose signature verifies."""
        try:
            sealed = split(payload)
        except EnvelopeError as error:
            raise Rejected("bad_signature", str(error)) from None
        if sealed is None:
            raise Rejected("unsigned", "no signature")
        key_id, signature, message = sealed
        key = self.keys.get(key_id)
        if key is None:
            raise Rejected("unknown_key", f"key {key_id!r} is not trusted here")
        try:
            key.verify(signature, message)
        except InvalidSignature:
            raise Rejected(
                "bad_signature", f"the signature of {key_id!r} does not verify"
            ) from None
        return key_id, message


def write_file(path: Path, data: bytes, mode: int) -> None:
    """``data`` into ``path``, created with ``mode`` (never readable by others meanwhile)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(descriptor, "wb") as handle:
        handle.write(data)
    os.chmod(path, mode)


def init_keys(
    directory: Path,
    robots: list[str],
    overwrite: bool = False,
    hub_listen: str = "tls/0.0.0.0:7447",
    ground_hub_connect: str | None = None,
) -> list[Path]:
    """An operator key pair and one per robot in ``directory`` (made 0700), the certificates,
    and the hub's Zenoh config listening on ``hub_listen``; with ``ground_hub_connect``, also
    ``zenohd-ground.json5``: a second site's hub, listening likewise and meshed with the hub
    at that endpoint. The files made."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    made = []
    for identity in [OPERATOR, *(robot_identity(r) for r in robots)]:
        private, public = directory / f"{identity}.key", directory / f"{identity}.pub"
        if private.exists() and not overwrite:
            continue
        key = Ed25519PrivateKey.generate()
        write_file(
            private,
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            ),
            0o600,
        )
        write_file(
            public,
            key.public_key().public_bytes(
                serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
            ),
            0o644,
        )
        made += [private, public]
    from services.transport import make_tls, write_router_config

    made += make_tls(directory, robots)
    made += write_router_config(directory, hub_listen)
    if ground_hub_connect is not None:
        made += write_router_config(
            directory, hub_listen, ground_hub_connect, name="zenohd-ground.json5"
        )
    return made


def add_keys_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    keys = subparsers.add_parser(
        "keys",
        help="make the signing keys of the operator and the robots",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = keys.add_subparsers(dest="keys_action", required=True, metavar="{init}")
    init = actions.add_parser("init", help="make the key pairs in DIR (existing ones are kept)")
    init.add_argument("directory", type=Path, metavar="DIR")
    init.add_argument("--robots", default="r1", help="robot ids, comma-separated (default: r1)")
    init.add_argument(
        "--fleet", type=int, metavar="N", help="the robots r1…rN (instead of --robots)"
    )
    init.add_argument(
        "--ground-hub-connect",
        metavar="ENDPOINT",
        help="also write zenohd-ground.json5: a second site's hub meshed with the hub at "
        "ENDPOINT (e.g. tls/zenoh:7447)",
    )
    init.add_argument("--overwrite", action="store_true", help="replace existing key pairs")
    init.add_argument(
        "--hub-listen",
        default="tls/0.0.0.0:7447",
        metavar="ENDPOINT",
        help="where the hub of DIR/zenohd.json5 listens (default: tls/0.0.0.0:7447)",
    )

    def run(args: argparse.Namespace) -> int:
        from pcsa_link.fleet import fleet_ids

        robots = [r.strip() for r in args.robots.split(",") if r.strip()]
        if args.fleet is not None:
            robots = fleet_ids(args.fleet)
        made = init_keys(
            args.directory, robots, args.overwrite, args.hub_listen, args.ground_hub_connect
        )
        print(
            f"{len(made)} files written in {args.directory} (keys, certificates, zenohd.json5)"
            if made
            else f"every key already in {args.directory}: nothing written"
        )
        return 0

    init.set_defaults(handler=run)
