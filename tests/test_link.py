"""Statistical checks of the impairment model over 100,000 messages with fixed seeds."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from pcsa_link.radio.emulator import DropCause, LinkEmulator
from pcsa_link.radio.profile import (
    PRESETS,
    FourStateLoss,
    GilbertElliottLoss,
    LinkProfile,
    RandomLoss,
    preset,
)

N = 100_000
PAYLOAD = bytes(range(100))


def fates(profile, n=N, spacing=0.001, distance=None):
    """Deliveries per message for n messages entering every ``spacing`` seconds."""
    link = LinkEmulator(profile)
    return link, [link.submit(i * spacing, PAYLOAD, distance) for i in range(n)]


def loss_runs(lost):
    """Lengths of the runs of consecutive losses."""
    runs, current = [], 0
    for is_lost in lost:
        if is_lost:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    return np.array(runs)


def test_random_loss_rate_matches_its_probability():
    link, out = fates(LinkProfile(loss=RandomLoss(probability=0.1), seed=1))
    rate = sum(not d for d in out) / N
    assert abs(rate - 0.1) < 4 * math.sqrt(0.1 * 0.9 / N)
    assert link.stats.dropped[DropCause.LOSS] == sum(not d for d in out)


def test_correlated_random_loss_keeps_losses_together():
    _, independent = fates(LinkProfile(loss=RandomLoss(probability=0.2), seed=2))
    _, correlated = fates(LinkProfile(loss=RandomLoss(probability=0.2, correlation=0.8), seed=2))
    assert (
        loss_runs([not d for d in correlated]).mean()
        > loss_runs([not d for d in independent]).mean()
    )


def test_gilbert_elliott_loss_rate_and_burst_length_match_closed_forms():
    p, r = 0.05, 0.25
    _, out = fates(LinkProfile(loss=GilbertElliottLoss(p=p, r=r), seed=3))
    lost = [not d for d in out]
    stationary_bad = p / (p + r)
    # losses are correlated (ρ = 1 − p − r), so the standard error is inflated by √((1+ρ)/(1−ρ))
    rho = 1 - p - r
    se = math.sqrt(stationary_bad * (1 - stationary_bad) / N * (1 + rho) / (1 - rho))
    assert abs(np.mean(lost) - stationary_bad) < 4 * se
    runs = loss_runs(lost)
    assert abs(runs.mean() - 1 / r) < 4 * math.sqrt(1 - r) / r / math.sqrt(runs.size)


def test_gilbert_elliott_with_losses_in_both_states():
    model = GilbertElliottLoss(p=0.1, r=0.4, loss_bad=0.5, loss_good=0.02)
    _, out = fates(LinkProfile(loss=model, seed=4))
    bad = 0.1 / 0.5
    expected = bad * 0.5 + (1 - bad) * 0.02
    assert abs(np.mean([not d for d in out]) - expected) < 0.01


def test_four_state_markov_loss_rate_matches_its_stationary_distribution():
    model = FourStateLoss(p13=0.02, p31=0.3, p32=0.2, p23=0.1, p14=0.01)
    _, out = fates(LinkProfile(loss=model, seed=5))
    transitions = np.array(
        [
            [1 - 0.02 - 0.01, 0.0, 0.02, 0.01],
            [0.0, 1 - 0.1, 0.1, 0.0],
            [0.3, 0.2, 1 - 0.3 - 0.2, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ]
    )
    values, vectors = np.linalg.eig(transitions.T)
    stationary = np.real(vectors[:, np.argmin(np.abs(values - 1))])
    stationary /= stationary.sum()
    expected = stationary[2] + stationary[3]  # states 3 and 4 lose the message
    assert abs(np.mean([not d for d in out]) - expected) < 0.01


@pytest.mark.parametrize(
    ("distribution", "sd_factor"),
    [("uniform", 1 / math.sqrt(3)), ("normal", 1.0), ("pareto", 1.0), ("paretonormal", 1.0)],
)
def test_delay_distributions_have_the_configured_mean_and_spread(distribution, sd_factor):
    profile = LinkProfile(
        delay={"mean_ms": 100.0, "jitter_ms": 10.0, "distribution": distribution}, seed=6
    )
    _, out = fates(profile)
    delays = np.array([1e3 * (d[0].time - i * 0.001) for i, d in enumerate(out)])
    assert abs(delays.mean() - 100.0) < 0.2
    assert abs(delays.std() - 10.0 * sd_factor) < 0.05 * 10.0 * sd_factor + 0.1
    assert delays.min() >= 0.0


def test_delay_correlation_sets_the_lag_one_autocorrelation():
    profile = LinkProfile(delay={"mean_ms": 100.0, "jitter_ms": 10.0, "correlation": 0.6}, seed=7)
    _, out = fates(profile)
    delays = np.array([d[0].time - i * 0.001 for i, d in enumerate(out)])
    lag1 = np.corrcoef(delays[:-1], delays[1:])[0, 1]
    assert abs(lag1 - 0.6) < 0.02
    # the stationary spread of c·J + (1 − c)·X is σ·√((1 − c)/(1 + c))
    assert abs(delays.std() * 1e3 - 10.0 * math.sqrt(0.4 / 1.6)) < 0.1


def test_duplicate_and_corrupt_rates_and_one_flipped_bit():
    link, out = fates(LinkProfile(duplicate=0.05, corrupt=0.02, seed=8))
    copies = np.array([len(d) for d in out])
    assert abs(np.mean(copies == 2) - 0.05) < 4 * math.sqrt(0.05 * 0.95 / N)
    corrupted = [d[0] for d in out if d[0].corrupted]
    assert abs(len(corrupted) / N - 0.02) < 4 * math.sqrt(0.02 * 0.98 / N)
    for delivery in corrupted[:500]:
        flipped = sum(bin(a ^ b).count("1") for a, b in zip(delivery.payload, PAYLOAD, strict=True))
        assert flipped == 1
    assert link.stats.duplicated == int(np.sum(copies == 2))
    assert link.stats.corrupted == len(corrupted)


def test_reorder_sends_candidates_at_once_so_they_overtake():
    profile = LinkProfile(delay={"mean_ms": 10.0}, reorder={"probability": 0.25, "gap": 1}, seed=9)
    link, out = fates(profile)
    reordered = np.array([d[0].reordered for d in out])
    assert abs(reordered.mean() - 0.25) < 4 * math.sqrt(0.25 * 0.75 / N)
    times = np.array([d[0].time for d in out])
    # a reordered message leaves before its predecessor (sent 1 ms earlier, delayed 10 ms)
    overtakes = times[1:] < times[:-1]
    assert np.all(overtakes[reordered[1:] & ~reordered[:-1]])
    assert link.stats.reordered == int(reordered.sum())


def test_reorder_gap_makes_only_every_gth_message_a_candidate():
    profile = LinkProfile(delay={"mean_ms": 10.0}, reorder={"probability": 1.0, "gap": 5}, seed=1)
    _, out = fates(profile, n=1000)
    reordered = [i for i, d in enumerate(out) if d[0].reordered]
    assert reordered[:3] == [4, 9, 14] and len(reordered) == 200


def test_rate_limit_throughput_and_tail_drops():
    # 100-byte messages plus 28 bytes overhead offered at 2 Mbit/s into a 1 Mbit/s pipe
    profile = LinkProfile(
        rate={"bits_per_second": 1e6, "overhead_bytes": 28, "queue_limit": 50}, seed=10
    )
    spacing = 8 * 128 / 2e6
    link, out = fates(profile, spacing=spacing)
    delivered = [d[0].time for d in out if d]
    span = max(delivered) - min(delivered)
    throughput = (len(delivered) - 1) * 8 * 128 / span
    assert abs(throughput - 1e6) / 1e6 < 0.001
    assert abs(link.stats.dropped[DropCause.QUEUE] / N - 0.5) < 0.01
    assert np.all(np.diff(delivered) >= 8 * 128 / 1e6 - 1e-12)  # serialised one at a time


def test_slotting_releases_messages_in_bursts():
    profile = LinkProfile(slot={"min_ms": 5.0, "max_ms": 10.0, "packets": 4}, seed=11)
    _, out = fates(profile, n=20_000)
    times = np.array([d[0].time for d in out])
    release, counts = np.unique(times, return_counts=True)
    assert counts.max() <= 4 and counts.mean() > 3
    gaps = np.diff(release)
    assert gaps.min() >= 0.005 - 1e-12 and np.all(times >= np.arange(times.size) * 0.001 - 1e-12)


def test_outage_windows_and_manual_down_drop_everything_inside():
    link, out = fates(LinkProfile(outages=[(10.0, 12.0)], seed=12), n=20_000)
    inside = [bool(d) for i, d in enumerate(out) if 10.0 <= i * 0.001 < 12.0]
    outside = [bool(d) for i, d in enumerate(out) if not 10.0 <= i * 0.001 < 12.0]
    assert not any(inside) and all(outside)
    assert link.stats.dropped[DropCause.OUTAGE] == 2000
    link.set_profile(link.profile.model_copy(update={"down": True}))
    assert link.submit(30.0, PAYLOAD) == []


def expected_radio_loss(radio, distance, size):
    """E over the shadowing s ~ N(0, σ²) of 1 − (1 − BER(SNR + s))^bits, BPSK, by quadrature."""
    from scipy import special

    shadow = np.linspace(-8, 8, 4001) * radio.shadowing_sd_db
    weights = np.exp(-0.5 * (shadow / radio.shadowing_sd_db) ** 2)
    weights /= weights.sum()
    snr = 10 ** ((radio.mean_snr_db(distance) + shadow) / 10)
    ber = 0.5 * special.erfc(np.sqrt(snr))
    return float(weights @ (1 - (1 - ber) ** (8 * size)))


def test_radio_loss_follows_path_loss_shadowing_and_ber_and_stops_at_the_cutoff():
    profile = LinkProfile(
        radio={"tx_power_dbm": 0.0, "shadowing_sd_db": 4.0, "max_range_m": 400.0}, seed=13
    )
    rates = []
    for distance in (20.0, 60.0, 120.0, 200.0):
        _, out = fates(profile, n=20_000, distance=distance)
        rate = float(np.mean([not d for d in out]))
        expected = expected_radio_loss(profile.radio, distance, len(PAYLOAD))
        assert abs(rate - expected) < 4 * math.sqrt(expected * (1 - expected) / 20_000) + 1e-4
        rates.append(rate)
    assert rates == sorted(rates) and rates[0] < 0.05 < rates[-1]
    _, beyond = fates(profile, n=1000, distance=450.0)
    assert not any(beyond)


def test_same_seed_and_inputs_give_every_message_the_same_fate():
    profile = PRESETS["wifi-edge"].model_copy(
        update={"duplicate": 0.01, "corrupt": 0.01, "seed": 42}
    )
    _, first = fates(profile, n=20_000)
    _, second = fates(profile, n=20_000)
    assert first == second
    _, other = fates(profile.model_copy(update={"seed": 43}), n=20_000)
    assert first != other


def test_a_profile_change_takes_effect_on_the_next_message():
    link = LinkEmulator(LinkProfile())
    assert link.submit(0.0, PAYLOAD)
    link.set_profile(LinkProfile(loss=RandomLoss(probability=1.0)))
    assert link.submit(0.001, PAYLOAD) == []
    stats = link.stats.to_dict(link.queue_depth(0.002))
    assert stats["sent"] == 2 and stats["delivered"] == 1 and stats["dropped"]["loss"] == 1


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"loss": {"kind": "random", "probability": 1.5}}, "probability"),
        ({"loss": {"kind": "telepathy"}}, "kind"),
        ({"delay": {"mean_ms": -1}}, "mean_ms"),
        ({"rate": {"bits_per_second": 0}}, "bits_per_second"),
        ({"slot": {"min_ms": 5, "max_ms": 1}}, "max_ms"),
        ({"outages": [[5, 2]]}, "outage"),
        ({"loss": {"kind": "markov4", "p13": 0.8, "p14": 0.5}}, "p13 \\+ p14"),
        ({"jitter": 3}, "jitter"),
    ],
)
def test_a_bad_profile_names_the_field(data, field):
    with pytest.raises(ValidationError, match=field):
        LinkProfile.model_validate(data)


def test_presets_are_valid_and_an_unknown_one_lists_them():
    assert set(PRESETS) == {"perfect", "wifi-good", "wifi-edge", "lte", "satellite"}
    assert preset("lte").delay.mean_ms == 50.0
    with pytest.raises(ValueError, match="perfect, wifi-good"):
        preset("carrier-pigeon")


def _fates(profile, n=50_000, rate=100.0, size=64):
    emulator = LinkEmulator(profile)
    delays = []
    for i in range(n):
        t = i / rate
        for delivery in emulator.submit(t, bytes(size)):
            delays.append(1e3 * (delivery.time - t))
    return np.array(delays), emulator.stats


def test_lte_preset_meets_its_3gpp_qci7_bounds():
    delays, stats = _fates(preset("lte"))
    assert np.percentile(delays, 98) <= 100.0  # packet delay budget, 98 % confidence
    loss = stats.dropped["loss"] / stats.sent
    assert loss <= 1e-3 + 4 * math.sqrt(1e-3 / stats.sent)  # packet error loss rate


def test_satellite_preset_is_a_geostationary_hop_within_y1541_class_1():
    c = 299_792.458  # km/s
    nearest = 2 * 35_786 / c * 1e3  # ground → satellite → ground, sub-satellite point, ms
    delays, stats = _fates(preset("satellite"))
    assert nearest == pytest.approx(238.7, abs=0.1)
    assert delays.min() >= nearest
    assert delays.mean() <= 400.0  # Y.1541 class 1 transfer delay
    assert np.percentile(delays, 99.9) - delays.min() <= 50.0  # delay variation
    assert stats.dropped["loss"] / stats.sent <= 1e-3 + 4 * math.sqrt(1e-3 / stats.sent)
