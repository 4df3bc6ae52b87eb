import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pcsa_link.pf.weights import effective_sample_size, log_sum_exp, normalise, normalised_weights

log_weight_arrays = arrays(
    np.float64,
    st.integers(1, 200),
    elements=st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False),
)


@given(log_weight_arrays)
def test_normalised_weights_sum_to_one_and_are_non_negative(log_weights):
    log_w, w = normalise(log_weights)
    assert np.all(w >= 0)
    assert math.isclose(w.sum(), 1.0, rel_tol=1e-9)
    assert math.isclose(log_sum_exp(log_w), 0.0, abs_tol=1e-9)


@given(log_weight_arrays, st.floats(-1e5, 1e5))
def test_normalisation_ignores_a_common_shift(log_weights, shift):
    np.testing.assert_allclose(
        normalised_weights(log_weights), normalised_weights(log_weights + shift), atol=1e-9
    )


@given(log_weight_arrays)
def test_effective_sample_size_lies_between_one_and_n(log_weights):
    ess = effective_sample_size(log_weights)
    assert 1.0 - 1e-9 <= ess <= log_weights.size + 1e-9


def test_effective_sample_size_of_uniform_and_degenerate_weights():
    assert math.isclose(effective_sample_size(np.zeros(50)), 50.0)
    one_hot = np.full(50, -np.inf)
    one_hot[7] = 0.0
    assert math.isclose(effective_sample_size(one_hot), 1.0)


def test_all_zero_weights_fall_back_to_uniform_instead_of_nan():
    log_w, w = normalise(np.full(10, -np.inf))
    assert np.all(np.isfinite(log_w))
    np.testing.assert_allclose(w, 0.1)


def test_underflowing_log_weights_stay_usable():
    w = normalised_weights(np.array([-1e5, -1e5 - math.log(3.0)]))
    np.testing.assert_allclose(w, [0.75, 0.25])
