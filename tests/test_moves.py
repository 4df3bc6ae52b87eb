import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcsa_link.pf.moves import EuclideanSpace, GFAMove, MetropolisMove, MoveContext, PCSAMove
from pcsa_link.pf.weights import normalise


def gaussian_target(centre, scale=1.0):
    def log_target(states):
        return -0.5 * np.sum(((states - centre) / scale) ** 2, axis=1)

    return log_target


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 60),
    d=st.integers(1, 3),
    growth_rate=st.floats(1e-4, 0.2),
)
def test_pcsa_moves_toward_the_sun_by_less_than_the_distance_and_only_uphill(
    seed, n, d, growth_rate
):
    rng = np.random.default_rng(seed)
    states = rng.normal(0, 5, size=(n, d))
    log_target = gaussian_target(rng.normal(0, 2, size=d), scale=3.0)
    log_weights = log_target(states)
    move = PCSAMove(iterations=1, growth_rate=growth_rate)
    result = move(states, log_weights, MoveContext(log_target), rng)

    sun = states[np.argmax(log_weights)]
    before = np.linalg.norm(sun - states, axis=1)
    moved = np.any(result.states != states, axis=1)
    step = np.linalg.norm(result.states - states, axis=1)
    # a move is strictly shorter than L_i and lands on the segment toward X_sun
    assert np.all(step[moved] < before[moved])
    after = np.linalg.norm(sun - result.states, axis=1)
    np.testing.assert_allclose(after[moved] + step[moved], before[moved], rtol=1e-9)
    # kept only when the weight improved; the others are untouched
    assert np.all(result.log_weights[moved] > log_weights[moved])
    np.testing.assert_array_equal(result.log_weights[~moved], log_weights[~moved])
    np.testing.assert_allclose(result.log_weights, log_target(result.states))
    assert result.accepted == int(moved.sum())


def test_pcsa_growth_follows_eq_14():
    """One cell, known numbers: V = (a/b)·Q·L with Q = 1 + L/(1+P)."""
    states = np.array([[0.0], [10.0]])
    log_weights = np.log(np.array([0.8, 0.2]))
    result = PCSAMove(iterations=1, growth_rate=0.002)(
        states,
        log_weights,
        MoveContext(lambda s: -np.abs(s[:, 0]) * 0.0 + (s[:, 0] < 10) * 5.0),
        np.random.default_rng(0),
    )
    q = 1.0 + 10.0 / (1.0 + 0.2)
    assert math.isclose(result.states[1, 0], 10.0 - 0.002 * q * 10.0)
    assert result.states[0, 0] == 0.0  # the sun itself does not move


def test_pcsa_never_lowers_any_weight_over_iterations():
    rng = np.random.default_rng(2)
    states = rng.normal(0, 4, size=(100, 2))
    log_target = gaussian_target(np.array([1.0, -1.0]))
    log_weights = log_target(states)
    result = PCSAMove(iterations=8, growth_rate=0.05)(
        states, log_weights, MoveContext(log_target), rng
    )
    assert np.all(result.log_weights >= log_weights)
    assert result.accepted > 0


def test_dead_cells_are_redrawn_from_the_proposal():
    rng = np.random.default_rng(0)
    states = np.concatenate([np.zeros((1, 1)), np.full((9, 1), 50.0)])
    log_target = gaussian_target(np.zeros(1))
    redrawn_slots = []

    def redraw(slots, generator):
        redrawn_slots.extend(slots.tolist())
        return generator.normal(0, 0.1, size=(slots.size, 1))

    move = PCSAMove(iterations=1, alpha=2.0, gamma=10.0, growth="piecewise")
    result = move(states, log_target(states), MoveContext(log_target, redraw), rng)
    assert sorted(redrawn_slots) == list(range(1, 10))  # Q = 1 + 50/(1+P) > γ for all but the sun
    assert result.redrawn == 9
    assert np.all(np.abs(result.states[1:]) < 1.0)


def test_dead_cells_stay_put_when_configured_to():
    states = np.array([[0.0], [50.0]])
    log_target = gaussian_target(np.zeros(1))
    move = PCSAMove(iterations=1, alpha=2.0, gamma=10.0, growth="piecewise", dead_cell="keep")
    result = move(states, log_target(states), MoveContext(log_target), np.random.default_rng(0))
    np.testing.assert_array_equal(result.states, states)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"iterations": 0}, "iterations"),
        ({"growth_rate": 0.0}, "growth_rate"),
        ({"growth_rate": -0.1}, "growth_rate"),
        ({"alpha": 1.0}, "alpha"),
        ({"alpha": 5.0, "gamma": 2.0}, "gamma"),
        ({"growth": "fastest"}, "growth"),
        ({"dead_cell": "zombie"}, "dead_cell"),
        ({"max_step_fraction": 1.5}, "max_step_fraction"),
    ],
)
def test_invalid_pcsa_parameters_name_the_parameter(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PCSAMove(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"iterations": 0}, "iterations"),
        ({"attraction": 0.0}, "attraction"),
        ({"repulsion": 2.0}, "repulsion"),
    ],
)
def test_invalid_gfa_parameters_name_the_parameter(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GFAMove(**kwargs)


def test_gfa_keeps_the_central_dust_and_never_lowers_weights_when_greedy():
    rng = np.random.default_rng(8)
    states = rng.normal(0, 3, size=(50, 2))
    log_target = gaussian_target(np.array([0.5, 0.5]))
    log_weights = log_target(states)
    centre = int(np.argmax(log_weights))
    one = GFAMove(iterations=1)(states, log_weights, MoveContext(log_target), rng)
    np.testing.assert_array_equal(one.states[centre], states[centre])
    result = GFAMove(iterations=3)(states, log_weights, MoveContext(log_target), rng)
    assert np.all(result.log_weights >= log_weights)
    np.testing.assert_allclose(result.log_weights, log_target(result.states))
    assert result.accepted > 0


def test_metropolis_move_leaves_its_target_invariant():
    """Draws from N(2, 0.5²) stay distributed as N(2, 0.5²) after many MH steps."""
    rng = np.random.default_rng(21)
    n = 20_000
    states = rng.normal(2.0, 0.5, size=(n, 1))
    log_target = gaussian_target(np.array([2.0]), scale=0.5)
    log_weights, _ = normalise(np.zeros(n))
    result = MetropolisMove(steps=10, scale=1.0)(states, log_weights, MoveContext(log_target), rng)
    assert abs(result.states.mean() - 2.0) < 4 * 0.5 / math.sqrt(n) * 3
    assert abs(result.states.std() - 0.5) < 0.02
    assert 0.2 < result.accepted / result.proposed < 0.9
    np.testing.assert_array_equal(result.log_weights, log_weights)


def test_metropolis_move_converges_toward_its_target_from_elsewhere():
    rng = np.random.default_rng(1)
    states = rng.normal(0.0, 1.0, size=(5000, 1))
    log_target = gaussian_target(np.array([1.0]), scale=1.0)
    result = MetropolisMove(steps=200, scale=1.0)(
        states, np.zeros(5000), MoveContext(log_target), rng
    )
    assert abs(result.states.mean() - 1.0) < 0.08


def test_the_sorted_nearest_neighbour_search_agrees_with_all_pairs():
    """GFA's nearest neighbour: scalar Euclidean states are sorted, any other space compares
    all pairs; on states without ties both find the same neighbour (batches too)."""
    from pcsa_link.geometry import PoseSpace
    from pcsa_link.pf.moves import _nearest_neighbours

    rng = np.random.default_rng(3)
    states = rng.normal(size=(7, 60, 1)) * 10
    sorted_search = _nearest_neighbours(states, EuclideanSpace())
    all_pairs = _nearest_neighbours(
        np.concatenate([states, np.zeros_like(states), np.zeros_like(states)], -1), PoseSpace()
    )
    np.testing.assert_array_equal(sorted_search, all_pairs)
    gaps = np.abs(states[..., 0][..., None, :] - states[..., 0][..., :, None])
    gaps[..., np.arange(60), np.arange(60)] = np.inf
    np.testing.assert_array_equal(sorted_search, gaps.argmin(-1))
    assert _nearest_neighbours(states[:, :1], EuclideanSpace()).tolist() == [[0]] * 7
