"""Network namespaces for tests: a process in one reaches the host only through its own veth
pair, as a process on another machine would through its network (root only; see
REFERENCE.md, "Network namespaces and time"). Everything made is deleted, also on failure."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

__all__ = ["Namespace", "namespaces", "unavailable"]


@dataclass(frozen=True)
class Namespace:
    name: str
    host_ip: str  # the host's end of the veth pair: where a process inside reaches the host
    ip: str  # the namespace's own address: where the host reaches a process inside

    def prefix(self) -> list[str]:
        """The command prefix that runs a program inside."""
        return ["ip", "netns", "exec", self.name]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    return None


@contextmanager
def _namespace(index: int) -> Iterator[Namespace]:
    tag = f"{os.getpid() % 10000}-{index}"
    name, host_side, inside = f"pcsa-{tag}", f"pv{tag}h", f"pv{tag}n"
    subnet = f"10.{200 + index}.{os.getpid() % 250}"
    space = Namespace(name, f"{subnet}.1", f"{subnet}.2")
    try:
        _ip("netns", "add", name)
        _ip("link", "add", host_side, "type", "veth", "peer", "name", inside)
        _ip("link", "set", inside, "netns", name)
        _ip("addr", "add", f"{space.host_ip}/30", "dev", host_side)
        _ip("link", "set", host_side, "up")
        _ip("netns", "exec", name, "ip", "addr", "add", f"{space.ip}/30", "dev", inside)
        _ip("netns", "exec", name, "ip", "link", "set", inside, "up")
        _ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
        yield space
    finally:
        subprocess.run(["ip", "link", "del", host_side], capture_output=True, timeout=10)
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


@contextmanager
def namespaces(count: int) -> Iterator[list[Namespace]]:
    """``count`` namespaces, each with its own veth pair to the host."""
    with ExitStack() as stack:
        yield [stack.enter_context(_namespace(i)) for i in range(count)]
