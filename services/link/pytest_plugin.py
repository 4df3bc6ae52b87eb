"""pytest fixtures for users' integration tests, enabled by ``pytest_plugins =
["services.link.pytest_plugin"]`` in a conftest.py:

- ``link_control``: a ``LinkControl`` for a running link emulator (``--pcsa-link-url`` or
  ``PCSA_LINK_URL``, default http://127.0.0.1:8001), reset after each test;
- ``two_networks``: two Zenoh routers on free ports and the link between them, nothing else
  of our stack (``services.link.testing``); yields a ``TwoNetworks`` (``.ground`` and
  ``.robot`` endpoints, ``.link`` its ``LinkControl``), one per test. Its routes come from a
  ``@pytest.mark.link_routes("uplink=KEYEXPR", …)`` marker on the test, or else carry every
  key both ways (``uplink=**``, ``downlink=**``: a key both sides publish does not echo).
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from services.link.client import LinkControl
from services.link.testing import TwoNetworks
from services.link.testing import two_networks as start_two_networks

__all__ = ["link_control", "pytest_addoption", "pytest_configure", "two_networks"]

EVERYTHING = ("uplink=**", "downlink=**")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--pcsa-link-url",
        default=os.environ.get("PCSA_LINK_URL", "http://127.0.0.1:8001"),
        help="control API of the pcsa-link link emulator",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "link_routes(*routes): the routes of the two_networks fixture's link"
    )


@pytest.fixture
def link_control(request: pytest.FixtureRequest) -> Iterator[LinkControl]:
    token = os.environ.get("PCSA_LINK_TOKEN")
    with LinkControl(request.config.getoption("--pcsa-link-url"), token=token) as link:
        yield link
        link.reset()


@pytest.fixture
def two_networks(request: pytest.FixtureRequest) -> Iterator[TwoNetworks]:
    marker = request.node.get_closest_marker("link_routes")
    routes = marker.args if marker is not None else EVERYTHING
    with start_two_networks(routes) as networks:
        yield networks
