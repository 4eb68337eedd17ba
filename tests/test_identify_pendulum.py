"""Pendulum damping (seed 000 sec. 4.5) and model validation (sec. 4.6)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pendulab.identify.fitting import IdentificationError
from pendulab.identify.pendulum import (
    MODELS,
    HBridgeRun,
    PendulumRun,
    emulate_free_swings,
    emulate_validation_run,
    find_swings,
    identify_damping,
    model_name,
    simulate_swing,
    validate_models,
    zeroing_voltage_sequence,
)
from pendulab.plant import hbridge, params, pendulum
from scipy.integrate import solve_ivp

PEND = params.load("pendulum-thesis")


def test_simulated_swing_is_eq_4_51() -> None:
    theta0 = math.radians(30.0)
    n, dt = 1501, 1e-3
    ours = simulate_swing(PEND, theta0, 0.0, dt, n)
    sol = solve_ivp(
        lambda _t, x: pendulum.dynamics(x, 0.0, PEND),
        (0.0, (n - 1) * dt),
        [theta0, 0.0],
        method="DOP853",
        t_eval=dt * np.arange(n),
        rtol=1e-10,
        atol=1e-12,
    )
    np.testing.assert_allclose(ours, sol.y[0], atol=1e-8)


@pytest.fixture(scope="module")
def viscous_result():  # type: ignore[no-untyped-def]
    run = emulate_free_swings(PEND, swing_time=6.0)
    return run, identify_damping(run, PEND)


def test_the_three_releases_are_found(viscous_result) -> None:  # type: ignore[no-untyped-def]
    _, res = viscous_result
    releases = [s.release_deg for s in res.swings]
    assert releases == pytest.approx([15.0, 25.0, 45.0], abs=0.5)


def test_viscous_damping_comes_back(viscous_result) -> None:  # type: ignore[no-untyped-def]
    _, res = viscous_result
    assert res.c_p == pytest.approx(PEND.c_p, rel=0.01)
    assert abs(res.c_p - PEND.c_p) < 3 * res.sigma_c_p + 1e-3 * PEND.c_p
    for swing in res.swings:
        assert swing.viscous.c_p == pytest.approx(PEND.c_p, rel=0.02)
        # Viscous damping: the same equivalent damping at every amplitude.
        c_eq = swing.decrement.c_equivalent
        assert np.median(c_eq) == pytest.approx(PEND.c_p, rel=0.05)
    # No Coulomb friction in the truth: the combined model finds almost none.
    assert res.tau_c < 0.02 * PEND.m_p * PEND.l_p * PEND.g * math.radians(1.0)


def test_coulomb_friction_is_told_apart_from_viscous_damping() -> None:
    tau = 1e-4
    run = emulate_free_swings(PEND, swing_time=6.0, coulomb=tau)
    res = identify_damping(run, PEND)
    assert res.tau_c == pytest.approx(tau, rel=0.05)
    assert res.c_p_coulomb_model == pytest.approx(PEND.c_p, rel=0.1)
    # What sec. 4.5 saw: a viscous-only fit needs more damping the smaller the swing,
    # and the decrement's equivalent damping rises as the amplitude falls.
    by_release = sorted(res.swings, key=lambda s: s.release_deg)
    fitted = [s.viscous.c_p for s in by_release]
    assert fitted[0] > fitted[1] > fitted[2] > PEND.c_p
    amplitude = np.concatenate([s.decrement.amplitude for s in by_release])
    c_eq = np.concatenate([s.decrement.c_equivalent for s in by_release])
    small = c_eq[amplitude < math.radians(12)]
    large = c_eq[amplitude > math.radians(30)]
    assert small.size > 3 and large.size > 3
    assert np.median(small) > 1.25 * np.median(large)  # viscous alone: 1.0


def test_inertia_from_the_swing_frequency() -> None:
    run = emulate_free_swings(PEND, release_deg=(25.0,), swing_time=5.0)
    wrong = pendulum.PendulumParams(
        m_p=PEND.m_p, l_p=PEND.l_p, J_p=1.1 * PEND.J_p, c_p=PEND.c_p, g=PEND.g
    )
    res = identify_damping(run, wrong, fit_inertia=True)
    assert res.J_p == pytest.approx(PEND.J_p, rel=0.002)
    assert res.c_p == pytest.approx(PEND.c_p, rel=0.03)


def test_a_record_without_a_swing_is_refused() -> None:
    t = np.arange(2000) * 1e-3
    still = PendulumRun(t, np.zeros_like(t))
    assert find_swings(still.t, still.theta) == []
    with pytest.raises(IdentificationError, match="no free swing found"):
        identify_damping(still, PEND)


# --------------------------------------------------------------------- sec. 4.6

THESIS = params.load("hbridge-thesis")


def test_zeroing_sequence_follows_sec_6_3_and_table_6_4_2() -> None:
    v = zeroing_voltage_sequence(amplitude=2.0, leg=0.5, pause=0.2)
    assert np.all(np.isin(np.abs(v), [0.0, 2.0]))  # equal magnitudes on both motors
    moving = v[np.any(v != 0, axis=1)]
    signs = [tuple(np.sign(r)) for r in moving]
    legs = [signs[0]] + [b for a, b in itertools.pairwise(signs) if a != b]
    # -Y, +Y, -Y (centre), then -X, +X, -X: Table 6.4.2 with positive = clockwise.
    assert legs == [(1, 1), (-1, -1), (1, 1), (1, -1), (-1, 1), (1, -1)]
    # Kinematics (eq. 6.2): both clockwise drives the carriage towards -Y.
    gain = hbridge.cart_from_motor_angles(1.0, 1.0, THESIS.r_w1)
    assert gain[1] < 0 and gain[0] == 0


@pytest.fixture(scope="module")
def second_order_validation():  # type: ignore[no-untyped-def]
    v = zeroing_voltage_sequence(leg=0.5, pause=0.3)
    run = emulate_validation_run(THESIS, v, motor_model="second")
    return run, validate_models(run, THESIS)


def test_the_truths_own_model_fits_best(second_order_validation) -> None:  # type: ignore[no-untyped-def]
    _, res = second_order_validation
    scores = {s.name: s for s in res.scores}
    best = scores[model_name("second", "nonlinear")]
    for channel in ("theta_m1", "theta_m2", "x", "y", "theta_p"):
        assert best.fit[channel] > 98.5, channel
        for s in res.scores:
            assert best.rms[channel] <= s.rms[channel] * 1.001, (channel, s.name)
    # The carriage drifts sideways under equal voltages (Fig. 4.6.4): the first legs
    # are pure Y commands, yet x moves.
    y_legs = slice(0, int(np.argmax(np.abs(res.record.x) > 0.05)))
    assert np.max(np.abs(res.record.x[y_legs])) > 1e-3


def test_a_linear_pendulum_loses_at_large_angles(second_order_validation) -> None:  # type: ignore[no-untyped-def]
    _, res = second_order_validation
    assert np.degrees(np.max(np.abs(res.record.theta_p))) > 25
    fits = {s.name: s.fit["theta_p"] for s in res.scores}
    for motor in ("first", "second"):
        assert fits[model_name(motor, "nonlinear")] > fits[model_name(motor, "linear")] + 10


def test_with_first_order_motors_the_first_order_model_wins() -> None:
    v = zeroing_voltage_sequence(leg=0.5, pause=0.3)
    run = emulate_validation_run(THESIS, v, motor_model="first")
    res = validate_models(run, THESIS)
    rms = {s.name: s.rms["omega_m1"] for s in res.scores}
    assert rms[model_name("first", "nonlinear")] < rms[model_name("second", "nonlinear")]
    assert len(res.scores) == len(MODELS)


def test_validation_needs_both_voltages() -> None:
    t = np.arange(10) * 1e-3
    bad = HBridgeRun(t, np.zeros((10, 1)), t, t, t)
    with pytest.raises(IdentificationError, match="'v1', 'v2'"):
        validate_models(bad, THESIS)
