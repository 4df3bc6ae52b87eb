"""What the three HTTP APIs (the estimator's, the link's, the pose API front's) share (their
server's settings are ``common.settings.HTTPSettings``): the robot-id path parameter, the
app with offline docs and clear 422s, the bearer token check, the pose fast path, uvicorn."""

from __future__ import annotations

import hmac
import math
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import HTTPException, Path
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi_offline import FastAPIOffline
from pydantic_core import to_json
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request

from protocols.keys import ROBOT_ID_PATTERN

if TYPE_CHECKING:
    from fastapi import FastAPI

__all__ = [
    "PoseFastPath",
    "RobotIdPath",
    "api_app",
    "pose_with_age",
    "require_bearer",
    "serve_http",
]

NO_AGE = b'"age":null}'  # how an estimate's JSON ends as the estimator makes it

RobotIdPath = Annotated[str, Path(pattern=ROBOT_ID_PATTERN)]  # protocols.messages.RobotId's


def api_app(**kwargs: Any) -> FastAPI:
    """A FastAPI app as every service's API is: ``/docs`` (Swagger UI) and ``/redoc`` load
    their scripts, styles and icon from the ``fastapi-offline`` package, not from a CDN; a
    request that fails validation gets a 422 naming the field whatever its input was (an
    ``Infinity``, a ``NaN`` or a deeply nested body is echoed as text, never a 500)."""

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

    app.add_exception_handler(StarletteHTTPException, _http_error)
    return app


async def _http_error(request: Any, error: Exception) -> Any:
    """FastAPI's answer to an HTTP error, but a 405 lists in ``Allow`` every method the path
    takes, over all routers (Starlette names only the first route's)."""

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


def require_bearer(request: Any, authorization: str | None, what: str) -> None:
    """401 unless ``Authorization`` carries the app's token (``app.state.token``, a SecretStr
    or None: open). Compared in constant time; the 401 says how to authenticate."""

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


def pose_with_age(payload: bytes, wall_time: float, now: float) -> bytes:
    """The JSON of ``GET /robots/{id}/pose``: an estimate's JSON (``payload``, ending in
    ``"age":null}``) with its age at ``now`` spliced in, formatted as pydantic formats a float,
    so the bytes are those the route's model would give."""
    return payload[: -len(NO_AGE)] + b'"age":' + to_json(max(0.0, now - wall_time)) + b"}"


class PoseFastPath:
    """ASGI middleware answering ``GET /robots/{id}/pose`` straight from ``served(robot_id,
    now)`` (the bytes the route would send, or None): no routing, dependencies or thread hop.
    The hot path under load of both the estimator and the pose API front. Everything else, a
    wrong token and an unknown robot included, goes to the app, which answers as it would."""

    def __init__(
        self, app: Any, served: Callable[[str, float], bytes | None], token: Any = None
    ) -> None:
        self.app, self.served = app, served
        self.expected = None if token is None else f"Bearer {token.get_secret_value()}".encode()

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        path = scope.get("path", "") if scope["type"] == "http" else ""
        if scope.get("method") == "GET" and path.startswith("/robots/") and path.endswith("/pose"):
            body = self._body(path[len("/robots/") : -len("/pose")], scope)
            if body is not None:
                headers = [(b"content-type", b"application/json")]
                headers.append((b"content-length", str(len(body)).encode()))
                await send({"type": "http.response.start", "status": 200, "headers": headers})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)

    def _body(self, robot_id: str, scope: Any) -> bytes | None:
        if self.expected is not None:
            given = dict(scope["headers"]).get(b"authorization", b"")
            if not hmac.compare_digest(given, self.expected):
                return None  # the route answers 401
        return self.served(robot_id, time.time())
