"""Every algorithm by name, in one table per problem, outside any benchmark.

A row says what the algorithm is made of: for SLAM its family (a particle filter, the
joint-state EKF, the iSAM2 smoother, dead reckoning) and, for the particle filters, the
proposal (FastSLAM 1.0's motion model or FastSLAM 2.0's refined Gaussian), the move step
(PCSA, GFA, resample-move or none) and the resampling policy; for the 1-D particle filter
the move step and the resampling policy; the colour it has in every figure, and any speed
aim the benchmarks report against. ``make_slam``
and ``make_filter`` build a filter from its row, so the benchmarks, the figures, the reports,
the live estimator and replay all take an algorithm by name from here. A new algorithm is its
move (or proposal) class, a member of the enum and one row.

Unknown names raise ``ValueError`` naming the valid ones (``parse_enum``).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcsa_link.pf.filter import ParticleFilter
from pcsa_link.pf.models import GrowthModel
from pcsa_link.pf.moves import GFAMove, MetropolisMove, MoveStep, PCSAMove
from pcsa_link.pf.resampling import ResamplingPolicy, ResamplingRule, ResamplingScheme
from pcsa_link.slam.dead_reckoning import DeadReckoning
from pcsa_link.slam.ekf_slam import EKFSLAM
from pcsa_link.slam.fastslam import Association, FastSLAM, FastSLAMConfig, Proposal
from pcsa_link.slam.interface import JointSLAMConfig, SLAMFilter
from pcsa_link.slam.smoother import ISAM2Config, ISAM2Smoother
from pcsa_link.validation import parse_enum
from pcsa_link.world.fleet import robot_scenario
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.scenario import Scenario

__all__ = [
    "PF_ALGORITHMS",
    "SLAM_ALGORITHMS",
    "PFAlgorithm",
    "PFAlgorithmSpec",
    "SLAMAlgorithm",
    "SLAMAlgorithmSpec",
    "SLAMFamily",
    "colour_of",
    "estimator_models",
    "make_filter",
    "make_slam",
]


class SLAMAlgorithm(enum.StrEnum):
    FASTSLAM1 = "fastslam1"
    FASTSLAM2 = "fastslam2"
    GFA = "gfa-fastslam2"
    PCSA = "pcsa-fastslam2"  # PCSA step, then FastSLAM 2.0's resampling rule
    PCSA_NEVER = "pcsa-fastslam2+never"  # PCSA step replacing resampling, as the paper says
    RESAMPLE_MOVE = "rm-fastslam2"
    EKF = "ekf-slam"  # one joint Gaussian over the pose and the map (Bailey's ekfslam)
    ISAM2 = "isam2"  # GTSAM's incremental smoother, one pose per scan
    DEAD_RECKONING = "dead-reckoning"  # the controls integrated, the scans unused


class SLAMFamily(enum.StrEnum):
    PARTICLE = "particle filter"
    EKF = "joint-state EKF"
    SMOOTHER = "factor-graph smoother"
    DEAD_RECKONING = "dead reckoning"


class PFAlgorithm(enum.StrEnum):
    PF = "pf"  # SIR, bootstrap proposal, systematic resampling when N_eff < N/2
    GFA = "gfa-pf"  # GFA move, then the same resampling rule
    PCSA = "pcsa-pf"  # PCSA move replacing resampling, as the paper says
    PCSA_ESS = "pcsa-pf+ess"  # PCSA move, then resampling when N_eff < N/2
    PCSA_ALWAYS = "pcsa-pf+always"  # PCSA move, then resampling at every step
    RESAMPLE_MOVE = "resample-move"  # resampling when N_eff < N/2, then 2 MH moves


def _no_move() -> MoveStep | None:
    return None


@dataclass(frozen=True)
class SLAMAlgorithmSpec:
    proposal: Proposal | None  # the particle filters' (None for the others)
    move: Callable[[], MoveStep | None]
    resampling: ResamplingPolicy | None  # ESS: Bailey's stratified resampling, N_eff < 0.75·N
    colour: str  # in every figure
    speed_aim: float | None = None  # real-time factor at N = 100 on bailey-webmap (issue 3)
    family: SLAMFamily = SLAMFamily.PARTICLE

    @property
    def particles(self) -> bool:
        """Whether it has particles (a number of them to choose, an N_eff, a move step)."""
        return self.family is SLAMFamily.PARTICLE


@dataclass(frozen=True)
class PFAlgorithmSpec:
    move: Callable[[], MoveStep | None]
    resampling: ResamplingPolicy  # ESS: systematic resampling when N_eff < threshold·N
    colour: str


_ESS, _NEVER, _ALWAYS = ResamplingPolicy.ESS, ResamplingPolicy.NEVER, ResamplingPolicy.ALWAYS
_FS1, _FS2 = Proposal.FASTSLAM1, Proposal.FASTSLAM2

# fmt: off
SLAM_ALGORITHMS: Mapping[SLAMAlgorithm, SLAMAlgorithmSpec] = {
    #                                            proposal  move         resampling  colour  aim
    SLAMAlgorithm.FASTSLAM1:     SLAMAlgorithmSpec(_FS1, _no_move,       _ESS,   "tab:purple"),
    SLAMAlgorithm.FASTSLAM2:     SLAMAlgorithmSpec(_FS2, _no_move,       _ESS,   "tab:blue", 200),
    SLAMAlgorithm.GFA:           SLAMAlgorithmSpec(_FS2, GFAMove,        _ESS,   "tab:orange"),
    SLAMAlgorithm.PCSA:          SLAMAlgorithmSpec(_FS2, PCSAMove,       _ESS,   "tab:green", 100),
    SLAMAlgorithm.PCSA_NEVER:    SLAMAlgorithmSpec(_FS2, PCSAMove,       _NEVER, "tab:olive"),
    SLAMAlgorithm.RESAMPLE_MOVE: SLAMAlgorithmSpec(_FS2, MetropolisMove, _ESS,   "tab:red"),
    SLAMAlgorithm.EKF:           SLAMAlgorithmSpec(None, _no_move,       None,   "tab:brown",
                                                   family=SLAMFamily.EKF),
    SLAMAlgorithm.ISAM2:         SLAMAlgorithmSpec(None, _no_move,       None,   "tab:pink",
                                                   family=SLAMFamily.SMOOTHER),
    SLAMAlgorithm.DEAD_RECKONING: SLAMAlgorithmSpec(None, _no_move,      None,   "tab:gray",
                                                    family=SLAMFamily.DEAD_RECKONING),
}

PF_ALGORITHMS: Mapping[PFAlgorithm, PFAlgorithmSpec] = {
    #                                          move            resampling  colour
    PFAlgorithm.PF:            PFAlgorithmSpec(_no_move,       _ESS,    "tab:blue"),
    PFAlgorithm.GFA:           PFAlgorithmSpec(GFAMove,        _ESS,    "tab:orange"),
    PFAlgorithm.PCSA:          PFAlgorithmSpec(PCSAMove,       _NEVER,  "tab:green"),
    PFAlgorithm.PCSA_ESS:      PFAlgorithmSpec(PCSAMove,       _ESS,    "tab:olive"),
    PFAlgorithm.PCSA_ALWAYS:   PFAlgorithmSpec(PCSAMove,       _ALWAYS, "tab:cyan"),
    PFAlgorithm.RESAMPLE_MOVE: PFAlgorithmSpec(MetropolisMove, _ESS,    "tab:red"),
}
# fmt: on


def colour_of(algorithm: SLAMAlgorithm | PFAlgorithm) -> str:
    """The algorithm's colour in every figure."""
    if isinstance(algorithm, SLAMAlgorithm):
        return SLAM_ALGORITHMS[algorithm].colour
    return PF_ALGORITHMS[algorithm].colour


def make_slam(
    algorithm: SLAMAlgorithm | str,
    scenario: Scenario | RobotProfile,
    n_particles: int,
    rng: np.random.Generator,
    association: Association | str = Association.KNOWN,
    max_landmarks: int | None = None,
) -> SLAMFilter:
    """The estimator ``algorithm`` names, with the scenario's noise and sensor models: for the
    particle filters Bailey's resampling (stratified when N_eff < 0.75·N) where the row
    resamples on N_eff; with unknown association, at most ``max_landmarks`` landmarks (per
    particle). The joint-state estimators take neither ``n_particles`` nor ``rng``: they
    draw nothing. A ``RobotProfile`` (a real robot) brings its motion model, its start
    covariance and its known-landmark gate; a ``Scenario`` the simulator's bicycle."""
    spec = SLAM_ALGORITHMS[parse_enum(SLAMAlgorithm, algorithm, "algorithm")]
    association = parse_enum(Association, association, "association")
    if not spec.particles:
        return _make_joint(spec.family, scenario, association, max_landmarks)
    assert spec.proposal is not None and spec.resampling is not None
    if spec.resampling is ResamplingPolicy.ESS:
        rule = ResamplingRule(ResamplingPolicy.ESS, 0.75, ResamplingScheme.STRATIFIED)
    else:
        rule = ResamplingRule(spec.resampling)
    config = FastSLAMConfig(
        control_covariance=scenario.control_covariance,
        observation_covariance=scenario.observation_covariance,
        wheelbase=scenario.wheelbase,
        n_particles=n_particles,
        proposal=spec.proposal,
        resampling=rule,
        move=spec.move(),
        association=association,
        sensor_range=scenario.sensor_range,
        sensor_half_fov=scenario.sensor_half_fov,
        max_landmarks=max_landmarks,
        **_profile_fields(scenario),
    )
    return FastSLAM(config, rng, scenario.start)


def estimator_models(
    scenario: Scenario,
    profile: RobotProfile | None = None,
    robot_id: str = "r1",
    *,
    turn_rates: bool = False,
) -> Scenario | RobotProfile:
    """What the estimator of robot ``robot_id`` on ``scenario``'s course is built from: the
    scenario's own models (the robot's start on the course), or a robot profile's in their
    place, started where the course starts the robot unless the profile says otherwise
    (``RobotProfile.start_for``). A differential-drive profile needs odometry with turn rates
    (``turn_rates``: recorded robots); our simulator's is a bicycle's, speed and steering."""
    course = robot_scenario(scenario, robot_id)
    if profile is None:
        return course
    if profile.takes_turn_rate and not turn_rates:
        raise ValueError(
            f"robot_profile: {profile.name!r} is a differential-drive robot's, and the "
            f"simulator drives {scenario.name}'s bicycle (speed and steering angle, no turn "
            "rate); give a bicycle profile, or play recordings of the robot (bench real, "
            "replay, up --play)"
        )
    return profile.start_for(robot_id, course.start)


def _profile_fields(models: Scenario | RobotProfile) -> dict[str, Any]:
    """What a robot profile adds to a configuration (nothing for a simulated scenario, whose
    estimators stay bit-identical; a start known exactly adds no start covariance)."""
    if not isinstance(models, RobotProfile):
        return {}
    return {
        "motion": models.motion_model(),
        "initial_covariance": models.start_cov if np.any(models.start_cov) else None,
        "gate_known": models.gate,
    }


def _make_joint(
    family: SLAMFamily,
    scenario: Scenario | RobotProfile,
    association: Association,
    max_landmarks: int | None,
) -> SLAMFilter:
    config = JointSLAMConfig(
        control_covariance=scenario.control_covariance,
        observation_covariance=scenario.observation_covariance,
        wheelbase=scenario.wheelbase,
        association=association,
        max_landmarks=max_landmarks,
        **_profile_fields(scenario),
    )
    if family is SLAMFamily.SMOOTHER:
        huber = scenario.huber if isinstance(scenario, RobotProfile) else None
        return ISAM2Smoother(ISAM2Config(**vars(config), huber=huber), scenario.start)
    if family is SLAMFamily.EKF:
        return EKFSLAM(config, scenario.start)
    return DeadReckoning(config, scenario.start)


def make_filter(
    algorithm: PFAlgorithm | str,
    model: GrowthModel,
    n_particles: int,
    rng: np.random.Generator,
    threshold: float = 0.5,
    runs: int | None = None,
) -> ParticleFilter:
    """The filter that ``algorithm`` names, with the parameters of the paper where it gives
    them (resampling on N_eff when N_eff < ``threshold``·N); ``runs`` particle sets at once
    (one per observation sequence) when given."""
    spec = PF_ALGORITHMS[parse_enum(PFAlgorithm, algorithm, "algorithm")]
    if spec.resampling is ResamplingPolicy.ESS:
        rule = ResamplingRule(ResamplingPolicy.ESS, threshold)
    else:
        rule = ResamplingRule(spec.resampling)
    return ParticleFilter(model, n_particles, rng, rule, spec.move(), runs)
