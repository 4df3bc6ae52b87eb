"""``pcsa-link keys init DIR``: the key directory a secure stack runs from.

A key directory holds one key pair per identity:

    operator.key / operator.pub      signs motion commands (the teleop)
    robot-{id}.key / robot-{id}.pub  signs the robot's telemetry (odometry, scans)
    shard-{name}.key / .pub          an estimator shard's: signs the checkpoints it sends
    telemetry.key / telemetry.pub    X25519: robots seal their session keys to .pub, the
                                     estimators open them (``sessions.py``)
    commands-{id}.key / .pub         X25519, robot {id}'s: the teleop seals its command keys
                                     to .pub, the robot opens them
    tls/                             the CA and a certificate per service (``tls.py``)
    zenohd.json5                     the ground network's Zenoh router config using them
                                     (mutual TLS, access control): ``zenohd -c`` or
                                     ``pcsa-link hub --zenoh-config``
    zenohd-robot.json5               the robot network's (the robots, the link)

Private keys are PKCS#8 PEM files readable by their owner only (0600), the directory 0700;
public keys are raw 32-byte Ed25519 keys in PEM. A key id is the file's stem; rotating a key
is adding ``operator-2.key`` (say) beside the old one: verifiers trust every ``operator*.pub``
of their directory, so the old one can be removed once no sender uses it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from pcsa_link.world.fleet import fleet_ids
from protocols.keys import shard_names
from services.security.files import write_key_pair
from services.security.sessions import WRAP, command_keys_name, make_wrap_keys
from services.security.signing import OPERATOR, robot_identity, shard_identity
from services.security.tls import make_tls, write_router_config

__all__ = ["DEFAULT_SHARDS", "add_keys_parser", "init_keys"]

DEFAULT_SHARDS = 4  # key pairs made for estimator-1 … -4 unless told


def init_keys(
    directory: Path,
    robots: list[str],
    overwrite: bool = False,
    hub_listen: str = "tls/0.0.0.0:7447",
    ground_hub_connect: str | None = None,
    shards: list[str] | None = None,
) -> list[Path]:
    """An operator key pair, one per robot and one per estimator shard (``shards``, default
    ``estimator-1`` … ``-4``: they sign the checkpoints they exchange) in ``directory`` (made
    0700), the certificates, and both networks' hub configs listening on ``hub_listen``; with
    ``ground_hub_connect``, also ``zenohd-ground.json5``: a second site's hub, listening
    likewise and meshed with the hub at that endpoint. The files made."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    made = []
    shards = shard_names(DEFAULT_SHARDS) if shards is None else shards
    identities = [OPERATOR, *map(robot_identity, robots), *map(shard_identity, shards)]
    for identity in identities:
        private, public = directory / f"{identity}.key", directory / f"{identity}.pub"
        if private.exists() and not overwrite:
            continue
        made += write_key_pair(private, public, Ed25519PrivateKey.generate())
    wraps = [WRAP, *map(command_keys_name, robots)]
    if overwrite:
        for name in wraps:
            (directory / f"{name}.key").unlink(missing_ok=True)
    for name in wraps:
        made += make_wrap_keys(directory, name)
    made += make_tls(directory, robots)
    made += write_router_config(directory, hub_listen)
    made += write_router_config(directory, hub_listen, name="zenohd-robot.json5", network="robot")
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
    init.add_argument(
        "--shards",
        type=int,
        default=DEFAULT_SHARDS,
        metavar="K",
        help=f"key pairs for the estimator shards estimator-1…K (default: {DEFAULT_SHARDS})",
    )
    init.add_argument("--overwrite", action="store_true", help="replace existing key pairs")
    init.add_argument(
        "--hub-listen",
        default="tls/0.0.0.0:7447",
        metavar="ENDPOINT",
        help="where the hub of DIR/zenohd.json5 listens (default: tls/0.0.0.0:7447)",
    )

    def run(args: argparse.Namespace) -> int:
        robots = [r.strip() for r in args.robots.split(",") if r.strip()]
        if args.fleet is not None:
            robots = fleet_ids(args.fleet)
        if args.shards < 0:
            raise ValueError("--shards: must be 0 or more")
        made = init_keys(
            args.directory,
            robots,
            args.overwrite,
            args.hub_listen,
            args.ground_hub_connect,
            shard_names(args.shards),
        )
        print(
            f"{len(made)} files written in {args.directory} (keys, certificates, the hubs' "
            "zenohd.json5 and zenohd-robot.json5)"
            if made
            else f"every key already in {args.directory}: nothing written"
        )
        return 0

    init.set_defaults(handler=run)
