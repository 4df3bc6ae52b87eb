"""Stepping a SLAM filter through a simulated run: the one run loop.

``step_through(slam, run)`` yields one ``Step`` per control step after the filter has taken it
(prediction with the measured control, then the update with the scan released at that step,
if any), so the benchmark, the consistency check and the cost profile each consume the same
loop and collect what they need (estimates, NEES, timings) outside it. With a clock, each step
carries the time its prediction and its update took.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

from pcsa_link.fastslam import FastSLAM, UpdateReport
from pcsa_link.simulation import Scan, SimulatedRun

__all__ = ["Step", "step_through"]

Clock = Callable[[], float]


@dataclass(frozen=True)
class Step:
    """Control step ``index`` (0-based) of a run, taken; its state is the filter's now."""

    index: int
    time: float  # simulated seconds at its end, (index + 1)·dt
    scan: Scan | None  # the scan released at its end, if any
    report: UpdateReport | None  # the filter's report on that scan
    predict_seconds: float = 0.0  # with a clock: wall time of the prediction
    update_seconds: float = 0.0  # with a clock: wall time of the update (0 without a scan)


def step_through(
    slam: FastSLAM, run: SimulatedRun, steps: int | None = None, clock: Clock | None = None
) -> Iterator[Step]:
    """Predict and update ``slam`` over the first ``steps`` control steps of ``run`` (all by
    default), yielding after each."""
    scans = run.scans_by_step()
    count = run.steps if steps is None else min(steps, run.steps)
    for k in range(count):
        t0 = clock() if clock else 0.0
        slam.predict(float(run.measured_speeds[k]), float(run.measured_steers[k]), run.dt)
        t1 = clock() if clock else 0.0
        scan = scans.get(k + 1)
        report = None if scan is None else slam.update(scan.measurements, scan.landmark_ids)
        t2 = clock() if clock else 0.0
        yield Step(k, (k + 1) * run.dt, scan, report, t1 - t0, t2 - t1)
