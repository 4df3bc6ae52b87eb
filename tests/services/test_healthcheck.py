"""The container health probe: the standard library alone, a clear reason either way."""

from __future__ import annotations

import http.server
import socket
import subprocess
import sys
import threading

import pytest

from services.bringup.healthcheck import check


@pytest.fixture
def http_server():
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200 if self.path == "/healthz" else 503)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_target_is_alive_and_healthy():
    assert check(None) == (True, "no check configured: alive")


def test_http_200_is_healthy_and_any_other_status_names_it(http_server):
    assert check(f"{http_server}/healthz")[0]
    healthy, reason = check(f"{http_server}/other")
    assert not healthy and reason.endswith("HTTP 503")


def test_a_port_that_refuses_is_unhealthy_with_the_target_named():
    port = _closed_port()
    healthy, reason = check(f"tcp://127.0.0.1:{port}", timeout=1.0)
    assert not healthy and f"127.0.0.1:{port}" in reason
    assert not check(f"http://127.0.0.1:{port}/healthz", timeout=1.0)[0]
    assert not check("ftp://example")[0]


def test_the_probe_runs_as_a_module_and_imports_no_cli(http_server):
    code = (
        "import runpy, sys; sys.argv = ['healthcheck', '--url', sys.argv[1]];"
        "\ntry:\n    runpy.run_module('services.bringup.healthcheck', run_name='__main__')"
        "\nexcept SystemExit as e:"
        "\n    heavy = ('pydantic', 'httpx2', 'services.common.cli')"
        "\n    print(e.code, [m for m in heavy if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, f"{http_server}/healthz"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.split("\n")
    assert out[-2] == "0 []"
