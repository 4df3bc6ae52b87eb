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

from pcsa_link.link_profile import LinkProfile, preset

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

    def get(self, direction: str) -> LinkProfile:
        return LinkProfile.model_validate(self._call("GET", f"/links/{direction}"))

    def set(self, uplink: ProfileLike | None = None, downlink: ProfileLike | None = None) -> None:
        """Replace the given directions' profiles (a LinkProfile, its JSON, or a preset name)."""
        for direction, profile in (("uplink", uplink), ("downlink", downlink)):
            if profile is not None:
                self._call("PUT", f"/links/{direction}", _as_json(profile))

    def patch(self, direction: str, **changes: Any) -> LinkProfile:
        return LinkProfile.model_validate(self._call("PATCH", f"/links/{direction}", changes))

    @contextmanager
    def outage(self, seconds: float, direction: str = "uplink") -> Iterator[dict[str, float]]:
        """An outage of ``direction`` for ``seconds``, ended early when the block exits."""
        window = self._call("POST", f"/links/{direction}/outage", {"seconds": seconds})
        try:
            yield window
        finally:
            self._call("DELETE", f"/links/{direction}/outage")

    def stats(self, direction: str) -> dict[str, Any]:
        result: dict[str, Any] = self._call("GET", f"/links/{direction}/stats")
        return result

    def reset(self) -> None:
        self._call("POST", "/reset")
