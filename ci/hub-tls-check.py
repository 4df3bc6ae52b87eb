"""Who may join the hub: plain TCP and TLS without a certificate must be refused, a service's
certificate accepted. Run inside a container of the compose stack (ci/compose-smoke.sh) or
anywhere: python ci/hub-tls-check.py HOST:PORT KEYS_DIR. Exit 1 naming what was wrong."""

import json
import sys

import zenoh

address, keys = sys.argv[1], sys.argv[2]


def joins(endpoint: str, tls: dict | None) -> bool:
    config = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 2000},
        "scouting": {"multicast": {"enabled": False}},
    }
    if tls is not None:
        config["transport"] = {"link": {"tls": tls}}
    try:
        zenoh.open(zenoh.Config.from_json5(json.dumps(config))).close()
        return True
    except zenoh.ZError:
        return False


ca = {"root_ca_certificate": f"{keys}/tls/ca.pem"}
link = dict(
    ca,
    enable_mtls=True,
    connect_certificate=f"{keys}/tls/link.pem",
    connect_private_key=f"{keys}/tls/link.key",
)
seen = {
    "plain TCP": joins(f"tcp/{address}", None),
    "TLS without a certificate": joins(f"tls/{address}", ca),
    "TLS with the link's certificate": joins(f"tls/{address}", link),
}
want = {"plain TCP": False, "TLS without a certificate": False}
want["TLS with the link's certificate"] = True
for case, joined in seen.items():
    print(f"hub {address}: {case}: {'joined' if joined else 'refused'}")
sys.exit(0 if seen == want else f"the hub's TLS is not what it should be: {seen}")
