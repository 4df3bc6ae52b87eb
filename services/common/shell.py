"""What every service shell shares: a clean stop on SIGINT and SIGTERM, rate-limited logs of
malformed input, paced loops."""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fastapi import FastAPI

__all__ = [
    "MalformedLog",
    "Publishers",
    "api_app",
    "free_port",
    "require_bearer",
    "serve_http",
    "sleep_until",
    "stop_event",
    "wait_until_answers",
]


STOP_GRACE = 15.0  # s a service may take to stop cleanly before it exits regardless


def _exit_now() -> None:
    """The clean stop took longer than ``STOP_GRACE`` (a Zenoh session waiting for a hub that
    is gone, say): exit now rather than outlive whatever stopped us."""
    os.write(2, f"stop took over {STOP_GRACE:g} s: exiting now\n".encode())
    os._exit(1)


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM, whose handlers replace the default ones (which would
    end the process before its Zenoh session and files are closed). uvicorn restores these
    handlers and re-raises the signal after its own graceful shutdown; they then just set the
    event. A service that has not stopped ``STOP_GRACE`` seconds after the first signal exits
    at once. Call it from the main thread."""
    stop = threading.Event()

    def handle(_signum: int, _frame: object) -> None:
        if not stop.is_set():  # the first stop signal starts the grace period
            timer = threading.Timer(STOP_GRACE, _exit_now)
            timer.daemon = True
            timer.start()
            # and the kernel's own backstop, in case a native call holds the interpreter
            # so that the timer cannot run: SIGALRM's default action ends the process
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.alarm(math.ceil(STOP_GRACE) + 5)
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, handle)
    return stop


def wait_for_stop(stop: threading.Event) -> None:
    """Block the main thread until ``stop`` is set, in short timed waits: a stop signal
    delivered to one of Zenoh's or Foxglove's native threads does not interrupt an untimed
    wait, and Python runs its handler only when the main thread is back in the interpreter
    (seen in CI: a service still running 30 s after its SIGTERM)."""
    while not stop.wait(0.2):
        pass


class MalformedLog:
    """Counts payloads dropped as malformed, per kind, and logs them at most once per
    ``interval`` seconds per kind (a flood of garbage does not flood the log)."""

    def __init__(self, log: logging.Logger, interval: float = 10.0) -> None:
        self.counts: dict[str, int] = {}
        self._log = log
        self._interval = interval
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def drop(self, kind: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            count = self.counts[kind] = self.counts.get(kind, 0) + 1
            if now - self._last.get(kind, -math.inf) < self._interval:
                return
            self._last[kind] = now
        self._log.warning("dropped malformed %s (%d so far): %s", kind, count, reason)

    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())


def sleep_until(deadline: float, stop: threading.Event) -> bool:
    """Wait until monotonic ``deadline`` or a stop; True if stopped."""
    return stop.wait(max(0.0, deadline - time.monotonic()))


class Publishers:
    """One Zenoh publisher per key, declared on first use: ``publishers.put(key, payload)``."""

    def __init__(self, session: Any) -> None:
        self._session = session
        self._publishers: dict[str, Any] = {}

    def put(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self._session.declare_publisher(key)
        publisher.put(payload)


def api_app(**kwargs: Any) -> FastAPI:
    """A FastAPI app as every service's API is: ``/docs`` (Swagger UI) and ``/redoc`` load
    their scripts, styles and icon from the ``fastapi-offline`` package, not from a CDN; a
    request that fails validation gets a 422 naming the field whatever its input was (an
    ``Infinity``, a ``NaN`` or a deeply nested body is echoed as text, never a 500)."""
    from fastapi.encoders import jsonable_encoder
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from fastapi_offline import FastAPIOffline
    from starlette.requests import Request

    kwargs.setdefault(
        "responses", {400: {"description": "a body that cannot be read (not JSON, too deep)"}}
    )
    app: FastAPI = FastAPIOffline(**kwargs)

    async def invalid(_request: Request, error: Exception) -> JSONResponse:
        assert isinstance(error, RequestValidationError)
        detail = []
        for item in error.errors():
            shown = {k: v for k, v in item.items() if k not in ("input", "ctx")}
            try:
                shown["input"] = jsonable_encoder(_json_safe(item.get("input")))
            except RecursionError:
                shown["input"] = "(too deeply nested to show)"
            if "ctx" in item:
                shown["ctx"] = {k: str(v) for k, v in item["ctx"].items()}
            detail.append(shown)
        return JSONResponse(status_code=422, content={"detail": detail})

    app.add_exception_handler(RequestValidationError, invalid)
    from starlette.exceptions import HTTPException as StarletteHTTPException

    app.add_exception_handler(StarletteHTTPException, _http_error)
    return app


async def _http_error(request: Any, error: Exception) -> Any:
    """FastAPI's answer to an HTTP error, but a 405 lists in ``Allow`` every method the path
    takes, over all routers (Starlette names only the first route's)."""
    from fastapi.exception_handlers import http_exception_handler
    from starlette.exceptions import HTTPException as StarletteHTTPException
    from starlette.responses import JSONResponse

    assert isinstance(error, StarletteHTTPException)
    if error.status_code != 405:
        return await http_exception_handler(request, error)
    allowed = {m.strip() for m in (error.headers or {}).get("Allow", "").split(",") if m.strip()}
    path = request.url.path
    for route in _routes(request.app.routes):
        regex = getattr(route, "path_regex", None)
        if regex is not None and regex.match(path):
            allowed |= set(getattr(route, "methods", None) or ())
    headers = {"Allow": ", ".join(sorted(allowed))} if allowed else None
    return JSONResponse({"detail": error.detail}, status_code=405, headers=headers)


def _routes(routes: Any) -> Any:
    """Every route, those of included routers too."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        yield from _routes(inner.routes) if inner is not None else [route]


def _json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as its text (JSON has no inf or nan)."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(item) for item in value]
    return value


def serve_http(
    app: Any, host: str, port: int, log_level: str, access_log: bool, reuse_port: bool = False
) -> None:
    """Serve ``app`` with uvicorn until SIGINT or SIGTERM. ``reuse_port``: bind with
    SO_REUSEPORT, so that several processes serve one port (the kernel spreads connections)."""
    import socket

    import uvicorn

    server = uvicorn.Server(
        uvicorn.Config(
            app,
            host=host,
            port=port,
            log_level=log_level,
            access_log=access_log,
            lifespan="on",  # the estimator's lifespan owns its worker
        )
    )
    if not reuse_port:
        server.run()
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind((host, port))
    server.run(sockets=[sock])


def free_port() -> int:
    """A TCP port free on loopback now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_until_answers(url: str, process: Any, timeout: float, name: str) -> None:
    """Poll ``url`` until it answers 200; RuntimeError if ``process`` (a Popen) exits first
    or ``timeout`` seconds pass."""
    import httpx2

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"{name} exited during start-up")
        try:
            if httpx2.get(url, timeout=0.5).status_code == 200:
                return
        except httpx2.HTTPError:
            pass
        time.sleep(0.05)
    raise RuntimeError(f"{name} did not answer {url} within {timeout:g} s")


def require_bearer(request: Any, authorization: str | None, what: str) -> None:
    """401 unless ``Authorization`` carries the app's token (``app.state.token``, a SecretStr
    or None: open). Compared in constant time; the 401 says how to authenticate."""
    import hmac

    from fastapi import HTTPException

    secret = getattr(request.app.state, "token", None)
    if secret is None:
        return
    expected = f"Bearer {secret.get_secret_value()}".encode()
    if not hmac.compare_digest((authorization or "").encode(), expected):
        raise HTTPException(
            401,
            f"{what}: send Authorization: Bearer <token>",
            headers={"WWW-Authenticate": f'Bearer realm="{request.app.title}"'},
        )
