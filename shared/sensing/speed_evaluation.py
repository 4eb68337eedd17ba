"""The offline test of the speed estimators (seed 000 ch. 3, sec. 3.2-3.5).

The thesis tests its estimators on a 0-500 rpm speed profile read through the emulated
encoder at 20 kHz and estimated once per 1 ms control tick. :func:`thesis_speed_profile`
builds such a profile, :func:`simulate` (with :func:`integrate_speed` and
:func:`run_estimator`) reads it through a :class:`~pendulab.sensing.encoders.QuadratureEncoder`
and runs an estimator of :mod:`pendulab.sensing.speed` tick by tick, :func:`evaluate`
scores it (the error figures of sec. 3.5: :func:`relative_error`, the RMS and largest
error, the lag of :func:`alignment_lag`), and :func:`calibrate_window_table` repeats the
calibration of the hybrid's lookup table described in sec. 3.4.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pendulab.sensing.encoders import QuadratureEncoder
from pendulab.sensing.speed import (
    HYBRID_SECTION_EDGES_RPM,
    RPM,
    PulseWindowEstimator,
    SpeedEstimator,
    make_speed_estimator,
)

#: Windows the calibration tries, between the thesis's limits of 2 and 120 pulses.
CALIBRATION_WINDOWS: tuple[int, ...] = (
    2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 35, 40, 45, 50, 60, 70, 80, 100, 120,
)  # fmt: skip

#: Speed below which the relative error is taken relative to this floor instead of the
#: true speed [rad/s]: 5 % of the 500 rpm range (see :func:`relative_error`).
RELATIVE_ERROR_FLOOR = 25.0 * RPM


# ---------------------------------------------------------------------------------------
# Offline evaluation (sec. 3.2-3.5).
# ---------------------------------------------------------------------------------------


def thesis_speed_profile(
    duration: float = 10.0,
    sample_rate: float = 20000.0,
    seed: int = 0,
    *,
    max_speed_rpm: float = 500.0,
    band: tuple[float, float] = (0.2, 2.0),
    components: int = 6,
) -> tuple[np.ndarray, np.ndarray]:
    """A 0-500 rpm test profile of the kind the control actions produce (sec. 3.2).

    The thesis shows its profile only as figures 3.2.1-3.2.2: "consistent with the
    frequency and magnitude of projected control actions", 0-500 rpm, with sign changes,
    sampled at 20 kHz. This one is a sum of ``components`` sines with seeded frequencies
    spread log-uniformly over ``band``, amplitudes falling as ``f^-1/2`` and random
    signs, scaled so that its largest magnitude is ``max_speed_rpm``. The band holds
    what the motors are asked to do: the pendulum's free swing is at 0.98 Hz (Table
    2.4.4) and the controllers are tuned for rise times of 0.5 s and settling in 3 s
    (Table 5.2.1). All sines start at zero phase, so the shaft starts at zero speed and
    angle and the start-up behaviour of sec. 3.3-3.4 is exercised. With the defaults
    the speed changes sign 13 times in 10 s and accelerates at up to about 200 rad/s^2;
    a motor driven by voltage steps accelerates far harder, which the benchmark's
    tiered-speed profile (after fig. 3.6.2) covers.

    Parameters
    ----------
    duration : float
        Length [s].
    sample_rate : float
        Sampling rate [Hz] (20 kHz, the DAQ's, sec. 3.2).
    seed : int
        Seed of the frequencies, amplitudes and signs.
    max_speed_rpm : float
        Largest speed magnitude [rpm].
    band : tuple of float
        Lowest and highest frequency [Hz].
    components : int
        Number of sines.

    Returns
    -------
    t : numpy.ndarray
        Sample times [s], starting at 0.
    omega : numpy.ndarray
        True speed at those times [rad/s].
    """
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration * sample_rate)) / sample_rate
    freqs = np.exp(rng.uniform(math.log(band[0]), math.log(band[1]), components))
    amplitudes = rng.uniform(0.3, 1.0, components) / np.sqrt(freqs)
    amplitudes *= rng.choice((-1.0, 1.0), components)
    shape = np.sin(2.0 * math.pi * freqs[:, None] * t[None, :]).T @ amplitudes
    omega = shape * (max_speed_rpm * RPM / np.max(np.abs(shape)))
    return t, omega


def integrate_speed(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Shaft angle [rad] from speed samples by the trapezoidal rule, zero at ``t[0]``."""
    increments = 0.5 * (omega[1:] + omega[:-1]) * np.diff(t)
    return np.concatenate(([0.0], np.cumsum(increments)))


def alignment_lag(
    t_estimate: np.ndarray,
    estimate: np.ndarray,
    t: np.ndarray,
    omega: np.ndarray,
    *,
    search: tuple[float, float] = (-0.01, 0.03),
) -> float:
    """Time shift [s] by which the truth must be delayed to best match the estimate.

    The lag minimises the RMS of ``estimate(t_k) - omega(t_k - lag)`` over ``search``;
    a pure delay of the estimate reads as that delay. The truth is interpolated
    linearly; the search runs on the truth's sample grid and the minimum is refined by
    a parabola through its neighbours. Only estimates whose shifted truth lies inside
    the record for every trial shift count, so all shifts see the same samples.

    Parameters
    ----------
    t_estimate, estimate : numpy.ndarray
        Estimate times [s] and values [rad/s].
    t, omega : numpy.ndarray
        The true speed [rad/s] on a fine, uniform grid.
    search : tuple of float
        Smallest and largest shift tried [s].

    Returns
    -------
    float
        Lag [s]; positive when the estimate trails the truth.
    """
    step = float(t[1] - t[0])
    shifts = np.arange(round(search[0] / step), round(search[1] / step) + 1) * step
    keep = (t_estimate - shifts[-1] >= t[0]) & (t_estimate - shifts[0] <= t[-1])
    te, est = t_estimate[keep], estimate[keep]
    cost = np.array([np.mean((est - np.interp(te - s, t, omega)) ** 2) for s in shifts])
    best = int(np.argmin(cost))
    if 0 < best < shifts.size - 1:
        c_minus, c_zero, c_plus = cost[best - 1], cost[best], cost[best + 1]
        curvature = c_minus - 2.0 * c_zero + c_plus
        if curvature > 0.0:
            return float(shifts[best] + 0.5 * step * (c_minus - c_plus) / curvature)
    return float(shifts[best])


def run_estimator(
    estimator: SpeedEstimator, t: np.ndarray, counts: np.ndarray, samples_per_tick: int
) -> tuple[np.ndarray, np.ndarray]:
    """Feed ``counts`` to ``estimator`` tick by tick, as a rig's estimator service would.

    Parameters
    ----------
    estimator : SpeedEstimator
        Reset before use.
    t, counts : numpy.ndarray
        Sample times [s] and counter readings.
    samples_per_tick : int
        Samples per control tick; a trailing partial tick is dropped.

    Returns
    -------
    t_tick : numpy.ndarray
        The last sample time of each tick [s].
    estimate : numpy.ndarray
        The estimate returned for each tick [rad/s].
    """
    estimator.reset()
    ticks = t.size // samples_per_tick
    estimate = np.empty(ticks)
    for k in range(ticks):
        window = slice(k * samples_per_tick, (k + 1) * samples_per_tick)
        estimate[k] = estimator.update(t[window], counts[window])
    return t[samples_per_tick - 1 : ticks * samples_per_tick : samples_per_tick], estimate


def simulate(
    estimator: SpeedEstimator,
    t: np.ndarray,
    omega_true: np.ndarray,
    encoder: QuadratureEncoder,
    tick: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a speed profile through an encoder and estimate it tick by tick.

    Parameters
    ----------
    estimator : SpeedEstimator
        Reset before use.
    t : numpy.ndarray
        Uniform sample times [s].
    omega_true : numpy.ndarray
        True speed at those times [rad/s].
    encoder : QuadratureEncoder
        The emulated encoder.
    tick : float
        Control period [s]; a whole number of samples.

    Returns
    -------
    t_tick, estimate, truth : numpy.ndarray
        Per tick: the last sample time [s], the estimate there and the true speed
        there [rad/s].
    """
    step = float(t[1] - t[0])
    samples_per_tick = round(tick / step)
    if samples_per_tick < 1 or not math.isclose(samples_per_tick * step, tick, rel_tol=1e-6):
        raise ValueError(f"tick {tick} s is not a whole number of {step} s samples")
    counts = encoder.counts(integrate_speed(t, omega_true))
    t_tick, estimate = run_estimator(estimator, t, counts, samples_per_tick)
    truth = omega_true[samples_per_tick - 1 :: samples_per_tick][: estimate.size]
    return t_tick, estimate, truth


def relative_error(
    estimate: np.ndarray, truth: np.ndarray, floor: float = RELATIVE_ERROR_FLOOR
) -> np.ndarray:
    """``|estimate - truth| / max(|truth|, floor)``, elementwise.

    Plain relative error is unbounded where the speed changes sign, so one zero
    crossing would dominate any mean; below ``floor`` the error is measured relative to
    the floor instead. The default floor is 5 % of the 500 rpm range (25 rpm), the
    error level sec. 3.4 calibrates its table to; every sample still counts, including
    the sign changes and the start-up the thesis singles out.
    """
    return np.abs(estimate - truth) / np.maximum(np.abs(truth), floor)


def evaluate(
    name: str | SpeedEstimator,
    t: np.ndarray,
    omega_true: np.ndarray,
    encoder: QuadratureEncoder,
    tick: float = 1e-3,
    *,
    options: dict[str, Any] | None = None,
    relative_error_floor: float = RELATIVE_ERROR_FLOOR,
) -> dict[str, Any]:
    """Score an estimator on a speed profile read through an emulated encoder (sec. 3.5).

    The true speed is integrated to the shaft angle, the encoder turns that into
    counter readings at the profile's sample times, and the estimator consumes them one
    tick at a time. Each tick's estimate is compared with the true speed at the tick's
    last sample, where the estimate is meant to be valid.

    Parameters
    ----------
    name : str or SpeedEstimator
        Estimator name for :func:`~pendulab.sensing.speed.make_speed_estimator`, or an
        estimator (it is reset).
    t : numpy.ndarray
        Uniform sample times [s].
    omega_true : numpy.ndarray
        True speed at those times [rad/s].
    encoder : QuadratureEncoder
        The emulated encoder.
    tick : float
        Control period [s]; a whole number of samples.
    options : dict, optional
        Keyword arguments for the estimator when ``name`` is a string.
    relative_error_floor : float
        See :func:`relative_error` [rad/s].

    Returns
    -------
    dict
        ``mean_relative_error`` and ``std_relative_error`` (fractions, over all ticks),
        ``rms_error`` [rad/s], ``max_abs_error`` [rad/s], ``lag`` [s] (from
        :func:`alignment_lag`), and the series ``t``, ``estimate``, ``truth``.
    """
    if isinstance(name, str):
        estimator = make_speed_estimator(name, encoder.counts_per_rev, **(options or {}))
    else:
        estimator = name
    t = np.asarray(t, dtype=float)
    omega_true = np.asarray(omega_true, dtype=float)
    t_tick, estimate, truth = simulate(estimator, t, omega_true, encoder, tick)
    rel = relative_error(estimate, truth, relative_error_floor)
    err = estimate - truth
    return {
        "mean_relative_error": float(np.mean(rel)),
        "std_relative_error": float(np.std(rel)),
        "rms_error": float(np.sqrt(np.mean(err**2))),
        "max_abs_error": float(np.max(np.abs(err))),
        "lag": alignment_lag(t_tick, estimate, t, omega_true),
        "t": t_tick,
        "estimate": estimate,
        "truth": truth,
    }


def calibrate_window_table(
    t: np.ndarray,
    omega_true: np.ndarray,
    encoder: QuadratureEncoder,
    *,
    section_edges_rpm: tuple[float, ...] = HYBRID_SECTION_EDGES_RPM,
    windows: tuple[int, ...] = CALIBRATION_WINDOWS,
    tick: float = 1e-3,
    relative_error_floor: float = RELATIVE_ERROR_FLOOR,
) -> tuple[int, ...]:
    """Calibrate the hybrid's lookup table as sec. 3.4 describes.

    The profile is estimated once with each fixed window; for each speed section the
    window with the smallest mean relative error over the ticks whose true speed lies
    in that section is chosen. A section the profile never visits takes the window of
    the section below it (the smallest window for the first).

    Parameters
    ----------
    t, omega_true : numpy.ndarray
        Calibration profile (sample times [s], true speed [rad/s]).
    encoder : QuadratureEncoder
        The emulated encoder.
    section_edges_rpm : tuple of float
        Upper bounds [rpm] of the sections but the last.
    windows : tuple of int
        Candidate windows [pulses].
    tick : float
        Control period [s].
    relative_error_floor : float
        See :func:`relative_error` [rad/s].

    Returns
    -------
    tuple of int
        Window per section, one more than ``section_edges_rpm``; pass it as
        ``windows=`` to :class:`~pendulab.sensing.speed.HybridSpeedEstimator`.
    """
    edges = np.asarray(section_edges_rpm, dtype=float) * RPM
    errors = []
    for window in windows:
        fixed = PulseWindowEstimator(encoder.counts_per_rev, (), (window,))
        _, estimate, truth = simulate(fixed, t, omega_true, encoder, tick)
        errors.append(relative_error(estimate, truth, relative_error_floor))
    error = np.array(errors)  # (window, tick)
    section = np.searchsorted(edges, np.abs(truth), side="right")
    table: list[int] = []
    for j in range(edges.size + 1):
        in_section = section == j
        if not np.any(in_section):
            table.append(table[-1] if table else min(windows))
            continue
        table.append(int(windows[int(np.argmin(error[:, in_section].mean(axis=1)))]))
    return tuple(table)
