"""Unknown data association: Montemerlo's landmark existence log-odds (pcsa_link/slam/fastslam.py).

A standing robot (zero control noise) sees a landmark straight ahead; a phantom observation
appears once. The real landmark is confirmed by re-observation, the phantom is removed after
being predicted visible and not seen, and a landmark outside the field of view loses nothing.
"""

import math

import numpy as np
import pytest

from pcsa_link.slam.fastslam import FastSLAM, FastSLAMConfig

TINY = np.diag([1e-10, 1e-10])
R = np.diag([0.05**2, math.radians(0.5) ** 2])


def standing_filter(**changes):
    config = FastSLAMConfig(
        TINY,
        R,
        4.0,
        n_particles=8,
        association="unknown",
        sensor_range=30.0,
        sensor_half_fov=math.pi / 2,
        **changes,
    )
    return FastSLAM(config, np.random.default_rng(3))


def scan(slam, *observations):
    slam.predict(0.0, 0.0, 0.025)  # standing still: the pose is the origin, heading +x
    return slam.update(np.array(observations, dtype=float).reshape(-1, 2))


def ids_mapped(slam):
    return [lm.landmark_id for lm in slam.landmark_estimates()]


def test_a_new_landmark_is_provisional_until_re_observed():
    slam = standing_filter()
    scan(slam, (10.0, 0.0))
    assert ids_mapped(slam) == []  # seen once: provisional (log-odds 1 < 3)
    scan(slam, (10.0, 0.0))
    assert ids_mapped(slam) == []
    scan(slam, (10.0, 0.0))
    assert ids_mapped(slam) == [0]  # seen in three scans: confirmed
    np.testing.assert_allclose(slam.landmark_estimates()[0].mean, [10.0, 0.0], atol=0.05)


def test_a_phantom_predicted_visible_and_not_seen_is_removed():
    slam = standing_filter()
    for _ in range(5):
        scan(slam, (10.0, 0.0))
    scan(slam, (10.0, 0.0), (12.0, 0.6))  # a phantom, once, in plain view
    phantom = 1
    assert slam.landmark_valid[:, phantom].all()
    scan(slam, (10.0, 0.0))  # log-odds 1 → 0: still there
    assert slam.landmark_valid[:, phantom].all()
    scan(slam, (10.0, 0.0))  # 0 → −1: removed
    assert not slam.landmark_valid[:, phantom].any()
    assert slam.landmark_valid[:, 0].all()
    assert ids_mapped(slam) == [0]


def test_empty_scans_count_as_not_seen():
    slam = standing_filter()
    for _ in range(4):
        scan(slam, (10.0, 0.0))
    before = slam.landmark_log_odds[:, 0].copy()
    scan(slam)  # a scan with no observation at all
    np.testing.assert_array_equal(slam.landmark_log_odds[:, 0], before - 1.0)


@pytest.mark.parametrize(
    ("observation", "why"),
    [((10.0, math.radians(120)), "behind the sensor's half-plane"), ((29.5, 0.0), "at its range")],
)
def test_a_landmark_out_of_view_loses_nothing(observation, why):
    # seen with a wider sensor, then filtered by the real one: it is never predicted visible
    slam = standing_filter()
    slam.config = FastSLAMConfig(
        TINY,
        R,
        4.0,
        n_particles=8,
        association="unknown",
        sensor_range=30.0,
        sensor_half_fov=math.pi,
    )
    for _ in range(3):
        scan(slam, observation)
    slam.config = standing_filter().config
    before = slam.landmark_log_odds[:, 0].copy()
    for _ in range(20):
        scan(slam)
    np.testing.assert_array_equal(slam.landmark_log_odds[:, 0], before, err_msg=why)
    assert slam.landmark_valid[:, 0].all()


def test_log_odds_are_capped_so_a_stale_landmark_goes_within_a_few_scans():
    slam = standing_filter()
    for _ in range(50):
        scan(slam, (10.0, 0.0))
    assert slam.landmark_log_odds[:, 0].max() == slam.config.existence_max
    misses = 0
    while slam.landmark_valid[:, 0].any():
        scan(slam)
        misses += 1
    assert misses == slam.config.existence_max + 1


def test_known_association_keeps_every_landmark():
    config = FastSLAMConfig(TINY, R, 4.0, n_particles=4, sensor_range=30.0)
    slam = FastSLAM(config, np.random.default_rng(0))
    slam.predict(0.0, 0.0, 0.025)
    slam.update(np.array([[10.0, 0.0]]), np.array([7]))
    for _ in range(20):
        slam.predict(0.0, 0.0, 0.025)
        slam.update(np.zeros((0, 2)), np.zeros(0, dtype=int))
    assert [lm.landmark_id for lm in slam.landmark_estimates()] == [7]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"sensor_range": -1.0}, "sensor_range"),
        ({"sensor_half_fov": 4.0}, "sensor_half_fov"),
        ({"existence_hit": 0.0}, "existence_hit"),
        ({"existence_confirm": 20.0}, "existence_initial ≤ existence_confirm ≤ existence_max"),
        ({"visibility_margin_range": math.nan}, "visibility_margin_range"),
    ],
)
def test_bad_existence_settings_name_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        FastSLAMConfig(TINY, R, 4.0, **change)


def test_with_unknown_association_no_map_grows_past_max_landmarks():
    from pcsa_link.algorithms import make_slam
    from pcsa_link.io import load_scenario

    slam = make_slam(
        "fastslam2",
        load_scenario("yard-loop"),
        10,
        np.random.default_rng(0),
        "unknown",
        max_landmarks=12,
    )
    rng = np.random.default_rng(1)
    for _ in range(5):  # scans of 40 observations scattered far apart: each a new landmark
        z = np.column_stack([rng.uniform(2, 25, 40), rng.uniform(-1.5, 1.5, 40)])
        slam.update(z)
    assert slam.landmark_count.max() == 12
    assert slam.landmark_means.shape[1] <= 64  # the capacity did not grow either
