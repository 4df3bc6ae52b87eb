"""``LinkControl``: drive the link emulator's control API from tests and scripts.

link = LinkControl("http://127.0.0.1:8001")
link.set(uplink={"loss": {"kind": "random", "probability": 0.2}, "delay": {"mean_ms": 100}})
with link.outage(seconds=2):           # uplink down for (at most) two seconds
    ...
print(link.stats("uplink")["dropped"])
link.reset()
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx2

from pcsa_link.radio.profile import LinkProfile, preset

__all__ = ["LinkControl", "LinkControlError"]

ProfileLike = LinkProfile | dict[str, Any] | str


class LinkControlError(RuntimeError):
    """The control API refused a request; ``status`` and ``detail`` say why."""

    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"link control API answered {status}: {detail}")
        self.status = status
        self.detail = detail


def _as_json(profile: ProfileLike) -> dict[str, Any]:
    if isinstance(profile, str):
        profile = preset(profile)
    if isinstance(profile, LinkProfile):
        return profile.model_dump(mode="json")
    return profile


class LinkControl:
    def __init__(
        self,
        url: str = "http://127.0.0.1:8001",
        token: str | None = None,
        client: httpx2.Client | None = None,
        timeout: float = 5.0,
    ) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._client = client or httpx2.Client(base_url=url, timeout=timeout)
        self._client.headers.update(headers)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> LinkControl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, path: str, json: Any = None) -> Any:
        response = self._client.request(method, path, json=json)
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise LinkControlError(response.status_code, detail)
        return response.json()

    def profiles(self) -> dict[str, LinkProfile]:
        return {d: LinkProfile.model_validate(p) for d, p in self._call("GET", "/links").items()}

    def get(self, direction: str, robot: str | None = None) -> LinkProfile:
        """The profile in force (for ``robot``: its own, or the shared one)."""
        return LinkProfile.model_validate(self._call("GET", _path(direction, robot)))

    def set(
        self,
        uplink: ProfileLike | None = None,
        downlink: ProfileLike | None = None,
        robot: str | None = None,
    ) -> None:
        """Replace the given directions' profiles (a LinkProfile, its JSON, or a preset name);
        with ``robot``, that robot's own, which no other robot meets."""
        for direction, profile in (("uplink", uplink), ("downlink", downlink)):
            if profile is not None:
                self._call("PUT", _path(direction, robot), _as_json(profile))

    def patch(self, direction: str, robot: str | None = None, **changes: Any) -> LinkProfile:
        return LinkProfile.model_validate(self._call("PATCH", _path(direction, robot), changes))

    def share(self, direction: str, robot: str) -> None:
        """``robot`` back on the direction's shared profile."""
        self._call("DELETE", _path(direction, robot))

    def robots(self) -> dict[str, dict[str, LinkProfile]]:
        """The robots with a profile of their own."""
        return {
            robot: {d: LinkProfile.model_validate(p) for d, p in profiles.items()}
            for robot, profiles in self._call("GET", "/robots").items()
        }

    @contextmanager
    def outage(
        self, seconds: float, direction: str = "uplink", robot: str | None = None
    ) -> Iterator[dict[str, float]]:
        """An outage of ``direction`` (of ``robot``'s alone) for ``seconds``, ended early when
        the block exits."""
        path = _path(direction, robot)
        window = self._call("POST", f"{path}/outage", {"seconds": seconds})
        try:
            yield window
        finally:
            self._call("DELETE", f"{path}/outage")

    def stats(self, direction: str, robot: str | None = None) -> dict[str, Any]:
        result: dict[str, Any] = self._call("GET", f"{_path(direction, robot)}/stats")
        return result

    def routes(self) -> list[dict[str, Any]]:
        """The routes between the two networks, with their counts (``GET /routes``)."""
        result: list[dict[str, Any]] = self._call("GET", "/routes")
        return result

    def set_route(self, index: int, profile: ProfileLike | None) -> None:
        """Give route ``index`` a profile of its own (None: back on its direction's)."""
        if profile is None:
            self._call("DELETE", f"/routes/{index}/profile")
        else:
            self._call("PUT", f"/routes/{index}/profile", _as_json(profile))

    def reset(self) -> None:
        self._call("POST", "/reset")


def _path(direction: str, robot: str | None) -> str:
    return f"/links/{direction}" if robot is None else f"/robots/{robot}/links/{direction}"
