import pytest
from fastapi.testclient import TestClient

from pcsa_link.radio.profile import LinkProfile
from services.link.api import create_link_app
from services.link.client import LinkControl, LinkControlError
from services.link.settings import LinkSettings
from services.link.state import LinkState


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock():
    return FakeClock()


def make(clock, **settings):
    config = LinkSettings(**settings)
    state = LinkState.from_settings(config, clock)
    return state, TestClient(create_link_app(state, config))


def test_defaults_are_perfect_links_and_health_is_ok(clock):
    _, client = make(clock)
    assert client.get("/healthz").json() == {"status": "ok", "workers": [], "restarts": {}}
    links = client.get("/links").json()
    assert set(links) == {"uplink", "downlink"}
    assert LinkProfile.model_validate(links["uplink"]) == LinkProfile()


def test_put_replaces_and_takes_effect_on_the_next_message(clock):
    state, client = make(clock)
    assert state.emulators["uplink"].submit(0.0, b"x")
    response = client.put("/links/uplink", json={"loss": {"kind": "random", "probability": 1.0}})
    assert response.status_code == 200
    assert state.emulators["uplink"].submit(0.1, b"x") == []
    assert state.emulators["downlink"].submit(0.1, b"x")  # the other direction is untouched


def test_a_bad_profile_gets_422_naming_the_field_and_changes_nothing(clock):
    state, client = make(clock)
    response = client.put("/links/downlink", json={"loss": {"kind": "random", "probability": 2}})
    assert response.status_code == 422
    assert any("probability" in map(str, error["loc"]) for error in response.json()["detail"])
    response = client.patch("/links/downlink", json={"delay": {"mean_ms": -5}})
    assert response.status_code == 422
    assert any("mean_ms" in map(str, error["loc"]) for error in response.json()["detail"])
    assert state.emulators["downlink"].profile == LinkProfile()


def test_patch_merges_nested_fields(clock):
    _, client = make(clock, uplink="lte")
    patched = client.patch("/links/uplink", json={"delay": {"jitter_ms": 1.0}, "duplicate": 0.1})
    assert patched.status_code == 200
    profile = LinkProfile.model_validate(patched.json())
    assert profile.delay.mean_ms == 50.0 and profile.delay.jitter_ms == 1.0
    assert profile.duplicate == 0.1 and profile.loss.kind == "random"


def test_unknown_direction_is_a_422(clock):
    _, client = make(clock)
    assert client.get("/links/sideways").status_code == 422


def test_with_a_token_state_changes_need_it_and_reads_do_not(clock):
    _, client = make(clock, token="s3cret")
    assert client.put("/links/uplink", json={}).status_code == 401
    assert client.post("/reset").status_code == 401
    assert client.get("/links").status_code == 200
    ok = client.put("/links/uplink", json={}, headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200


def test_an_outage_drops_messages_for_its_duration_and_can_end_early(clock):
    state, client = make(clock)
    window = client.post("/links/uplink/outage", json={"seconds": 2.0}).json()
    assert window == {"start": 0.0, "end": 2.0}
    uplink = state.emulators["uplink"]
    assert uplink.submit(1.0, b"cmd") == []
    assert uplink.submit(2.5, b"cmd")
    client.post("/links/uplink/outage", json={"seconds": 10.0})
    clock.t += 3.0
    assert client.delete("/links/uplink/outage").json() == {"ended": 1}
    assert uplink.submit(3.5, b"cmd")
    assert client.post("/links/uplink/outage", json={"seconds": 0}).status_code == 422


def test_stats_count_what_happened_and_reset_clears_them(clock):
    state, client = make(clock, downlink="perfect")
    client.put("/links/downlink", json={"loss": {"kind": "random", "probability": 1.0}})
    for i in range(5):
        state.emulators["downlink"].submit(0.01 * i, b"odom")
    stats = client.get("/links/downlink/stats").json()
    assert stats["sent"] == 5 and stats["dropped"]["loss"] == 5 and stats["delivered"] == 0
    client.post("/reset")
    stats = client.get("/links/downlink/stats").json()
    assert stats["sent"] == 0
    assert state.emulators["downlink"].profile == LinkProfile()


def test_the_client_drives_the_api(clock):
    state, client = make(clock, token="t")
    link = LinkControl(client=client, token="t")
    link.set(uplink="satellite", downlink={"duplicate": 0.5})
    assert link.get("uplink").delay.mean_ms == 280.0
    assert link.profiles()["downlink"].duplicate == 0.5
    assert link.patch("uplink", delay={"mean_ms": 10.0}).delay.mean_ms == 10.0
    with link.outage(seconds=5.0):
        assert state.emulators["uplink"].submit(1.0, b"cmd") == []
    assert state.emulators["uplink"].submit(1.0, b"cmd")  # ended when the block exited
    assert link.stats("uplink")["dropped"]["outage"] == 1
    with pytest.raises(LinkControlError) as error:
        link.set(uplink={"loss": {"kind": "warp"}})
    assert error.value.status == 422
    link.reset()
    assert link.get("uplink") == LinkProfile()


def test_an_unknown_preset_in_the_settings_stops_at_start(clock):
    with pytest.raises(ValueError, match="unknown link preset 'tin-can'"):
        make(clock, uplink="tin-can")


def test_a_message_kind_can_have_its_own_profile_and_stats(clock):
    state, client = make(clock)
    client.put(
        "/links/downlink",
        json={"kinds": {"scan": {"loss": {"kind": "random", "probability": 1.0}}}},
    )
    with state.lock:
        scans = state.emulator_for("downlink", "scan")
        odometry = state.emulator_for("downlink", "odom")
    assert scans is not odometry and odometry is state.emulators["downlink"]
    assert scans.submit(0.0, b"scan") == [] and odometry.submit(0.0, b"odom")
    stats = client.get("/links/downlink/stats").json()
    assert stats["sent"] == 1 and stats["kinds"]["scan"]["dropped"]["loss"] == 1
    nested = {"kinds": {"scan": {"kinds": {"scan": {}}}}}
    assert client.put("/links/downlink", json=nested).status_code == 422


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"delay": {"mean_ms": 1e13}}, "mean_ms"),
        ({"delay": {"jitter_ms": 1e9}}, "jitter_ms"),
        ({"rate": {"bits_per_second": 5e-324}}, "bits_per_second"),
        ({"slot": {"min_ms": 1e-9, "max_ms": 1e-9, "packets": 1}}, "min_ms"),
        ({"seed": -1}, "seed"),
        ({"seed": 2**64}, "seed"),
        ({"radio": {"tx_power_dbm": 1e308}}, "tx_power_dbm"),
        ({"kinds": {"no such kind!": {}}}, "kinds"),
    ],
)
def test_a_value_that_could_stop_the_link_is_a_422_naming_it(clock, body, field):
    """Each of these once stopped the delivery thread, spun the link or answered 500."""
    state, client = make(clock)
    for method in (client.put, client.patch):
        response = method("/links/uplink", json=body)
        assert response.status_code == 422, response.text
        assert field in response.text
    assert state.emulators["uplink"].profile == LinkProfile()  # nothing half-applied
    assert state.emulators["uplink"].submit(0.0, b"cmd")  # and it still forwards


@pytest.mark.parametrize(
    "text", ['{"delay": {"mean_ms": Infinity}}', '{"delay": {"mean_ms": NaN}}']
)
def test_non_finite_numbers_are_refused(clock, text):
    _, client = make(clock)
    response = client.put(
        "/links/uplink", content=text, headers={"content-type": "application/json"}
    )
    assert response.status_code == 422


def test_a_refused_token_says_how_to_authenticate(clock):
    _, client = make(clock, token="s3cret")
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Bearer s3cre"}):
        response = client.post("/reset", headers=headers)
        assert response.status_code == 401
        assert response.headers["www-authenticate"].startswith("Bearer")


def test_reset_starts_a_new_generation_of_deliveries(clock):
    state, client = make(clock)
    before = state.generation
    client.post("/reset")
    assert state.generation == before + 1


@pytest.mark.parametrize(
    ("body", "status"),
    [
        (b'{"delay": ' * 100_000 + b"1" + b"}" * 100_000, 400),  # nested past any parser
        (b'{"seed": 1e400}', 422),  # overflows to inf
        (b'{"delay": {"mean_ms": -Infinity}}', 422),
    ],
)
def test_hostile_bodies_get_a_4xx_and_the_link_lives_on(clock, body, status):
    state, client = make(clock)
    response = client.put(
        "/links/uplink", content=body, headers={"content-type": "application/json"}
    )
    assert response.status_code == status, response.text[:200]
    assert client.get("/healthz").json() == {"status": "ok", "workers": [], "restarts": {}}
    assert state.emulators["uplink"].submit(0.0, b"cmd")


def test_outages_posted_again_and_again_stay_bounded(clock):
    """Each POST adds a window; ended ones are dropped, so the profile stays valid."""
    state, client = make(clock)
    for _ in range(1_100):
        assert client.post("/links/uplink/outage", json={"seconds": 1.0}).status_code == 200
        clock.t += 2.0  # each window is over before the next is asked for
    assert len(state.emulators["uplink"].profile.outages) == 1
    assert client.put("/links/uplink", json=client.get("/links/uplink").json()).status_code == 200
    for _ in range(1_000):  # overlapping windows still in force count against the bound
        client.post("/links/uplink/outage", json={"seconds": 60.0})
    refused = client.post("/links/uplink/outage", json={"seconds": 60.0})
    assert refused.status_code == 422 and "outages" in refused.text


def test_the_token_comes_from_the_environment_or_a_file_never_the_command_line(
    clock, tmp_path, monkeypatch
):
    import pydantic
    import pytest

    from services.common.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser(["link"]).parse_args(["link", "--token", "s3cret"])
    secret = tmp_path / "token"
    secret.write_text("from-a-file\n")
    args = build_parser(["link"]).parse_args(["link", "--token-file", str(secret)])
    settings = LinkSettings(token_file=args.token_file)
    assert settings.token is not None and settings.token.get_secret_value() == "from-a-file"
    assert "from-a-file" not in repr(settings) and "from-a-file" not in str(settings.model_dump())
    _, client = make(clock, token_file=secret)
    assert client.post("/reset").status_code == 401
    assert client.post("/reset", headers={"Authorization": "Bearer from-a-file"}).status_code == 200
    monkeypatch.setenv("PCSA_LINK_TOKEN", "from-env")
    assert LinkSettings().token.get_secret_value() == "from-env"
    (tmp_path / "empty").write_text("  \n")
    with pytest.raises(pydantic.ValidationError, match=r"token_file .* is empty"):
        LinkSettings(token_file=tmp_path / "empty")
    with pytest.raises(pydantic.ValidationError, match=r"token_file .*No such file"):
        LinkSettings(token_file=tmp_path / "missing")


def test_the_link_stats_message_has_no_nan_before_any_delivery():
    import json
    import time

    from services.link.settings import LinkSettings
    from services.link.state import LinkState
    from services.link.stats import _stats_message

    state = LinkState.from_settings(LinkSettings(), time.monotonic)
    for direction, emulator in state.emulators.items():
        payload = _stats_message(direction, emulator.stats.to_dict(0))
        body = json.loads(payload)  # strict JSON: a NaN would not parse as a message
        assert body["direction"] == direction and body["latency_ms"]["p50"] is None


def _fate(state, robot, direction="uplink", kind="cmd", t=0.0):
    """Delivered? One message of ``robot`` through the emulator it meets."""
    with state.lock:
        return bool(state.emulator_for(direction, kind, robot).submit(t, b"x"))


def test_a_robots_own_profile_affects_that_robot_only(clock):
    state, client = make(clock)
    cut = {"loss": {"kind": "random", "probability": 1.0}}
    assert client.put("/robots/r2/links/uplink", json=cut).status_code == 200
    assert not _fate(state, "r2") and _fate(state, "r1") and _fate(state, "r3")
    assert _fate(state, "r2", "downlink")  # its other direction still shares the fleet's
    assert client.get("/robots/r2/links/uplink").json()["loss"]["probability"] == 1.0
    assert client.get("/robots/r1/links/uplink").json() == client.get("/links/uplink").json()
    assert set(client.get("/robots").json()) == {"r2"}
    # the robot's own counts; a robot sharing the fleet's emulator has none of its own
    assert client.get("/robots/r2/links/uplink/stats").json()["dropped"]["loss"] == 1
    missing = client.get("/robots/r1/links/uplink/stats")
    assert missing.status_code == 404 and "GET /links/uplink/stats" in missing.json()["detail"]
    # back on the shared profile
    assert client.delete("/robots/r2/links/uplink").status_code == 200
    assert _fate(state, "r2") and client.get("/robots").json() == {}
    assert client.delete("/robots/r2/links/uplink").status_code == 404


def test_a_robots_outage_and_patch_start_from_the_shared_profile(clock):
    _, client = make(clock, uplink="lte")
    shared = client.get("/links/uplink").json()
    window = client.post("/robots/r5/links/uplink/outage", json={"seconds": 2.0}).json()
    assert window["end"] - window["start"] == 2.0
    assert client.get("/robots/r5/links/uplink/outage").json()["active"] is True
    assert client.get("/links/uplink/outage").json()["active"] is False
    own = client.get("/robots/r5/links/uplink").json()
    assert own["delay"] == shared["delay"] and len(own["outages"]) == 1
    assert client.delete("/robots/r5/links/uplink/outage").json() == {"ended": 1}
    patched = client.patch("/robots/r7/links/downlink", json={"duplicate": 0.5}).json()
    assert patched["duplicate"] == 0.5
    assert client.get("/links/downlink").json()["duplicate"] != 0.5  # the fleet's unchanged
    client.post("/reset")
    assert client.get("/robots").json() == {}


def test_robot_paths_refuse_bad_ids_and_directions(clock):
    _, client = make(clock)
    assert client.get("/robots/r%20x/links/uplink").status_code == 422
    assert client.get("/robots/r1/links/sideways").status_code == 422


def test_link_control_client_speaks_the_robot_paths(clock):
    state, client = make(clock)
    control = LinkControl.__new__(LinkControl)
    control._client = client
    control.set(uplink={"loss": {"kind": "random", "probability": 1.0}}, robot="r3")
    assert control.get("uplink", robot="r3").loss.probability == 1.0
    assert set(control.robots()) == {"r3"}
    with control.outage(1.0, "downlink", robot="r3"):
        assert control.get("downlink", robot="r3").outages
    control.share("uplink", "r3")
    assert _fate(state, "r3")


def test_robot_profiles_are_bounded_and_say_so(clock, monkeypatch):
    import services.link.api as link_api

    monkeypatch.setattr(link_api, "MAX_ROBOT_PROFILES", 3)
    _, client = make(clock)
    for robot in ("a", "b", "c"):
        assert (
            client.patch(f"/robots/{robot}/links/uplink", json={"duplicate": 0.1}).status_code
            == 200
        )
    refused = client.post("/robots/d/links/uplink/outage", json={"seconds": 1.0})
    assert refused.status_code == 409 and "DELETE one" in refused.json()["detail"]
    assert client.put("/robots/a/links/uplink", json={}).status_code == 200  # its own: fine
    assert client.delete("/robots/a/links/uplink").status_code == 200
    assert client.put("/robots/d/links/uplink", json={}).status_code == 200  # room again
