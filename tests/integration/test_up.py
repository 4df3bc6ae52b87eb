"""``pcsa-link up`` itself: one command, the whole stack, a clean stop."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx2
import pytest

from pcsa_link.io import read_recording
from services.common.processes import free_api_port, stop_processes
from tests.integration.conftest import free_port, wait_for

pytestmark = pytest.mark.integration


def up_command(ports, *args):
    return [
        sys.executable,
        "-m",
        "services.common.cli",
        "up",
        "--scenario",
        "yard-loop",
        *[str(v) for pair in ports.items() for v in pair],
        *args,
    ]


def up(*args):
    ports = {
        "--hub-port": free_port(),
        "--robot-hub-port": free_port(),
        "--api-port": free_api_port(),  # its shards listen on the ports just above
        "--link-port": free_port(),
        "--foxglove-port": free_port(),
    }
    log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed by the caller)
    process = subprocess.Popen(
        up_command(ports, *args), stdout=log, stderr=subprocess.STDOUT, text=True
    )
    return process, log, ports


def output(log):
    log.seek(0)
    return log.read()


def stop_up(process, log, sig=signal.SIGINT):
    """Stop an ``up`` started by ``up()`` (``sig``, then SIGKILL after 60 s, reaped either
    way); its whole log, the log file closed."""
    try:
        stop_processes([process], 60.0, sig)
    finally:
        text = output(log)
        log.close()
    return text


def answers(process, log, url):
    """A condition for ``wait_for``: ``url`` answers 200, while ``up`` still runs."""

    def check():
        assert process.poll() is None, output(log)
        try:
            return httpx2.get(url, timeout=0.5).status_code == 200
        except httpx2.HTTPError:
            return False

    return check


def test_up_drives_the_course_records_it_and_stops_when_done(tmp_path):
    # at 2×: at 4× on a slow, loaded machine the robot's control loop fell behind and the
    # autopilot did not finish the course in 120 s (a fresh-clone run here)
    process, log, ports = up("--time-scale", "2", "--exit-when-done", "--record", str(tmp_path))
    try:
        try:
            code = process.wait(timeout=300)  # a 25 s course, and start-up
        except subprocess.TimeoutExpired:
            raise AssertionError(f"up still running after 300 s:\n{output(log)[-4000:]}") from None
    finally:
        text = stop_up(process, log)
    assert code == 0, text
    assert f"curl http://127.0.0.1:{ports['--api-port']}/robots/r1/pose" in text
    for name in ("hub", "robot-hub", "link", "estimator", "recorder", "robot", "teleop"):
        assert f"\n{name:<11} | " in text, name
    assert "course done" in text and "the course is done: stopping the stack" in text
    # a newcomer's first screen: no ERROR that is not one (up's own readiness probes included)
    errors = [line for line in text.splitlines() if " ERROR " in line]
    assert errors == [], errors
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    try:
        topics = {m.topic for m in read_recording(files[0])}
    except Exception as error:
        raise AssertionError(f"{error}\n{text[-4000:]}") from None
    assert {"pcsa/r1/robot/odom", "pcsa/r1/truth/pose", "pcsa/r1/estimate/pose"} <= topics
    replay = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.common.cli",
            "replay",
            str(files[0]),
            "--no-progress",
            "--json",
            str(tmp_path / "replay.json"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert replay.returncode == 0, replay.stderr
    summary = json.loads((tmp_path / "replay.json").read_text())["robots"]["r1"]
    assert summary["live_reproduced"] == summary["live_estimates"] > 0
    assert "reproduced exactly (the live run's settings)" in replay.stdout


def test_ctrl_c_stops_every_service_cleanly():
    process, log, ports = up("--time-scale", "2")
    api = f"http://127.0.0.1:{ports['--api-port']}"
    try:
        wait_for(answers(process, log, f"{api}/readyz"), 60.0, "the stack to be ready")
        first = httpx2.get(f"{api}/robots/r1/pose").json()
        wait_for(
            lambda: httpx2.get(f"{api}/robots/r1/pose").json()["stamp"] > first["stamp"] + 1.0,
            10.0,
            "the estimate to move on",
        )
    finally:
        text = stop_up(process, log, signal.SIGINT)
    assert process.returncode == 0, text
    for name in ("teleop", "robot", "estimator", "link", "hub", "robot-hub"):
        assert any(
            line.startswith(f"{name:<11} | ") and "stopped" in line for line in text.splitlines()
        ), (name, text[-2000:])
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            httpx2.get(f"{api}/healthz", timeout=0.2)
        except httpx2.HTTPError:
            break  # the port is closed: the estimator is gone
        time.sleep(0.1)
    else:
        raise AssertionError("the estimator still answers after up stopped")


@pytest.mark.parametrize(
    "option", ["--hub-port", "--robot-hub-port", "--api-port", "--link-port", "--foxglove-port"]
)
def test_up_refuses_a_port_someone_else_listens_on_before_starting_anything(option):
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        taken = squatter.getsockname()[1]
        ports = {
            "--hub-port": free_port(),
            "--robot-hub-port": free_port(),
            "--api-port": free_port(),
            "--link-port": free_port(),
            "--foxglove-port": free_port(),
        }
        ports[option] = taken
        result = subprocess.run(up_command(ports), capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    text = result.stdout + result.stderr
    assert f"port {taken} on 127.0.0.1" in text and option in text
    assert "Traceback" not in text
    assert "hub         |" not in text  # no service was started


def children_of(pid):
    """Pids whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone while we looked
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited: only its parent has not reaped it yet


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal: Linux")
def test_no_service_outlives_up_killed_with_sigkill():
    process, log, ports = up("--time-scale", "2")
    api = f"http://127.0.0.1:{ports['--api-port']}"
    try:
        wait_for(answers(process, log, f"{api}/healthz"), 60.0, "the estimator to answer")
        # hub, robot-hub, link, estimator, foxglove, robot, teleop
        wait_for(lambda: len(children_of(process.pid)) == 7, 30.0, "all seven services")
        services = children_of(process.pid)
        run_dir = _run_dir(services)
        process.kill()  # SIGKILL: up gets no chance to stop anything, its run directory included
        process.wait(timeout=10)
        try:  # each has its SIGTERM at once; 30 s covers a slow stop on a loaded machine
            wait_for(lambda: not any(alive(pid) for pid in services), 30.0, "every service to exit")
        except TimeoutError:
            survivors = [Path(f"/proc/{p}/cmdline").read_bytes() for p in services if alive(p)]
            raise AssertionError(f"still running after up was killed: {survivors}") from None
        for hub in ("--hub-port", "--robot-hub-port"):  # nothing listens on a hub's port now
            with socket.socket() as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a server would
                probe.bind(("127.0.0.1", ports[hub]))
        assert run_dir.is_dir()  # with the run's private keys: removed here, as up could not
        shutil.rmtree(run_dir)
    finally:
        stop_up(process, log)  # reaped here, not left to a later test's garbage collector


def _run_dir(pids):
    """``up``'s private run directory, from its services' command lines (``DIR/keys/…``)."""
    args = [a for p in pids for a in Path(f"/proc/{p}/cmdline").read_bytes().decode().split("\0")]
    path = Path(next(a for a in args if "/pcsa-link-up-" in a))
    while not path.name.startswith("pcsa-link-up-"):
        path = path.parent
    return path


def _child_pid(parent, service):
    """The pid of ``up``'s child running ``pcsa-link <service>``, from /proc."""
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            lines = status.read_text().splitlines()
            ppid = int(next(x for x in lines if x.startswith("PPid:")).split()[1])
            cmdline = (status.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, StopIteration, ValueError):
            continue
        if ppid == parent and b"services.common.cli" in cmdline and service.encode() in cmdline:
            return int(status.parent.name)
    return None


def test_a_killed_estimator_is_restarted_from_its_checkpoint_and_the_robot_drives_on():
    process, log, ports = up("--time-scale", "2")
    api = f"http://127.0.0.1:{ports['--api-port']}"
    try:
        wait_for(answers(process, log, f"{api}/readyz"), 60.0, "the stack to be ready")
        wait_for(
            lambda: httpx2.get(f"{api}/robots/r1/pose").json()["stamp"] > 4.0,
            20.0,
            "a few seconds of estimates (and a checkpoint)",
        )
        estimator = _child_pid(process.pid, "estimator")
        assert estimator is not None
        before = httpx2.get(f"{api}/robots/r1/pose").json()["stamp"]
        os.kill(estimator, signal.SIGKILL)
        wait_for(
            lambda: "estimator exited with -9: restarting it" in output(log), 10.0, "up to notice"
        )
        wait_for(answers(process, log, f"{api}/readyz"), 60.0, "the restarted estimator")
        stats = httpx2.get(f"{api}/robots/r1/stats").json()
        assert stats["restored"], stats  # resumed from the checkpoint, not from the start
        assert httpx2.get(f"{api}/robots/r1/pose").json()["stamp"] >= before
        assert _child_pid(process.pid, "estimator") not in (None, estimator)
        assert process.poll() is None  # the stack, the robot with it, lives on
    finally:
        stop_up(process, log)


def test_a_dead_link_stops_the_stack_with_a_failure():
    process, log, ports = up("--time-scale", "2")
    api = f"http://127.0.0.1:{ports['--api-port']}"
    try:
        wait_for(answers(process, log, f"{api}/readyz"), 60.0, "the stack to be ready")
        link = _child_pid(process.pid, "link")
        assert link is not None
        os.kill(link, signal.SIGKILL)
        assert process.wait(timeout=60) == 1
    finally:
        text = stop_up(process, log)
    assert "link exited with -9: stopping the stack" in text


def test_up_runs_a_sharded_fleet_securely_behind_the_pose_api_front():
    """Mutual TLS and access control for the fleet too: the shards' liveliness tokens, the
    front's queries and their answers all pass the hub's rules."""
    process, log, ports = up("--robots", "4", "--shards", "2", "--time-scale", "2")
    api = f"http://127.0.0.1:{ports['--api-port']}"
    try:
        wait_for(answers(process, log, f"{api}/readyz"), 60.0, "the front to be ready")
        robots = lambda: {r["robot_id"] for r in httpx2.get(f"{api}/robots").json()}  # noqa: E731
        wait_for(lambda: robots() == {"r1", "r2", "r3", "r4"}, 30.0, "every robot served")
        wait_for(
            lambda: sorted(httpx2.get(f"{api}/shards").json()) == ["estimator-1", "estimator-2"],
            15.0,
            "both shards announced (the second after its warm-up)",
        )

        def served_by_both():  # a robot handed over answers again on its next message
            shards = set()
            for robot_id in ("r1", "r2", "r3", "r4"):
                stats = httpx2.get(f"{api}/robots/{robot_id}/stats", timeout=5.0)
                landmarks = httpx2.get(f"{api}/robots/{robot_id}/map", timeout=5.0)
                if stats.status_code != 200 or landmarks.status_code != 200:
                    return False
                assert landmarks.json()["robot_id"] == robot_id
                shards.add(stats.json()["shard"])
            return shards == {"estimator-1", "estimator-2"}  # both serve a share

        wait_for(served_by_both, 15.0, "every robot answered for by its shard")
        assert "(mutual TLS" in output(log)
    finally:
        text = stop_up(process, log)
    assert "Traceback" not in text, text[-3000:]
