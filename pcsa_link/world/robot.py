"""The simulated robot: its command gate (teleop safety) and its vehicle and sensors.

Pure: the shell passes both clocks in. Safety timers use the wall clock (``now``, seconds),
because safety is about real time whatever the simulation's time scale; the vehicle advances
in simulated seconds (``dt``).

The command gate follows the conventions of ROS teleop stacks (REFERENCE.md):

- a command is applied only if it is newer than every command applied before from the same
  sender session (a duplicate or an out-of-order command is dropped and counted) and no older
  than its ``max_age`` (a stale one is dropped and counted). Its age is what the robot knows
  of it across two unsynchronised clocks (``pcsa_link.clock.Age``: provable bounds and an
  estimate): provably older than ``max_age`` (its lower bound) is stale; provably younger (its
  upper bound) is fresh; between, the bounds cannot decide, and the estimate (exact when the
  two one-way delays are equal) decides, counted as ``undecided``. With no upper bound yet
  (no echo of the robot's own stamps has come back) a command is ``unsynced``, dropped;
- sessions and far sequence jumps are the guard's (``pcsa_link.guard``, the estimator's
  too): a newer sender session (a restarted teleop) starts the sequence numbers afresh once
  its second command confirms it; an older one is dropped as out of order;
- the applied command is in force until ``stamp + command_timeout``; after that the robot
  brakes to a stop on its own (state ``holding``), since a single "stop" could be lost;
- after ``comms_lost_after`` seconds without a valid command the state latches
  ``comms_lost``: motion commands are dropped until one arrives with ``rearm`` set;
- an ``estop`` command latches ``estop`` at once, whatever its age or order; only a later
  command with ``rearm`` set (and no ``estop``) clears it; in signed runs an e-stop provably
  older than ``max_age`` is a replay, dropped as stale.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcsa_link.clock import Age
from pcsa_link.geometry import wrap_angle, wrap_scalar
from pcsa_link.guard import Admission, SessionGuard
from pcsa_link.motion.vehicle import observe, vehicle_step, visible_landmarks
from pcsa_link.validation import require_positive
from pcsa_link.world.scenario import Scenario

__all__ = [
    "CommandGate",
    "GateCounts",
    "SafetyConfig",
    "SafetyState",
    "SimulatedRobot",
    "Verdict",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class SafetyState(enum.StrEnum):
    DRIVING = "driving"
    HOLDING = "holding"
    COMMS_LOST = "comms_lost"
    ESTOP = "estop"


class Verdict(enum.StrEnum):
    APPLIED = "applied"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"
    LATCHED = "latched"  # comms lost or e-stop: motion commands ignored until a re-arm
    ESTOP = "estop"
    IMPLAUSIBLE = "implausible"  # a far sequence jump or a new session, not yet confirmed
    UNAUTHENTICATED = "unauthenticated"  # unsigned, signed by no trusted key, or corrupted
    UNSYNCED = "unsynced"  # its age cannot be bounded yet: no echo of the robot's clock


@dataclass(frozen=True)
class SafetyConfig:
    command_timeout: float = 0.5  # s of wall clock a command stays in force after its stamp
    comms_lost_after: float = 3.0  # s of wall clock without a valid command: latch
    brake_decel: float = 60.0  # m/s² (simulated): from 3 m/s to rest in 50 ms
    max_speed: float = 5.0  # m/s; commands beyond are clipped
    history: int = 1024  # recent sequence numbers remembered to tell duplicates apart
    max_jump: int = 400  # a sequence number further ahead waits for the next to confirm it

    def __post_init__(self) -> None:
        require_positive(self.command_timeout, "command_timeout")
        require_positive(self.brake_decel, "brake_decel")
        require_positive(self.max_speed, "max_speed")
        if not self.comms_lost_after >= self.command_timeout:
            raise ValueError(
                f"comms_lost_after must be ≥ command_timeout ({self.command_timeout}), "
                f"got {self.comms_lost_after}"
            )


@dataclass
class GateCounts:
    received: int = 0
    applied: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    stale: int = 0
    latched: int = 0
    implausible: int = 0  # far jumps no next command confirmed, new sessions' first commands,
    # and commands whose stamp contradicts what the robot knows of the sender's clock
    unsynced: int = 0  # no bound on their age yet
    undecided: int = 0  # applied on the age estimate: the bounds could not decide


@dataclass
class CommandGate:
    """Decides which commands the robot obeys, and what it drives at each moment."""

    config: SafetyConfig = field(default_factory=SafetyConfig)
    state: SafetyState = SafetyState.HOLDING
    counts: GateCounts = field(default_factory=GateCounts)
    last_seq: int | None = None
    speed: float = 0.0
    steer: float = 0.0
    valid_until: float = -math.inf  # wall clock until which the last command is in force
    last_valid: float | None = None  # wall clock of the last valid command's stamp
    last_stamp: float | None = None
    last_received: float | None = None  # wall clock at which the last valid one arrived
    _seen: deque[int] = field(default_factory=deque)  # the last ``history`` numbers, in order
    _seen_set: set[int] = field(default_factory=set)  # the same, for a test in constant time
    _arrivals: deque[float] = field(default_factory=deque)
    holder: str | None = None  # the operator whose commands the robot obeys (signed runs)
    guard: SessionGuard = field(init=False)  # sessions and far jumps (pcsa_link.guard)

    def __post_init__(self) -> None:
        self.guard = SessionGuard(self.config.max_jump)

    @property
    def session(self) -> int | None:
        """The operator session whose commands are believed."""
        return self.guard.session

    def offer(
        self,
        now: float,
        *,
        session: int,
        seq: int,
        stamp: float,
        speed: float,
        steer: float,
        max_age: float,
        estop: bool = False,
        rearm: bool = False,
        operator: str | None = None,
        age: Age | None = None,
        clock_jump: bool = False,
    ) -> Verdict:
        """Consider one received command at wall time ``now``. ``operator``: the key that
        signed it (signed runs): an e-stop from any operator latches; a re-arm releases only
        when it comes from the operator holding the robot (the one of the last applied
        command); another operator takes over only by a confirmed new session. ``age``:
        what is known of its age (None: the sender's clock is this one, the age is
        ``now − stamp``); ``clock_jump``: its stamp contradicts what is known of the
        sender's clock (``pcsa_link.clock``), so only an e-stop is taken from it."""
        self.counts.received += 1
        self._arrivals.append(now)
        age = Age.exact(now - stamp) if age is None else age
        if estop:
            replayed = session == self.session and seq in self._seen_set
            if operator is not None and (replayed or age.low > max_age):
                # signed runs: a replayed or stale e-stop is not an operator's, now
                self.counts.stale += 1
                return Verdict.STALE
            if session == self.session:
                self._remember(seq)
            self.state = SafetyState.ESTOP
            self.valid_until = -math.inf
            return Verdict.ESTOP
        if clock_jump:
            self.counts.implausible += 1
            return Verdict.IMPLAUSIBLE
        admission, held = self.guard.admit(
            "cmd",
            session,
            seq,
            self.last_seq,
            self.counts,
            (now, seq, stamp, speed, steer, rearm, age),
        )
        if admission is Admission.OLDER:
            self.counts.out_of_order += 1
            return Verdict.OUT_OF_ORDER
        if admission is Admission.HELD:
            return Verdict.IMPLAUSIBLE
        if admission is Admission.RESTART:
            self.last_seq = None
            self._seen.clear()
            self._seen_set.clear()
        if admission is Admission.CONFIRMED:  # the held one first: it came first
            arrived, h_seq, h_stamp, h_speed, h_steer, h_rearm, h_age = held
            self._judge(
                now, h_seq, h_stamp, h_speed, h_steer, h_rearm, h_age.later(now - arrived),
                max_age=max_age, operator=operator,
            )  # fmt: skip
        return self._judge(
            now, seq, stamp, speed, steer, rearm, age, max_age=max_age, operator=operator
        )

    def _judge(
        self,
        now: float,
        seq: int,
        stamp: float,
        speed: float,
        steer: float,
        rearm: bool,
        age: Age,
        *,
        max_age: float,
        operator: str | None,
    ) -> Verdict:
        """A command of the current session the guard believes: a duplicate, late, stale,
        unsynced, latched, or applied."""
        if seq in self._seen_set:
            self.counts.duplicate += 1
            return Verdict.DUPLICATE
        if self.last_seq is not None and seq < self.last_seq:
            self._remember(seq)
            self.counts.out_of_order += 1
            return Verdict.OUT_OF_ORDER
        self._remember(seq)
        if math.isinf(age.high) and age.low <= max_age:
            self.counts.unsynced += 1
            return Verdict.UNSYNCED
        if age.low > max_age or (age.high > max_age and age.estimate > max_age):
            self.counts.stale += 1  # provably stale, or undecided and stale by the estimate
            return Verdict.STALE
        if self.state in (SafetyState.COMMS_LOST, SafetyState.ESTOP):
            holds = self.holder is None or operator == self.holder
            if not rearm or not holds:
                self.counts.latched += 1
                return Verdict.LATCHED
            self.state = SafetyState.HOLDING
        self.last_seq = seq
        self.holder = operator if operator is not None else self.holder
        self.speed = max(-self.config.max_speed, min(self.config.max_speed, speed))
        self.steer = steer
        self.last_stamp = stamp
        self.last_received = now
        if age.high > max_age:
            self.counts.undecided += 1
        in_force_from = now - max(0.0, age.estimate)  # a stamp from the future earns nothing
        self.last_valid = in_force_from
        self.valid_until = in_force_from + self.config.command_timeout
        self.state = SafetyState.DRIVING
        self.counts.applied += 1
        return Verdict.APPLIED

    def release(self, now: float) -> bool:
        """Clear a comms-lost or e-stop latch by a re-arm that is not a command (a ROS 2
        peer's on its own topic, outside every command session): the robot then holds, and
        latches comms lost again unless a valid command comes within ``comms_lost_after``."""
        if self.state not in (SafetyState.COMMS_LOST, SafetyState.ESTOP):
            return False
        self.state = SafetyState.HOLDING
        self.last_valid = now
        self.valid_until = -math.inf
        return True

    def _remember(self, seq: int) -> None:
        if seq in self._seen_set:
            return  # an e-stop seen again: already remembered
        self._seen.append(seq)
        self._seen_set.add(seq)
        if len(self._seen) > self.config.history:
            self._seen_set.discard(self._seen.popleft())

    def target(self, now: float) -> tuple[float, float] | None:
        """The (speed, steer) to drive at wall time ``now``, or None: brake to a stop."""
        if self.state is SafetyState.DRIVING and now > self.valid_until:
            self.state = SafetyState.HOLDING
        if (
            self.state is SafetyState.HOLDING
            and self.last_valid is not None
            and now - self.last_valid > self.config.comms_lost_after
        ):
            self.state = SafetyState.COMMS_LOST
        if self.state is SafetyState.DRIVING:
            return self.speed, self.steer
        return None

    def link_quality(self, now: float, expected_rate: float, window: float = 1.0) -> float:
        """Share of the expected commands (at ``expected_rate`` per second) that arrived
        during the last ``window`` seconds, duplicates included, capped at 1."""
        while self._arrivals and self._arrivals[0] < now - window:
            self._arrivals.popleft()
        return min(1.0, len(self._arrivals) / max(expected_rate * window, 1e-9))


@dataclass
class SimulatedRobot:
    """The true vehicle of a scenario and its noisy odometry and range-bearing sensor.

    Steering follows a command at the scenario's steering-rate limit within its steering
    limit; speed follows at ``accel`` m/s² (a stop brakes at the gate's ``brake_decel``).
    """

    scenario: Scenario
    rng: np.random.Generator
    accel: float = 60.0
    pose: FloatArray = field(init=False)
    speed: float = 0.0
    steer: float = 0.0
    time: float = 0.0  # simulated seconds since the start
    steps: int = 0

    def __post_init__(self) -> None:
        require_positive(self.accel, "accel")
        self.pose = self.scenario.start.copy()
        self._landmarks = self.scenario.landmark_array
        self._q_sd = np.sqrt(np.diag(self.scenario.control_covariance))
        self._r_sd = np.sqrt(np.diag(self.scenario.observation_covariance))

    def step(self, target: tuple[float, float] | None, dt: float, brake_decel: float) -> None:
        """One control period of ``dt`` simulated seconds toward ``target`` (None: stop)."""
        speed_goal, steer_goal = (0.0, self.steer) if target is None else target
        limit = (brake_decel if target is None else self.accel) * dt
        self.speed += max(-limit, min(limit, speed_goal - self.speed))
        rate = self.scenario.max_steer_rate * dt
        steer_goal = max(-self.scenario.max_steer, min(self.scenario.max_steer, steer_goal))
        self.steer += max(-rate, min(rate, steer_goal - self.steer))
        self.pose = vehicle_step(self.pose, self.speed, self.steer, dt, self.scenario.wheelbase)
        self.time += dt
        self.steps += 1

    def odometry(self) -> tuple[float, float]:
        """The measured (speed, steer) of the last period: truth plus Q-noise, as Bailey's
        simulator gives the filter (so the filter's motion model is the right one)."""
        noise = self.rng.standard_normal(2) * self._q_sd
        return self.speed + float(noise[0]), wrap_scalar(self.steer + float(noise[1]))

    def scan(self) -> tuple[IntArray, FloatArray]:
        """Ids and noisy (range, bearing) of the landmarks in view."""
        ids = visible_landmarks(
            self.pose, self._landmarks, self.scenario.sensor_range, self.scenario.sensor_half_fov
        )
        z = observe(self.pose[None, :], self._landmarks[ids])
        z = z + self.rng.standard_normal(z.shape) * self._r_sd
        z[:, 1] = wrap_angle(z[:, 1])
        z[:, 0] = np.maximum(z[:, 0], 0.0)
        return ids, z
