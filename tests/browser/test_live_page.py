"""The live map in a real browser: Debian's Chromium, headless, driven by Playwright.

The estimator's app is served by uvicorn on loopback while a thread feeds it a simulated run's
telemetry at 4× real time (its core, no Zenoh: the page and the API are what is tested here).
`make browser` installs Chromium first (ci/browser.sh); these tests are the `browser` marker.
"""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import uvicorn

from services.common.processes import free_port
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.estimator.worker import EstimatorService
from tests.integration.conftest import wait_for
from tests.services.test_estimator_api import telemetry

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("PCSA_CHROMIUM", "/usr/bin/chromium")
ARTEFACTS = Path(__file__).resolve().parents[2] / "out" / "test-artifacts"


def _serve(settings: EstimatorSettings) -> tuple[EstimatorService, uvicorn.Server, int]:
    """The estimator's app for ``settings`` on a free loopback port, up."""
    service = EstimatorService(EstimatorCore(settings))
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(settings, service), host="127.0.0.1", port=port, log_level="warning"
        )
    )
    threading.Thread(target=server.run, daemon=True).start()
    wait_for(lambda: server.started, 15.0, "the estimator's server up")
    return service, server, port


@pytest.fixture
def served_page():
    service, server, port = _serve(
        EstimatorSettings(scenario="yard-loop", particles=30, insecure=True)
    )
    run, messages = telemetry(1900)
    stop = threading.Event()

    def feed():  # odometry at 4× real time, each scan right after its step's odometry
        for key, payload in messages:
            if stop.is_set():
                return
            service.submit(key, payload)
            if key.endswith("/odom"):
                time.sleep(run.dt / 4)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        yield f"http://127.0.0.1:{port}/"
    finally:
        stop.set()
        feeder.join(timeout=10)
        server.should_exit = True


@pytest.fixture
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"no Chromium at {CHROMIUM}: run `make browser` (ci/browser.sh installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(executable_path=CHROMIUM, headless=True)
        try:
            yield instance
        finally:
            instance.close()


def test_the_live_page_loads_clean_and_follows_the_robot(served_page, browser):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    problems = []
    page.on(
        "console",
        lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None,
    )
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("requestfailed", lambda r: problems.append(f"failed: {r.url} {r.failure}"))
    page.on(
        "response",
        lambda r: problems.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None,
    )
    external = []
    page.on(
        "request", lambda r: external.append(r.url) if not r.url.startswith(served_page) else None
    )
    started = time.monotonic()
    page.goto(served_page)
    page.wait_for_function("window.pcsaView && window.pcsaView.poseEvents > 0", timeout=15_000)
    first_pose = time.monotonic() - started
    # the pose streams (SSE) and the trajectory is polled: "before" is taken once the first poll
    # has landed, or that poll's whole backlog would count as the robot moving on
    page.wait_for_function("window.pcsaView.trajectory.length > 0", timeout=15_000)
    state = lambda: page.evaluate(  # noqa: E731
        "JSON.stringify({pose: window.pcsaView.pose, landmarks: window.pcsaView.landmarks.length,"
        " events: window.pcsaView.poseEvents, path: window.pcsaView.trajectory.length})"
    )
    before = json.loads(state())
    page.wait_for_function(
        f"window.pcsaView.landmarks.length > {before['landmarks']} && "
        f"window.pcsaView.trajectory.length > {before['path'] + 40} && "
        f"window.pcsaView.pose.stamp > {before['pose']['stamp'] + 2.0}",
        timeout=20_000,
    )
    after = json.loads(state())
    moved = abs(after["pose"]["x"] - before["pose"]["x"]) + abs(
        after["pose"]["y"] - before["pose"]["y"]
    )
    assert moved > 1.0, (before["pose"], after["pose"])  # the robot marker follows the robot
    assert after["events"] > before["events"]
    shown = page.locator('#stats dd[data-field="landmarks"]').inner_text()
    assert int(shown) >= after["landmarks"] > 0  # the panel says what the map draws
    assert page.locator("#connection").inner_text() == "live"
    assert page.locator("#robot option").all_inner_texts() == ["r1"]
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTEFACTS / "live-page.png"))
    assert problems == [] and external == []
    print(f"first pose on the page {first_pose:.2f} s after navigation")


def test_the_page_marks_a_suspect_landmark_and_counts_the_rejections(browser):
    from tests.services.test_import_mrclam import MISLABEL_PROFILE, mislabelled_telemetry

    settings = EstimatorSettings(robot_profile=MISLABEL_PROFILE, algorithm="ekf-slam",
                                 insecure=True)  # fmt: skip
    service, server, port = _serve(settings)
    try:
        for key, payload in mislabelled_telemetry():
            service.submit(key, payload)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_function("window.pcsaView && window.pcsaView.suspects.has(6)", timeout=15_000)
        shown = page.locator('#stats dd[data-field="gate: rejected / suspect"]')
        assert shown.inner_text() == "8 / 1"  # as the map response says (the services test)
        assert page.locator(".legend .swatch.suspect").count() == 1
        page.screenshot(path=str(ARTEFACTS / "live-page-suspect.png"))
    finally:
        server.should_exit = True


def test_an_outage_from_the_link_api_shows_on_the_page(browser):
    """The whole stack (pcsa-link up, mutual TLS, signed messages): the page shows the robot
    driving, then what an uplink outage does to it, as the robot reports it."""
    import httpx2

    from tests.integration.test_up import answers, stop_up, up

    process, log, ports = up("--time-scale", "2", "--foxglove-port", "0")
    try:
        base = f"http://127.0.0.1:{ports['--api-port']}/"
        wait_for(answers(process, log, f"{base}readyz"), 60.0, "the stack up")
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(base)
        page.wait_for_function(
            "document.getElementById('state').textContent === 'driving'", timeout=20_000
        )
        # the simulator's true path and the filter's 100 particles are drawn too
        page.wait_for_function(
            "window.pcsaView.truth.length > 10 && window.pcsaView.particles.length === 100",
            timeout=20_000,
        )
        ARTEFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTEFACTS / "live-page-stack.png"))
        started = time.monotonic()
        response = httpx2.post(
            f"http://127.0.0.1:{ports['--link-port']}/links/uplink/outage",
            json={"seconds": 3.0},
            timeout=5,
        )
        assert response.status_code == 200, response.text
        page.wait_for_selector("#uplink:not([hidden])", timeout=10_000)  # the link's own word
        shown = time.monotonic() - started
        assert page.locator("#uplink").inner_text().startswith("command link cut")
        page.wait_for_function(  # and the robot's: it brakes to a stop
            "document.getElementById('state').textContent !== 'driving'", timeout=10_000
        )
        robot_said = time.monotonic() - started
        assert page.locator("#state").inner_text() in ("holding", "comms lost")
        ARTEFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTEFACTS / "live-page-outage.png"))
        # and the robot drives again once commands get through
        page.wait_for_function(
            "document.getElementById('state').textContent === 'driving'", timeout=20_000
        )
        # the page's own control: the link API called from the page (CORS), the same effect
        page.fill("#outage-seconds", "3")
        page.click("#outage button")
        page.wait_for_function(
            "document.getElementById('outage-result').textContent.startsWith('command link cut')",
            timeout=5_000,
        )
        page.wait_for_function(
            "document.getElementById('state').textContent !== 'driving'", timeout=10_000
        )
        stats = httpx2.get(f"http://127.0.0.1:{ports['--link-port']}/links/uplink/stats").json()
        assert stats["dropped"]["outage"] > 0
        assert errors == []
        print(
            f"the outage showed on the page {shown:.2f} s after the link API call, "
            f"the robot's holding {robot_said:.2f} s after"
        )
    finally:
        text = stop_up(process, log, signal.SIGTERM)
    assert "Traceback" not in text, text[-3000:]


def test_bench_view_measures_the_stack_watched_and_not(tmp_path):
    from services.common.cli import main

    code = main(
        ["bench", "view", "--repeats", "1", "--seconds", "2", "--warmup", "1",
         "--scenario", "yard-loop", "--json", str(tmp_path / "v.json"),
         "--report", str(tmp_path / "v.md")]
    )  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "v.json").read_text())
    watched = data["runs"]["with"][0]
    assert watched["page_updates_per_s"] > 1 and watched["foxglove_messages_per_s"] > 10
    assert watched["rtf"] > 0 and data["runs"]["without"][0]["rtf"] > 0
    assert "nobody watching" in (tmp_path / "v.md").read_text()
