"""Transport security on the Zenoh hub: a project CA, one certificate per identity, mutual TLS,
and access control on the hub so that each identity publishes and subscribes only its own keys.

``make_tls(DIR)`` (run by ``pcsa-link keys init``) writes ``DIR/tls/ca.pem`` and, per
identity, ``{identity}.pem`` / ``{identity}.key`` (ECDSA P-256, the key 0600), each valid for
``localhost``, ``127.0.0.1`` and the compose service names. The certificate's common name is
the identity the hub's access control matches. There are two networks, each with its hub:
the robot network's admits the robots, the link and the test identities (observer, fuzzer);
the ground network's admits every identity but the robots'. A robot key is one key on both
(the link carries it across). Who may do what (default deny):

    link            crosses the link: reads, publishes, asks, answers and mirrors the tokens
                    of the routed keys (pcsa/*/robot/*, pcsa/*/truth/pose) on each network
    robot-{id}      publishes pcsa/{id}/robot/{odom,scan,status,key,frame} and its truth,
                    reads pcsa/{id}/robot/{cmd,cmdkey}
    operator        publishes pcsa/*/robot/{cmd,cmdkey} and its progress, reads status, truth,
                    estimate
    estimator       reads the ground-side telemetry (and a simulated robot's truth, for its live
                    map), publishes pcsa/*/estimate/*, answers pcsa/*/estimate/api/* for the
                    front, declares and watches shard tokens on pcsa/_estimators/*, and
                    puts, reads, answers and asks the shards' checkpoints (pcsa/_checkpoints/*)
    api             the pose API front: reads estimate poses, asks the shards, watches tokens
    recorder        reads everything, answers its stats query
    observer        reads everything, may query (tests, benchmarks, a viewer)
    fuzzer          may publish anything (``bench chaos``: an insider the signatures stop)

The hub itself holds ``hub``; another hub meshed with it (a second site) presents it too,
and may carry anything (it checks its own clients against its own rules). Everything here
is configuration; the services open their sessions with it
(``services.common.settings.ZenohSettings``).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from protocols.keys import DOWNLINK_KINDS, history_key
from protocols.ros2 import TOPICS, graph_key, topic_pattern
from services.security.files import write_file

__all__ = [
    "ACCESS",
    "client_tls",
    "identities",
    "make_tls",
    "router_config",
    "write_router_config",
]

SERVICE_NAMES = (
    "localhost",
    "zenoh",
    "zenoh-ground",  # the ground site's router in the two-site compose profile
    "zenoh-robot",  # the robot network's router
    "link",
    "robot",
    "teleop",
    "estimator",
    "recorder",
    "api",
)
RECORDER_STATS = "pcsa/_recorder/stats"

# identity → (publishes, subscribes, answers queries on, queries, liveliness); {id}: each
# robot's id. Liveliness: may declare tokens on, and watch, these keys.
SHARD_TOKENS = "pcsa/_estimators/*"
ESTIMATE_QUERIES = "pcsa/*/estimate/api/*"
CHECKPOINTS = "pcsa/_checkpoints/*"  # the shards' checkpoints, signed (exchange.py)


# ROS 2 mode's topics, any domain and robot ({id}: one robot's), and the ROS graph's tokens
def _ros(robot: str, *roles: str) -> list[str]:
    return [topic_pattern("*", robot, role) for role in roles]


ROS_TOPICS = _ros("*", *TOPICS)
ROS_GRAPH = graph_key()
# zenoh.ext's keys under the telemetry's: publishers' tokens, heartbeats and caches
ADVANCED = history_key("*", "*")


def _telemetry(robot: str) -> list[str]:
    """A robot's telemetry keys, where its publishers' caches reply (never its commands')."""
    return [f"pcsa/{robot}/robot/{kind}" for kind in DOWNLINK_KINDS]


# what the link carries: its default routes, and ROS 2 mode's
ROUTED = [
    "pcsa/*/robot/*",
    "pcsa/*/truth/pose",
    *_ros("*", "cmd", "estop", "odom", "scan", "status"),
    ROS_GRAPH,
    ADVANCED,
]
ACCESS: dict[str, tuple[list[str], list[str], list[str], list[str], list[str]]] = {
    "link": (
        [*ROUTED, "pcsa/_link/*/stats"],  # and its counts, once a second
        ROUTED,
        ROUTED,  # queries on a routed key cross: it answers them on the near side …
        ROUTED,  # … and asks them on the far side
        ROUTED,  # liveliness tokens mirrored
    ),
    "robot-{id}": (
        [
            "pcsa/{id}/robot/odom",
            "pcsa/{id}/robot/scan",
            "pcsa/{id}/robot/status",
            "pcsa/{id}/robot/key",  # its telemetry key, sealed to the estimators and signed
            "pcsa/{id}/robot/frame",  # batched: a period's odometry, scan and status
            "pcsa/{id}/truth/pose",
            *_ros("{id}", "odom", "scan", "status"),
            "pcsa/{id}/robot/*/@adv/**",  # its telemetry publishers' heartbeats
        ],
        [
            "pcsa/{id}/robot/cmd",
            "pcsa/{id}/robot/cmdkey",  # an operator's command key, sealed to it and signed
            *_ros("{id}", "cmd", "estop"),
            "pcsa/{id}/robot/*/@adv/**",
        ],
        # their caches, for a late subscriber and a shard taking the robot over: a cache
        # replies on the topic's own key
        ["pcsa/{id}/robot/*/@adv/**", *_telemetry("{id}")],
        [],
        # its own node's and topics' tokens in the ROS graph; its publishers'
        [graph_key("*", "{id}"), "pcsa/{id}/robot/*/@adv/**"],
    ),
    "operator": (
        [
            "pcsa/*/robot/cmd",
            "pcsa/*/robot/cmdkey",
            "pcsa/*/teleop/status",
            *_ros("*", "cmd", "estop"),
        ],
        [
            "pcsa/*/robot/status",
            "pcsa/*/robot/frame",  # a batched robot's status comes in its frames
            "pcsa/*/truth/pose",
            "pcsa/*/estimate/pose",
            *_ros("*", "status", "pose"),
        ],
        [],
        [],
        [ROS_GRAPH],
    ),
    # the telemetry on one subscriber (in order); the simulator's truth for the live map;
    # a shard's token, the others' watched; its robots' answers for the pose API front
    "estimator": (
        ["pcsa/*/estimate/*", *_ros("*", "pose", "map", "path"), CHECKPOINTS],
        [
            "pcsa/*/robot/*",
            "pcsa/*/truth/pose",
            *_ros("*", "odom", "scan"),
            CHECKPOINTS,
            ADVANCED,  # the telemetry publishers' heartbeats: misses at the end of a burst
        ],
        [ESTIMATE_QUERIES, CHECKPOINTS],
        # a shard starting asks the others; a publisher's cache, which replies on the topic's
        # own key
        [CHECKPOINTS, ADVANCED, *_telemetry("*")],
        [SHARD_TOKENS, ROS_GRAPH, ADVANCED],
    ),
    "api": ([], ["pcsa/*/estimate/pose"], [], [ESTIMATE_QUERIES], [SHARD_TOKENS]),
    "recorder": ([], ["pcsa/**", *ROS_TOPICS], [RECORDER_STATS], [], []),
    "observer": ([], ["pcsa/**", *ROS_TOPICS], [], ["pcsa/**"], [SHARD_TOKENS, ROS_GRAPH]),
    "fuzzer": (["pcsa/**"], ["pcsa/**"], [], ["pcsa/**"], []),
    # another router of ours (two sites meshed): it carries its own clients' messages, whose
    # rights it has checked against its own rules
    "hub": (["pcsa/**"], ["pcsa/**"], ["pcsa/**"], ["pcsa/**"], ["pcsa/**"]),
}


# the identities each network's hub admits
NETWORKS = {
    "ground": [p for p in ACCESS if p != "robot-{id}"],
    "robot": ["robot-{id}", "link", "observer", "fuzzer", "hub"],
}


def identities(robots: list[str]) -> list[str]:
    """Every identity of a stack with these robots (and the hub's)."""
    return [n.replace("{id}", r) for n in ACCESS for r in (robots if "{id}" in n else [""])]


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def make_tls(directory: Path, robots: list[str], days: int = 825) -> list[Path]:
    """A CA and a certificate per identity in ``directory/tls`` (kept if there already)."""
    tls = directory / "tls"
    if (tls / "ca.pem").exists():
        return []
    tls.mkdir(parents=True, exist_ok=True)
    os.chmod(tls, 0o700)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name("pcsa-link CA"))
        .issuer_name(_name("pcsa-link CA"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    made = [tls / "ca.pem"]
    write_file(made[0], ca.public_bytes(serialization.Encoding.PEM), 0o644)
    names: list[x509.GeneralName] = [x509.DNSName(n) for n in SERVICE_NAMES]
    names.append(x509.IPAddress(ipaddress.ip_address("127.0.0.1")))
    for identity in identities(robots):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(identity))
            .issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        write_file(tls / f"{identity}.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
        write_file(tls / f"{identity}.key", _pem_key(key), 0o600)
        made += [tls / f"{identity}.pem", tls / f"{identity}.key"]
    return made  # the CA's key is not kept: new certificates come from a new CA


def client_tls(tls: Path, identity: str) -> dict[str, Any]:
    """``transport.link.tls`` of a client presenting ``identity``'s certificate."""
    cert, key = tls / f"{identity}.pem", tls / f"{identity}.key"
    if not (cert.is_file() and key.is_file()):
        raise ValueError(f"zenoh_tls: no certificate for {identity!r} in {tls} (keys init)")
    return {
        "root_ca_certificate": str(tls / "ca.pem"),
        "enable_mtls": True,
        "connect_certificate": str(cert),
        "connect_private_key": str(key),
    }


def _rules(identity: str, access: tuple[list[str], ...]) -> list[dict[str, Any]]:
    publishes, subscribes, answers, queries, liveliness = access
    out = []

    def rule(suffix: str, messages: list[str], flow: str, keys: list[str]) -> None:
        if keys:
            out.append(
                {
                    "id": f"{identity}-{suffix}",
                    "messages": messages,
                    "flows": [flow],
                    "permission": "allow",
                    "key_exprs": keys,
                }
            )

    rule("send", ["put"], "ingress", publishes)
    # a publisher learns who reads (any reader's key expression, pcsa/** for a recorder):
    # without it a declared publisher stops sending once the hub answers its matching query
    readers = ["pcsa/**", *ROS_TOPICS, ADVANCED]
    rule("matched", ["declare_subscriber"], "egress", readers if publishes else [])
    rule("listen", ["declare_subscriber"], "ingress", subscribes)
    rule("receive", ["put"], "egress", subscribes)
    rule("serve", ["declare_queryable", "reply"], "ingress", answers)
    rule("asked", ["query"], "egress", answers)
    rule("ask", ["query"], "ingress", queries)
    rule("answered", ["reply", "declare_queryable"], "egress", queries)
    alive = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
    rule("alive", alive, "ingress", liveliness)
    rule("watched", ["liveliness_token", "reply"], "egress", liveliness)
    return out


def router_config(
    listen: list[str], tls: Path, connect: list[str] | None = None, network: str = "ground"
) -> dict[str, Any]:
    """The hub's Zenoh config: mutual TLS with the hub's certificate, access control by
    certificate name, default deny, for the identities ``network`` admits (``NETWORKS``).
    Robot identities are those with a certificate in ``tls``. ``connect``: other hubs to mesh
    with (a second site's ground router), presenting the hub's certificate to them."""
    if network not in NETWORKS:
        raise ValueError(f"network must be one of {', '.join(NETWORKS)}, got {network!r}")
    robots = sorted(p.stem[len("robot-") :] for p in tls.glob("robot-*.pem"))
    rules, subjects, policies = [], [], []
    for pattern in NETWORKS[network]:
        access = ACCESS[pattern]
        for robot in robots if "{id}" in pattern else [""]:
            identity = pattern.replace("{id}", robot)
            concrete = tuple([k.replace("{id}", robot) for k in keys] for keys in access)
            identity_rules = _rules(identity, concrete)
            rules += identity_rules
            subjects.append({"id": identity, "cert_common_names": [identity]})
            policies.append({"rules": [r["id"] for r in identity_rules], "subjects": [identity]})
    certificates = {
        "root_ca_certificate": str(tls / "ca.pem"),
        "enable_mtls": True,
        "listen_certificate": str(tls / "hub.pem"),
        "listen_private_key": str(tls / "hub.key"),
    }
    if connect:
        certificates["connect_certificate"] = str(tls / "hub.pem")
        certificates["connect_private_key"] = str(tls / "hub.key")
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        **({"connect": {"endpoints": connect}} if connect else {}),
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": certificates}},
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    }


def write_router_config(
    directory: Path,
    listen: str,
    connect: str | None = None,
    name: str = "zenohd.json5",
    network: str = "ground",
) -> list[Path]:
    """``directory/{name}``: the hub's config for these certificates, their paths as given (a
    container mounting ``directory`` at the same path reads it as it is: compose's ``/keys``);
    ``connect``: the hub it meshes with. Rewritten whenever the certificates or the endpoints
    change; [] if unchanged."""
    for field, endpoint in (("hub_listen", listen), ("connect", connect or "tls/")):
        if not endpoint_is_tls(endpoint):
            raise ValueError(f"{field}: {endpoint!r} is not a tls/ endpoint (mutual TLS only)")
    path = directory / name
    tls = directory.absolute() / "tls"
    config = router_config([listen], tls, [connect] if connect else None, network)
    text = json.dumps(config, indent=2) + "\n"
    if path.is_file() and path.read_text() == text:
        return []
    write_file(path, text.encode(), 0o644)
    return [path]


def endpoint_is_tls(endpoint: str) -> bool:
    return endpoint.startswith(("tls/", "quic/"))
