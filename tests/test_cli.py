import json
import subprocess
import sys

import pytest

from services.common.cli import build_parser, main


def test_top_level_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "bench" in out and "pcsa-link" in out


def test_bench_pf_help_explains_its_options(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "pf", "--help"])
    out = capsys.readouterr().out
    for option in ("--form", "--runs", "--particles", "--seed", "--json", "--plot", "--report"):
        assert option in out


def test_bench_pf_writes_json_figures_and_a_results_page(tmp_path, capsys):
    json_path, plots, report = tmp_path / "pf.json", tmp_path / "fig", tmp_path / "docs" / "r.md"
    code = main(
        [
            "bench",
            "pf",
            "--runs",
            "3",
            "--particles",
            "10,20",
            "--curve-particles",
            "10,20",
            "--curve-runs",
            "2",
            "--steps",
            "15",
            "--ess-particles",
            "20",
            "--snapshot-particles",
            "10",
            "--snapshot-times",
            "2,15",
            "--seed",
            "1",
            "--no-progress",
            "--json",
            str(json_path),
            "--plot",
            str(plots),
            "--report",
            str(report),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "Table 1" in out and "pcsa-pf" in out
    data = json.loads(json_path.read_text())
    assert data["config"]["runs"] == 3
    pngs = sorted(p.name for p in plots.glob("*.png"))
    assert len(pngs) == 4
    assert all((plots / name).read_bytes().startswith(b"\x89PNG") for name in pngs)
    page = report.read_text()
    assert "## What we found" in page and "../fig/pf_fig2_rmse_vs_n.png" in page


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bench", "pf", "--algorithms", "pf,warp"], "unknown algorithm(s) warp"),
        (["bench", "pf", "--particles", "ten"], "comma-separated integers"),
        (["bench", "pf", "--runs", "1", "--no-progress"], "runs must be an integer ≥ 2"),
    ],
)
def test_bad_arguments_exit_2_with_a_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_console_script_entry_point_runs():
    result = subprocess.run(
        [sys.executable, "-m", "services.common.cli", "bench", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0
    assert "pf" in result.stdout


def test_a_parser_is_built_for_its_command_and_carries_nothing_to_the_next():
    """build_parser gives the full parser only to the command named (the others are one-line
    stand-ins), and a parser built for one command leaves no trace in the next one built."""
    argv = ["bench", "pf", "--runs", "3"]
    assert build_parser(argv).parse_args(argv).runs == 3
    robot = build_parser(["robot"])
    assert robot.parse_args(["robot", "--time-scale", "2"]).time_scale == "2"
    with pytest.raises(SystemExit) as exit_info:  # bench is a stand-in in robot's parser
        robot.parse_args(argv)
    assert exit_info.value.code == 2
    assert build_parser(argv).parse_args(argv).runs == 3


HEAVY = ("numba", "scipy", "matplotlib", "zenoh", "uvicorn", "gtsam", "foxglove")
COMMANDS = [
    ["up"], ["estimator"], ["link"], ["robot"], ["teleop"], ["record"], ["hub"], ["foxglove"],
    ["replay"], ["recover"], ["export"], ["healthcheck"], ["api"], ["keys"], ["bench", "pf"],
    ["bench", "slam"], ["bench", "scale"], ["bench", "nees"], ["bench", "link"],
    ["bench", "live"], ["bench", "record"], ["bench", "chaos"], ["bench", "view"],
    ["bench", "fleet"],
]  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_help_imports_no_heavy_module(command):
    """--help builds only its own command's parser; the compiler, the statistics, the plots,
    Zenoh and the HTTP server are imported where they are used, so help comes at once."""
    probe = (
        "import sys\n"
        "from services.common.cli import main\n"
        "try:\n"
        f"    main({[*command, '--help']!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    assert result.stdout.strip().splitlines()[-1] == "[]", result.stdout[-500:]


def test_up_help_lists_the_valid_names(capsys):
    with pytest.raises(SystemExit):
        main(["up", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in ("bailey-webmap", "paper-table4", "yard-loop", "wifi-edge", "satellite"):
        assert name in text
    assert "pcsa-fastslam2" in text and "rm-fastslam2" in text


@pytest.mark.parametrize(
    "kind, config",
    [
        ("pf", "pcsa_link.bench.pf:PFBenchConfig"),
        ("slam", "pcsa_link.bench.slam:SLAMBenchConfig"),
        ("scale", "pcsa_link.bench.scale:ScaleConfig"),
    ],
)
def test_bench_options_are_generated_from_their_config_dataclass(kind, config):
    """Every config field is an option; parsing no option gives the dataclass's own defaults,
    and an option reaches its field."""
    import dataclasses
    import importlib

    from services.common.cli import build_parser
    from services.common.options import config_from_args

    module, name = config.split(":")
    cls = getattr(importlib.import_module(module), name)
    parser = build_parser(["bench", kind])
    args = parser.parse_args(["bench", kind])
    assert config_from_args(cls, args) == cls()
    for field in dataclasses.fields(cls):
        assert hasattr(args, field.name), f"bench {kind} lacks --{field.name.replace('_', '-')}"
    changed = parser.parse_args(["bench", kind, "--seed", "12345"])
    assert config_from_args(cls, changed) == dataclasses.replace(cls(), seed=12345)
