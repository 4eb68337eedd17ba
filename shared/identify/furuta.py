"""Parameter identification of the Furuta pendulum: seed 001 chapter 3.

**EKF (sec. 3.2).** The pendulum's viscous and Coulomb friction ``C1, Kf1`` from a
free swing. The model is eq. 3.14, ``J1 beta'' + C1 beta' + m1 g l1 sin(beta) + Kf1
f(beta') = 0`` with ``J1 = J1' + m1 l1^2`` and ``f`` the smooth sign of eq. 2.16,
discretised at the 5 ms sample time (eq. 3.16-3.17) and augmented with the two
parameters as random constants (eq. 3.12, 3.18-3.19); the measurements are the angle
and its Euler difference (eq. 3.20). As in sec. 3.2.4 the potentiometer's angle is
low-passed first (eq. 3.22, coefficient from eq. 3.26, 45 rad/s) and, offline, run
forward and backward for zero phase; the estimates are the means of the last 10 % of
the filter's parameter track (Appendix C).

The discrete model is a choice (:class:`EkfSettings` ``scheme``), because the printed
one biases the result:

* eq. 3.17 is the explicit Euler step, which adds energy to an undamped oscillator at
  the rate of a negative damping ``J1 w^2 Ts = m1 g l1 Ts`` (1.2e-4 N m s here, eleven
  times the published ``C1``): ``scheme="explicit"``;
* Appendix A's code updates the speed first and then the angle with the new speed
  (semi-implicit Euler), which keeps the energy but is still a first-order step: on
  noise-free emulated swings its ``C1`` comes out half as large again as the truth
  (``scheme="semi-implicit"``);
* Runge-Kutta steps within each sample, which sec. 3.2.2 names for more accuracy, are
  the default (``scheme="rk4"``).

The appendix's sigmoid is ``tanh(20 x)``, eq. 2.16 with ``k = 40``; the steepness here
defaults to the model's (:data:`pendulab.plant.furuta.SIGN_STEEPNESS`).

**Nonlinear least squares (sec. 3.3).** ``J0, C0, Kf0, Ku`` from pulse responses of the
arm and pendulum angles: the full model of eq. 2.17 is simulated with the rig's zero-
order hold and fitted by trust-region-reflective least squares (eq. 3.27), the other
parameters held at their set's values.

Records are the run CSV's columns ``t, u, alpha, beta`` (docs/formats.md); row ``k``'s
command is the one held over the period that ends at ``t[k]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numba
import numpy as np
from pendulab.identify.fitting import (
    IdentificationError,
    Progress,
    least_squares_covariance,
    sample_period,
)
from pendulab.plant import furuta
from pendulab.plant.furuta import FurutaParams
from pendulab.sensing.emulator import FurutaEmulator, step_furuta
from pendulab.sensing.encoders import Potentiometer
from pendulab.sensing.estimation import low_pass_coefficient
from scipy.optimize import least_squares
from scipy.signal import filtfilt, lfilter

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Cut-off of the seed's low-pass filter [rad/s] (sec. 3.2.4, from the spectrum, Fig. 3.4).
CUTOFF = 45.0
#: Appendix C's tuning: process noise, measurement noise, initial covariance.
APPENDIX_C_TUNING = (1e-14, 2.0, 1e-2)
#: Appendix C's initial parameter guesses ``C1, Kf1``.
APPENDIX_C_GUESS = (1e-4, 1e-4)
#: Sec. 3.2.4's published EKF result ``C1, Kf1`` (Table 3.3).
PUBLISHED_EKF = (1.059e-5, 5.036e-4)
#: Sec. 3.3.1's published least-squares result ``J0, C0, Kf0, Ku`` (Table 3.3), in the
#: model's units: the printed ``Ku`` = 0.0225 V per step of the Arduino's 0-255 scale
#: is 0.0225 * 255 / 7200 = 7.96875e-4 V per STM32 count (eq. 5.3).
PUBLISHED_PULSE = (3.822e-3, 1.155e-3, 0.0665, 7.96875e-4)
#: The printed ``Ku`` in its own unit, V per 8-bit step, for the comparison's text.
PUBLISHED_KU_PER_8BIT_STEP = 0.0225


def counts_from_8bit_steps(steps: float) -> float:
    """A command of the seed's 8-bit scale (Arduino ``analogWrite``, sec. 2.2) in STM32
    counts, to the nearest count the timer can take: the same duty cycle."""
    return float(round(steps * furuta.PWM_ARR / furuta.ARDUINO_PWM_TOP))


@dataclass(frozen=True)
class FurutaRun:
    """A Furuta record: time [s], command [PWM counts], arm and pendulum angles [rad]."""

    t: np.ndarray
    u: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray


# ------------------------------------------------------------------ filters (3.22-3.26)


def low_pass(x: np.ndarray, a: float) -> np.ndarray:
    """First-order recursive low-pass of eq. 3.22, ``y[k] = a y[k-1] + (1 - a) x[k]``.

    Started at ``y[0] = x[0]`` as in Appendix B.
    """
    x = np.asarray(x, dtype=float)
    y, _ = lfilter([1.0 - a], [1.0, -a], x, zi=[a * x[0]])
    return y


def zero_phase_low_pass(x: np.ndarray, a: float) -> np.ndarray:
    """Eq. 3.22 run forward and backward (``filtfilt``): squared magnitude, no phase.

    Offline only: the result at a sample depends on later ones (sec. 3.2.4).
    """
    return filtfilt([1.0 - a], [1.0, -a], np.asarray(x, dtype=float))


def low_pass_magnitude(a: float, omega: np.ndarray, dt: float) -> np.ndarray:
    """``|H(e^jw)|`` of eq. 3.24 at frequencies ``omega`` [rad/s]."""
    w = np.asarray(omega, dtype=float) * dt
    return (1 - a) / np.sqrt(1 - 2 * a * np.cos(w) + a * a)


def euler_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """Backward difference of eq. 3.16, zero at the first sample (Appendix A)."""
    out = np.zeros_like(np.asarray(x, dtype=float))
    out[1:] = np.diff(x) / dt
    return out


def find_jumps(
    beta: np.ndarray, *, max_step: float = 0.3, reacquire_after: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Potentiometer readings off the pendulum's path, and the path without them.

    Inside the potentiometer's blind zone (seed 001 sec. 4.1) the reading is random,
    and a record unwrapped across it may be off by whole turns afterwards. Each reading
    is compared, modulo a turn, with the linear extrapolation of the two samples
    before it; one further than ``max_step`` is replaced by the extrapolation. After
    ``reacquire_after`` consecutive rejections the reading is taken again.

    Returns
    -------
    cleaned : numpy.ndarray
        The angle with rejected readings replaced and whole turns restored.
    rejected : numpy.ndarray of bool
        Which samples were replaced.
    """
    out = np.asarray(beta, dtype=float).copy()
    rejected = np.zeros(out.size, dtype=bool)
    misses = 0
    for k in range(2, out.size):
        predicted = 2 * out[k - 1] - out[k - 2]
        reading = predicted + math.remainder(out[k] - predicted, 2 * math.pi)
        if abs(reading - predicted) > max_step and misses < reacquire_after:
            out[k] = predicted
            rejected[k] = True
            misses += 1
        else:
            out[k] = reading
            misses = 0
    return out, rejected


def reject_jumps(
    beta: np.ndarray, *, max_step: float = 0.3, reacquire_after: int = 20
) -> np.ndarray:
    """The angle with blind-zone readings replaced (:func:`find_jumps`)."""
    return find_jumps(beta, max_step=max_step, reacquire_after=reacquire_after)[0]


# ------------------------------------------------------------------ the EKF (3.14-3.20)


@dataclass(frozen=True)
class EkfSettings:
    """Tuning and model choices of the joint state-parameter EKF.

    Parameters
    ----------
    process_noise, measurement_noise, initial_covariance : float
        The diagonal of ``Q``, ``R`` and ``P[0|0]`` (scalars as in Appendix C).
    initial_parameters : (C1, Kf1)
        First guesses (Appendix C: 1e-4 each).
    scheme : {"rk4", "semi-implicit", "explicit"}
        The discrete model of eq. 3.15 over one sample. ``"rk4"``: Runge-Kutta with
        ``substeps`` steps per sample (sec. 3.2.2: "higher-order Runge-Kutta methods
        can be used if the accuracy needs to be improved"), with the speed measured by
        the central difference of the filtered angle (the instantaneous speed the RK4
        state holds). ``"semi-implicit"``: Appendix A's Euler step (speed first, then
        the angle with the new speed) with eq. 3.16's backward difference, which is
        the Euler state's speed. ``"explicit"``: eq. 3.17 as printed.
    substeps : int
        RK4 steps per sample.
    sign_steepness : float
        ``k`` of eq. 2.16 in the model.
    cutoff : float
        Low-pass cut-off [rad/s]; eq. 3.26 gives the coefficient.
    zero_phase : bool
        Filter forward and backward (offline, sec. 3.2.4) or forward only (real time).
    tail : float
        Fraction of the record at the end whose parameter track is averaged.
    """

    process_noise: float = APPENDIX_C_TUNING[0]
    measurement_noise: float = APPENDIX_C_TUNING[1]
    initial_covariance: float = APPENDIX_C_TUNING[2]
    initial_parameters: tuple[float, float] = APPENDIX_C_GUESS
    scheme: str = "rk4"
    substeps: int = 10
    sign_steepness: float = furuta.SIGN_STEEPNESS
    cutoff: float = CUTOFF
    zero_phase: bool = True
    tail: float = 0.1


def euler_transition(
    X: np.ndarray, J1: float, mgl: float, dt: float, k: float, explicit: bool
) -> tuple[np.ndarray, np.ndarray]:
    """``F(X)`` of eq. 3.19 and its Jacobian ``A = dF/dX``."""
    b, bd, C1, Kf1 = X
    f = math.tanh(0.5 * k * bd)  # eq. 2.16
    df = 0.5 * k * (1.0 - f * f)
    acc = (C1 * bd + mgl * math.sin(b) + Kf1 * f) / J1
    bd_next = bd - dt * acc
    d_bd = np.array(
        [-dt * mgl * math.cos(b) / J1, 1.0 - dt * (C1 + Kf1 * df) / J1, -dt * bd / J1, -dt * f / J1]
    )
    A = np.eye(4)
    A[1] = d_bd
    if explicit:  # eq. 3.17: the angle advances with the old speed
        b_next = b + dt * bd
        A[0] = [1.0, dt, 0.0, 0.0]
    else:  # Appendix A: the angle advances with the new speed
        b_next = b + dt * bd_next
        A[0] = np.array([1.0, 0.0, 0.0, 0.0]) + dt * d_bd
    return np.array([b_next, bd_next, C1, Kf1]), A


@numba.njit(cache=True)
def _rk4_free_swing(X: np.ndarray, c: np.ndarray, dt: float, nsub: int) -> np.ndarray:
    """Eq. 3.15 over one sample by RK4; ``c = [J1, m1 g l1, k]``, parameters in ``X``."""
    b, bd, C1, Kf1 = X[0], X[1], X[2], X[3]
    h = dt / nsub
    for _ in range(nsub):
        a1 = -(C1 * bd + c[1] * np.sin(b) + Kf1 * np.tanh(0.5 * c[2] * bd)) / c[0]
        b2, bd2 = b + 0.5 * h * bd, bd + 0.5 * h * a1
        a2 = -(C1 * bd2 + c[1] * np.sin(b2) + Kf1 * np.tanh(0.5 * c[2] * bd2)) / c[0]
        b3, bd3 = b + 0.5 * h * bd2, bd + 0.5 * h * a2
        a3 = -(C1 * bd3 + c[1] * np.sin(b3) + Kf1 * np.tanh(0.5 * c[2] * bd3)) / c[0]
        b4, bd4 = b + h * bd3, bd + h * a3
        a4 = -(C1 * bd4 + c[1] * np.sin(b4) + Kf1 * np.tanh(0.5 * c[2] * bd4)) / c[0]
        b = b + h / 6.0 * (bd + 2.0 * bd2 + 2.0 * bd3 + bd4)
        bd = bd + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return np.array([b, bd, C1, Kf1])


def _rk4_transition(
    X: np.ndarray, J1: float, mgl: float, dt: float, k: float, nsub: int
) -> tuple[np.ndarray, np.ndarray]:
    """``F(X)`` by RK4 and its Jacobian by central differences."""
    c = np.array([J1, mgl, k])
    F = _rk4_free_swing(X, c, dt, nsub)
    A = np.empty((4, 4))
    steps = (1e-6, 1e-6, 1e-9, 1e-8)
    for j in range(4):
        d = np.zeros(4)
        d[j] = steps[j]
        A[:, j] = (_rk4_free_swing(X + d, c, dt, nsub) - _rk4_free_swing(X - d, c, dt, nsub)) / (
            2 * steps[j]
        )
    return F, A


@dataclass(frozen=True)
class EkfResult:
    """The EKF's tracks and the estimates of sec. 3.2.4.

    ``C1, Kf1`` are the means over the last ``tail`` of the record (Appendix C),
    ``sigma_*`` the filter's final standard deviations scaled by the innovations'
    consistency (their mean normalised square over its expectation, as ``s^2``
    scales a least-squares covariance), ``precision_*`` Appendix C's
    ``(max - mean) / mean`` over the tail, in %.
    """

    t: np.ndarray
    measured: np.ndarray
    track: np.ndarray
    C1: float
    Kf1: float
    sigma_C1: float
    sigma_Kf1: float
    filter_sigma_C1: float
    filter_sigma_Kf1: float
    precision_C1: float
    precision_Kf1: float
    innovation_scale: float


def measurements(run: FurutaRun, settings: EkfSettings = EkfSettings()) -> np.ndarray:
    """Angle and speed measurements of eq. 3.20 from the potentiometer's angle.

    Jump rejection (:func:`reject_jumps`), the low-pass of eq. 3.22 (zero phase if
    ``settings.zero_phase``), then the speed: the Euler difference of eq. 3.16 for the
    Euler schemes, the central difference for RK4 (see :class:`EkfSettings`).
    """
    dt = sample_period(run.t)
    a = low_pass_coefficient(settings.cutoff, dt)  # eq. 3.26
    beta = reject_jumps(run.beta)
    filtered = zero_phase_low_pass(beta, a) if settings.zero_phase else low_pass(beta, a)
    if settings.scheme == "rk4":
        speed = np.gradient(filtered, dt)  # central: the speed at the sample
    else:
        speed = euler_difference(filtered, dt)  # eq. 3.16: the mean over the last period
    return np.column_stack([filtered, speed])


def ekf_estimate(
    run: FurutaRun,
    p: FurutaParams,
    settings: EkfSettings = EkfSettings(),
    *,
    progress: Progress | None = None,
) -> EkfResult:
    """Joint state-parameter EKF of sec. 3.2 on one free-swing record.

    Parameters
    ----------
    run : FurutaRun
        A free swing of the pendulum (``u`` is not used; the arm is not excited).
    p : FurutaParams
        ``m1, l1, J1_cm, g`` are the known parameters of eq. 3.14.
    settings : EkfSettings
    progress : callable, optional

    Returns
    -------
    EkfResult
    """
    dt = sample_period(run.t)
    if settings.scheme not in ("rk4", "semi-implicit", "explicit"):
        raise IdentificationError(
            f"scheme must be 'rk4', 'semi-implicit' or 'explicit', got {settings.scheme!r}"
        )
    y = measurements(run, settings)
    n = y.shape[0]
    J1 = p.J1_cm + p.m1 * p.l1**2  # parallel axes, eq. 3.14
    mgl = p.m1 * p.g * p.l1
    Q = settings.process_noise * np.eye(4)
    R = settings.measurement_noise * np.eye(2)
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # eq. 3.20
    X = np.array([y[0, 0], 0.0, *settings.initial_parameters])
    P = settings.initial_covariance * np.eye(4)
    track = np.empty((n, 4))
    nis = np.empty(n)
    explicit = settings.scheme == "explicit"
    report_every = max(n // 10, 1)
    for k in range(n):
        # Correct with the measurement of sample k (eq. 3.10) ...
        S = C @ P @ C.T + R
        nu = y[k] - C @ X
        K = np.linalg.solve(S, C @ P).T
        X = X + K @ nu
        P = P - K @ C @ P
        nis[k] = float(nu @ np.linalg.solve(S, nu))
        track[k] = X
        # ... then predict sample k + 1 (eq. 3.9).
        if settings.scheme == "rk4":
            X, A = _rk4_transition(X, J1, mgl, dt, settings.sign_steepness, settings.substeps)
        else:
            X, A = euler_transition(X, J1, mgl, dt, settings.sign_steepness, explicit)
        P = A @ P @ A.T + Q
        if progress and k % report_every == 0:
            progress(f"EKF {100 * k // n} %: C1 {X[2]:.3g}, Kf1 {X[3]:.3g}")
    tail = track[max(int((1 - settings.tail) * n), 0) :]
    C1, Kf1 = float(tail[:, 2].mean()), float(tail[:, 3].mean())
    # The innovations' mean normalised square is 2 (two measurements) for a filter
    # whose R matches the noise; its ratio to 2 rescales the covariance.
    scale = float(np.mean(nis) / 2.0)
    P_sigma = np.sqrt(np.maximum(np.diag(P), 0.0))
    return EkfResult(
        t=run.t,
        measured=y,
        track=track,
        C1=C1,
        Kf1=Kf1,
        sigma_C1=float(P_sigma[2] * math.sqrt(scale)),
        sigma_Kf1=float(P_sigma[3] * math.sqrt(scale)),
        filter_sigma_C1=float(P_sigma[2]),
        filter_sigma_Kf1=float(P_sigma[3]),
        precision_C1=float(100 * (tail[:, 2].max() - C1) / C1) if C1 else math.nan,
        precision_Kf1=float(100 * (tail[:, 3].max() - Kf1) / Kf1) if Kf1 else math.nan,
        innovation_scale=scale,
    )


def emulate_free_swing(
    truth: FurutaParams,
    beta0: float,
    *,
    duration: float = 10.0,
    dt: float = 5e-3,
    arm: str = "held",
    seed: int = 12,
) -> FurutaRun:
    """A free swing of the emulated pendulum, let go from rest at ``beta0``.

    Parameters
    ----------
    truth : FurutaParams
    beta0 : float
        Release angle [rad from hanging].
    duration, dt : float
        Record length and sample period [s].
    arm : {"held", "free"}
        ``"held"``: the arm does not move, so the pendulum obeys eq. 3.14 exactly (the
        premise of sec. 3.2.2). ``"free"``: the whole rig
        (:class:`~pendulab.sensing.emulator.FurutaEmulator`) at 0 counts, where the pendulum's
        reaction moves the arm a little and the arm's friction takes energy from the
        swing: a loss eq. 3.14 does not model.
    seed : int
        Seed of the potentiometer's noise.

    Returns
    -------
    FurutaRun
        The potentiometer's reading (noise, 12 bits, blind zone), unwrapped by
        continuity as the run export does.
    """
    n = round(duration / dt) + 1
    pot = Potentiometer(seed=seed)
    if arm == "free":
        emu = FurutaEmulator(
            truth, state=np.array([0.0, beta0, 0.0, 0.0]), control_period=dt, potentiometer=pot
        )
        return _record(emu, np.zeros(n))
    if arm != "held":
        raise ValueError(f"arm must be 'held' or 'free', got {arm!r}")
    true_beta = simulate_free_swing(truth, beta0, n, dt)
    beta = np.empty(n)
    beta[0] = pot.read(float(true_beta[0]))
    for k in range(1, n):
        reading = pot.read(float(true_beta[k]))
        beta[k] = beta[k - 1] + math.remainder(reading - beta[k - 1], 2 * math.pi)
    return FurutaRun(dt * np.arange(n), np.zeros(n), np.zeros(n), beta)


def _record(emu: FurutaEmulator, u: np.ndarray) -> FurutaRun:
    n = u.size
    alpha = np.empty(n)
    beta = np.empty(n)
    frame = emu.read()
    scale = 2 * math.pi / emu.arm_encoder.counts_per_rev
    alpha[0], beta[0] = frame.arm_counts * scale, frame.pendulum_angle
    for k in range(1, n):
        frame = emu.step(u[k])
        alpha[k] = frame.arm_counts * scale
        beta[k] = beta[k - 1] + math.remainder(frame.pendulum_angle - beta[k - 1], 2 * math.pi)
    return FurutaRun(emu.control_period * np.arange(n), u.copy(), alpha, beta)


def simulate_free_swing(
    p: FurutaParams, beta0: float, n: int, dt: float, *, substeps: int = 20
) -> np.ndarray:
    """Pendulum angle of eq. 3.14 (arm fixed) from rest at ``beta0``, ``n`` samples.

    Integrated finely (RK4, ``substeps`` per sample) with the model's sign steepness:
    the emulated truth and the validation of sec. 3.2.4.
    """
    c = np.array([p.J1_cm + p.m1 * p.l1**2, p.m1 * p.g * p.l1, furuta.SIGN_STEEPNESS])
    out = np.empty(n)
    X = np.array([beta0, 0.0, p.C1, p.Kf1])
    out[0] = beta0
    for i in range(1, n):
        X = _rk4_free_swing(X, c, dt, substeps)
        out[i] = X[0]
    return out


@dataclass(frozen=True)
class EkfIdentification:
    """Sec. 3.2.4: one EKF result per record and their combination."""

    runs: list[EkfResult]
    C1: float
    Kf1: float
    sigma_C1: float
    sigma_Kf1: float
    settings: EkfSettings
    notes: list[str] = field(default_factory=list)

    def estimates(self) -> dict[str, tuple[float, float, str]]:
        """Name -> (value, 1-sigma, unit)."""
        out = {
            "C1": (self.C1, self.sigma_C1, "N m s/rad"),
            "Kf1": (self.Kf1, self.sigma_Kf1, "N m"),
        }
        for i, r in enumerate(self.runs):
            out[f"run{i + 1}.C1"] = (r.C1, r.sigma_C1, "N m s/rad")
            out[f"run{i + 1}.Kf1"] = (r.Kf1, r.sigma_Kf1, "N m")
            out[f"run{i + 1}.precision_C1"] = (r.precision_C1, 0.0, "%")
            out[f"run{i + 1}.precision_Kf1"] = (r.precision_Kf1, 0.0, "%")
        return out


def identify_ekf(
    runs: Sequence[FurutaRun],
    p: FurutaParams,
    settings: EkfSettings = EkfSettings(),
    *,
    progress: Progress | None = None,
) -> EkfIdentification:
    """Sec. 3.2.4 on several free swings: the EKF on each, then their mean.

    The combined 1-sigma is the larger of the runs' spread and their own 1-sigma
    (sec. 3.2's second convergence criterion: the same values from every start).
    """
    if not runs:
        raise IdentificationError("the EKF needs at least one free-swing record")
    results = []
    for i, run in enumerate(runs):
        if progress:
            progress(f"free swing {i + 1}/{len(runs)}")
        results.append(ekf_estimate(run, p, settings, progress=progress))
    c = np.array([r.C1 for r in results])
    kf = np.array([r.Kf1 for r in results])
    own_c = float(np.sqrt(np.mean([r.sigma_C1**2 for r in results])))
    own_k = float(np.sqrt(np.mean([r.sigma_Kf1**2 for r in results])))
    spread_c = float(c.std(ddof=1)) if c.size > 1 else 0.0
    spread_k = float(kf.std(ddof=1)) if kf.size > 1 else 0.0
    notes = []
    if np.any(c < 0) or np.any(kf < 0):
        notes.append("a negative friction estimate: the filter has not converged")
    return EkfIdentification(
        results,
        float(c.mean()),
        float(kf.mean()),
        max(spread_c, own_c),
        max(spread_k, own_k),
        settings,
        notes,
    )


def ekf_figures(
    result: EkfIdentification, p: FurutaParams, truth: FurutaParams | None = None
) -> list[tuple[str, Figure]]:
    """Fig. 3.8-3.10: the tracks of ``beta, beta', C1, Kf1``, and the validation.

    Returns ``(caption, figure)`` pairs.
    """
    from pendulab.identify.report import new_figure

    figs: list[tuple[str, Figure]] = []
    for i, r in enumerate(result.runs):
        fig, axes = new_figure(2, 2, width=9.0, height=3.0)
        titles = ("beta [rad]", "beta dot [rad/s]", "C1 [N m s/rad]", "Kf1 [N m]")
        for j, ax in enumerate(axes.ravel()):
            if j < 2:
                ax.plot(r.t, r.measured[:, j], color="0.6", lw=0.8, label="filtered measurement")
            ax.plot(r.t, r.track[:, j], "b-", lw=1.0, label="EKF")
            if j == 2:
                ax.axhline(r.C1, color="r", ls="--", label=f"tail mean {r.C1:.3g}")
                if truth is not None:
                    ax.axhline(truth.C1, color="k", ls=":", label=f"truth {truth.C1:.3g}")
                ax.set_ylim(0, max(5 * abs(r.C1), 1e-6))
            if j == 3:
                ax.axhline(r.Kf1, color="r", ls="--", label=f"tail mean {r.Kf1:.3g}")
                if truth is not None:
                    ax.axhline(truth.Kf1, color="k", ls=":", label=f"truth {truth.Kf1:.3g}")
                ax.set_ylim(0, max(2 * abs(r.Kf1), 1e-6))
            ax.set_title(titles[j])
            ax.set_xlabel("time [s]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"EKF on free swing {i + 1} from {r.measured[0, 0]:.2f} rad (Fig. 3.8)")
        figs.append(
            (
                f"Free swing {i + 1}: filtered measurements and the EKF's tracks of the "
                "state and of C1, Kf1 (Fig. 3.8)",
                fig,
            )
        )

    fig, axes = new_figure(len(result.runs), 1, width=9.0, height=3.0)
    axes = np.asarray(axes).reshape(len(result.runs), 1)
    fitted = replace(p, C1=result.C1, Kf1=result.Kf1)
    for ax, r in zip(axes[:, 0], result.runs, strict=True):
        dt = float(r.t[1] - r.t[0])
        sim = simulate_free_swing(fitted, float(r.measured[0, 0]), r.t.size, dt)
        ax.plot(r.t, r.measured[:, 0], "k-", lw=1.0, label="measured (filtered)")
        ax.plot(r.t, sim, "r--", lw=0.9, label="eq. 3.14 with the estimates")
        ax.set_ylabel("beta [rad]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Validation: simulated against measured (Fig. 3.9-3.10)")
    figs.append(("Eq. 3.14 with the estimates against each record (Fig. 3.9-3.10)", fig))
    return figs


# ------------------------------------------------------------------ NLS (3.3)

PULSE_PARAMETERS = ("J0", "C0", "Kf0", "Ku")
PULSE_UNITS = {"J0": "kg m^2", "C0": "N m s/rad", "Kf0": "N m", "Ku": "V/count"}


@dataclass(frozen=True)
class PulseProtocol:
    """Pulse experiments of sec. 3.3.1: a held command, then the free response.

    Amplitudes are STM32 counts, the unit of the model's input. The seed's ``u(0) = 40``
    is on the Arduino's 0-255 scale: the defaults are its 40, -50, 60 and -30 steps
    at the same duty cycle, 7200/255 counts a step (:func:`counts_from_8bit_steps`).

    Parameters
    ----------
    amplitudes : sequence of float
        One experiment per amplitude (STM32 counts, signed).
    pulse : float
        Length of the pulse [s].
    duration : float
        Length of each record [s].
    dt : float
        Sample period [s] (5 ms, sec. 3.2.2).
    """

    amplitudes: Sequence[float] = tuple(map(counts_from_8bit_steps, (40, -50, 60, -30)))
    pulse: float = 0.25
    duration: float = 2.5
    dt: float = 5e-3

    def commands(self, amplitude: float) -> np.ndarray:
        """The command column of one experiment [STM32 counts]."""
        n = round(self.duration / self.dt) + 1
        u = np.zeros(n)
        u[1 : 1 + round(self.pulse / self.dt)] = amplitude
        return u


#: Sec. 3.3.1's validation pulses ``u(0) = 40`` and ``30`` 8-bit steps (Fig. 3.11-3.12).
VALIDATION_PROTOCOL = PulseProtocol(amplitudes=tuple(map(counts_from_8bit_steps, (40, 30))))


def emulate_pulses(
    truth: FurutaParams, protocol: PulseProtocol = PulseProtocol(), *, seed: int = 21
) -> list[FurutaRun]:
    """The protocol's experiments on the emulated rig, each from rest hanging."""
    runs = []
    for i, amplitude in enumerate(protocol.amplitudes):
        emu = FurutaEmulator(
            truth, control_period=protocol.dt, potentiometer=Potentiometer(seed=seed + i)
        )
        runs.append(_record(emu, protocol.commands(amplitude)))
    return runs


def simulate_pulse(
    p: FurutaParams,
    run: FurutaRun,
    *,
    beta0: float | None = None,
    max_substep: float = 2.5e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Arm and pendulum angles of eq. 2.17 for a record's commands, from its first sample.

    The state starts at rest at the record's first angles; the commands are held as
    the emulator and the rig hold them.
    """
    dt = sample_period(run.t)
    c = furuta.coefficients(p)
    nsub = max(1, math.ceil(dt / max_substep - 1e-9))
    x = np.array([run.alpha[0], run.beta[0] if beta0 is None else beta0, 0.0, 0.0])
    out = np.empty((2, run.t.size))
    _simulate_record(x, np.asarray(run.u, dtype=float), c, dt, nsub, out)
    return out[0], out[1]


@numba.njit(cache=True)
def _simulate_record(
    x: np.ndarray, u: np.ndarray, c: np.ndarray, dt: float, nsub: int, out: np.ndarray
) -> None:
    """Angles at every sample of a record, the emulator's RK4 step per period."""
    out[0, 0], out[1, 0] = x[0], x[1]
    for k in range(1, u.size):
        step_furuta(x, u[k], c, dt, nsub)
        out[0, k], out[1, k] = x[0], x[1]


@dataclass(frozen=True)
class PulseIdentification:
    """Sec. 3.3's result with the fit's covariance and the validation."""

    params: FurutaParams
    values: dict[str, float]
    sigma: dict[str, float]
    correlation: np.ndarray
    initial: dict[str, float]
    runs: list[FurutaRun]
    fitted: list[tuple[np.ndarray, np.ndarray]]
    validation_runs: list[FurutaRun]
    validation: list[tuple[np.ndarray, np.ndarray]]
    cost: float
    evaluations: int
    notes: list[str] = field(default_factory=list)

    def estimates(self) -> dict[str, tuple[float, float, str]]:
        """Name -> (value, 1-sigma, unit)."""
        return {n: (self.values[n], self.sigma[n], PULSE_UNITS[n]) for n in PULSE_PARAMETERS}


def identify_pulses(
    runs: Sequence[FurutaRun],
    p: FurutaParams,
    *,
    initial: dict[str, float] | None = None,
    validation_runs: Sequence[FurutaRun] = (),
    max_substep: float = 1e-3,
    progress: Progress | None = None,
) -> PulseIdentification:
    """Nonlinear least squares of sec. 3.3 for ``J0, C0, Kf0, Ku`` (eq. 3.27).

    The residuals are the arm and pendulum angles of every record against the model's,
    each channel of each record divided by its spread so that the two angles weigh
    alike (they differ by an order of magnitude). Trust-region-reflective, as the seed
    (``scipy.optimize.least_squares(method="trf")``), in log parameters so they stay
    positive; 1-sigma from ``s^2 (J^T J)^-1``.

    Parameters
    ----------
    runs : sequence of FurutaRun
        Pulse responses from rest.
    p : FurutaParams
        The known parameters (all but the four fitted).
    initial : dict, optional
        First guesses by name; the seed notes the result depends on them. Default:
        half the set's ``J0``, ``C0`` and ``Kf0`` and 1.5 times its ``Ku``.
    validation_runs : sequence of FurutaRun
        Records not fitted, simulated with the estimates (Fig. 3.11-3.12).
    max_substep : float
        Longest RK4 step of the model [s]: at 1 ms the angles differ from the
        emulator's 0.25 ms steps by under 1e-6 rad, a thousandth of an arm count.
    progress : callable, optional
        Told the cost as the iteration proceeds.
    """
    if not runs:
        raise IdentificationError("the pulse fit needs at least one record")
    for r in runs:
        if not np.any(r.u):
            raise IdentificationError("a pulse record has no non-zero command in column 'u'")
    guess = {
        "J0": 0.5 * p.J0,
        "C0": 0.5 * max(p.C0, 1e-5),
        "Kf0": 0.5 * max(p.Kf0, 1e-4),
        "Ku": 1.5 * p.Ku,
    }
    if initial:
        unknown = set(initial) - set(PULSE_PARAMETERS)
        if unknown:
            raise IdentificationError(
                f"unknown initial value(s) {sorted(unknown)}; fitted: {PULSE_PARAMETERS}"
            )
        guess.update(initial)
    for name, v in guess.items():
        if not v > 0:
            raise IdentificationError(f"initial {name} must be positive, got {v}")
    # Blind-zone readings of the potentiometer carry no information: cleaned and
    # given no weight.
    cleaned = [find_jumps(r.beta) for r in runs]
    runs = [replace(r, beta=b) for r, (b, _) in zip(runs, cleaned, strict=True)]
    beta_weight = [np.where(bad, 0.0, 1.0) for _, bad in cleaned]
    rejected = sum(int(bad.sum()) for _, bad in cleaned)
    spreads = [(1 / max(np.std(r.alpha), 1e-6), 1 / max(np.std(r.beta), 1e-6)) for r in runs]
    weights = spreads
    calls = [0]
    n_global = len(PULSE_PARAMETERS)

    def with_values(x: np.ndarray) -> FurutaParams:
        return replace(
            p, **{n: float(math.exp(v)) for n, v in zip(PULSE_PARAMETERS, x, strict=True)}
        )

    # Per record two nuisance parameters: an offset of the arm reading (a counter
    # floors, so it reads half a count low on average) and of the pendulum's initial
    # angle (the potentiometer's noise is on the first reading too).
    def run_residual(q: FurutaParams, i: int, x: np.ndarray) -> np.ndarray:
        r = runs[i]
        d_alpha, d_beta = x[n_global + 2 * i], x[n_global + 2 * i + 1]
        a, b = simulate_pulse(q, r, beta0=float(r.beta[0] + d_beta), max_substep=max_substep)
        wa, wb = weights[i]
        return np.concatenate([wa * (a + d_alpha - r.alpha), wb * beta_weight[i] * (b - r.beta)])

    def resid(x: np.ndarray) -> np.ndarray:
        q = with_values(x[:n_global])
        out = np.concatenate([run_residual(q, i, x) for i in range(len(runs))])
        calls[0] += 1
        if progress and calls[0] % 10 == 0:
            progress(f"least squares: {calls[0]} evaluations, cost {0.5 * float(out @ out):.4g}")
        return out

    sizes = [2 * r.t.size for r in runs]
    offsets = np.concatenate([[0], np.cumsum(sizes)])

    def jacobian(x: np.ndarray) -> np.ndarray:
        # Forward differences for the shared parameters; each record's nuisance
        # parameters only touch that record's rows.
        q = with_values(x[:n_global])
        base = [run_residual(q, i, x) for i in range(len(runs))]
        J = np.zeros((int(offsets[-1]), x.size))
        for j in range(n_global):
            xj = x.copy()
            xj[j] += 1e-6
            qj = with_values(xj[:n_global])
            for i in range(len(runs)):
                J[offsets[i] : offsets[i + 1], j] = (run_residual(qj, i, xj) - base[i]) / 1e-6
        for i, r in enumerate(runs):
            rows = slice(offsets[i], offsets[i + 1])
            J[offsets[i] : offsets[i] + r.t.size, n_global + 2 * i] = weights[i][0]
            xb = x.copy()
            xb[n_global + 2 * i + 1] += 1e-6
            J[rows, n_global + 2 * i + 1] = (run_residual(q, i, xb) - base[i]) / 1e-6
        return J

    x0 = np.concatenate([np.log([guess[n] for n in PULSE_PARAMETERS]), np.zeros(2 * len(runs))])
    # Two stages. The pendulum's oscillation makes the full cost many-valleyed (a
    # simulated swing half a period off is a local minimum); the arm's angle alone
    # is a smooth function of the four parameters. So: the arm first, with the
    # pendulum's residuals weighted down, then both from there.
    weights = [(wa, 1e-3 * wb) for wa, wb in spreads]
    first = least_squares(resid, x0, jac=jacobian, method="trf", x_scale=1.0, tr_solver="lsmr")
    weights = spreads
    sol = least_squares(resid, first.x, jac=jacobian, method="trf", x_scale=1.0, tr_solver="lsmr")
    cov_all = least_squares_covariance(sol)
    cov = cov_all[:n_global, :n_global]
    values = {
        n: float(math.exp(v)) for n, v in zip(PULSE_PARAMETERS, sol.x[:n_global], strict=True)
    }
    # Log parameters: sigma(v) = v sigma(log v).
    s_log = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sigma = {n: values[n] * float(s) for n, s in zip(PULSE_PARAMETERS, s_log, strict=True)}
    d = np.where(s_log > 0, s_log, 1.0)
    corr = cov / np.outer(d, d)
    fitted_p = with_values(sol.x[:n_global])
    notes = []
    if rejected:
        notes.append(f"{rejected} potentiometer readings off the path (blind zone) left out")
    if not sol.success:
        notes.append(f"least squares stopped: {sol.message}")
    big = [
        (PULSE_PARAMETERS[i], PULSE_PARAMETERS[j], corr[i, j])
        for i in range(4)
        for j in range(i + 1, 4)
        if abs(corr[i, j]) > 0.95
    ]
    for a, b, c in big:
        notes.append(
            f"{a} and {b} are strongly correlated ({c:+.3f}): the data separate them poorly"
        )
    return PulseIdentification(
        params=fitted_p,
        values=values,
        sigma=sigma,
        correlation=corr,
        initial=guess,
        runs=list(runs),
        fitted=[simulate_pulse(fitted_p, r) for r in runs],
        validation_runs=list(validation_runs),
        validation=[simulate_pulse(fitted_p, r) for r in validation_runs],
        cost=float(sol.cost),
        evaluations=calls[0],
        notes=notes,
    )


def pulse_figures(result: PulseIdentification) -> list[tuple[str, Figure]]:
    """The fitted pulse responses and the validation runs (Fig. 3.11-3.12).

    Returns ``(caption, figure)`` pairs.
    """
    from pendulab.identify.report import new_figure

    figs: list[tuple[str, Figure]] = []
    for caption, title, runs, sims in (
        (
            "Pulse responses used in the fit: arm and pendulum angles, record against model",
            "Pulse responses used in the fit (sec. 3.3.1)",
            result.runs,
            result.fitted,
        ),
        (
            "Validation records, not fitted, against the model with the estimates (Fig. 3.11-3.12)",
            "Validation (Fig. 3.11-3.12)",
            result.validation_runs,
            result.validation,
        ),
    ):
        if not runs:
            continue
        fig, axes = new_figure(len(runs), 2, width=9.0, height=2.6)
        axes = np.asarray(axes).reshape(len(runs), 2)
        for i, (r, (a, b)) in enumerate(zip(runs, sims, strict=True)):
            amp = float(r.u[np.argmax(np.abs(r.u))])
            steps = amp * furuta.ARDUINO_PWM_TOP / furuta.PWM_ARR
            ax = axes[i, 0]
            ax.plot(r.t, r.alpha, "k-", lw=1.2, label="measured")
            ax.plot(r.t, a, "r--", lw=0.9, label="model")
            ax.set_ylabel("arm alpha [rad]")
            ax.set_title(f"u(0) = {amp:.0f} counts ({steps:.0f} 8-bit steps)", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            ax = axes[i, 1]
            ax.plot(r.t, r.beta, "k-", lw=1.2)
            ax.plot(r.t, b, "r--", lw=0.9)
            ax.set_ylabel("pendulum beta [rad]")
            ax.grid(True, alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        fig.suptitle(title)
        figs.append((caption, fig))
    return figs
