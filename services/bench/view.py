"""``pcsa-link bench view``: what watching costs. Each repeat starts the whole stack twice,
without viewers and with the live map open in headless Chromium and a Foxglove WebSocket
client subscribed to every channel (order alternating between repeats), and measures for
``--seconds`` after ``--warmup``:

- page load: navigation to the first pose drawn (the page's own ``pcsaView`` counters);
- update rate: pose events the page received per second, and Foxglove messages per second;
- the estimator's real-time factor (``GET /robots/{id}/stats``) with and without viewers.

Medians over the repeats. Needs Debian's Chromium (``make browser`` installs it).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import httpx2

from pcsa_link.io import load_scenario
from services.bench.page import write_outputs
from services.bench.stack import profile_args, running_up
from services.common.options import add_profile_option, simulated_profile
from services.common.processes import free_port
from services.recording.foxglove import SUBPROTOCOL

__all__ = ["add_view_bench_parser", "run_bench_view"]

log = logging.getLogger("pcsa_link.bench")

CHROMIUM = os.environ.get("PCSA_CHROMIUM", "/usr/bin/chromium")


def _foxglove_counter(uri: str, stop: threading.Event, counts: dict[str, int]) -> None:
    """Subscribe to every channel the server advertises; count the data frames."""
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    deadline = time.monotonic() + 20
    while True:
        try:
            ws = connect(uri, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=2)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    with ws:
        next_id = 1
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                message = json.loads(frame)
                if message.get("op") == "advertise":
                    subscriptions = []
                    for channel in message["channels"]:
                        subscriptions.append({"id": next_id, "channelId": channel["id"]})
                        next_id += 1
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif frame and frame[0] == 0x01:
                counts["messages"] += 1


def _rtf(base: str) -> float:
    stats = httpx2.get(f"{base}/robots/r1/stats", timeout=5).json()
    return float(stats["real_time_factor"] or 0.0)


def _one(args: argparse.Namespace, viewers: bool) -> dict[str, float]:
    fox_port = free_port() if viewers else 0
    stack_args = ["--scenario", args.scenario, "--time-scale", str(args.time_scale),
                  *profile_args(args.robot_profile)]  # fmt: skip
    with running_up([*stack_args, "--foxglove-port", str(fox_port)]) as stack:
        if not viewers:
            time.sleep(args.warmup + args.seconds)  # the same span, nothing watching
            return {"rtf": _rtf(stack.base)}
        from playwright.sync_api import sync_playwright

        stop, counts = threading.Event(), {"messages": 0}
        counter = threading.Thread(
            target=_foxglove_counter, args=(f"ws://127.0.0.1:{fox_port}", stop, counts)
        )
        counter.start()
        try:
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True)
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                start = time.monotonic()
                page.goto(stack.base + "/")
                page.wait_for_function("window.pcsaView && window.pcsaView.poseEvents > 0")
                load = time.monotonic() - start
                time.sleep(max(0.0, args.warmup - load))
                events0, messages0 = page.evaluate("window.pcsaView.poseEvents"), counts["messages"]
                time.sleep(args.seconds)
                events = page.evaluate("window.pcsaView.poseEvents") - events0
                messages = counts["messages"] - messages0
                browser.close()
        finally:
            stop.set()
            counter.join(timeout=10)
        return {
            "rtf": _rtf(stack.base),
            "page_load_s": load,
            "page_updates_per_s": events / args.seconds,
            "foxglove_messages_per_s": messages / args.seconds,
        }


def run_bench_view(args: argparse.Namespace) -> int:
    if args.repeats < 1 or args.seconds <= 0 or args.warmup < 0:
        raise ValueError("--repeats ≥ 1, --seconds > 0 and --warmup ≥ 0 are needed")
    simulated_profile(args.robot_profile, [load_scenario(args.scenario)])
    if not Path(CHROMIUM).exists():
        raise ValueError(f"no Chromium at {CHROMIUM} (make browser installs Debian's)")
    runs: dict[str, list[dict[str, float]]] = {"with": [], "without": []}
    for index in range(args.repeats):
        for viewers in (True, False) if index % 2 == 0 else (False, True):
            name = "with" if viewers else "without"
            log.info("repeat %d of %d, viewers %s", index + 1, args.repeats, name)
            runs[name].append(_one(args, viewers))
            print(f"repeat {index + 1} ({name} viewers): {json.dumps(runs[name][-1])}", flush=True)
    median = {
        name: {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        for name, rows in runs.items()
    }
    print("median: " + json.dumps(median))
    config = {k: getattr(args, k) for k in ("repeats", "seconds", "warmup", "scenario")}
    config["time_scale"] = args.time_scale
    data: dict[str, Any] = {"config": config, "runs": runs, "median": median}
    write_outputs(args, data, render="pcsa_link.present.service_pages:view_markdown")
    return 0


def add_view_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "view",
        help="the live map and Foxglove attached against not: load time, update rate, RTF",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--repeats", type=int, default=3, help="stack pairs, one after another")
    parser.add_argument("--seconds", type=float, default=20.0, help="measured time per stack")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds before measuring")
    parser.add_argument("--scenario", default="bailey-webmap")
    add_profile_option(parser)
    parser.add_argument("--time-scale", dest="time_scale", type=float, default=1.0)
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_view)
