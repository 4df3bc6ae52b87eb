"""The teleop's drivers: what to command each control period (``services.teleop.main`` runs them).

``Autopilot`` follows the scenario's waypoint course, ``ScriptedDriver`` plays a CSV script,
``KeyboardDriver`` holds what the keys last set.
"""

from __future__ import annotations

import csv
import math
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from pcsa_link.motion.vehicle import WaypointFollower
from pcsa_link.world.scenario import Scenario

__all__ = [
    "Autopilot",
    "Drive",
    "Driver",
    "KeyboardDriver",
    "ScriptedDriver",
    "load_script",
    "read_keys",
]


@dataclass(frozen=True)
class Drive:
    speed: float
    steer: float
    estop: bool = False
    rearm: bool = False


class Driver(Protocol):
    def command(self, sim_time: float, dt: float) -> Drive | None: ...

    @property
    def done(self) -> bool: ...


class Autopilot:
    """Waypoint following from the latest pose (None: hold still until one arrives).

    The steering it commands evolves by Bailey's rate-limited law from its own previous
    command, not from the robot's reported steering: with a delayed link, steering from the
    delayed feedback shrinks the loop gain and the robot circles a waypoint for ever
    (measured: 100 ms of command delay was enough on yard-loop)."""

    def __init__(self, scenario: Scenario, loops: int | None = None) -> None:
        self.scenario = scenario
        self.follower = WaypointFollower(
            scenario.waypoint_array,
            scenario.max_steer,
            scenario.max_steer_rate,
            scenario.waypoint_reach,
            loops or scenario.loops,
        )
        self.pose: np.ndarray | None = None
        self.steer = 0.0

    def set_pose(self, x: float, y: float, heading: float) -> None:
        self.pose = np.array([x, y, heading])

    @property
    def done(self) -> bool:
        return self.follower.finished

    def command(self, sim_time: float, dt: float) -> Drive | None:
        if self.pose is None:
            return Drive(0.0, 0.0)
        if self.done:
            return Drive(0.0, self.steer)
        self.steer = self.follower.steer(self.pose, self.steer, dt)
        return Drive(0.0 if self.done else self.scenario.speed, self.steer)


def load_script(path: Path) -> list[tuple[float, Drive]]:
    """Rows of a command script, sorted by time; errors name the line."""
    try:
        text = path.read_text()
    except OSError as error:
        raise ValueError(f"script {path}: {error.strerror}") from None
    rows = []
    reader = csv.DictReader(text.splitlines())
    missing = {"time", "speed", "steer_deg"} - set(reader.fieldnames or [])
    if missing:
        raise ValueError(f"script {path}: header lacks {', '.join(sorted(missing))}")
    for line, row in enumerate(reader, start=2):
        try:
            t, speed, steer = float(row["time"]), float(row["speed"]), float(row["steer_deg"])
            estop = row.get("estop", "0") in ("1", "true")
            rearm = row.get("rearm", "0") in ("1", "true")
        except (TypeError, ValueError):
            raise ValueError(f"script {path} line {line}: not numbers: {row}") from None
        if not all(math.isfinite(v) for v in (t, speed, steer)) or t < 0:
            raise ValueError(f"script {path} line {line}: time ≥ 0 and finite values needed")
        rows.append((t, Drive(speed, math.radians(steer), estop, rearm)))
    if not rows:
        raise ValueError(f"script {path}: no rows")
    return sorted(rows, key=lambda r: r[0])


class ScriptedDriver:
    def __init__(self, rows: list[tuple[float, Drive]]) -> None:
        self.rows = rows
        self._time = 0.0

    @property
    def done(self) -> bool:
        return self._time >= self.rows[-1][0]

    def command(self, sim_time: float, dt: float) -> Drive | None:
        self._time = sim_time
        current = None
        for t, drive in self.rows:
            if t > sim_time:
                break
            current = drive
        return current if current is not None else Drive(0.0, 0.0)


class KeyboardDriver:
    """Keys to a held command: the robot keeps what the keys last set."""

    SPEED_STEP = 0.5
    STEER_STEP = math.radians(5.0)

    def __init__(self, max_speed: float, max_steer: float) -> None:
        self.max_speed, self.max_steer = max_speed, max_steer
        self.speed = self.steer = 0.0
        self.estop = self.rearm = self.quit = False

    @property
    def done(self) -> bool:
        return self.quit

    def on_key(self, key: str) -> None:
        if key == "w":
            self.speed = min(self.max_speed, self.speed + self.SPEED_STEP)
        elif key == "s":
            self.speed = max(-self.max_speed, self.speed - self.SPEED_STEP)
        elif key == "a":
            self.steer = min(self.max_steer, self.steer + self.STEER_STEP)
        elif key == "d":
            self.steer = max(-self.max_steer, self.steer - self.STEER_STEP)
        elif key == " ":
            self.speed = self.steer = 0.0
        elif key == "e":
            self.estop, self.speed = True, 0.0
        elif key == "r":
            self.estop, self.rearm = False, True
        elif key == "q":
            self.quit, self.speed = True, 0.0

    def command(self, sim_time: float, dt: float) -> Drive | None:
        drive = Drive(self.speed, self.steer, self.estop, self.rearm)
        self.rearm = False
        return drive


def read_keys(driver: KeyboardDriver, stop: threading.Event) -> None:
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    try:
        while not stop.is_set() and not driver.quit:
            ready, _, _ = select.select([sys.stdin], [], [], 0.1)
            if ready:
                driver.on_key(sys.stdin.read(1))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
