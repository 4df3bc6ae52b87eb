"""What a running stack's processes cost, read from /proc (Linux): each service's processes,
their CPU time, by thread class too, and resident memory (``bench fleet``)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cpu_seconds", "per_service", "rss_mb", "stack_processes", "thread_seconds"]

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def stack_processes(root: int) -> dict[int, str]:
    """The descendants of ``root`` that run a pcsa-link service: pid → service name."""
    out, pending = {}, [root]
    while pending:
        pid = pending.pop()
        try:
            for task in Path(f"/proc/{pid}/task").iterdir():
                pending += [int(c) for c in (task / "children").read_text().split()]
            args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode() for a in args if a]
        if "services.common.cli" in words and pid != root:
            name = words[words.index("services.common.cli") + 1]
            if "--shard" in words:
                name = words[words.index("--shard") + 1]
            out[pid] = name
    return out


def _stat_seconds(stat: Path) -> float:
    """User and system CPU seconds of a ``/proc/…/stat`` file (a process's or a thread's)."""
    fields = stat.read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def cpu_seconds(pid: int) -> float:
    return _stat_seconds(Path(f"/proc/{pid}/stat"))


# the Zenoh runtime's own threads (tokio pools, by name): the rest of a process's threads run
# Python, its main thread or the callbacks Zenoh hands samples to
ZENOH_THREADS = ("rx-", "tx-", "net-", "app-", "acc-")


def thread_seconds(pid: int) -> dict[str, float]:
    """CPU seconds of one process's threads by class: ``main``, ``callbacks`` (every other
    thread that runs Python: Zenoh's callback threads, the estimator's worker, uvicorn's) and
    ``zenoh`` (the runtime's own)."""
    out = {"main": 0.0, "callbacks": 0.0, "zenoh": 0.0}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
            seconds = _stat_seconds(task / "stat")
        except OSError:
            continue  # a thread that ended
        kind = (
            "main" if task.name == str(pid) else "zenoh" if name.startswith(ZENOH_THREADS)
            else "callbacks"
        )  # fmt: skip
        out[kind] += seconds
    return out


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def per_service(
    processes: dict[int, str], before: dict[int, dict[str, float]], window: float
) -> dict[str, dict[str, float]]:
    """Cores by service and thread class over the window since ``before``."""
    out: dict[str, dict[str, float]] = {}
    for pid, name in processes.items():
        sums = out.setdefault(name, {"main": 0.0, "callbacks": 0.0, "zenoh": 0.0})
        for kind, seconds in thread_seconds(pid).items():
            sums[kind] += max(0.0, seconds - before[pid][kind]) / window
    return out
