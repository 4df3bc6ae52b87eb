import math

import numpy as np
import pytest
from scipy import stats

from pcsa_link.pf.models import (
    GrowthForm,
    GrowthModel,
    LinearGaussianModel,
    kalman_filter,
    simulate,
)


def test_standard_and_paper_forms_differ_as_written():
    x = np.array([[2.0]])
    standard = GrowthModel(GrowthForm.STANDARD).transition_mean(3, x)[0, 0]
    printed = GrowthModel(GrowthForm.PAPER_AS_PRINTED).transition_mean(3, x)[0, 0]
    assert math.isclose(standard, 0.5 * 2 + 25 * 2 / 5 + 8 * math.cos(3.6))
    assert math.isclose(printed, 0.5 * 2 + 2.5 * 2 / 5 + 8 * math.cos(2.4))


def test_growth_densities_match_scipy():
    model = GrowthModel()
    states = np.array([[-3.0], [0.5], [4.0]])
    y = np.array([1.2])
    np.testing.assert_allclose(
        model.log_likelihood(1, states, y),
        stats.norm.logpdf(1.2, loc=states[:, 0] ** 2 / 20, scale=1.0),
    )
    previous = np.array([[1.0], [2.0], [-1.0]])
    mean = model.transition_mean(4, previous)[:, 0]
    np.testing.assert_allclose(
        model.log_transition_density(4, previous, states),
        stats.norm.logpdf(states[:, 0], loc=mean, scale=math.sqrt(10.0)),
    )


def test_simulated_noise_has_the_configured_variances():
    model = GrowthModel()
    rng = np.random.default_rng(4)
    previous = np.zeros((200_000, 1))
    draws = model.sample_transition(2, previous, rng) - model.transition_mean(2, previous)
    assert abs(draws.var() - 10.0) < 0.15


def test_simulate_shapes_and_determinism():
    model = GrowthModel()
    x1, y1 = simulate(model, 100, np.random.default_rng(1))
    x2, y2 = simulate(model, 100, np.random.default_rng(1))
    assert x1.shape == (101, 1) and y1.shape == (100, 1)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(y1, y2)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("process_variance", {"process_variance": -1.0}),
        ("observation_variance", {"observation_variance": 0.0}),
        ("form", {"form": "quadratic"}),
    ],
)
def test_invalid_growth_parameters_name_the_field(field, kwargs):
    with pytest.raises(ValueError, match=field):
        GrowthModel(**kwargs)


def test_kalman_filter_matches_closed_form_steady_state_variance():
    model = LinearGaussianModel.scalar(a=0.9, q=1.0, c=1.0, r=1.0, p0=1.0)
    _, y = simulate(model, 200, np.random.default_rng(0))
    _, covs = kalman_filter(model, y)
    # steady-state Riccati: P = (a²P + q) r / (a²P + q + r) with predicted M = a²P + q
    p = covs[-1, 0, 0]
    m = 0.81 * p + 1.0
    assert math.isclose(p, m / (m + 1.0), rel_tol=1e-9)


def test_non_positive_definite_covariance_is_rejected():
    with pytest.raises(ValueError, match="process_covariance"):
        LinearGaussianModel(np.eye(2), -np.eye(2), np.eye(2), np.eye(2), np.zeros(2), np.eye(2))
