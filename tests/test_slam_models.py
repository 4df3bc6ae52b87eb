"""The vehicle and sensor models own one reference form and one kernel each; they agree."""

import math

import numpy as np
import pytest

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion.sensor_model import RangeBearingSensor
from pcsa_link.motion.vehicle_model import BicycleModel
from pcsa_link.pf.moves import MetropolisMove, PCSAMove
from pcsa_link.slam.config import Proposal
from pcsa_link.slam.proposals import MotionProposal, RefinedGaussianProposal, make_proposal

Q = np.diag([0.3**2, math.radians(3) ** 2])
R = np.diag([0.1**2, math.radians(1) ** 2])


def test_the_vehicle_kernel_moves_as_its_reference_form():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(50, 3)) * [10, 10, 3]
    model = BicycleModel(4.0, Q)
    moved = model.move(poses, 3.0, 0.2, 0.025)
    reference = model.step(poses, 3.0, 0.2, 0.025)
    np.testing.assert_allclose(moved[:, :2], reference[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(moved[:, 2]), reference[:, 2], atol=1e-12)


def test_noisy_controls_have_the_control_covariance():
    speeds, steers = BicycleModel(4.0, Q).sample_controls(
        3.0, 0.1, 200_000, np.random.default_rng(1)
    )
    cov = np.cov(np.stack([speeds, steers]))
    np.testing.assert_allclose(np.diag(cov), np.diag(Q), rtol=0.02)
    assert abs(cov[0, 1]) < 1e-4
    assert abs(speeds.mean() - 3.0) < 0.005 and abs(steers.mean() - 0.1) < 0.001


def test_a_singular_control_covariance_still_samples():
    model = BicycleModel(4.0, np.diag([0.09, 0.0]))
    speeds, steers = model.sample_controls(1.0, 0.0, 1000, np.random.default_rng(2))
    assert np.all(np.abs(steers) < 1e-5) and speeds.std() > 0.2


def test_the_sensor_sees_what_its_observation_says_and_nothing_without_a_range():
    sensor = RangeBearingSensor(R, max_range=10.0, half_fov=math.pi / 2)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi]])
    landmarks = np.array([[[5.0, 0.0], [-5.0, 0.0], [9.5, 0.0]]] * 2)
    visible = sensor.visible(poses, landmarks, range_margin=1.0, bearing_margin=0.0)
    assert visible.tolist() == [[True, False, False], [False, True, False]]
    unlimited = RangeBearingSensor(R)
    assert not unlimited.visible(poses, landmarks, 0.0, 0.0).any()
    z = sensor.observe(poses[:1], landmarks[0, :1])
    np.testing.assert_allclose(z, [[5.0, 0.0]])


def test_innovations_match_the_matrix_form():
    rng = np.random.default_rng(3)
    sensor = RangeBearingSensor(R)
    poses = rng.normal(size=(20, 3))
    landmarks = poses[:, :2] + rng.uniform(3, 8, size=(20, 2))
    pose_covs = np.tile(np.eye(3) * 0.01, (20, 1, 1))
    lm_covs = np.tile(np.eye(2) * 0.04, (20, 1, 1))
    zp, s_inv = sensor.innovations(poses, pose_covs, landmarks, lm_covs)
    _, hv, hf = sensor.jacobians(poses, landmarks)
    s = hf @ lm_covs @ hf.transpose(0, 2, 1) + hv @ pose_covs @ hv.transpose(0, 2, 1) + R
    np.testing.assert_allclose(s_inv, np.linalg.inv(s), rtol=1e-10)
    np.testing.assert_allclose(zp, sensor.observe(poses, landmarks))


@pytest.mark.parametrize(
    "kind, cls, ratio",
    [
        (Proposal.FASTSLAM1, MotionProposal, False),
        (Proposal.FASTSLAM2, RefinedGaussianProposal, True),
    ],
)
def test_each_proposal_says_whether_its_weight_carries_the_prior_proposal_ratio(kind, cls, ratio):
    proposal = make_proposal(kind)
    assert isinstance(proposal, cls) and proposal.weighs_by_ratio is ratio


@pytest.mark.parametrize("move", [None, PCSAMove(), MetropolisMove()])
def test_move_and_resample_keeps_the_order_and_counts(move):
    """The shared schedule: a weighted move before resampling, one after, never both."""
    from pcsa_link.pf.moves import MoveContext, move_and_resample

    rng = np.random.default_rng(4)
    states = rng.normal(size=(40, 1))
    scores = -0.5 * (states[:, 0] - 1.0) ** 2

    def target(x):
        return -0.5 * (x[:, 0] - 1.0) ** 2

    seen = []

    def resample(weights, ess):
        seen.append(("resample", ess))
        return np.argsort(-weights)[np.arange(40) % 5]

    def resampled(ancestors):
        seen.append(("after", ancestors is not None))
        return MoveContext(target)

    result = move_and_resample(
        move,
        states,
        scores,
        rng,
        weighted=lambda: MoveContext(target),
        resample=resample,
        resampled=resampled,
        before_resampling=lambda s, w: seen.append(("weighted", float(w.sum()))),
    )
    kinds = [k for k, _ in seen]
    after = move is not None and move.stage == "after-resampling"
    assert kinds == ["weighted", "resample"] + (["after"] if after else [])
    assert seen[0][1] == pytest.approx(1.0)
    np.testing.assert_allclose(result.log_weights, np.full(40, -math.log(40)))
    assert result.ancestors is not None and result.states.shape == (40, 1)
    assert (result.proposed > 0) == (move is not None)
