import itertools
import json

import numpy as np
import pytest

from pcsa_link.algorithms import PFAlgorithm
from pcsa_link.bench.pf import PFBenchConfig, batch_size, run_pf_benchmark
from pcsa_link.io import to_jsonable
from pcsa_link.present.pf_page import pf_sentence

SMALL = PFBenchConfig(
    runs=4,
    particles=(20, 40),
    curve_particles=(10, 20, 40),
    curve_runs=3,
    steps=25,
    seed=5,
    ess_particles=40,
    snapshot_particles=20,
    snapshot_times=(2, 10, 25),
)


def fake_clock(step=0.001):
    ticks = itertools.count()
    return lambda: next(ticks) * step


@pytest.fixture(scope="module")
def small_result():
    return run_pf_benchmark(SMALL, clock=fake_clock())


def test_every_cell_has_its_runs_and_finite_metrics(small_result):
    for (_algorithm, n), cell in small_result.cells.items():
        assert cell.rmse.shape == (SMALL.runs_for(n),)
        assert np.all(np.isfinite(cell.rmse)) and np.all(cell.rmse > 0)
        assert np.all((cell.mean_ess >= 1) & (cell.mean_ess <= n))
        assert cell.ess_curve.shape == (SMALL.steps,)
    assert (PFAlgorithm.PCSA, 10) in small_result.cells
    assert (PFAlgorithm.PCSA_ESS, 10) not in small_result.cells  # curve uses the paper's four


def test_timings_come_from_the_injected_clock(small_result):
    # the fake clock advances one tick per call and is read twice per batch of runs; a run's
    # time is its batch's divided by the runs in it (one batch per cell at these sizes)
    for (_, n), cell in small_result.cells.items():
        assert batch_size(n) >= SMALL.runs_for(n)
        np.testing.assert_allclose(cell.seconds, 0.001 / SMALL.runs_for(n))


def test_snapshots_cover_every_algorithm_and_time(small_result):
    seen = {(s.algorithm, s.t) for s in small_result.snapshots}
    assert seen == {(a, t) for a in SMALL.algorithms for t in SMALL.snapshot_times}
    for snap in small_result.snapshots:
        assert snap.states.shape == (SMALL.snapshot_particles,)
        assert np.isclose(snap.weights.sum(), 1.0)


def test_results_serialise_to_strict_json(small_result):
    text = json.dumps(to_jsonable(small_result.to_dict()), allow_nan=False)
    data = json.loads(text)
    assert set(data["table1_rmse"]) == {a.value for a in SMALL.algorithms}
    assert data["paired_vs_pf"]["pcsa-pf"]["40"]["n"] == SMALL.runs
    assert len(data["table3_ess"]["pf"]["over_time"]) == SMALL.steps


def test_every_algorithm_filters_the_same_data_from_the_same_random_stream(monkeypatch):
    """Common random numbers: at each N and batch, every algorithm's filter gets a generator
    in the same state and the same observations; other batches and Ns get other streams."""
    import pcsa_link.bench.pf as bench

    given: dict[tuple[str, int], list[tuple[str, bytes]]] = {}
    make, run = bench.make_filter, bench.run_filter

    def spy_make(algorithm, model, n, rng, runs):
        state = str(rng.bit_generator.state)
        given.setdefault((algorithm.value, n), []).append([state])
        return make(algorithm, model, n, rng, runs=runs)

    def spy_run(particle_filter, observations, observer):
        last = list(given.values())[-1][-1]
        last.append(observations.tobytes())
        return run(particle_filter, observations, observer)

    monkeypatch.setattr(bench, "make_filter", spy_make)
    monkeypatch.setattr(bench, "run_filter", spy_run)
    bench.run_pf_benchmark(SMALL, clock=fake_clock())
    for n in SMALL.particles:
        streams = [given[(a.value, n)] for a in SMALL.algorithms]
        assert all(s == streams[0] for s in streams), f"N = {n}: algorithms drew differently"
    states = {batch[0] for batches in given.values() for batch in batches}
    assert len(states) == len({(n, len(b)) for (_, n), b in given.items()}) >= 2


def test_common_random_numbers_and_determinism(small_result):
    again = run_pf_benchmark(SMALL, clock=fake_clock())
    for key, cell in small_result.cells.items():
        np.testing.assert_array_equal(cell.rmse, again.cells[key].rmse)
    from dataclasses import replace

    other_seed = run_pf_benchmark(replace(SMALL, seed=6), clock=fake_clock())
    assert not np.array_equal(
        other_seed.cells[(PFAlgorithm.PF, 20)].rmse, small_result.cells[(PFAlgorithm.PF, 20)].rmse
    )


def test_paired_comparison_against_pf_is_zero_for_pf_itself(small_result):
    comparison = small_result.versus_pf(PFAlgorithm.PF, 20)
    assert comparison.difference.mean == 0.0 and comparison.t_pvalue == 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"runs": 1}, "runs"),
        ({"particles": (0,)}, "particles"),
        ({"algorithms": ("pcsa-pf",)}, "must include 'pf'"),
        ({"algorithms": ("pf", "magic")}, "algorithm must be one of"),
        ({"snapshot_times": (0,)}, "snapshot_times"),
        ({"form": "cubic"}, "form"),
    ],
)
def test_invalid_configuration_is_rejected_with_a_reason(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PFBenchConfig(**kwargs)


@pytest.mark.parametrize(
    ("helped", "hurt", "sentence"),
    [
        ([], [30, 50], "has a significantly higher RMSE than PF at every particle count tested "
         "(N = 30 and 50)"),
        ([], [], "is not distinguishable from PF at any particle count tested (N = 30 and 50)"),
        ([30], [], "has a significantly lower RMSE than PF at N = 30 and is not "
         "distinguishable from it at N = 50"),
        ([50], [30], "has a significantly higher RMSE than PF at N = 30 and a significantly "
         "lower one at N = 50"),
    ],
)  # fmt: skip
def test_the_pcsa_verdict_reads_as_a_sentence(helped, hurt, sentence):
    assert pf_sentence(helped, hurt, [30, 50]) == sentence
