"""``make test`` runs its steps through ci/run-steps.sh: a failure names the failing step, the
steps that passed and the steps that did not run, and exits with make's failure code."""

import os
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "ci" / "run-steps.sh"


def run_steps(tmp_path, *steps):
    (tmp_path / "Makefile").write_text(
        "first:\n\t@echo first ran\nbroken:\n\t@exit 3\nlast:\n\t@echo last ran\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    return subprocess.run(
        ["bash", str(SCRIPT), *steps],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


def test_a_failing_step_is_named_with_what_did_not_run(tmp_path):
    result = run_steps(tmp_path, "first", "broken", "last")
    assert result.returncode == 2  # make's code for a failed recipe
    assert "first ran" in result.stdout and "last ran" not in result.stdout
    assert "make test FAILED at step 'broken' (exit 2" in result.stderr
    assert "passed: first" in result.stderr
    assert "not run: last" in result.stderr


def test_all_steps_passing_says_so(tmp_path):
    result = run_steps(tmp_path, "first", "last")
    assert result.returncode == 0
    assert "all 2 steps passed: first last" in result.stdout
