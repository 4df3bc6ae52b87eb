"""The API documentation pages of both services work offline: every script, style sheet and
icon they reference is served by the app itself, and none points at another host."""

import re

import pytest
from fastapi.testclient import TestClient

from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.estimator.worker import EstimatorService
from services.link.api import create_link_app
from services.link.settings import LinkSettings
from services.link.state import LinkState


def estimator_client():
    settings = EstimatorSettings(scenario="yard-loop", particles=5, insecure=True)
    return TestClient(create_app(settings, EstimatorService(EstimatorCore(settings))))


def link_client():
    settings = LinkSettings()
    return TestClient(create_link_app(LinkState.from_settings(settings, lambda: 0.0), settings))


@pytest.mark.parametrize("make_client", [estimator_client, link_client])
@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_every_asset_from_the_app(make_client, page):
    client = make_client()
    response = client.get(page)
    assert response.status_code == 200
    html = response.text
    assert "http://" not in html and "https://" not in html
    assets = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html)
    assert assets, html  # the page does load its script and styles
    for url in assets:
        assert url.startswith("/"), f"{page} references {url}"
        fetched = client.get(url)
        assert fetched.status_code == 200, url
        assert len(fetched.content) > 100, url
    assert "cdn" not in html.lower()
