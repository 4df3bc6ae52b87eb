"""The estimator's settings (``PCSA_ESTIMATOR_*``, ``[estimator]`` in a config file)."""

from __future__ import annotations

import enum
from typing import Any, ClassVar

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from pcsa_link.algorithms import SLAMAlgorithm
from pcsa_link.io import load_profile
from pcsa_link.slam.fastslam import Association
from protocols.keys import ROBOT_ID_PATTERN
from services.common.settings import (
    HTTPSettings,
    ProtocolSettings,
    ScenarioName,
    SignedSettings,
    TokenSettings,
    WritableDirectory,
)
from services.security.signing import shard_identity

__all__ = ["EstimatorSettings"]


class EstimatorSettings(ProtocolSettings, SignedSettings, TokenSettings, HTTPSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_ESTIMATOR_", extra="forbid")
    section: ClassVar[str] = "estimator"

    def tls_identity(self) -> str:
        return "estimator"

    scenario: ScenarioName = "bailey-webmap"
    robot_profile: str | None = Field(
        None,
        description="a real robot's profile (a name in profiles/, a TOML/JSON file or inline "
        "JSON): its motion model, noise, start and known-landmark gate replace the scenario's",
    )
    algorithm: SLAMAlgorithm = SLAMAlgorithm.PCSA
    particles: int = Field(100, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    association: Association = Association.KNOWN
    max_robots: int = Field(16, ge=1)
    max_observations: int = Field(
        256, ge=1, le=4096, description="observations per scan; a larger scan is refused"
    )
    max_landmarks: int = Field(
        2048, ge=1, description="landmark ids per robot; observations of new ids past it dropped"
    )
    trajectory_limit: int = Field(200_000, ge=1, description="poses kept per robot")
    smoothed_every: float = Field(
        1.0, gt=0.0, description="wall s between refreshes of a smoother's whole trajectory"
    )
    queue_limit: int = Field(50_000, ge=1, description="messages waiting for the filter")
    queue_bytes: int = Field(
        256 * 2**20, ge=2**20, description="bytes of messages waiting for the filter"
    )
    estimate_period: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="telemetry s between the pose estimates made from odometry alone (0: one "
        "per message; a scan always makes one); a fleet's estimators save CPU with 0.05",
    )
    publish_estimates: bool = True
    publish_rate: float = Field(20.0, gt=0.0, description="estimate poses per wall s per robot")
    state_dir: WritableDirectory | None = Field(
        None, description="checkpoint the filters here and resume from them after a restart"
    )
    checkpoint_every: float = Field(2.0, gt=0.0, description="wall s between checkpoints")
    stale_after: float = Field(
        2.0, gt=0.0, description="wall s without applied telemetry: the estimate is stale"
    )
    show_truth: bool = Field(
        False,
        description="also read a simulated robot's true pose (pcsa/*/truth/pose) to draw it on "
        "the live map (up turns it on; a real robot has none)",
    )
    miss_detection: bool = Field(
        False,
        description="subscribe to the telemetry with zenoh.ext's advanced subscriber and count "
        "what its sample-miss detection reports lost (zenoh_missed); off by default: at 1,300 "
        "messages a second it lost about 2 in 100 here, where a plain subscriber lost none",
    )
    link_url: str | None = Field(
        None, description="the link API, for the live map's controls (its page calls it)"
    )
    shard: str | None = Field(
        None,
        pattern=ROBOT_ID_PATTERN,  # a shard's name is a key chunk, as a robot id is
        description="serve a share of the fleet as this shard: the shards alive split the "
        "robots among them (Zenoh liveliness), exchange signed checkpoints over Zenoh and "
        "take over a dead one's robots from them",
    )

    # what decides the estimates: a replay needs these, a checkpoint must match them
    IDENTITY_FIELDS: ClassVar[tuple[str, ...]] = (
        "scenario",
        "algorithm",
        "particles",
        "seed",
        "association",
    )

    @model_validator(mode="after")
    def _smoother_needs_ids(self) -> EstimatorSettings:
        if self.algorithm is SLAMAlgorithm.ISAM2 and self.association is Association.UNKNOWN:
            raise ValueError(
                "association: isam2 takes known landmark ids only (its gated association, "
                "on marginals without their cross-covariance, diverged on bailey-webmap: "
                "docs/results-slam-unknown.md); use ekf-slam or a particle filter"
            )
        return self

    @model_validator(mode="after")
    def _shard_has_state_and_key(self) -> EstimatorSettings:
        if self.shard is None:
            return self
        if self.state_dir is None:
            raise ValueError(
                "state_dir: a shard needs a state directory of its own, where it keeps the "
                "checkpoints the shards exchange, to take over a dead shard's robots"
            )
        key = None if self.keys is None else self.keys / f"{shard_identity(self.shard)}.key"
        if key is not None and not key.is_file():
            raise ValueError(
                f"keys: no {key.name} in {self.keys}, to sign the checkpoints this shard "
                f"sends (pcsa-link keys init {self.keys} --shards K makes estimator-1…K's)"
            )
        return self

    @field_validator("robot_profile")
    @classmethod
    def _profile_loads(cls, value: str | None) -> str | None:
        if value is not None:
            load_profile(value)  # a ValueError names what is wrong with it
        return value

    def identity(self) -> dict[str, Any]:
        """The settings that decide the estimates, as plain JSON values (the robot profile
        only when one is given, so a checkpoint made without one still matches)."""
        out = {
            name: str(value) if isinstance(value, enum.Enum) else value
            for name in self.IDENTITY_FIELDS
            for value in [getattr(self, name)]
        }
        if self.robot_profile is not None:
            out["robot_profile"] = self.robot_profile
        return out
