"""Furuta identification (seed 001 ch. 3): filters, EKF, nonlinear least squares."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pendulab.identify.fitting import IdentificationError
from pendulab.identify.furuta import (
    PUBLISHED_EKF,
    PUBLISHED_KU_PER_8BIT_STEP,
    PUBLISHED_PULSE,
    PULSE_PARAMETERS,
    EkfSettings,
    FurutaRun,
    PulseProtocol,
    counts_from_8bit_steps,
    ekf_estimate,
    emulate_free_swing,
    emulate_pulses,
    euler_transition,
    find_jumps,
    identify_ekf,
    identify_pulses,
    low_pass,
    low_pass_magnitude,
    reject_jumps,
    zero_phase_low_pass,
)
from pendulab.plant import furuta, params
from pendulab.sensing.estimation import low_pass_coefficient

TABLE33 = params.load("furuta-table33")
DT = 5e-3


def test_truth_sets_hold_the_published_results() -> None:
    assert (TABLE33.C1, TABLE33.Kf1) == PUBLISHED_EKF
    assert tuple(getattr(TABLE33, n) for n in PULSE_PARAMETERS) == PUBLISHED_PULSE
    # Table 3.3's Ku is per 8-bit step; the set holds it per STM32 count (eq. 5.3).
    assert PUBLISHED_PULSE[3] == pytest.approx(PUBLISHED_KU_PER_8BIT_STEP * 255 / 7200, rel=1e-15)
    assert PUBLISHED_KU_PER_8BIT_STEP == 0.0225


def test_low_pass_is_eq_3_22_and_its_cut_off_eq_3_25() -> None:
    a = low_pass_coefficient(45.0, DT)  # eq. 3.26
    assert a == pytest.approx(0.8, abs=0.005)  # sec. 3.2.4: "a ~ 0.8"
    assert low_pass_magnitude(a, np.array([45.0]), DT)[0] == pytest.approx(1 / math.sqrt(2))
    x = np.random.default_rng(3).normal(size=200)
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, x.size):
        y[k] = a * y[k - 1] + (1 - a) * x[k]
    np.testing.assert_allclose(low_pass(x, a), y, rtol=1e-12)


def test_zero_phase_filter_squares_the_magnitude_and_has_no_delay() -> None:
    a = low_pass_coefficient(45.0, DT)
    w = 10.0
    t = DT * np.arange(4000)
    x = np.sin(w * t)
    inner = slice(500, -500)
    y = zero_phase_low_pass(x, a)
    X = np.column_stack([np.sin(w * t[inner]), np.cos(w * t[inner])])
    (s, c), *_ = np.linalg.lstsq(X, y[inner], rcond=None)
    assert math.hypot(s, c) == pytest.approx(low_pass_magnitude(a, np.array([w]), DT)[0] ** 2)
    assert abs(math.atan2(c, s)) < 1e-6
    # The causal filter lags by the phase of eq. 3.23.
    yc = low_pass(x, a)
    (s, c), *_ = np.linalg.lstsq(X, yc[inner], rcond=None)
    expected = -np.angle(1 - a * np.exp(-1j * w * DT))
    assert math.atan2(c, s) == pytest.approx(expected, abs=1e-4)


def test_blind_zone_readings_are_replaced() -> None:
    t = DT * np.arange(400)
    beta = np.sin(3.0 * t)
    noisy = beta.copy()
    rng = np.random.default_rng(5)
    bad = np.sort(rng.choice(np.arange(10, 390), 12, replace=False))
    # Random readings, each at least 0.5 rad off the path, and a whole turn added
    # after the first, as an unwrapping across the blind zone can leave it.
    noisy[bad] += rng.choice([-1, 1], bad.size) * rng.uniform(0.5, math.pi, bad.size)
    noisy[bad[0] + 1 :] += 2 * math.pi
    cleaned, rejected = find_jumps(noisy)
    assert np.max(np.abs(cleaned - beta)) < 0.01
    assert set(np.flatnonzero(rejected)) == set(bad)
    np.testing.assert_array_equal(reject_jumps(noisy), cleaned)


@pytest.fixture(scope="module")
def swings() -> list[FurutaRun]:
    return [
        emulate_free_swing(TABLE33, b0, duration=8.0, seed=12 + i)
        for i, b0 in enumerate((1.09, -1.09))
    ]


def test_ekf_recovers_the_published_c1_kf1(swings: list[FurutaRun]) -> None:
    res = identify_ekf(swings, TABLE33)
    # Kf1 is well determined; C1, the viscous part, takes a tenth of the energy and
    # carries the 45 rad/s filter's bias (sec. 3.2.4 reports the same direction).
    assert res.Kf1 == pytest.approx(TABLE33.Kf1, rel=0.05)
    assert res.C1 == pytest.approx(TABLE33.C1, rel=0.3)
    assert abs(res.C1 - TABLE33.C1) < 3 * res.sigma_C1
    for run in res.runs:
        assert run.precision_C1 < 1.0 and run.precision_Kf1 < 1.0  # converged tails


def test_eq_3_17_as_printed_adds_energy_that_c1_has_to_absorb(swings: list[FurutaRun]) -> None:
    res = identify_ekf(swings[:1], TABLE33, EkfSettings(scheme="explicit"))
    # Explicit Euler grows an undamped oscillation like a damping of -J1 w^2 Ts.
    J1 = TABLE33.J1_cm + TABLE33.m1 * TABLE33.l1**2
    w2 = TABLE33.m1 * TABLE33.g * TABLE33.l1 / J1
    assert res.C1 - TABLE33.C1 == pytest.approx(J1 * w2 * DT, rel=0.3)


def test_ekf_is_exact_on_data_from_its_own_model() -> None:
    # Appendix A's Euler step generates the data: the filter must return its parameters.
    J1 = TABLE33.J1_cm + TABLE33.m1 * TABLE33.l1**2
    mgl = TABLE33.m1 * TABLE33.g * TABLE33.l1
    X = np.array([1.09, 0.0, TABLE33.C1, TABLE33.Kf1])
    beta = [X[0]]
    for _ in range(1600):
        X, _ = euler_transition(X, J1, mgl, DT, furuta.SIGN_STEEPNESS, False)
        beta.append(X[0])
    n = len(beta)
    run = FurutaRun(DT * np.arange(n), np.zeros(n), np.zeros(n), np.array(beta))
    res = ekf_estimate(run, TABLE33, EkfSettings(scheme="semi-implicit", cutoff=600.0))
    assert res.C1 == pytest.approx(TABLE33.C1, rel=0.05)
    assert res.Kf1 == pytest.approx(TABLE33.Kf1, rel=0.01)


def test_least_squares_recovers_the_published_j0_c0_kf0_ku() -> None:
    # The seed's 40 and -60 steps of the 8-bit scale, in STM32 counts.
    amplitudes = (counts_from_8bit_steps(40), counts_from_8bit_steps(-60))
    assert amplitudes == (1129.0, -1694.0)
    runs = emulate_pulses(TABLE33, PulseProtocol(amplitudes=amplitudes, duration=2.0))
    res = identify_pulses(runs, TABLE33)
    for name in PULSE_PARAMETERS:
        truth = getattr(TABLE33, name)
        assert res.values[name] == pytest.approx(truth, rel=0.02), name
        assert res.initial[name] != pytest.approx(truth, rel=0.2)  # it had to get there
        assert abs(res.values[name] - truth) < 4 * res.sigma[name] + 1e-3 * truth, name


def test_a_record_without_a_pulse_is_refused() -> None:
    run = emulate_free_swing(TABLE33, 0.5, duration=1.0)
    with pytest.raises(IdentificationError, match="no non-zero command in column 'u'"):
        identify_pulses([run], TABLE33)
    with pytest.raises(IdentificationError, match="unknown initial"):
        identify_pulses(
            emulate_pulses(TABLE33, PulseProtocol(amplitudes=(1129.0,))),
            TABLE33,
            initial={"C1": 1.0},
        )


def test_free_arm_adds_damping_eq_3_14_does_not_model() -> None:
    held = identify_ekf([emulate_free_swing(TABLE33, 1.09, duration=8.0)], TABLE33)
    free = identify_ekf([emulate_free_swing(TABLE33, 1.09, duration=8.0, arm="free")], TABLE33)
    assert free.C1 > held.C1 + 0.5 * TABLE33.C1
