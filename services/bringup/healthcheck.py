"""``pcsa-link healthcheck``: the container health check of every service (one image).

``--url URL`` (or ``PCSA_HEALTHCHECK=http://…``): healthy when the URL answers 200.
``--tcp HOST:PORT`` (or ``PCSA_HEALTHCHECK=tcp://HOST:PORT``): healthy when it accepts a
connection (the Zenoh hub). Neither: healthy (the process is alive; robot, teleop and the
recorder have no port of their own). Exit code 0 healthy, 1 not, with the reason on stderr.

The image's HEALTHCHECK runs ``python -m services.bringup.healthcheck``: the standard library
only, no CLI, no settings, so a probe stays well inside its timeout on a machine whose cores
the services keep busy (the full CLI once took longer than 4 s three times running there).
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import urllib.error
import urllib.request

__all__ = ["add_healthcheck_parser", "check"]


def check(target: str | None, timeout: float = 3.0) -> tuple[bool, str]:
    """(healthy, the reason) for ``target``: ``tcp://HOST:PORT``, an HTTP URL, or None."""
    if not target:
        return True, "no check configured: alive"
    if target.startswith("tcp://"):
        host, _, port = target[len("tcp://") :].rpartition(":")
        try:
            with socket.create_connection((host, int(port)), timeout=timeout):
                return True, f"{target} accepts connections"
        except (OSError, ValueError) as error:
            return False, f"{target}: {error}"
    if not target.startswith(("http://", "https://")):
        return False, f"{target}: neither tcp://HOST:PORT nor an http:// URL"
    try:
        with urllib.request.urlopen(target, timeout=timeout) as response:
            status = response.status
    except urllib.error.HTTPError as error:
        status = error.code
    except (OSError, ValueError) as error:
        return False, f"{target}: {error}"
    return status == 200, f"{target}: HTTP {status}"


def _run(args: argparse.Namespace) -> int:
    target = None
    if args.url:
        target = args.url
    elif args.tcp:
        target = f"tcp://{args.tcp}"
    else:
        target = os.environ.get("PCSA_HEALTHCHECK") or None
    healthy, reason = check(target)
    print(reason, file=sys.stderr if not healthy else sys.stdout)
    return 0 if healthy else 1


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", help="an HTTP URL that must answer 200")
    parser.add_argument("--tcp", metavar="HOST:PORT", help="a port that must accept connections")


def add_healthcheck_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "healthcheck",
        help="exit 0 if this container's service is healthy (for HEALTHCHECK)",
        description=(__doc__ or "").split("\n\n", 1)[1],
    )
    _add_arguments(parser)
    parser.set_defaults(handler=_run)


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="healthcheck", description=__doc__)
    _add_arguments(_parser)
    sys.exit(_run(_parser.parse_args()))
