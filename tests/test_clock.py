"""pcsa_link.clock: bounds on another machine's clock from stamps and echoes, and what they
say of a message's age, over simulated exchanges (a robot's commands and statuses)."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pcsa_link.clock import DRIFT_BOUND, Age, ClockSync, Sample
from pcsa_link.world.robot import CommandGate, Verdict

CMD_PERIOD, STATUS_PERIOD = 0.025, 0.2


def uniform(mean, jitter):
    """A delay draw: mean ± jitter, uniform (netem's 'mean jitter' without a distribution)."""
    return lambda rng, t: max(0.0, mean + jitter * rng.uniform(-1.0, 1.0))


def exchange(seed, theta, up, down, duration, start=1000.0):
    """The robot's view of ``duration`` s of operator commands (every 25 ms, each echoing the
    last robot status received) and robot statuses (every 200 ms). True time is the
    operator's clock; the robot's reads ``t + theta(t)``. ``up``/``down``: delay draws.
    Returns, per command in arrival order: (true arrival time, robot's receive time, the
    command's true age, its stamp, the echo it carried)."""
    rng = np.random.default_rng(seed)
    statuses = []  # (operator's arrival = T2, robot's stamp = T1)
    for k in range(int(duration / STATUS_PERIOD) + 1):
        sent = start + k * STATUS_PERIOD
        statuses.append((sent + down(rng, sent), sent + theta(sent)))
    statuses.sort()
    arrivals = []
    index, echo = 0, None
    for j in range(int(duration / CMD_PERIOD)):
        sent = start + j * CMD_PERIOD
        while index < len(statuses) and statuses[index][0] <= sent:
            echo = (statuses[index][1], statuses[index][0])
            index += 1
        delay = up(rng, sent)
        arrived = sent + delay
        arrivals.append((arrived, arrived + theta(arrived), delay, sent, echo))
    arrivals.sort()
    return arrivals


def run(sync, arrivals, each=None):
    """Feed the robot's ClockSync; ``each(true_time, sync, robot_time, age, true_age)``."""
    samples = []
    for true_time, now, true_age, stamp, echo in arrivals:
        samples.append(sync.offer(now, received=(stamp, now), echoed=echo))
        if each is not None:
            each(true_time, sync, now, sync.age(stamp, now), true_age)
    return samples


def constant(value):
    return lambda t: value


@pytest.mark.parametrize("theta", [2.0, 60.0, -2.0, -60.0])
@pytest.mark.parametrize("seed", range(5))
def test_with_symmetric_delays_the_offset_is_within_5_ms_after_5_s(theta, seed):
    arrivals = exchange(seed, constant(theta), uniform(0.05, 0.01), uniform(0.05, 0.01), 5.0)
    sync = ClockSync()
    assert set(run(sync, arrivals)) == {Sample.ACCEPTED}
    now = arrivals[-1][1]
    assert abs(sync.offset(now) - theta) < 0.005
    lower, upper = sync.bounds(now)
    assert lower <= theta <= upper


@pytest.mark.parametrize(("up", "down"), [(0.15, 0.0), (0.15, 0.03), (0.02, 0.2)])
@pytest.mark.parametrize("seed", range(5))
def test_with_asymmetric_delays_the_error_is_within_half_the_asymmetry_plus_5_ms(up, down, seed):
    theta = 2.0
    arrivals = exchange(seed, constant(theta), uniform(up, 0.01), uniform(down, 0.01), 5.0)
    sync = ClockSync()
    run(sync, arrivals)
    now = arrivals[-1][1]
    error = sync.offset(now) - theta
    assert abs(error) <= abs(up - down) / 2 + 0.005
    assert np.sign(error) == np.sign(up - down)  # the estimate leans toward the slower path
    assert sync.uncertainty(now) >= abs(error)  # and the stated uncertainty covers it


@given(
    theta=st.floats(-1e5, 1e5),
    drift=st.floats(-DRIFT_BOUND, DRIFT_BOUND),
    up=st.floats(0.0, 2.0),
    down=st.floats(0.0, 2.0),
    jitter=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**32 - 1),
)
@settings(max_examples=60, deadline=None)
# at the drift bound itself, where widening by ρ per second of the robot's clock (rather
# than ρ/(1 − ρ)) fell short by ρ² per second: a case CI's run of this test found
@example(theta=0.0, drift=-DRIFT_BOUND, up=0.0, down=0.0, jitter=0.0, seed=0)
@example(theta=27.7, drift=DRIFT_BOUND, up=0.0, down=0.0, jitter=0.0, seed=1)
def test_the_truth_is_always_within_the_bounds_and_every_age_bound_holds(
    theta, drift, up, down, jitter, seed
):
    """Whatever the offset, the delays and a drift within the bound: nothing is refused, the
    true offset is inside the bounds, and every command's true age inside its age bounds."""

    def offset(t):
        return theta + drift * (t - 1000.0)

    arrivals = exchange(seed, offset, uniform(up, jitter), uniform(down, jitter), 6.0)
    sync = ClockSync()
    slack = 1e-6 + 1e-12 * abs(theta)  # round-off of the sums, nothing more

    def check(true_time, sync, now, age, true_age):
        lower, upper = sync.bounds(now)
        assert lower - slack <= offset(true_time) <= upper + slack
        assert age.low - slack <= true_age <= age.high + slack

    assert set(run(sync, arrivals, check)) == {Sample.ACCEPTED}


def test_a_drift_of_100_ppm_is_followed_and_measured():
    def offset(t):
        return 2.0 + 100e-6 * (t - 1000.0)

    arrivals = exchange(3, offset, uniform(0.05, 0.01), uniform(0.05, 0.01), 60.0)
    sync = ClockSync()
    assert set(run(sync, arrivals)) == {Sample.ACCEPTED}
    true_time, now = arrivals[-1][:2]
    assert abs(sync.offset(now) - offset(true_time)) < 0.005
    assert sync.drift() == pytest.approx(100e-6, abs=40e-6)
    # kept until the once-a-second history changes, and always the history's own slope
    sync = ClockSync()
    for part in (arrivals[: len(arrivals) // 2], arrivals[len(arrivals) // 2 :]):
        run(sync, part)
        drift = sync.drift()
        assert drift is not None and sync.drift() is drift
        t, theta = np.array(sync._history).T
        assert drift == float(np.polyfit(t - t[0], theta, 1)[0])


def test_a_clock_drifting_faster_than_a_crystal_contradicts_the_bounds_and_is_measured():
    def offset(t):
        return 2.0 + 5000e-6 * (t - 1000.0)

    arrivals = exchange(4, offset, uniform(0.005, 0.001), uniform(0.005, 0.001), 40.0)
    sync = ClockSync()
    samples = run(sync, arrivals)
    assert Sample.IMPLAUSIBLE in samples and Sample.RESYNCED in samples
    assert sync.drift() is None or sync.drift() > DRIFT_BOUND


def test_a_clock_step_is_refused_until_it_persists_then_learnt_afresh():
    def offset(t):
        return 2.0 if t < 1010.0 else 3.0  # the robot's clock steps 1 s ahead at t = 1010

    arrivals = exchange(5, offset, uniform(0.05, 0.01), uniform(0.05, 0.01), 25.0)
    sync = ClockSync(resync_after=5.0)
    samples = run(sync, arrivals)
    first_bad = samples.index(Sample.IMPLAUSIBLE)
    resynced = samples.index(Sample.RESYNCED)
    seconds = arrivals[resynced][0] - arrivals[first_bad][0]
    assert 5.0 <= seconds < 5.1  # refused for resync_after, then believed
    assert samples[:first_bad] == [Sample.ACCEPTED] * first_bad
    assert abs(sync.offset(arrivals[-1][1]) - 3.0) < 0.005


def test_an_attacker_who_delays_every_command_hides_at_most_the_drift_bound_per_second():
    """Synchronised for 10 s on an honest link (50 ms each way), then every command is held
    back longer and longer (+20 ms each second, 100 s). The robot never learns a wrong
    offset faster than its widening, ρ/(1 − ρ) = 500.25 ppm at the drift bound ρ = 500 ppm:
    the age it estimates falls short of the truth by at most the uncertainty it had when the
    attack began plus that per second since, and a command that is older than max_age by
    more than that is refused."""
    attack_from = 1010.0
    rate = ClockSync().widening
    assert DRIFT_BOUND < rate < DRIFT_BOUND * (1 + 1e-3)

    def up(rng, t):
        honest = 0.05 + 0.01 * rng.uniform(-1.0, 1.0)
        return honest + max(0.0, t - attack_from) * 0.02

    arrivals = exchange(6, constant(2.0), up, uniform(0.05, 0.01), 110.0)
    sync = ClockSync()
    gate = CommandGate()
    state = {"u0": None, "refused": 0, "late": 0}

    def check(true_time, sync, now, age, true_age):
        if true_time < attack_from:
            return
        if state["u0"] is None:
            state["u0"] = sync.uncertainty(now)
        hidden = true_age - age.estimate
        assert hidden <= state["u0"] + rate * (true_time - attack_from) + 1e-9
        assert age.low <= true_age + 1e-9  # the provable bound holds under attack
        verdict = gate.offer(
            now, session=1, seq=gate.counts.received, stamp=0.0, speed=1.0, steer=0.0,
            max_age=0.5, age=age,
        )  # fmt: skip
        if true_age > 0.5 + state["u0"] + rate * (true_time - attack_from):
            state["late"] += 1
            # stale; or, once 400 in a row were refused, a far sequence jump held first
            assert verdict in (Verdict.STALE, Verdict.IMPLAUSIBLE)
            state["refused"] += 1

    run(sync, arrivals, check)
    assert state["late"] > 2000  # the attack delayed most commands well past max_age
    assert state["refused"] == state["late"]
    assert sync.implausible == 0  # delay alone never looks like a jump


def test_ages_before_the_first_echo_have_no_upper_bound_and_a_prior_gives_one():
    sync = ClockSync()
    assert sync.offer(10.0, received=(7.0, 10.0)) is Sample.ACCEPTED
    age = sync.age(7.0, 10.0)
    assert age.low == 0.0 and math.isinf(age.high) and not sync.synchronised(10.0)
    known = ClockSync(prior=0.05)  # the clocks agree within 50 ms
    age = known.age(9.9, 10.0)
    assert age.low == pytest.approx(0.05) and age.high == pytest.approx(0.15)
    assert age.estimate == pytest.approx(0.1) and known.synchronised(10.0)
    assert Age.exact(0.2) == Age(0.2, 0.2, 0.2) and Age(0, 1, 2).later(1.0) == Age(1, 2, 3)


def test_the_gate_names_the_undecided_case_and_acts_on_the_estimate():
    gate = CommandGate()

    def offer(seq, age):
        return gate.offer(
            100.0, session=1, seq=seq, stamp=0.0, speed=1.0, steer=0.0, max_age=0.5, age=age
        )

    assert offer(0, Age(0.0, 0.1, math.inf)) is Verdict.UNSYNCED
    assert offer(1, Age(0.6, 0.7, 0.8)) is Verdict.STALE  # provably stale
    assert offer(2, Age(0.1, 0.2, 0.3)) is Verdict.APPLIED  # provably fresh
    assert gate.counts.undecided == 0
    assert offer(3, Age(0.1, 0.4, 0.7)) is Verdict.APPLIED  # undecided: fresh by the estimate
    assert gate.counts.undecided == 1
    assert gate.valid_until == pytest.approx(100.0 - 0.4 + gate.config.command_timeout)
    assert offer(4, Age(0.3, 0.6, 0.9)) is Verdict.STALE  # undecided: stale by the estimate
    assert (gate.counts.stale, gate.counts.unsynced, gate.counts.applied) == (2, 1, 2)
    estop = gate.offer(
        100.0, session=1, seq=5, stamp=0.0, speed=0.0, steer=0.0, max_age=0.5, estop=True,
        age=Age(0.0, 0.1, math.inf),
    )  # fmt: skip
    assert estop is Verdict.ESTOP  # an e-stop is taken unless provably stale
