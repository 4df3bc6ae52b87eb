"""What a link profile says: the impairments of one direction of the link, as data.

A ``LinkProfile`` is a frozen pydantic model (the link service's API takes and returns it);
every number is finite and bounded (the limits below, docs/link.md). ``preset(name)`` gives
the named profiles. ``pcsa_link.radio.emulator`` applies a profile to messages.
"""

from __future__ import annotations

import enum
import math
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    model_validator,
)

__all__ = [
    "MAX_DELAY_MS",
    "MAX_OUTAGES",
    "MAX_QUEUE",
    "MAX_RATE_BPS",
    "MAX_SEED",
    "MIN_RATE_BPS",
    "MIN_SLOT_MS",
    "PRESETS",
    "Delay",
    "DelayDistribution",
    "FourStateLoss",
    "GilbertElliottLoss",
    "LinkProfile",
    "NoLoss",
    "Radio",
    "RandomLoss",
    "Rate",
    "Reorder",
    "Slot",
    "preset",
]


Probability = Annotated[StrictFloat, Field(ge=0.0, le=1.0)]


class _Model(BaseModel):
    # every number finite: nan and inf are refused with the field named (422 over the API); every
    # number and flag strict: a JSON boolean is not a number, nor a string a float (as the schema)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# Limits of the profile fields (docs/link.md): wide enough for any radio worth emulating,
# narrow enough that no value can overflow a clock or stall the delivery loop.
MAX_DELAY_MS = 60_000.0  # one minute of latency or jitter
MIN_RATE_BPS = 100.0  # a 1 kB message then takes 80 s: slow, but it still arrives
MAX_RATE_BPS = 1e12
MIN_SLOT_MS = 0.1
MAX_QUEUE = 1_000_000
MAX_OUTAGES = 1_000
MAX_SEED = 2**53 - 1  # the largest integer every JSON parser keeps exactly


class NoLoss(_Model):
    kind: Literal["none"] = "none"


class RandomLoss(_Model):
    """Independent loss with probability ``probability``; netem's ``loss random p c``."""

    kind: Literal["random"] = "random"
    probability: Probability
    correlation: Probability = 0.0


class GilbertElliottLoss(_Model):
    """netem ``loss gemodel p r 1-h 1-k``: p good→bad, r bad→good, loss 1-h in bad, 1-k in good.

    Stationary share of the bad state p/(p+r); with 1-h = 1 and 1-k = 0 that is the loss
    rate and the mean loss burst is 1/r messages.
    """

    kind: Literal["gilbert-elliott"] = "gilbert-elliott"
    p: Probability
    r: Probability | None = None  # netem's default: 1 - p
    loss_bad: Probability = 1.0  # 1 - h
    loss_good: Probability = 0.0  # 1 - k

    @property
    def recovery(self) -> float:
        return 1.0 - self.p if self.r is None else self.r


class FourStateLoss(_Model):
    """netem ``loss state p13 p31 p32 p23 p14`` (Salsano et al.'s GI model): states 1 (sent,
    gap), 2 (sent, burst), 3 (lost, burst), 4 (lost, isolated in a gap)."""

    kind: Literal["markov4"] = "markov4"
    p13: Probability
    p31: Probability = 1.0
    p32: Probability = 0.0
    p23: Probability = 0.0
    p14: Probability = 0.0

    @model_validator(mode="after")
    def _rows_sum_to_at_most_one(self) -> FourStateLoss:
        if self.p13 + self.p14 > 1.0:
            raise ValueError("p13 + p14 must be ≤ 1 (transitions out of state 1)")
        if self.p31 + self.p32 > 1.0:
            raise ValueError("p31 + p32 must be ≤ 1 (transitions out of state 3)")
        return self


LossModel = Annotated[
    NoLoss | RandomLoss | GilbertElliottLoss | FourStateLoss, Field(discriminator="kind")
]


class DelayDistribution(enum.StrEnum):
    UNIFORM = "uniform"  # mean ± jitter
    NORMAL = "normal"  # jitter is the standard deviation
    PARETO = "pareto"  # Pareto (shape 3) scaled to zero mean, standard deviation = jitter
    PARETONORMAL = "paretonormal"  # netem's mix: 1/4 normal + 3/4 pareto, same scaling


class Delay(_Model):
    mean_ms: StrictFloat = Field(0.0, ge=0.0, le=MAX_DELAY_MS)
    jitter_ms: StrictFloat = Field(0.0, ge=0.0, le=MAX_DELAY_MS)
    distribution: DelayDistribution = DelayDistribution.NORMAL
    correlation: Probability = 0.0


class Reorder(_Model):
    """netem ``reorder p gap g``: every g-th message is sent at once with probability p."""

    probability: Probability = 0.0
    gap: StrictInt = Field(1, ge=1, le=MAX_QUEUE)


class Rate(_Model):
    bits_per_second: StrictFloat = Field(ge=MIN_RATE_BPS, le=MAX_RATE_BPS)
    overhead_bytes: StrictInt = Field(0, ge=0, le=65_535)
    queue_limit: StrictInt = Field(1000, ge=1, le=MAX_QUEUE)  # messages waiting; beyond: tail drop


class Slot(_Model):
    """netem ``slot min max packets n``: a slot opens every U(min, max) ms and releases up to
    ``packets`` waiting messages."""

    min_ms: StrictFloat = Field(ge=MIN_SLOT_MS, le=MAX_DELAY_MS)
    max_ms: StrictFloat = Field(ge=MIN_SLOT_MS, le=MAX_DELAY_MS)
    packets: StrictInt = Field(16, ge=1, le=MAX_QUEUE)

    @model_validator(mode="after")
    def _ordered(self) -> Slot:
        if self.max_ms < self.min_ms:
            raise ValueError("max_ms must be ≥ min_ms")
        return self


class Radio(_Model):
    """Log-distance path loss with shadowing (Gazebo RFComms and ns-3 style)."""

    base_station: tuple[StrictFloat, StrictFloat] = (0.0, 0.0)
    tx_power_dbm: StrictFloat = Field(20.0, ge=-100.0, le=100.0)
    # path loss at 1 m (2.4 GHz free space ≈ 40 dB)
    reference_loss_db: StrictFloat = Field(40.0, ge=0.0, le=200.0)
    path_loss_exponent: StrictFloat = Field(3.0, gt=0.0, le=10.0)
    shadowing_sd_db: StrictFloat = Field(4.0, ge=0.0, le=50.0)
    noise_floor_dbm: StrictFloat = Field(-95.0, ge=-200.0, le=0.0)
    max_range_m: StrictFloat = Field(300.0, gt=0.0, le=1e7)

    def mean_snr_db(self, distance: float) -> float:
        path_loss = self.reference_loss_db + 10.0 * self.path_loss_exponent * math.log10(
            max(distance, 1.0)
        )
        return self.tx_power_dbm - path_loss - self.noise_floor_dbm


class LinkProfile(_Model):
    """Everything one direction of the link does to a message. All fields are optional."""

    loss: LossModel = NoLoss()
    delay: Delay = Delay()
    duplicate: Probability = 0.0
    corrupt: Probability = 0.0
    reorder: Reorder = Reorder()
    rate: Rate | None = None
    slot: Slot | None = None
    radio: Radio | None = None
    # [start, end) in the link's seconds
    outages: list[tuple[StrictFloat, StrictFloat]] = Field(
        default_factory=list, max_length=MAX_OUTAGES
    )
    down: StrictBool = False
    seed: StrictInt = Field(0, ge=0, le=MAX_SEED)
    # per message kind (the last key segment: cmd, odom, scan, status): a profile of its own
    kinds: dict[Annotated[str, Field(pattern=r"^[a-z]{1,16}$")], LinkProfile] = Field(
        default_factory=dict, max_length=8
    )

    @model_validator(mode="after")
    def _outages_ordered(self) -> LinkProfile:
        for start, end in self.outages:
            if not (math.isfinite(start) and math.isfinite(end) and end > start):
                raise ValueError(f"outage window ({start}, {end}) must have end > start")
        for kind, profile in self.kinds.items():
            if profile.kinds:
                raise ValueError(f"kinds.{kind} cannot have kinds of its own")
        return self


def preset(name: str) -> LinkProfile:
    """A named profile; ValueError listing the valid names otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown link preset {name!r}; valid: {', '.join(PRESETS)}") from None


PRESETS: dict[str, LinkProfile] = {
    "perfect": LinkProfile(),
    # good indoor Wi-Fi: a few ms, rare isolated losses
    "wifi-good": LinkProfile(
        loss=RandomLoss(probability=0.005), delay=Delay(mean_ms=3.0, jitter_ms=1.0)
    ),
    # Wi-Fi at the edge of coverage: bursty loss, aggregation, jitter
    "wifi-edge": LinkProfile(
        loss=GilbertElliottLoss(p=0.02, r=0.25),
        delay=Delay(mean_ms=15.0, jitter_ms=10.0, distribution=DelayDistribution.PARETONORMAL),
        slot=Slot(min_ms=4.0, max_ms=12.0, packets=8),
    ),
    # LTE at the bounds of 3GPP TS 23.203 Table 6.1.7, QCI 7 (voice, live video, interactive
    # gaming; non-GBR): packet delay budget 100 ms at 98 % confidence, packet error loss rate
    # 1e-3. Normal 50 ± 20 ms puts the 98th percentile at 91 ms.
    "lte": LinkProfile(
        loss=RandomLoss(probability=0.001), delay=Delay(mean_ms=50.0, jitter_ms=20.0)
    ),
    # a geostationary hop: ground → satellite → ground is 239 ms at the sub-satellite point
    # and 278 ms at the edge of coverage (35,786 km altitude at the speed of light); uniform
    # 260–300 ms, within ITU-T Y.1541 class 1 (transfer delay 400 ms, delay variation 50 ms,
    # loss ratio 1e-3). The 512 kbit/s pipe and its 200-message queue are our own sizing.
    "satellite": LinkProfile(
        loss=RandomLoss(probability=0.001),
        delay=Delay(mean_ms=280.0, jitter_ms=20.0, distribution=DelayDistribution.UNIFORM),
        rate=Rate(bits_per_second=512_000, overhead_bytes=40, queue_limit=200),
    ),
}
