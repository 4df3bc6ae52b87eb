import pytest

pytestmark = pytest.mark.integration

USERS_TEST = """
def test_users_integration_test(link_control):
    link_control.set(uplink="lte")
    assert link_control.get("uplink").delay.mean_ms == 50.0
    with link_control.outage(seconds=5):
        assert link_control.get("uplink").outages
"""


def test_the_link_control_fixture_serves_a_users_test_suite(pytester, link_service):
    pytester.makepyfile(test_user=USERS_TEST)
    result = pytester.runpytest_subprocess(
        "-p",
        "services.link.pytest_plugin",
        "--pcsa-link-url",
        link_service.url,
        "-p",
        "no:cacheprovider",
    )
    result.assert_outcomes(passed=1)
    from services.link.client import LinkControl

    with LinkControl(link_service.url) as link:
        assert link.get("uplink").delay.mean_ms == 0.0  # the fixture reset the link afterwards
