import math

import numpy as np
import pytest

from pcsa_link.algorithms import PFAlgorithm, make_filter
from pcsa_link.pf.filter import ParticleFilter, run_filter
from pcsa_link.pf.models import GrowthModel, LinearGaussianModel, kalman_filter, simulate
from pcsa_link.pf.moves import MetropolisMove, MoveResult, MoveStage, PCSAMove
from pcsa_link.pf.resampling import ResamplingRule
from pcsa_link.pf.weights import log_sum_exp

LINEAR = LinearGaussianModel.scalar(a=0.9, q=1.0, c=1.0, r=1.0, p0=1.0)


def kalman_gap(n_particles, seeds, move=None):
    """RMS over t and seeds of (PF mean − Kalman mean), and the mean Kalman variance."""
    squared, variances = [], []
    for seed in seeds:
        _, y = simulate(LINEAR, 50, np.random.default_rng([seed, 0]))
        kf_means, kf_covs = kalman_filter(LINEAR, y)
        pf = ParticleFilter(LINEAR, n_particles, np.random.default_rng([seed, 1]), move=move)
        run = run_filter(pf, y)
        squared.append((run.estimates[:, 0] - kf_means[:, 0]) ** 2)
        variances.append(kf_covs[:, 0, 0])
    return math.sqrt(np.mean(squared)), float(np.mean(variances))


@pytest.mark.parametrize("move", [None, MetropolisMove()], ids=["sir", "resample-move"])
def test_particle_filter_mean_matches_kalman_filter_within_a_tolerance_shrinking_with_n(move):
    seeds = range(6)
    gaps = {}
    for n in (100, 1600):
        gap, variance = kalman_gap(n, seeds, move)
        # Monte Carlo error of a weighted mean: about sqrt(P/N_eff), N_eff ≥ N/2 here
        assert gap < 4.0 * math.sqrt(variance / n), (n, gap)
        gaps[n] = gap
    assert gaps[1600] < gaps[100] / 2  # 16× the particles: about 4× smaller


def test_weights_stay_normalised_at_every_step_for_every_algorithm():
    model = GrowthModel()
    _, y = simulate(model, 30, np.random.default_rng(0))
    for algorithm in PFAlgorithm:
        pf = make_filter(algorithm, model, 50, np.random.default_rng(1))
        for t, obs in enumerate(y, start=1):
            record = pf.step(t, obs)
            assert math.isclose(log_sum_exp(pf.log_weights), 0.0, abs_tol=1e-9)
            assert 1.0 - 1e-9 <= record.ess <= 50 + 1e-9
            assert np.all(np.isfinite(pf.states))


@pytest.mark.parametrize("algorithm", list(PFAlgorithm))
def test_same_seed_gives_the_same_numbers(algorithm):
    model = GrowthModel()
    _, y = simulate(model, 40, np.random.default_rng(7))
    runs = [
        run_filter(make_filter(algorithm, model, 60, np.random.default_rng(3)), y) for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].estimates, runs[1].estimates)
    np.testing.assert_array_equal(runs[0].ess, runs[1].ess)
    other = run_filter(make_filter(algorithm, model, 60, np.random.default_rng(4)), y)
    assert not np.array_equal(runs[0].estimates, other.estimates)


def test_never_resampling_keeps_the_weights_and_always_resampling_resets_them():
    model = GrowthModel()
    _, y = simulate(model, 5, np.random.default_rng(0))
    never = ParticleFilter(model, 30, np.random.default_rng(0), ResamplingRule(policy="never"))
    always = ParticleFilter(model, 30, np.random.default_rng(0), ResamplingRule(policy="always"))
    for t, obs in enumerate(y, start=1):
        assert not never.step(t, obs).resampled
        assert always.step(t, obs).resampled
        np.testing.assert_allclose(always.log_weights, -math.log(30))


def test_pcsa_filter_reports_move_statistics():
    model = GrowthModel()
    _, y = simulate(model, 20, np.random.default_rng(0))
    run = run_filter(ParticleFilter(model, 40, np.random.default_rng(0), move=PCSAMove()), y)
    assert 0.0 < run.acceptance <= 1.0


@pytest.mark.parametrize("n", [0, -5])
def test_particle_count_below_one_is_rejected(n):
    with pytest.raises(ValueError, match="n_particles must be an integer ≥ 1"):
        ParticleFilter(GrowthModel(), n, np.random.default_rng(0))


class _ScaleSpy:
    """A move that does nothing but check the weights it is given against its target."""

    stage = MoveStage.BEFORE_RESAMPLING
    name = "spy"

    def __init__(self):
        self.gaps = []

    def __call__(self, states, log_weights, context, rng):
        self.gaps.append(np.max(np.abs(context.log_target(states) - log_weights)))
        return MoveResult(states, log_weights, 0, 0, 0)


def test_a_weighted_move_sees_current_weights_on_its_targets_scale():
    """PCSA keeps a moved state when its weight beats the current one (eq. 12–13): both must
    be the same unnormalised log-weight, or every comparison is biased by the normaliser
    (it was, before the schedule was shared: the current weights came normalised)."""
    from pcsa_link.algorithms import SLAMAlgorithm, make_slam
    from pcsa_link.io import load_scenario
    from pcsa_link.runs import step_through
    from pcsa_link.world.simulation import simulate_run

    spy = _ScaleSpy()
    model = GrowthModel()
    _, y = simulate(model, 30, np.random.default_rng(0))
    run_filter(ParticleFilter(model, 50, np.random.default_rng(1), move=spy), y)
    assert len(spy.gaps) == 30 and max(spy.gaps) < 1e-9
    slam_spy = _ScaleSpy()
    scenario = load_scenario("yard-loop")
    slam = make_slam(SLAMAlgorithm.FASTSLAM2, scenario, 20, np.random.default_rng(2))
    slam.config.__dict__["move"] = slam_spy  # the same filter, the spy as its move step
    for _ in step_through(slam, simulate_run(scenario, np.random.default_rng(3)), 200):
        pass
    assert len(slam_spy.gaps) > 10 and max(slam_spy.gaps) < 1e-9


@pytest.mark.parametrize("algorithm", list(PFAlgorithm))
def test_one_particle_set_stepped_as_a_batch_is_the_single_filter(algorithm):
    """R particle sets step as one array (the benchmark's speed); with R = 1 the batch draws
    the same numbers in the same order as the single filter, so it gives the same run."""
    model = GrowthModel()
    _, y = simulate(model, 30, np.random.default_rng(5))
    single = run_filter(make_filter(algorithm, model, 40, np.random.default_rng(6)), y)
    batch = run_filter(make_filter(algorithm, model, 40, np.random.default_rng(6), runs=1), y[None])
    np.testing.assert_allclose(batch.estimates[0], single.estimates, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(batch.ess[0], single.ess, rtol=1e-9)
    assert batch.resample_count[0] == single.resample_count


@pytest.mark.parametrize(
    "algorithm", [PFAlgorithm.PF, PFAlgorithm.PCSA, PFAlgorithm.GFA, PFAlgorithm.RESAMPLE_MOVE]
)
def test_a_batch_of_runs_filters_as_well_as_the_runs_one_by_one(algorithm):
    """Each row of a batch is its own filter: on 60 simulated runs the batched RMSE and the
    one-by-one RMSE agree within their standard errors (different draws, same law)."""
    model = GrowthModel()
    data = [simulate(model, 40, np.random.default_rng(100 + r)) for r in range(60)]
    truth = np.stack([d[0][1:, 0] for d in data])
    y = np.stack([d[1] for d in data])
    batch = run_filter(make_filter(algorithm, model, 50, np.random.default_rng(1), runs=60), y)
    batched = np.sqrt(np.mean((batch.estimates[..., 0] - truth) ** 2, axis=1))
    one_by_one = np.array(
        [
            np.sqrt(
                np.mean(
                    (
                        run_filter(
                            make_filter(algorithm, model, 50, np.random.default_rng(r)), y[r]
                        ).estimates[:, 0]
                        - truth[r]
                    )
                    ** 2
                )
            )
            for r in range(60)
        ]
    )
    assert len(set(np.round(batched, 9))) > 50  # the rows are not copies of one another
    se = np.hypot(batched.std(ddof=1), one_by_one.std(ddof=1)) / np.sqrt(60)
    assert abs(batched.mean() - one_by_one.mean()) < 4 * se
