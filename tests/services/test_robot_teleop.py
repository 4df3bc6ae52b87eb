import math
import subprocess
import sys

import numpy as np
import pytest

from pcsa_link.io import load_scenario
from pcsa_link.world.robot import SimulatedRobot
from protocols.codec import decode, encode
from protocols.messages import GroundTruth, LandmarkScan, MotionCommand, Odometry, RobotStatus
from services.bringup.commands import service_commands
from services.bringup.settings import UpSettings
from services.common.cli import main
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.teleop.main import Autopilot, KeyboardDriver, ScriptedDriver, load_script


def command(seq, now, **kw):
    return encode(
        MotionCommand(robot_id="r1", session=1, seq=seq, stamp=now, speed=3.0, steer=0.0, **kw)
    )


def test_robot_node_publishes_each_kind_and_obeys_commands():
    node = RobotNode(
        RobotSettings(scenario="yard-loop", insecure=True, clock_offset_bound=0.0), session_id=5
    )
    now = 1000.0
    published = []
    for k in range(16):
        node.on_command(command(k, now), now)
        published += node.step(now)
        now += node.period
    keys = [key for key, _ in published]
    assert keys.count("pcsa/r1/robot/odom") == 16
    assert keys.count("pcsa/r1/robot/scan") == 2
    assert keys.count("pcsa/r1/truth/pose") == 16
    truth = decode(published[-1][1], GroundTruth)
    assert truth.speed == pytest.approx(3.0) and truth.x > 0.5 and truth.cmd_seq == 15
    odom = [decode(p, Odometry) for k, p in published if k.endswith("odom")]
    assert [o.seq for o in odom] == list(range(16))
    scan = decode(next(p for k, p in published if k.endswith("scan")), LandmarkScan)
    assert all(o.landmark_id is not None for o in scan.observations)
    status = decode(node.status(now), RobotStatus)
    assert status.state == "driving" and status.commands_applied == 16


def test_robot_node_counts_malformed_and_foreign_commands():
    node = RobotNode(
        RobotSettings(scenario="yard-loop", insecure=True, clock_offset_bound=0.0), session_id=5
    )
    assert node.on_command(b"garbage", 0.0) is None
    other = MotionCommand(robot_id="r2", session=1, seq=0, stamp=0.0, speed=1.0, steer=0.0)
    assert node.on_command(encode(other), 0.0) is None
    assert node.malformed.counts == {"cmd": 2}
    assert decode(node.status(0.0), RobotStatus).malformed == 2


def test_a_re_arm_outside_the_commands_is_refused_from_the_future_or_the_past():
    from pcsa_link.world.robot import SafetyState, Verdict

    node = RobotNode(
        RobotSettings(scenario="yard-loop", insecure=True, clock_offset_bound=0.1), session_id=5
    )
    now = 1000.0
    node.on_command(command(0, now, estop=True), now)
    assert node.gate.state is SafetyState.ESTOP
    assert node.release(now, session=7, stamp=now + 1e9) is Verdict.IMPLAUSIBLE
    assert node.release(now, session=8, stamp=now - 5.0) is Verdict.STALE
    assert node.gate.state is SafetyState.ESTOP  # neither released the latch
    assert node.release(now + 0.01, session=9, stamp=now) is Verdict.APPLIED
    assert node.gate.state is SafetyState.HOLDING


def test_robot_brakes_after_the_timeout_on_the_wall_clock():
    node = RobotNode(
        RobotSettings(scenario="yard-loop", time_scale=4.0, insecure=True, clock_offset_bound=0.0),
        session_id=5,
    )
    node.on_command(command(0, 0.0), 0.0)
    now = 0.0
    for _ in range(40):
        node.step(now)
        now += node.period
    assert node.robot.speed > 2.9
    while now < 0.5:
        node.step(now)
        now += node.period
    node.step(0.501)
    node.step(0.51)
    assert node.robot.speed == 0.0


def test_autopilot_drives_the_course_to_done():
    scenario = load_scenario("yard-loop")
    pilot = Autopilot(scenario)
    assert pilot.command(0.0, 0.025).speed == 0.0  # no pose yet: hold still
    robot = SimulatedRobot(scenario, np.random.default_rng(0))
    for _ in range(4000):
        pilot.set_pose(*robot.pose)
        drive = pilot.command(0.0, 0.025)
        robot.step((drive.speed, drive.steer), 0.025, 60.0)
        if pilot.done:
            break
    assert pilot.done and math.hypot(*robot.pose[:2]) < 3.0
    assert pilot.command(0.0, 0.025).speed == 0.0


def test_script_rows_are_in_force_until_the_next(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("time,speed,steer_deg,estop\n0,1.0,0,0\n2.5,2.0,10,0\n5,0,0,1\n")
    driver = ScriptedDriver(load_script(path))
    assert driver.command(1.0, 0.025).speed == 1.0
    drive = driver.command(3.0, 0.025)
    assert drive.speed == 2.0 and drive.steer == pytest.approx(math.radians(10))
    assert not driver.done
    assert driver.command(6.0, 0.025).estop and driver.done


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("speed,steer_deg\n1,2\n", "header lacks time"),
        ("time,speed,steer_deg\n0,x,1\n", "line 2"),
        ("time,speed,steer_deg\n", "no rows"),
        ("time,speed,steer_deg\n-1,0,0\n", "line 2"),
    ],
)
def test_bad_scripts_name_the_problem(tmp_path, text, message):
    path = tmp_path / "s.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_script(path)


def test_keyboard_keys_set_a_held_command():
    keys = KeyboardDriver(max_speed=6.0, max_steer=0.5)
    for key in "www":
        keys.on_key(key)
    keys.on_key("a")
    drive = keys.command(0.0, 0.025)
    assert drive.speed == 1.5 and drive.steer == pytest.approx(math.radians(5))
    keys.on_key("e")
    assert keys.command(0.0, 0.025).estop
    keys.on_key("r")
    first, second = keys.command(0.0, 0.025), keys.command(0.0, 0.025)
    assert first.rearm and not first.estop and not second.rearm
    keys.on_key("q")
    assert keys.done


def test_up_starts_every_service_with_the_same_options():
    commands = dict(service_commands(UpSettings(time_scale=3.0, api_port=9000, loops=1)))
    hubs = ["hub", "robot-hub", "link"]
    assert list(commands) == [*hubs, "estimator", "foxglove", "robot", "teleop"]
    with_recorder = dict(service_commands(UpSettings(record="rec", foxglove_port=0)))
    assert list(with_recorder) == [*hubs, "estimator", "recorder", "robot", "teleop"]
    # two networks: the robot joins the robot hub alone, the rest the ground hub, the link both
    ground, robot = "tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"
    assert commands["robot-hub"][commands["robot-hub"].index("--listen") + 1] == robot
    assert commands["robot"][commands["robot"].index("--zenoh-connect") + 1] == robot
    for name in ("estimator", "foxglove", "teleop"):
        assert commands[name][commands[name].index("--zenoh-connect") + 1] == ground
    link = commands["link"]
    assert link[link.index("--ground-connect") + 1] == ground
    assert link[link.index("--robot-connect") + 1] == robot
    # the live map's controls: the estimator knows the link API, which lets the page call it
    assert "http://127.0.0.1:8001" in commands["estimator"]
    assert "http://127.0.0.1:9000" in commands["link"] and "--cors-origins" in commands["link"]
    assert "--estimator-url" in with_recorder["recorder"]
    assert "9000" in commands["estimator"] and "pcsa-fastslam2" in commands["estimator"]
    for name in ("robot", "teleop"):
        assert commands[name][commands[name].index("--time-scale") + 1] == "3.0"
    assert "--auto-rearm" in commands["teleop"] and "--loops" in commands["teleop"]


@pytest.mark.parametrize("service", ["robot", "teleop", "estimator", "link", "hub", "up"])
def test_every_service_has_a_help_that_lists_its_settings(service, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([service, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "settings" in out and "PCSA_" in out


def test_a_bad_setting_stops_at_start_up_with_the_field_named(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["robot", "--time-scale", "-2"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "time_scale" in err and "greater than 0" in err


def test_settings_come_from_a_toml_file_below_the_environment(tmp_path, monkeypatch):
    config = tmp_path / "pcsa.toml"
    config.write_text('[robot]\ntime_scale = 2.5\nrobot_id = "from-file"\n')
    monkeypatch.setenv("PCSA_CONFIG", str(config))
    monkeypatch.setenv("PCSA_ROBOT_ROBOT_ID", "from-env")
    settings = RobotSettings(insecure=True)
    assert settings.time_scale == 2.5 and settings.robot_id == "from-env"
    assert RobotSettings(robot_id="from-cli", insecure=True).robot_id == "from-cli"
    config.write_text("[robot]\nbrake_decel = -1\n")
    with pytest.raises(ValueError, match="brake_decel"):
        RobotSettings(insecure=True)
    monkeypatch.setenv("PCSA_CONFIG", str(tmp_path / "missing.toml"))
    with pytest.raises(ValueError, match="not a file"):
        RobotSettings(insecure=True)


def test_up_refuses_a_bad_preset_before_starting_anything():
    result = subprocess.run(
        [sys.executable, "-m", "services.common.cli", "up", "--uplink", "nonsense"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "unknown link preset 'nonsense'" in result.stderr


def test_the_teleop_node_ticks_commands_progress_and_auto_rearm_without_zenoh():
    from protocols.codec import decode, encode
    from protocols.messages import GroundTruth, MotionCommand, RobotState, RobotStatus
    from protocols.messages import TeleopStatus as Progress
    from services.teleop.node import TeleopNode
    from services.teleop.settings import TeleopSettings

    settings = TeleopSettings(scenario="yard-loop", auto_rearm=True, status_rate=5.0, insecure=True)
    scenario = load_scenario("yard-loop")
    node = TeleopNode(settings, Autopilot(scenario), session_id=7, start=100.0)
    first = dict(node.tick(100.0, 1.7e9))
    command = decode(first["pcsa/r1/robot/cmd"], MotionCommand)
    assert (command.seq, command.session, command.speed, command.rearm) == (0, 7, 0.0, False)
    assert decode(first["pcsa/r1/teleop/status"], Progress).commands_sent == 1
    start = scenario.start
    truth = GroundTruth(robot_id="r1", session=1, seq=0, stamp=0.0, wall_time=1.7e9,
                        x=float(start[0]), y=float(start[1]), heading=float(start[2]),
                        speed=0.0, steer=0.0)  # fmt: skip
    node.on_pose(encode(truth))
    second = dict(node.tick(100.05, 1.7e9 + 0.05))
    assert "pcsa/r1/teleop/status" not in second  # 5 Hz: not due 50 ms later
    command = decode(second["pcsa/r1/robot/cmd"], MotionCommand)
    assert command.seq == 1 and command.speed == scenario.speed  # the pose came: it drives
    node.on_status(b"not json", 1.7e9 + 0.1)
    lost = RobotStatus(robot_id="r1", session=1, seq=0, stamp=1.0, wall_time=1.7e9,
                       state=RobotState.COMMS_LOST, link_quality=0.0)  # fmt: skip
    node.on_status(encode(lost), 1.7e9 + 0.1)
    third = dict(node.tick(100.3, 1.7e9 + 0.3))
    assert decode(third["pcsa/r1/robot/cmd"], MotionCommand).rearm  # --auto-rearm
    progress = decode(third["pcsa/r1/teleop/status"], Progress)
    assert progress.robot_state is RobotState.COMMS_LOST and progress.commands_sent == 3
    assert node.malformed.counts == {"status": 1} and node.statuses_received == 1


@pytest.mark.parametrize(
    "options",
    [
        {"time_scale": 3.0, "api_port": 9000, "loops": 1},
        {"robots": 8, "shards": 2, "fronts": 2, "record": "rec", "exit_when_done": True},
        {"auto_rearm": False, "algorithm": "ekf-slam", "uplink": "wifi-edge", "secure": True},
    ],
    ids=["one robot", "a sharded fleet, recorded", "secure"],
)
def test_up_gives_each_child_exactly_the_settings_it_built(options, tmp_path, monkeypatch):
    """Each child's arguments, parsed by that child's own parser, give back the settings
    object up built for it, field by field: an option renamed in a child fails here."""
    from services.bringup.commands import children
    from services.common.cli import build_parser, settings_arguments, settings_from_args

    monkeypatch.chdir(tmp_path)  # the recorder's output and the state directory land here
    (tmp_path / "keys" / "tls").mkdir(parents=True)
    secure = options.pop("secure", False)
    settings = UpSettings(**options, **({"keys": tmp_path / "keys"} if secure else {}))
    made = children(settings, state_dir=tmp_path / "state")
    assert {name for name, _, _ in made} >= {
        "hub",
        "link",
        "estimator" if settings.shards == 1 else "api",
        "robot",
        "teleop",
    }
    for name, command, child in made:
        argv = [command, *settings_arguments(child)]
        parsed = settings_from_args(type(child), build_parser(argv).parse_args(argv))
        for field in child.model_fields_set:
            assert getattr(parsed, field) == getattr(child, field), (name, field)
    teleop = next(child for name, _, child in made if name == "teleop")
    assert teleop.auto_rearm is settings.auto_rearm and teleop.insecure is not secure


def test_a_field_up_names_that_its_child_lacks_is_an_error():
    from services.common.cli import child_settings
    from services.robot.settings import RobotSettings

    with pytest.raises(ValueError, match="RobotSettings has no field time_scal"):
        child_settings(RobotSettings, time_scal=2.0)
    with pytest.raises(ValueError, match="less than or equal to 100"):
        child_settings(RobotSettings, time_scale=1e6)


def test_up_accepts_exactly_what_its_children_accept():
    from pydantic import ValidationError

    from services.estimator.settings import EstimatorSettings
    from services.robot.settings import RobotSettings
    from services.teleop.settings import TeleopSettings

    pairs = [
        ("robots", RobotSettings, "robots"),
        ("robots", TeleopSettings, "robots"),
        ("particles", EstimatorSettings, "particles"),
        ("time_scale", RobotSettings, "time_scale"),
        ("time_scale", TeleopSettings, "time_scale"),
        ("loops", TeleopSettings, "loops"),
        ("api_port", EstimatorSettings, "port"),
    ]
    for up_field, child, field in pairs:
        assert UpSettings.model_fields[up_field].metadata == child.model_fields[field].metadata
    top = RobotSettings.model_fields["robots"].metadata[-1].le
    assert UpSettings(robots=top).robots == top
    with pytest.raises(ValidationError, match="robots"):
        UpSettings(robots=top + 1)
