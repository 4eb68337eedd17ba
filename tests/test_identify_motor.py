"""Motor-driver identification (seed 000 sec. 4.4) against emulated truth and the tables."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pendulab.identify.fitting import IdentificationError, sample_period
from pendulab.identify.motor import (
    TABLE_4_4_1,
    TABLE_4_4_3,
    TABLE_4_4_4,
    MotorParams,
    MotorRun,
    Prototype,
    fit_motor_parameters,
    identify_motor,
    motor_response,
    position_step_shape,
    prototype_of,
    segment_run,
    speed_step_shape,
)
from pendulab.identify.motor_experiment import (
    QUICK_PROTOCOL,
    MotorProtocol,
    emulate_motor_experiment,
)
from pendulab.plant import params
from scipy import signal

THESIS = params.load("hbridge-thesis")


@pytest.fixture(scope="module")
def motor1_run() -> tuple[MotorParams, MotorRun]:
    truth = MotorParams.from_hbridge(THESIS, 1)
    return truth, emulate_motor_experiment(truth, QUICK_PROTOCOL)


@pytest.fixture(scope="module")
def motor1_result(motor1_run: tuple[MotorParams, MotorRun]):  # type: ignore[no-untyped-def]
    truth, run = motor1_run
    return identify_motor(run, J=truth.J, anchor=("R", truth.R, 0.01))


def test_eq_4_41_prototype_is_the_motor_transfer_function() -> None:
    m = MotorParams.from_hbridge(THESIS, 2)
    w = np.geomspace(0.1, 1e4, 50)
    np.testing.assert_allclose(prototype_of(m).response(w), motor_response(m, w), rtol=1e-12)


def test_step_shapes_are_the_prototype_step_responses() -> None:
    zeta, wn = 0.16, 180.0
    t = np.linspace(0.0, 0.2, 2001)
    _, y = signal.step(([wn**2], [1.0, 2 * zeta * wn, wn**2]), T=t)
    np.testing.assert_allclose(speed_step_shape(t, zeta, wn), y, atol=1e-9)
    # eq. 4.48 is the integral of eq. 4.46.
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])
    np.testing.assert_allclose(position_step_shape(t, zeta, wn), integral, atol=1e-6)


def test_eq_4_39_cannot_see_a_common_scale_of_R_L_k_t() -> None:
    # The reason sec. 4.4's least squares is underdetermined: no current is measured.
    m = TABLE_4_4_4[1]
    scaled = MotorParams(m.J, 3 * m.R, 3 * m.L, m.beta, m.k_e, 3 * m.k_t)
    a, b = prototype_of(m), prototype_of(scaled)
    assert b.as_tuple() == pytest.approx(a.as_tuple(), rel=1e-12)


def test_segmentation_finds_the_protocol(motor1_run: tuple[MotorParams, MotorRun]) -> None:
    _, run = motor1_run
    plateaus, harmonics = segment_run(run.t, run.v)
    levels = {round(p.level, 6) for p in plateaus}
    assert set(QUICK_PROTOCOL.dc_levels) <= levels
    found = np.array([h.omega for h in harmonics])
    np.testing.assert_allclose(found, QUICK_PROTOCOL.frequencies, rtol=1e-3)


def test_emulated_motor_1_gives_back_its_parameters(
    motor1_run: tuple[MotorParams, MotorRun], motor1_result
) -> None:  # type: ignore[no-untyped-def]
    truth, _ = motor1_run
    res = motor1_result
    proto = prototype_of(truth)
    # eq. 4.42: the DC slope is k_e + R beta / k_t, 2e-4 above k_e here.
    assert res.dc.k_e == pytest.approx(truth.k_e + truth.R * truth.beta / truth.k_t, rel=1e-3)
    freq = res.methods["frequency"]
    assert freq.as_tuple() == pytest.approx(proto.as_tuple(), rel=3e-3)
    for method in ("position", "speed"):
        assert res.methods[method].zeta == pytest.approx(proto.zeta, rel=0.02)
        assert res.methods[method].omega_n == pytest.approx(proto.omega_n, rel=0.01)
    # With R measured (the anchor), L and k_t follow; each within 3 sigma and 2 %.
    for name in ("L", "k_t"):
        estimate, sigma = getattr(res.fit.params, name), res.fit.sigma[name]
        assert abs(estimate - getattr(truth, name)) < max(3 * sigma, 0.0)
        assert estimate == pytest.approx(getattr(truth, name), rel=0.02)
    # beta cannot be told from k_e: its 1-sigma is its prior's, and the result says so.
    assert res.fit.prior_ratio["beta"] > 0.9
    assert any("beta is not determined" in n for n in res.notes)


def test_measured_frequency_response_is_the_true_one(motor1_run, motor1_result) -> None:  # type: ignore[no-untyped-def]
    truth, _ = motor1_run
    frf = motor1_result.frf
    expected = motor_response(truth, frf.omega)
    below = frf.omega <= 400
    # Magnitude and phase: the held input (half a period late) and the central
    # difference are corrected; a sign error in either would show as a phase error.
    np.testing.assert_allclose(np.abs(frf.response[below]), np.abs(expected[below]), rtol=0.01)
    phase_error = np.angle(frf.response[below] / expected[below])
    assert np.max(np.abs(phase_error)) < 0.01


def test_emulated_motor_2_outside_the_band_still_gives_its_prototype() -> None:
    truth = MotorParams.from_hbridge(THESIS, 2)
    run = emulate_motor_experiment(truth, QUICK_PROTOCOL)
    res = identify_motor(run, J=truth.J, anchor=("R", truth.R, 0.01))
    proto = prototype_of(truth)
    assert proto.omega_n > max(QUICK_PROTOCOL.frequencies)
    target = res.target.prototype
    assert target.k == pytest.approx(proto.k, rel=0.01)
    assert target.omega_n == pytest.approx(proto.omega_n, rel=0.02)
    assert target.zeta == pytest.approx(proto.zeta, rel=0.05)


def test_table_4_4_4_is_a_least_squares_fit_to_table_4_4_3() -> None:
    # Table 4.4.4 was fitted with k_e = 4 x the DC slope (0.4517 = 4 x 0.1129) and the
    # frequency-response gain of Table 4.4.2 (2.218 = 8.872 / 4). Given its R and beta
    # (the two directions the data cannot fix), the least squares of sec. 4.4 returns
    # its L and k_t.
    pub = TABLE_4_4_4[1]
    k, zeta, wn = TABLE_4_4_3[1]
    fit = fit_motor_parameters(
        Prototype(k / 4, zeta, wn),
        pub.k_e,
        pub.J,
        sigma_k_e=1e-5 * pub.k_e,
        anchor=("R", pub.R, 1e-4),
        beta_prior=(pub.beta, 1e-3 * pub.beta),
    )
    assert fit.params.L == pytest.approx(pub.L, rel=0.015)
    assert fit.params.k_t == pytest.approx(pub.k_t, rel=0.015)
    assert fit.prototype.zeta == pytest.approx(zeta, rel=1e-3)
    assert fit.prototype.omega_n == pytest.approx(wn, rel=1e-3)
    # Table 4.4.4's own prototype misses the target by what the text calls "minimal".
    own = prototype_of(pub)
    assert own.zeta == pytest.approx(zeta, rel=0.01)
    assert own.omega_n == pytest.approx(wn, rel=0.005)
    assert 4 * own.k == pytest.approx(k, rel=0.005)


@pytest.mark.parametrize(("motor", "tolerance"), [(1, 0.015), (2, 0.03)])
def test_table_4_6_1_motors_are_table_4_4_4_in_rad_per_s_up_to_the_unseen_scale(
    motor: int, tolerance: float
) -> None:
    # Undo the factor 4 (k_e / 4, k_t x 4): the same transfer function as Table 4.6.1's
    # motor, whose R, L, k_t differ from Table 4.4.4's by one common factor.
    pub = TABLE_4_4_4[motor]
    rescaled = MotorParams(pub.J, pub.R, pub.L, pub.beta, pub.k_e / 4, 4 * pub.k_t)
    used = MotorParams.from_hbridge(THESIS, motor)
    assert prototype_of(used).as_tuple() == pytest.approx(
        prototype_of(rescaled).as_tuple(), rel=tolerance
    )
    ratios = np.array([used.R / rescaled.R, used.L / rescaled.L, used.k_t / rescaled.k_t])
    assert np.ptp(ratios) / ratios.mean() < 0.06


def test_default_anchor_is_table_4_4_1_and_a_wrong_anchor_name_is_refused() -> None:
    target = prototype_of(TABLE_4_4_1)
    fit = fit_motor_parameters(target, TABLE_4_4_1.k_e, TABLE_4_4_1.J)
    assert fit.anchor[0] == "R"
    with pytest.raises(IdentificationError, match="anchor must be R, L or k_t"):
        fit_motor_parameters(target, 0.06, 5.1e-5, anchor=("beta", 1e-5, 0.1))


def test_a_record_without_harmonic_segments_is_refused() -> None:
    protocol = MotorProtocol(dc_levels=(-12.0, 12.0), frequencies=(), hold=0.3)
    truth = MotorParams.from_hbridge(THESIS, 1)
    run = emulate_motor_experiment(truth, protocol)
    with pytest.raises(IdentificationError, match="at least 3 harmonic segments, found 0"):
        identify_motor(run)


def test_an_irregular_time_column_is_named() -> None:
    t = np.arange(10) * 1e-3
    t[5] += 0.5e-3
    with pytest.raises(IdentificationError, match=r"column 't' is not uniformly sampled"):
        sample_period(t)
    assert math.isclose(sample_period(np.arange(10) * 1e-3), 1e-3)
