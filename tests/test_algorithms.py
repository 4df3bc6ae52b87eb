"""The algorithm registry (pcsa_link/algorithms.py): one row per algorithm, and the filter a
row describes is the filter its name builds."""

import numpy as np
import pytest

from pcsa_link.algorithms import (
    PF_ALGORITHMS,
    SLAM_ALGORITHMS,
    PFAlgorithm,
    SLAMAlgorithm,
    colour_of,
    make_filter,
    make_slam,
)
from pcsa_link.io import load_scenario
from pcsa_link.pf.models import GrowthModel
from pcsa_link.pf.resampling import ResamplingPolicy


def test_every_algorithm_has_one_row_and_a_colour_of_its_own():
    assert set(SLAM_ALGORITHMS) == set(SLAMAlgorithm)
    assert set(PF_ALGORITHMS) == set(PFAlgorithm)
    for table in (SLAM_ALGORITHMS, PF_ALGORITHMS):
        colours = [colour_of(a) for a in table]
        assert len(set(colours)) == len(colours)


@pytest.mark.parametrize("algorithm", [a for a in SLAMAlgorithm if SLAM_ALGORITHMS[a].particles])
def test_make_slam_builds_what_the_row_says(algorithm):
    scenario = load_scenario("yard-loop")
    slam = make_slam(algorithm.value, scenario, 12, np.random.default_rng(0))
    spec = SLAM_ALGORITHMS[algorithm]
    assert slam.config.proposal is spec.proposal
    assert slam.config.resampling.policy is spec.resampling
    expected_move = spec.move()
    assert type(slam.config.move) is type(expected_move)
    assert slam.config.sensor_range == scenario.sensor_range
    assert slam.n_particles == 12


@pytest.mark.parametrize("algorithm", list(PFAlgorithm))
def test_make_filter_builds_what_the_row_says(algorithm):
    pf = make_filter(algorithm, GrowthModel(), 10, np.random.default_rng(0))
    spec = PF_ALGORITHMS[algorithm]
    assert pf.resampling.policy is spec.resampling
    assert type(pf.move) is type(spec.move())


def test_pcsa_as_the_paper_says_never_resamples():
    assert SLAM_ALGORITHMS[SLAMAlgorithm.PCSA_NEVER].resampling is ResamplingPolicy.NEVER
    assert PF_ALGORITHMS[PFAlgorithm.PCSA].resampling is ResamplingPolicy.NEVER


def test_an_unknown_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="fastslam2"):
        make_slam("fastslam3", load_scenario("yard-loop"), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="resample-move"):
        make_filter("pf2", GrowthModel(), 5, np.random.default_rng(0))
