"""Routes between the two networks: their grammar, their settings, ``GET /routes`` and a
profile of a route's own, over a ``LinkState`` (no Zenoh session)."""

import pytest
from fastapi.testclient import TestClient

from pcsa_link.radio.profile import preset
from services.link.api import create_link_app
from services.link.routes import DEFAULT_ROUTES, Direction, Route, parse_route
from services.link.settings import LinkSettings
from services.link.state import LinkState

SIDES = {"ground_connect": ["tcp/127.0.0.1:9"], "robot_connect": ["tcp/127.0.0.1:10"]}


@pytest.mark.parametrize(
    ("spec", "route"),
    [
        ("uplink=0/r1/cmd_vel/**", Route(Direction.UPLINK, "0/r1/cmd_vel/**")),
        ("downlink:lte=a/*/b", Route(Direction.DOWNLINK, "a/*/b", profile="lte")),
        ("downlink:simulation=x/$*y", Route(Direction.DOWNLINK, "x/$*y", simulation=True)),
        ("uplink=@ros2_lv/0/**", Route(Direction.UPLINK, "@ros2_lv/0/**")),
    ],
)
def test_a_route_reads_and_writes_back_as_it_was_given(spec, route):
    assert parse_route(spec) == route
    assert route.spec == spec


def test_the_default_routes_are_our_stacks_keys_the_same_on_both_sides():
    routes = [parse_route(spec) for spec in DEFAULT_ROUTES]
    uplink = [r.key_expr for r in routes if r.direction == Direction.UPLINK]
    # commands and the operator's command keys up; and for the telemetry's advanced
    # publishers (zenoh.ext), a subscriber's queries for their history, never a command's
    assert uplink == ["pcsa/*/robot/cmd", "pcsa/*/robot/cmdkey"] + [
        f"pcsa/*/robot/{kind}/@adv/**" for kind in ("odom", "scan", "status", "key", "frame")
    ]
    downlink = [r.key_expr for r in routes if r.direction == Direction.DOWNLINK]
    assert "pcsa/*/robot/odom/@adv/**" in downlink and not any("cmd" in k for k in downlink)
    assert [r.key_expr for r in routes if r.simulation] == ["pcsa/*/truth/pose"]
    assert LinkSettings(**SIDES).route == list(DEFAULT_ROUTES)


def test_the_state_holds_the_configured_routes_and_their_own_profiles():
    assert len(LinkState.from_settings(LinkSettings(), lambda: 0.0).routes) == len(DEFAULT_ROUTES)
    settings = LinkSettings(**SIDES, route=["uplink=a/**", "downlink:lte=b/**"])
    state = LinkState.from_settings(settings, lambda: 0.0)
    assert [r.spec for r in state.routes] == ["uplink=a/**", "downlink:lte=b/**"]
    assert state.route_emulators[1].profile == preset("lte")  # its own from the start


def test_in_ros2_mode_the_link_also_carries_the_domain_s_topics_and_graph():
    from services.link.routes import ros2_routes

    settings = LinkSettings(**SIDES, protocol="ros2", ros_domain=4)
    state = LinkState.from_settings(settings, lambda: 0.0)
    specs = [r.spec for r in state.routes]
    assert specs[: len(DEFAULT_ROUTES)] == list(DEFAULT_ROUTES)
    added = [spec for spec in ros2_routes(4) if spec not in DEFAULT_ROUTES]
    assert specs[len(DEFAULT_ROUTES) :] == added  # each once (the truth's is in both)
    assert "uplink=4/*/cmd_vel/geometry_msgs::msg::dds_::Twist_/*" in specs
    assert "downlink=@ros2_lv/4/**" in specs
    assert LinkSettings(**SIDES, ros_domain=4).routes() == list(DEFAULT_ROUTES)  # ours alone


def test_a_route_meets_its_own_profile_else_its_directions():
    settings = LinkSettings(**SIDES, route=["uplink=a/**", "uplink=b/**"])
    state = LinkState.from_settings(settings, lambda: 0.0)
    client = TestClient(create_link_app(state, settings))
    assert state.route_emulator(0, "x", "") is state.emulators[Direction.UPLINK]
    lossy = {"loss": {"kind": "random", "probability": 1.0}}
    assert client.put("/routes/0/profile", json=lossy).status_code == 200
    assert state.route_emulator(0, "x", "").submit(0.0, b"m") == []  # all lost
    assert state.route_emulator(1, "x", "").submit(0.0, b"m")  # the other route untouched
    listed = client.get("/routes").json()
    assert [r["spec"] for r in listed] == ["uplink=a/**", "uplink=b/**"]
    assert listed[0]["profile"]["loss"]["probability"] == 1.0 and listed[1]["profile"] is None
    assert set(listed[0]["counts"]) >= {"samples", "delivered", "dropped", "queries", "tokens"}
    assert client.delete("/routes/0/profile").status_code == 200
    assert client.delete("/routes/0/profile").status_code == 404
    assert client.put("/routes/7/profile", json=lossy).status_code == 404
    client.put("/routes/1/profile", json=lossy)
    client.post("/reset")
    assert client.get("/routes").json()[1]["profile"] is None


def test_a_simulation_route_cannot_be_given_a_profile():
    settings = LinkSettings(**SIDES)
    state = LinkState.from_settings(settings, lambda: 0.0)
    client = TestClient(create_link_app(state, settings))
    truth = next(r["index"] for r in client.get("/routes").json() if r["simulation"])
    response = client.put(f"/routes/{truth}/profile", json={"down": True})
    assert response.status_code == 409 and "never impaired" in response.json()["detail"]


def test_a_token_guards_route_changes():
    settings = LinkSettings(**SIDES, token="s3cret")
    state = LinkState.from_settings(settings, lambda: 0.0)
    client = TestClient(create_link_app(state, settings))
    assert client.get("/routes").status_code == 200
    assert client.put("/routes/0/profile", json={"down": True}).status_code == 401


def test_a_sides_config_file_keeps_its_endpoints_unless_connect_is_given(tmp_path, monkeypatch):
    import json

    import services.link.settings as link_settings

    config = tmp_path / "robot.json5"
    config.write_text(
        json.dumps({"mode": "client", "connect": {"endpoints": ["tcp/10.0.0.9:7447"]}})
    )
    seen = {}

    def fake_open(make, field, endpoints, wait):
        seen[field] = (endpoints, json.loads(make().get_json("connect/endpoints")))

    monkeypatch.setattr(link_settings, "open_zenoh", fake_open)
    LinkSettings(robot_config=config).open_side("robot")
    assert seen["robot_connect"] == ([f"the endpoints of {config}"], ["tcp/10.0.0.9:7447"])
    LinkSettings(robot_config=config, robot_connect=["tcp/127.0.0.1:1"]).open_side("robot")
    assert seen["robot_connect"] == (["tcp/127.0.0.1:1"], ["tcp/127.0.0.1:1"])
