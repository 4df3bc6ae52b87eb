"""A bad configuration stops at start-up with one line that names the field."""

import json

import pytest

from services.common.cli import main

TWO = ["link", "--ground-connect", "tcp/127.0.0.1:9", "--robot-connect", "tcp/127.0.0.1:9"]


@pytest.mark.parametrize(
    ("argv", "env", "field", "reason"),
    [
        (["robot"], {"PCSA_ROBOT_TIME_SCALE": "nan"}, "time_scale", "finite number"),
        (["robot", "--time-scale", "inf"], {}, "time_scale", "finite number"),
        (["estimator"], {"PCSA_ESTIMATOR_STATE_DIR": "/proc/nowhere"}, "state_dir", "cannot write"),
        (["up", "--scenario", "narnia"], {}, "scenario", "bailey-webmap, paper-table4"),
        (["estimator", "--shard", "s9", "--insecure"], {}, "state_dir", "of its own"),
        (
            ["estimator", "--shard", "s9", "--state-dir", "/tmp", "--keys", "/tmp"],
            {},
            "keys",
            "no shard-s9.key in /tmp",
        ),
        (["link", "--downlink", "wifi-bad"], {}, "downlink", "perfect, wifi-good"),
        ([*TWO, "--route", "sideways=a/b"], {}, "route.0", "unknown direction 'sideways'"),
        ([*TWO, "--route", "uplink=a//b"], {}, "route.0", "empty chunks are forbidden"),
        ([*TWO, "--route", "uplink=a/#"], {}, "route.0", "forbidden characters"),
        ([*TWO, "--route", "uplink:wifi-bad=a"], {}, "route.0", "unknown link preset"),
        ([*TWO, "--route", "uplink"], {}, "route.0", "DIRECTION[:PROFILE]=KEYEXPR"),
        (["link", "--robot-config", "/nowhere.json5"], {}, "robot_config", "is not a file"),
        (["up", "--teleop", "none", "--exit-when-done"], {}, "exit_when_done", "never done"),
        (["up", "--link-port", "7448"], {}, "link_port", "port 7448 is robot_hub_port's"),
        (
            ["up", "--shards", "3", "--api-port", "65525"],
            {},
            "api_port (+11: estimator-2)",
            "port 65536 is past 65535",
        ),
        (
            ["up", "--shards", "2", "--api-port", "9000", "--link-port", "9011"],
            {},
            "api_port (+11: estimator-2)",
            "port 9011 is link_port's",
        ),
        (["record", "--protocol", "ros2", "--compression", "lz4"], {}, "compression", "rosbag2"),
        (["robot", "--protocol", "ros2", "--insecure"], {}, "clock_offset_bound", "no echo"),
        (
            ["robot", "--insecure"],
            {"PCSA_ROBOT_CLOCK_OFFSET_BOUND": "soon"},
            "clock_offset_bound",
            "valid number",
        ),
    ],
)
def test_a_bad_setting_exits_2_naming_the_field(argv, env, field, reason, monkeypatch, capsys):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"  {field}: " in err and reason in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("world", "message"),
    [
        ({"landmarks": [[0, 0]]}, "waypoints must be a list of [x, y] number pairs (missing)"),
        ([[0, 0], [1, 1]], "must hold a JSON object"),
        ({"landmarks": [[0, 0, 1]], "waypoints": [[1, 1]]}, "landmarks must be a list"),
        ({"landmarks": [[0, 0]], "waypoints": [1, 2]}, "waypoints must be a list"),
        ({"landmarks": [["a", 0]], "waypoints": [[1, 1]]}, "landmarks must be a list"),
    ],
)
def test_a_bad_map_file_is_one_clear_error(tmp_path, world, message, capsys):
    (tmp_path / "map.json").write_text(json.dumps(world))
    scenario = tmp_path / "mine.json"
    scenario.write_text(json.dumps({"name": "mine", "map": "map.json"}))
    with pytest.raises(SystemExit) as exit_info:
        main(["up", "--scenario", str(scenario)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "scenario" in err and "Traceback" not in err


def test_a_service_that_does_not_stop_within_the_grace_exits_regardless(tmp_path):
    """After SIGTERM a service has STOP_GRACE s to stop cleanly; then it exits anyway (a
    Zenoh session waiting for a hub that is gone must not outlive what stopped it)."""
    import signal
    import subprocess
    import sys
    import time

    from tests.integration.conftest import wait_for

    code = (
        "import time, services.common.shell as shell\n"
        "shell.STOP_GRACE = 0.5\n"
        "stop = shell.stop_event()\n"
        "print('ready', flush=True)\n"
        "stop.wait()\n"
        "time.sleep(60)  # a cleanup that hangs\n"
    )
    out, err = tmp_path / "out", tmp_path / "err"
    with out.open("w") as stdout, err.open("w") as stderr:
        process = subprocess.Popen([sys.executable, "-c", code], stdout=stdout, stderr=stderr)
        wait_for(lambda: "ready" in out.read_text(), 20.0, "the service up")
        started = time.monotonic()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 1
        assert time.monotonic() - started < 10
    assert "exiting now" in err.read_text()


def test_a_stop_signal_taken_by_a_native_thread_still_stops_the_service():
    """Zenoh's and Foxglove's native threads may receive the SIGTERM; an untimed wait in the
    main thread then never returns (Python runs the handler only in the main thread, once it
    is back in the interpreter). ``wait_for_stop`` waits in short slices: the service stops."""
    import subprocess
    import sys

    code = (
        "import signal, threading, time\n"
        "from services.common.shell import stop_event, wait_for_stop\n"
        "stop = stop_event()\n"
        "def other_thread():\n"
        "    time.sleep(0.3)\n"
        "    signal.pthread_kill(threading.get_ident(), signal.SIGTERM)  # to this thread\n"
        "threading.Thread(target=other_thread, daemon=True).start()\n"
        "wait_for_stop(stop)\n"
        "print('stopped', flush=True)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=20
    )
    assert result.returncode == 0 and "stopped" in result.stdout, result.stderr


def test_null_in_the_environment_leaves_an_optional_setting_unset(monkeypatch):
    """How the compose file leaves the clocks' bound unset unless PCSA_CLOCK_OFFSET_BOUND is
    given (ROS 2 mode needs it)."""
    from services.robot.settings import RobotSettings

    monkeypatch.setenv("PCSA_ROBOT_CLOCK_OFFSET_BOUND", "null")
    assert RobotSettings(insecure=True).clock_offset_bound is None
    monkeypatch.setenv("PCSA_ROBOT_CLOCK_OFFSET_BOUND", "0.1")
    assert RobotSettings(insecure=True).clock_offset_bound == 0.1
