"""What a results page says a reader may expect when re-running its command.

Accuracy figures come from seeded generators and are bit-exact on one machine and library
build; across CPUs and builds the round-off differs and chaotic filters amplify it, so only
summaries over seeds carry over, within their intervals (docs/algorithms.md,
Reproducibility). Timings belong to the machine and moment that printed them.
"""

from __future__ import annotations

__all__ = ["ACCURACY_REPRODUCIBILITY", "TIMING_REPRODUCIBILITY"]

ACCURACY_REPRODUCIBILITY = (
    "Reproducibility: on the machine and library build that printed this page, its command "
    "prints the same figures again, bit for bit (every random draw comes from a seeded "
    "generator). On another CPU or build the round-off differs and the chaotic filters "
    "amplify it: single seeds' figures can change, sometimes by metres, and the summaries "
    "over seeds are statistical: expect them again within their intervals, not to the "
    "printed digit (docs/algorithms.md, Reproducibility)."
)
TIMING_REPRODUCIBILITY = (
    "Reproducibility: timings are of the machine named above under whatever else it ran; a "
    "re-run prints other figures. Compare ratios and medians, not single figures."
)
