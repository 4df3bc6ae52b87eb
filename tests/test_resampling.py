import numpy as np
import pytest

from pcsa_link.pf.resampling import (
    ResamplingPolicy,
    ResamplingRule,
    ResamplingScheme,
    get_resampler,
)

SCHEMES = [s.value for s in ResamplingScheme]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_every_scheme_gives_each_particle_n_w_copies_on_average(scheme):
    """E[copies_i] = N·w_i: the mean over many draws lies within 5 standard errors."""
    rng = np.random.default_rng(11)
    n, repeats = 20, 4000
    weights = rng.dirichlet(np.full(n, 0.7))
    resample = get_resampler(scheme)
    counts = np.stack([np.bincount(resample(weights, n, rng), minlength=n) for _ in range(repeats)])
    expected = n * weights
    # multinomial variance N·w(1-w) bounds every scheme here (they reduce variance)
    standard_error = np.sqrt(n * weights * (1 - weights) / repeats) + 1e-12
    assert np.all(np.abs(counts.mean(axis=0) - expected) < 5 * standard_error + 1e-9)
    assert np.all(counts.sum(axis=1) == n)


def cumulative_error(scheme, weights, rng):
    """max over i of |copies of particles 0…i − N·(w_0 + … + w_i)| for one resampling."""
    n = weights.size
    counts = np.bincount(get_resampler(scheme)(weights, n, rng), minlength=n)
    return np.abs(np.cumsum(counts) - n * np.cumsum(weights)).max(), counts


@pytest.mark.parametrize("scheme", ["systematic", "stratified"])
def test_stratified_and_systematic_keep_every_cumulative_count_within_one_of_n_w(scheme):
    """One uniform per stratum [k/N, (k+1)/N): the copies of the first i particles never
    differ from N times their cumulative weight by one or more, so no particle's copies
    differ from N·w by two or more (systematic, one shared uniform: by one or more)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        weights = rng.dirichlet(np.full(30, 0.5))
        error, counts = cumulative_error(scheme, weights, rng)
        assert error < 1.0 + 1e-9
        bound = 1.0 if scheme == "systematic" else 2.0
        assert np.all(np.abs(counts - 30 * weights) < bound + 1e-9)


def test_multinomial_is_not_low_variance():
    """The same check fails for multinomial draws: it is the baseline the others improve on."""
    rng = np.random.default_rng(3)
    errors = [
        cumulative_error("multinomial", rng.dirichlet(np.full(30, 0.5)), rng)[0] for _ in range(200)
    ]
    assert max(errors) >= 2.0


def test_residual_keeps_the_deterministic_copies():
    """Residual resampling gives every particle ⌊N·w⌋ copies first, the rest drawn."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        weights = rng.dirichlet(np.full(30, 0.5))
        counts = np.bincount(get_resampler("residual")(weights, 30, rng), minlength=30)
        floors = np.floor(30 * weights)
        assert np.all(counts >= floors)
        assert np.all(counts - floors <= 30 - floors.sum())


@pytest.mark.parametrize("scheme", SCHEMES)
def test_indices_are_valid_and_zero_weight_particles_are_never_drawn(scheme):
    rng = np.random.default_rng(5)
    weights = np.array([0.0, 0.5, 0.0, 0.5, 0.0])
    indices = get_resampler(scheme)(weights, 1000, rng)
    assert indices.shape == (1000,)
    assert set(np.unique(indices)) <= {1, 3}


@pytest.mark.parametrize("scheme", SCHEMES)
def test_same_generator_seed_gives_same_indices(scheme):
    weights = np.random.default_rng(0).dirichlet(np.ones(40))
    first = get_resampler(scheme)(weights, 40, np.random.default_rng(99))
    second = get_resampler(scheme)(weights, 40, np.random.default_rng(99))
    np.testing.assert_array_equal(first, second)


def test_unknown_scheme_names_the_valid_ones():
    with pytest.raises(ValueError, match="multinomial, stratified, systematic, residual"):
        get_resampler("bogus")


def test_policies_decide_as_documented():
    assert ResamplingRule(ResamplingPolicy.ALWAYS).should_resample(100.0, 100)
    assert not ResamplingRule(ResamplingPolicy.NEVER).should_resample(1.0, 100)
    ess_rule = ResamplingRule(ResamplingPolicy.ESS, threshold=0.75)
    assert ess_rule.should_resample(74.9, 100)
    assert not ess_rule.should_resample(75.0, 100)


@pytest.mark.parametrize("threshold", [0.0, -0.1, 1.5, float("nan")])
def test_threshold_outside_unit_interval_is_rejected_with_its_name(threshold):
    with pytest.raises(ValueError, match="threshold"):
        ResamplingRule(ResamplingPolicy.ESS, threshold=threshold)


def test_unknown_policy_is_rejected_with_valid_values():
    with pytest.raises(ValueError, match="policy must be one of: always, ess, never"):
        ResamplingRule(policy="sometimes")  # type: ignore[arg-type]
