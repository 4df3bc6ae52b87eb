"""Both HTTP APIs fuzzed from their own OpenAPI documents (schemathesis, bounded and seeded):
no 5xx, every response what the document says it is, and the services still work after."""

import hypothesis
import pytest
import schemathesis
from fastapi.testclient import TestClient
from schemathesis.checks import positive_data_acceptance

from pcsa_link.radio.profile import preset
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.worker import EstimatorService
from services.link.api import create_link_app
from services.link.settings import LinkSettings
from services.link.state import LinkState
from tests.services.test_estimator_api import settings, telemetry

FUZZ = hypothesis.settings(
    max_examples=30,
    deadline=None,
    derandomize=True,  # the same cases every run
    suppress_health_check=list(hypothesis.HealthCheck),
    database=None,
)

_core = EstimatorCore(settings(stale_after=3600.0))
for _key, _payload in telemetry(120)[1]:
    _core.process(_key, _payload)
_service = EstimatorService(_core)  # its worker runs only while this module's tests do
ESTIMATOR = create_app(_core.settings, _service)
_clock = [0.0]
LINK_STATE = LinkState.from_settings(LinkSettings(), lambda: _clock[0])
LINK = create_link_app(LINK_STATE, LinkSettings())


def _schema(app):
    """The app's OpenAPI document, read without serving it: serving runs the app's lifespan,
    which would start (and then stop) the estimator's worker at import."""
    schema = schemathesis.openapi.from_dict(app.openapi())
    schema.app = app
    return schema


estimator_schema = _schema(ESTIMATOR).exclude(
    path="/robots/{robot_id}/pose/stream"  # an endless stream: tested on its own
)
link_schema = _schema(LINK)


@pytest.fixture(scope="module", autouse=True)
def running_worker():
    """The estimator's worker running, so its health endpoints answer 200 throughout; stopped
    when the module's tests are done."""
    _service.start()
    yield
    _service.stop()


@estimator_schema.parametrize()
@FUZZ
def test_the_estimator_api_under_fuzzing(case):
    case.call_and_validate()


# A profile has rules across fields that JSON Schema cannot state (an outage ends after it
# starts, a slot's min_ms ≤ max_ms): such a request is schema-valid and rightly refused with a
# 422 naming the rule, so "every schema-valid request is accepted" is not asked of this API.
CROSS_FIELD_RULES = [positive_data_acceptance]


@link_schema.parametrize()
@FUZZ
def test_the_link_api_under_fuzzing(case):
    case.call_and_validate(excluded_checks=CROSS_FIELD_RULES)


def test_both_services_still_work_after_the_fuzzing():
    """Runs after the fuzz tests above (pytest keeps a module's order)."""
    # the estimator still estimates: more telemetry moves its pose on
    before = _core.snapshots["r1"].pose.stamp
    _, messages = telemetry(200)
    for key, payload in messages[len(telemetry(120)[1]) :]:
        _core.process(key, payload)
    assert _core.snapshots["r1"].pose.stamp > before
    # the link still forwards: after a reset, a message crosses it
    client = TestClient(LINK)
    assert client.post("/reset").status_code == 200
    emulator = LINK_STATE.emulators["uplink"]
    emulator.set_profile(preset("perfect"))
    assert emulator.submit(_clock[0], b"still here", None)
