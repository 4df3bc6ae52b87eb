"""A pytest fixture for users' integration tests: ``link_control``, a ``LinkControl`` for the
running link emulator (``--pcsa-link-url`` or ``PCSA_LINK_URL``, default
http://127.0.0.1:8001), reset after each test. Enabled by ``pytest_plugins =
["services.link.pytest_plugin"]`` in a conftest.py."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from services.link.client import LinkControl

__all__ = ["link_control", "pytest_addoption"]


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--pcsa-link-url",
        default=os.environ.get("PCSA_LINK_URL", "http://127.0.0.1:8001"),
        help="control API of the pcsa-link link emulator",
    )


@pytest.fixture
def link_control(request: pytest.FixtureRequest) -> Iterator[LinkControl]:
    token = os.environ.get("PCSA_LINK_TOKEN")
    with LinkControl(request.config.getoption("--pcsa-link-url"), token=token) as link:
        yield link
        link.reset()
