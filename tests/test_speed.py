"""Encoder speed estimation (seed 000 ch. 3): eq. 3.1-3.3, the hybrid's rules, the tracker."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pendulab.sensing import speed, speed_evaluation
from pendulab.sensing.encoders import QuadratureEncoder
from pendulab.sensing.speed import (
    DEFAULT_ESTIMATOR,
    ESTIMATOR_NAMES,
    RPM,
    HybridSpeedEstimator,
    PeriodSpeedEstimator,
    SpeedEstimator,
    make_speed_estimator,
)

SAMPLE_RATE = 20000.0
CPR = 2000
PULSE_METHODS = ("frequency", "period", "hybrid")


def samples(duration: float) -> np.ndarray:
    return np.arange(round(duration * SAMPLE_RATE)) / SAMPLE_RATE


def estimate(
    name: str, t: np.ndarray, omega: np.ndarray, seed: int = 0, **options: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tick times, estimates, truth) for a profile read by a seeded 2000-count encoder."""
    estimator = make_speed_estimator(name, CPR, **options)
    return speed_evaluation.simulate(estimator, t, omega, QuadratureEncoder(seed=seed))


@pytest.fixture(scope="module")
def thesis_results() -> dict[str, dict]:
    """Every estimator on the default 10 s thesis profile (sec. 3.5)."""
    t, omega = speed_evaluation.thesis_speed_profile()
    encoder = QuadratureEncoder(seed=0)
    return {name: speed_evaluation.evaluate(name, t, omega, encoder) for name in ESTIMATOR_NAMES}


# --- registry ------------------------------------------------------------------------


def test_registry() -> None:
    assert ESTIMATOR_NAMES == ("frequency", "period", "hybrid", "tracking")
    assert DEFAULT_ESTIMATOR == "tracking"
    for name in ESTIMATOR_NAMES:
        estimator = make_speed_estimator(name, 1234)
        assert isinstance(estimator, SpeedEstimator)
        assert estimator.counts_per_rev == 1234
    with pytest.raises(ValueError, match="unknown speed estimator"):
        make_speed_estimator("kalman", CPR)
    with pytest.raises(TypeError):
        make_speed_estimator("hybrid", CPR, no_such_option=1)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        speed.PulseWindowEstimator(CPR, (1.0, 2.0), (2, 3))  # one window short
    with pytest.raises(ValueError):
        speed.PulseWindowEstimator(CPR, (2.0, 1.0), (2, 3, 4))  # edges not ascending
    with pytest.raises(ValueError):
        speed.PulseWindowEstimator(CPR, (), (0,))
    with pytest.raises(ValueError):
        make_speed_estimator("hybrid", 0)
    with pytest.raises(ValueError):
        make_speed_estimator("tracking", CPR, jerk_psd=0.0)
    t, omega = speed_evaluation.thesis_speed_profile(0.1)
    with pytest.raises(ValueError, match="whole number"):
        speed_evaluation.evaluate("hybrid", t, omega, QuadratureEncoder(), tick=1.03e-3)


# --- constant speed --------------------------------------------------------------------

# Largest relative error of any tick after 0.5 s at constant speed, from the error budget
# of each method: a window of k pulses spans k counts with both end edges displaced by up
# to 5/90 count (relative error 0.11/k) and both end times quantised to one 50 us sample.
# At 10 rpm (333 counts/s, a pulse every 3 ms): frequency k=1 -> 11.1 % + 1.7 %; hybrid's
# table gives k=2 -> 5.6 % + 0.8 %; period k=110 -> 0.1 % + 0.03 %. At 450 rpm (15000
# counts/s): period 0.1 % + 0.7 %; hybrid k=100 -> 0.1 % + 0.75 %. The tracker's bounds
# are what it achieves with margin (its errors are not a fixed window's).
CONSTANT_SPEED_TOLERANCE = {
    ("frequency", 10.0): 0.13,
    ("period", 10.0): 0.01,
    ("hybrid", 10.0): 0.065,
    ("tracking", 10.0): 0.03,
    ("period", 450.0): 0.01,
    ("hybrid", 450.0): 0.01,
    ("tracking", 450.0): 0.005,
}


@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize(("name", "rpm"), sorted(CONSTANT_SPEED_TOLERANCE))
def test_constant_speed(name: str, rpm: float, direction: float) -> None:
    t = samples(1.0)
    omega = np.full(t.size, direction * rpm * RPM)
    t_tick, est, truth = estimate(name, t, omega, seed=5)
    settled = t_tick > 0.5
    rel = np.abs(est[settled] - truth[settled]) / abs(truth[0])
    assert np.max(rel) < CONSTANT_SPEED_TOLERANCE[(name, rpm)]
    assert np.all(np.sign(est[settled]) == direction)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_frequency_method_is_quantised_at_high_speed(direction: float) -> None:
    # Eq. 3.1 at 450 rpm: pulses 0.75 samples apart on average, so the time difference is
    # 1 or 2 samples and the estimate can only read 600 or 300 rpm (sec. 3.2, fig. 3.2.3).
    t = samples(0.5)
    omega = np.full(t.size, direction * 450.0 * RPM)
    t_tick, est, _ = estimate("frequency", t, omega)
    counts_per_sample = np.abs(est[t_tick > 0.05]) * CPR / (2.0 * math.pi) / SAMPLE_RATE
    samples_between_pulses = 1.0 / counts_per_sample
    np.testing.assert_allclose(samples_between_pulses, np.round(samples_between_pulses), 1e-9)
    assert set(np.round(samples_between_pulses).astype(int)) <= {1, 2}
    # On average a third off: "incapable of tracking the actual speed with any resolution".
    assert abs(np.mean(np.abs(est[t_tick > 0.05])) / (450.0 * RPM) - 1.0) > 0.2


# --- sign changes ----------------------------------------------------------------------


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_sign_changes(name: str) -> None:
    t = samples(2.0)
    omega = 200.0 * RPM * np.sin(2.0 * math.pi * t)  # four reversals
    _, est, truth = estimate(name, t, omega)
    clear = np.abs(truth) > 25.0 * RPM
    wrong_sign = np.sum(np.sign(est[clear]) != np.sign(truth[clear]))
    if name == "period":
        # The 110-pulse memory lags the reversal (sec. 3.3, first anomaly).
        assert wrong_sign > 20
    else:
        assert wrong_sign == 0
    if name in ("hybrid", "tracking"):
        assert np.mean(speed_evaluation.relative_error(est, truth)) < 0.05


# --- start-up --------------------------------------------------------------------------


def staircase(pulse_every: int, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact counter readings that step +1 every ``pulse_every`` samples."""
    t = np.arange(n_samples) / SAMPLE_RATE
    counts = (np.arange(n_samples) // pulse_every).astype(np.int64)
    return t, counts


def test_start_up_uses_the_memory_available() -> None:
    # A table that always asks for 50 pulses; after m < 50 pulses the hybrid must use the
    # oldest one it has (sec. 3.4), i.e. the slope from the first pulse to the last.
    t, counts = staircase(pulse_every=10, n_samples=200)
    hybrid = HybridSpeedEstimator(CPR, section_edges_rpm=(), windows=(50,))
    period = PeriodSpeedEstimator(CPR)
    exact = (1.0 / (10.0 / SAMPLE_RATE)) * 2.0 * math.pi / CPR
    # Tick 0 holds one pulse (sample 0 is the reference, not a pulse): nothing to divide.
    assert hybrid.update(t[:20], counts[:20]) == 0.0
    period.update(t[:20], counts[:20])
    for tick in range(1, 10):
        window = slice(20 * tick, 20 * (tick + 1))
        got = hybrid.update(t[window], counts[window])
        from_start = period.update(t[window], counts[window])
        assert got == pytest.approx(exact, rel=1e-12)
    assert hybrid.pulses == 19
    # The period method stands the acquisition's first sample in for the missing pulses:
    # 19 counts over the 190 samples since t = 0, which is also exact on this staircase.
    assert from_start == pytest.approx(exact, rel=1e-12)


def test_no_estimate_before_two_pulses() -> None:
    t, counts = staircase(pulse_every=30, n_samples=40)  # one pulse, at sample 30
    hybrid = make_speed_estimator("hybrid", CPR)
    assert hybrid.update(t[:20], counts[:20]) == 0.0
    assert hybrid.update(t[20:], counts[20:]) == 0.0


def test_start_up_rule_removes_the_period_drift() -> None:
    # Accelerating from rest at 500 rad/s^2: 20 ms in, only 32 pulses exist. The plain
    # period method then divides by the time since the start and reads about half the
    # speed (the drift of sec. 3.3); the hybrid uses its few pulses and is close.
    t = samples(0.05)
    omega = 500.0 * t
    t_tick, hybrid, truth = estimate("hybrid", t, omega)
    _, period, _ = estimate("period", t, omega)
    at = np.argmin(np.abs(t_tick - 0.02))
    assert truth[at] == pytest.approx(10.0, rel=0.01)
    assert abs(hybrid[at] / truth[at] - 1.0) < 0.12
    assert period[at] / truth[at] < 0.6
    _, tracking, _ = estimate("tracking", t, omega)
    assert abs(tracking[at] / truth[at] - 1.0) < 0.02


# --- zero speed ------------------------------------------------------------------------


def run_then_stop(stop_at: float, duration: float, rpm: float = 100.0) -> np.ndarray:
    t = samples(duration)
    return t, np.where(t < stop_at, rpm * RPM, 0.0)


@pytest.mark.parametrize("name", PULSE_METHODS)
@pytest.mark.parametrize("timeout", [speed.ZERO_SPEED_TIMEOUT, 0.1])
def test_zero_speed_timeout(name: str, timeout: float) -> None:
    t, omega = run_then_stop(0.4, 1.2)
    encoder = QuadratureEncoder(seed=0)
    counts = encoder.counts(speed_evaluation.integrate_speed(t, omega))
    last_pulse = t[np.flatnonzero(np.diff(counts))[-1] + 1]
    estimator = make_speed_estimator(name, CPR, zero_speed_timeout=timeout)
    t_tick, est, _ = speed_evaluation.simulate(estimator, t, omega, encoder)
    quiet = t_tick - last_pulse
    held = (quiet > 0.0) & (quiet < timeout - 1e-3)
    # Until the timeout the last computed speed is held (sec. 3.6: no pulse, no trigger).
    assert np.all(np.abs(est[held] / (100.0 * RPM) - 1.0) < 0.15)
    assert np.all(est[held] == est[held][0])
    # After it the switch reads zero.
    assert np.all(est[quiet > timeout] == 0.0)


def test_tracking_settles_to_zero_at_standstill() -> None:
    # A 50 ms stop from 100 rpm. No timeout: the pulse-timing bound (1.11 counts over the
    # time since the last edge) pulls the speed down, 0.11 rpm 0.3 s after the last edge.
    t = samples(1.5)
    omega = 100.0 * RPM * np.clip(1.0 - (t - 0.2) / 0.05, 0.0, 1.0)
    t_tick, est, _ = estimate("tracking", t, omega)
    assert np.max(np.abs(est[t_tick > 0.55])) < 0.25 * RPM
    assert np.max(np.abs(est[t_tick > 1.2])) < 0.1 * RPM


def test_tracking_survives_a_long_standstill() -> None:
    # 30 s without an edge, then a start to 100 rpm through a 10 ms lag: the covariance
    # stays bounded and sound, and the filter follows the start within a few ticks.
    rest = 30.0
    t = samples(rest + 0.1)
    omega = 100.0 * RPM * (1.0 - np.exp(-np.clip(t - rest, 0.0, None) / 0.01))
    estimator = make_speed_estimator("tracking", CPR)
    t_tick, est, truth = speed_evaluation.simulate(estimator, t, omega, QuadratureEncoder(seed=0))
    assert np.all(np.isfinite(est))
    assert np.max(np.abs(est[t_tick < rest])) < 1e-3 * RPM
    moving = t_tick > rest + 0.02
    assert np.max(np.abs(est[moving] - truth[moving])) < 5.0 * RPM
    assert abs(est[-1] / truth[-1] - 1.0) < 0.03


# --- history ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_reset_forgets_everything(name: str) -> None:
    t, omega = speed_evaluation.thesis_speed_profile(0.6, seed=3)
    encoder = QuadratureEncoder(seed=1)
    counts = (
        encoder.counts(speed_evaluation.integrate_speed(t, omega)) + 12345
    )  # anywhere on the wheel
    used = make_speed_estimator(name, CPR)
    first = speed_evaluation.run_estimator(used, t, counts[::-1].copy(), 20)[
        1
    ]  # run_estimator resets
    assert np.any(first != 0.0)
    for k in range(10):  # dirty it again, then reset by hand
        used.update(t[20 * k : 20 * k + 20] + 5.0, counts[20 * k : 20 * k + 20] - 99)
    used.reset()
    fresh = make_speed_estimator(name, CPR)
    for k in range(t.size // 20):
        window = slice(20 * k, 20 * k + 20)
        assert used.update(t[window], counts[window]) == fresh.update(t[window], counts[window])


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_tick_boundaries_do_not_matter(name: str) -> None:
    # State carries across calls: 20-sample ticks, 7-sample chunks and single samples
    # give the same estimate at the same sample.
    t, omega = speed_evaluation.thesis_speed_profile(0.3, seed=2)
    counts = QuadratureEncoder(seed=2).counts(speed_evaluation.integrate_speed(t, omega))
    results = []
    for chunk in (20, 7, 1):
        estimator = make_speed_estimator(name, CPR)
        values = np.empty(t.size)
        for start in range(0, t.size, chunk):
            stop = min(start + chunk, t.size)
            values[stop - 1] = estimator.update(t[start:stop], counts[start:stop])
        results.append(values[139::140])  # samples that end a chunk in all three runs
    np.testing.assert_allclose(results[1], results[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(results[2], results[0], rtol=1e-12, atol=1e-12)


# --- the thesis's test (sec. 3.2-3.5) ---------------------------------------------------


def test_thesis_profile() -> None:
    t, omega = speed_evaluation.thesis_speed_profile()
    assert t.size == 200_000
    assert t[1] - t[0] == pytest.approx(1.0 / SAMPLE_RATE)
    assert omega[0] == 0.0
    assert np.max(np.abs(omega)) == pytest.approx(500.0 * RPM)
    assert np.sum(np.diff(np.sign(omega[1:])) != 0) >= 6  # sign changes
    _, omega2 = speed_evaluation.thesis_speed_profile()
    np.testing.assert_array_equal(omega, omega2)
    assert not np.array_equal(omega, speed_evaluation.thesis_speed_profile(seed=1)[1])


def test_hybrid_reproduces_the_thesis_figure(thesis_results: dict[str, dict]) -> None:
    # Sec. 3.5: mean relative error 3.1 %, standard deviation 3.5 %. The profile, the
    # table's sections and the error definition are reconstructions (the thesis prints
    # none of them), so agreement to within a factor of two is what can be asked:
    # 1-6 % for the mean, 1.75-7 % for the spread.
    hybrid = thesis_results["hybrid"]
    assert 0.01 < hybrid["mean_relative_error"] < 0.06
    assert 0.0175 < hybrid["std_relative_error"] < 0.07
    # "A minor phase delay" (sec. 3.4): a millisecond or two.
    assert 0.5e-3 < hybrid["lag"] < 5e-3
    # The hybrid "improves the error across both speed regimes" over eq. 3.1 and 3.2.
    for name in ("frequency", "period"):
        assert thesis_results[name]["mean_relative_error"] > 2.0 * hybrid["mean_relative_error"]
        assert thesis_results[name]["rms_error"] > 2.0 * hybrid["rms_error"]
    # The period method's long memory shows as lag.
    assert thesis_results["period"]["lag"] > 5.0 * hybrid["lag"]


def test_tracking_beats_the_hybrid(thesis_results: dict[str, dict]) -> None:
    hybrid, tracking = thesis_results["hybrid"], thesis_results["tracking"]
    assert tracking["mean_relative_error"] < 0.5 * hybrid["mean_relative_error"]
    assert tracking["std_relative_error"] < hybrid["std_relative_error"]
    assert tracking["rms_error"] < 0.5 * hybrid["rms_error"]
    assert tracking["lag"] <= hybrid["lag"]
    assert abs(tracking["lag"]) < 0.5e-3


def test_tracking_beats_the_hybrid_on_other_seeds() -> None:
    # Not tuned to one profile: a different profile and code wheel, and a faster band.
    for seed, band in ((7, (0.2, 2.0)), (8, (0.5, 5.0))):
        t, omega = speed_evaluation.thesis_speed_profile(4.0, seed=seed, band=band)
        encoder = QuadratureEncoder(seed=seed)
        hybrid = speed_evaluation.evaluate("hybrid", t, omega, encoder)
        tracking = speed_evaluation.evaluate("tracking", t, omega, encoder)
        assert tracking["mean_relative_error"] < hybrid["mean_relative_error"]
        assert tracking["lag"] <= hybrid["lag"]


def test_default_table_is_the_calibration_output() -> None:
    # HYBRID_WINDOWS is what sec. 3.4's calibration gives on a held-out profile/wheel.
    t, omega = speed_evaluation.thesis_speed_profile(seed=1)
    table = speed_evaluation.calibrate_window_table(t, omega, QuadratureEncoder(seed=1))
    assert table == speed.HYBRID_WINDOWS
    assert len(table) == len(speed.HYBRID_SECTION_EDGES_RPM) + 1
    assert min(table) >= 2 and max(table) <= 120  # the thesis's limits


# --- scoring helpers -------------------------------------------------------------------


def test_alignment_lag_recovers_a_pure_delay() -> None:
    t, omega = speed_evaluation.thesis_speed_profile(2.0, seed=4)
    t_tick = t[19::20]
    for delay in (0.0, 2.0e-3, 3.33e-3):
        delayed = np.interp(t_tick - delay, t, omega)
        assert speed_evaluation.alignment_lag(t_tick, delayed, t, omega) == pytest.approx(
            delay, abs=2e-5
        )


def test_relative_error_uses_the_floor() -> None:
    floor = speed_evaluation.RELATIVE_ERROR_FLOOR
    assert floor == pytest.approx(25.0 * RPM)
    rel = speed_evaluation.relative_error(np.array([11.0, 1.0, -1.0]), np.array([10.0, 0.0, 0.0]))
    np.testing.assert_allclose(rel, [0.1, 1.0 / floor, 1.0 / floor])


def _random_walks(seed: int, n_ticks: int, per_tick: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Three encoders' counts over ``n_ticks`` ticks: speeds that change and reverse."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_ticks * per_tick) * 5e-5
    rates = np.cumsum(rng.normal(0.0, 40.0, (3, t.size)), axis=1)  # counts/s, drifting
    counts = np.floor(np.cumsum(rates * 5e-5, axis=1)).astype(np.int64)
    counts[2, t.size // 2 : t.size // 2 + 8000] = counts[2, t.size // 2]  # a standstill
    return t, counts


@pytest.mark.parametrize("name", ["hybrid", "frequency", "period"])
def test_a_bank_gives_each_estimators_own_numbers(name: str) -> None:
    t, counts = _random_walks(seed=11, n_ticks=1500)
    cprs = (2000, 1000, 500)
    alone = [speed.make_speed_estimator(name, c) for c in cprs]
    banked = [speed.make_speed_estimator(name, c) for c in cprs]
    bank = speed.PulseWindowBank(banked)
    out = np.empty(3)
    for k in range(1500):
        sl = slice(20 * k, 20 * (k + 1))
        expected = [e.update(t[sl], counts[j, sl]) for j, e in enumerate(alone)]
        bank.update(t[sl], np.ascontiguousarray(counts[:, sl]), out)
        assert out.tolist() == expected, k  # the same arithmetic, to the bit
        if k == 700:  # the estimators' own reset reaches the bank's state
            for e in (*alone, *banked):
                e.reset()
    assert [e.pulses for e in banked] == [e.pulses for e in alone]
    assert min(e.pulses for e in banked) > 100


def test_a_bank_refuses_estimators_of_different_tables() -> None:
    with pytest.raises(ValueError, match="one table"):
        speed.PulseWindowBank(
            [speed.make_speed_estimator("hybrid", 2000), speed.make_speed_estimator("period", 2000)]
        )


def test_a_warmed_up_state_estimator_reads_as_a_fresh_one() -> None:
    """``warm_up`` (run before a service takes readings) leaves no trace of its frame."""
    from pendulab.sensing.emulator import HBridgeFrame
    from pendulab.sensing.estimation import HBridgeStateEstimator

    rng = np.random.default_rng(5)
    t = samples(0.2)
    counts = np.cumsum(rng.integers(-1, 3, size=(3, t.size)), axis=1)  # seeded motion
    fresh, warmed = HBridgeStateEstimator(r_w1=0.01), HBridgeStateEstimator(r_w1=0.01)
    warmed.warm_up()
    per_tick = 20  # 1 kHz ticks of 20 kHz samples
    for k in range(0, t.size, per_tick):
        frame = HBridgeFrame(t=t[k : k + per_tick] + 1.0, counts=counts[:, k : k + per_tick])
        np.testing.assert_array_equal(warmed.raw(frame), fresh.raw(frame))
