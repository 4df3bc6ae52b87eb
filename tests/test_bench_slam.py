import json

import numpy as np
import pytest

from pcsa_link.algorithms import SLAMAlgorithm
from pcsa_link.bench.slam import SLAMBenchConfig, run_slam_seed, summarise
from pcsa_link.io import load_scenario, to_jsonable
from services.common.cli import main

SHORT = load_scenario("paper-table4").model_copy(update={"max_duration": 25.0, "name": "short"})
CONFIG = SLAMBenchConfig(
    scenarios=("short",),
    seeds=3,
    particles=20,
    algorithms=(SLAMAlgorithm.FASTSLAM2, SLAMAlgorithm.PCSA, SLAMAlgorithm.FASTSLAM1),
    sweep_particles=(5, 20),
    sweep_seeds=2,
    sweep_algorithms=(SLAMAlgorithm.FASTSLAM2,),
    seed=3,
)


def ticking_clock():
    state = {"t": 0.0}

    def clock():
        state["t"] += 0.5
        return state["t"]

    return clock


@pytest.fixture(scope="module")
def result():
    seeds = [run_slam_seed(CONFIG, SHORT, r, ticking_clock()) for r in range(CONFIG.seeds)]
    return summarise(CONFIG, {"short": SHORT}, seeds)


def test_every_seed_has_every_cell_with_finite_metrics(result):
    for seed in result.seeds:
        expected = {(a, 20) for a in CONFIG.algorithms}
        if seed.seed_index < 2:
            expected |= {(SLAMAlgorithm.FASTSLAM2, 5)}
        assert set(seed.metrics) == expected
        for metrics in seed.metrics.values():
            assert np.isfinite([metrics.mean_error, metrics.rmse_x, metrics.landmark_rmse]).all()
            assert metrics.seconds == 0.5  # one tick of the injected clock per run


def test_every_algorithm_filters_the_same_run_from_the_same_random_stream(monkeypatch):
    """Common random numbers: for one seed, every algorithm at N filters the same simulated
    run with a generator in the same state; another seed gets another run and stream."""
    import pcsa_link.bench.slam as bench

    given: dict[int, dict[SLAMAlgorithm, tuple[str, bytes]]] = {}
    make, run = bench.make_slam, bench.filter_run
    current: list[tuple[int, SLAMAlgorithm, str]] = []

    def spy_make(algorithm, scenario, n, rng, association):
        current.append((n, algorithm, str(rng.bit_generator.state)))
        return make(algorithm, scenario, n, rng, association)

    def spy_run(slam, simulated, scenario, clock):
        n, algorithm, state = current[-1]
        if n == CONFIG.particles:
            given.setdefault(seed[0], {})[algorithm] = (state, simulated.measured_speeds.tobytes())
        return run(slam, simulated, scenario, clock)

    monkeypatch.setattr(bench, "make_slam", spy_make)
    monkeypatch.setattr(bench, "filter_run", spy_run)
    seed = [0]
    for seed[0] in (0, 1):
        bench.run_slam_seed(CONFIG, SHORT, seed[0], ticking_clock())
    for index in (0, 1):
        draws = list(given[index].values())
        assert set(given[index]) == set(CONFIG.algorithms)
        assert all(d == draws[0] for d in draws), f"seed {index}: algorithms drew differently"
    first, second = next(iter(given[0].values())), next(iter(given[1].values()))
    assert first[0] != second[0] and first[1] != second[1]


def test_common_random_numbers_and_determinism(result):
    again = run_slam_seed(CONFIG, SHORT, 1, ticking_clock())
    original = next(s for s in result.seeds if s.seed_index == 1)
    for key, metrics in original.metrics.items():
        assert metrics.mean_error == again.metrics[key].mean_error


def test_paired_comparison_and_json(result):
    comparison = result.versus_baseline("short", SLAMAlgorithm.PCSA, "mean_error")
    assert comparison.n == 3
    data = json.loads(json.dumps(to_jsonable(result.to_dict()), allow_nan=False))
    table = data["scenarios"]["short"]["table5_6"]
    assert set(table) == {a.value for a in CONFIG.algorithms}
    assert data["scenarios"]["short"]["particle_sweep"]["fastslam2"]["5"]["mean_error"]["n"] == 2


def test_the_sweep_uses_the_same_seeds_at_every_particle_count(result):
    # N = 20 is also the main runs' N: the main table has 3 seeds, the sweep its first 2
    assert result.summary("short", SLAMAlgorithm.FASTSLAM2, 20, "mean_error").n == 3
    assert result.sweep_summary("short", SLAMAlgorithm.FASTSLAM2, 20, "mean_error").n == 2
    assert result.sweep_summary("short", SLAMAlgorithm.FASTSLAM2, 5, "mean_error").n == 2
    data = result.to_dict()["scenarios"]["short"]["particle_sweep"]["fastslam2"]
    assert data["20"]["mean_error"]["n"] == data["5"]["mean_error"]["n"] == 2


def test_traces_are_kept_for_seed_zero_only(result):
    for seed in result.seeds:
        assert bool(seed.traces) == (seed.seed_index == 0)
    seed0 = result.seed_zero("short")
    assert seed0.truth is not None
    assert seed0.traces[SLAMAlgorithm.FASTSLAM2].estimates.shape == (seed0.truth.shape[0] - 1, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seeds": 1}, "seeds"),
        ({"algorithms": ("pcsa-fastslam2",)}, "fastslam2"),
        ({"algorithms": ("fastslam2", "fastslam9")}, "algorithm must be one of"),
        ({"association": "guess"}, "association"),
        ({"scenarios": ()}, "scenarios"),
    ],
)
def test_invalid_configuration_is_rejected_with_a_reason(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SLAMBenchConfig(**kwargs)


def test_bench_slam_command_writes_json_figures_tum_and_report(tmp_path, capsys):
    scenario_file = tmp_path / "tiny.json"
    scenario_file.write_text(
        json.dumps(
            {
                **json.loads(SHORT.model_dump_json()),
                "name": "tiny",
                "max_duration": 15.0,
            }
        )
    )
    out = tmp_path / "out"
    code = main(
        [
            "bench",
            "slam",
            "--scenarios",
            str(scenario_file),
            "--seeds",
            "2",
            "--particles",
            "10",
            "--algorithms",
            "fastslam2,pcsa-fastslam2",
            "--sweep-particles",
            "5,10",
            "--sweep-seeds",
            "2",
            "--workers",
            "2",
            "--no-progress",
            "--json",
            str(out / "slam.json"),
            "--plot",
            str(out / "fig"),
            "--tum",
            str(out / "tum"),
            "--report",
            str(out / "results.md"),
        ]
    )
    assert code == 0
    assert "tiny: mean ± 95% CI over 2 seeds" in capsys.readouterr().out
    assert json.loads((out / "slam.json").read_text())["config"]["particles"] == 10
    assert len(list((out / "fig").glob("*.png"))) == 4
    truth = np.loadtxt(out / "tum" / "tiny_truth.tum")
    estimate = np.loadtxt(out / "tum" / "tiny_fastslam2.tum")
    assert truth.shape[1] == 8 and truth.shape == estimate.shape
    np.testing.assert_allclose(np.linalg.norm(truth[:, 4:], axis=1), 1.0, atol=1e-5)
    assert np.all(np.diff(truth[:, 0]) > 0)
    page = (out / "results.md").read_text()
    assert "## Scenario `tiny`" in page and "fig/slam_tiny_trajectories.png" in page


def test_bench_slam_rejects_an_unknown_scenario(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "slam", "--scenarios", "narnia", "--no-progress"])
    assert exit_info.value.code == 2
    assert "unknown scenario 'narnia'" in capsys.readouterr().err


def test_unknown_association_is_paired_with_known_and_counts_landmarks():
    config = SLAMBenchConfig(
        scenarios=("short",),
        seeds=2,
        particles=20,
        algorithms=(SLAMAlgorithm.FASTSLAM2,),
        sweep_seeds=0,
        association="unknown",
        seed=3,
    )
    seeds = [run_slam_seed(config, SHORT, r, ticking_clock()) for r in range(config.seeds)]
    result = summarise(config, {"short": SHORT}, seeds)
    for seed in seeds:
        unknown = seed.metrics[(SLAMAlgorithm.FASTSLAM2, 20)]
        known = seed.known_metrics[SLAMAlgorithm.FASTSLAM2]
        # the same simulated run: the same landmarks seen; known ids map exactly those
        assert unknown.landmarks_seen == known.landmarks_seen > 0
        assert known.landmark_count_error == 0
    errors = result.landmark_count_errors("short", SLAMAlgorithm.FASTSLAM2)
    assert errors.shape == (2,)
    paired = result.versus_known("short", SLAMAlgorithm.FASTSLAM2, "mean_error")
    assert paired.n == 2
    data = to_jsonable(result.to_dict())["scenarios"]["short"]["landmark_count"]["fastslam2"]
    assert data["mapped_minus_seen"] == errors.tolist()
    assert data["paired_vs_known"]["mean_error"]["n"] == 2
    table = result.to_dict()
    assert table["config"]["association"] == "unknown"


def test_known_association_benches_have_no_known_reference_runs(result):
    assert all(not seed.known_metrics for seed in result.seeds)
    assert (
        result.to_dict()["scenarios"]["short"]["landmark_count"]["fastslam2"]["within_one"] == 1.0
    )
