"""Motor-driver identification of the H-bridge rig: seed 000 sec. 4.4.

The procedure of the thesis, on recorded arrays (time, applied voltage, motor shaft
angle from the encoder) of one unloaded motor-driver pair:

1. **DC curve** (eq. 4.42): the steady speed of every constant-voltage plateau gives
   the voltage-speed line ``V = k_e Omega``; its slope is ``k_e``.
2. **Step responses**: the reversal steps between plateaus are fitted with the
   second-order prototype's position (eq. 4.48) and speed (eq. 4.46) responses, one fit
   per step, aggregated as mean and spread (Table 4.4.2).
3. **Frequency response**: harmonic segments ``v = 7.32 sin(omega_f t)`` (eq. 4.49,
   0.1-600 rad/s); each segment's speed is band-pass filtered at its own frequency (the
   thesis's "notch filter", which keeps the forcing frequency) and fitted with eq.
   4.50, as is the voltage; their ratio is one point of the transfer function.
4. **Prototype fit**: eq. 4.40 fitted to the frequency response (Table 4.4.2), and the
   target prototype chosen from the three methods (Table 4.4.3).
5. **Motor parameters**: a least-squares fit of ``R, L, beta, k_t`` of eq. 4.39/4.41
   (``J`` nominal, ``k_e`` held to the DC slope of step 1) to the target prototype
   (Table 4.4.4).

What the data can and cannot determine (see docs/identification.md): eq. 4.39 is
unchanged when ``R, L, k_t`` are all multiplied by one factor (the current is never
measured), and the DC curve measures ``k_e + R beta / k_t``, not ``k_e``, so ``beta``
trades against ``k_e``. The thesis calls the fit underdetermined; here it is closed by
an explicit anchor (one of ``R, L, k_t`` given with its uncertainty, e.g. a measured
resistance) and a prior on ``beta`` (Table 4.4.1's nominal by default). The reported
1-sigma of ``beta`` then shows that the data add nothing to the prior.

Units: angles in rad, speeds in rad/s, voltages in V. A run's row ``k`` holds the
voltage applied over the sample period that ends at ``t[k]`` and the angle read at
``t[k]``, as in the run CSVs (docs/formats.md).

The error, the progress callback and the least-squares helpers every identification
procedure shares are in :mod:`pendulab.identify.fitting`.

This module holds the procedure, the motor model (:class:`MotorParams`,
:func:`motor_response`, the prototype) and the record it reads (:class:`MotorRun`). The
emulated experiment (the protocol of plateaus, steps and sine inputs, the simulated
motor, :func:`~pendulab.identify.motor_experiment.emulate_motor_experiment`) is in
:mod:`pendulab.identify.motor_experiment`; the figures
(:func:`~pendulab.identify.motor_figures.motor_figures`) are in
:mod:`pendulab.identify.motor_figures`. Their old names here still work for one release,
with a ``DeprecationWarning``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pendulab._compat import moved_names
from pendulab.identify.fitting import (
    IdentificationError,
    Progress,
    least_squares_covariance,
    linear_fit,
    resolution,
    sample_period,
)
from pendulab.plant.hbridge import HBridgeParams
from scipy.optimize import OptimizeResult, least_squares

#: Harmonic input amplitude of eq. 4.49 [V].
HARMONIC_AMPLITUDE = 7.32


# --------------------------------------------------------------------------- helpers


def sine_fit(
    t: np.ndarray, y: np.ndarray, omega: float
) -> tuple[float, float, float, float, float]:
    """Fit ``y = A sin(omega t + phi) + c`` at a known frequency (eq. 4.50).

    Linear least squares in ``a sin + b cos + c``.

    Returns
    -------
    A, phi, c : float
        Amplitude (>= 0), phase [rad] and offset.
    sigma_A, sigma_phi : float
        1-sigma of amplitude and phase from the residual variance.
    """
    X = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    coef = linear_fit(X, y)
    a, b, c = coef
    resid = y - X @ coef
    dof = max(t.size - 3, 1)
    cov = np.linalg.pinv(X.T @ X) * float(resid @ resid) / dof
    A = math.hypot(a, b)
    phi = math.atan2(b, a)
    if A > 0:
        ga = np.array([a / A, b / A, 0.0])
        gp = np.array([-b / A**2, a / A**2, 0.0])
        sA = math.sqrt(max(float(ga @ cov @ ga), 0.0))
        sp = math.sqrt(max(float(gp @ cov @ gp), 0.0))
    else:
        sA = sp = math.inf
    return A, phi, float(c), sA, sp


def narrowband(y: np.ndarray, cycles: int, width: float = 1.3) -> np.ndarray:
    """Keep only the band around the forcing frequency of a whole-cycle segment.

    The thesis filters each harmonic segment "with a notch filter at that segment's
    frequency" so that only the forcing frequency remains; that is a narrow band-pass.
    Done here in the frequency domain on a segment of exactly ``cycles`` periods, where
    the forcing frequency is DFT bin ``cycles``: zero phase by construction, and
    well-conditioned at any frequency (an IIR design at 0.1 rad/s and 1 kHz is not).

    Parameters
    ----------
    y : numpy.ndarray
        The segment.
    cycles : int
        Whole periods of the forcing frequency in the segment.
    width : float
        Keep bins from ``cycles / width`` to ``cycles * width`` (at least one each side).

    Returns
    -------
    numpy.ndarray
        The filtered segment, same length.
    """
    spectrum = np.fft.rfft(y)
    bins = np.arange(spectrum.size)
    lo = min(math.floor(cycles / width), cycles - 1)
    hi = max(math.ceil(cycles * width), cycles + 1)
    spectrum[(bins < lo) | (bins > hi)] = 0.0
    return np.fft.irfft(spectrum, n=y.size)


# ------------------------------------------------------------------ model (eq. 4.39-4.48)


@dataclass(frozen=True)
class MotorParams:
    """One motor-driver pair of eq. 4.12 / 4.39 (Table 4.4.1 symbols).

    Attributes
    ----------
    J : float
        Rotor inertia [kg m^2].
    R : float
        Line-to-line resistance [ohm].
    L : float
        Terminal inductance [H].
    beta : float
        Friction coefficient [N m s].
    k_e : float
        Electric constant [V s/rad].
    k_t : float
        Torque constant [N m/A].
    """

    J: float
    R: float
    L: float
    beta: float
    k_e: float
    k_t: float

    @classmethod
    def from_hbridge(cls, p: HBridgeParams, motor: int) -> MotorParams:
        """Motor 1 or 2 of an H-bridge parameter set (Table 4.6.1)."""
        if motor not in (1, 2):
            raise ValueError(f"motor must be 1 or 2, got {motor!r}")
        s = str(motor)
        return cls(
            J=getattr(p, "J_" + s),
            R=getattr(p, "R_" + s),
            L=getattr(p, "L_" + s),
            beta=getattr(p, "beta_" + s),
            k_e=getattr(p, "k_e" + s),
            k_t=getattr(p, "k_t" + s),
        )


#: Table 4.4.1: the BN34-25EU-02LH datasheet values, before any driver.
TABLE_4_4_1 = MotorParams(J=5.1e-5, R=0.253, L=6.2e-4, beta=9e-6, k_e=0.06, k_t=0.06)

#: Table 4.4.3: the thesis's target prototypes (gain, damping ratio, natural frequency).
TABLE_4_4_3 = {1: (8.872, 0.155, 179.49), 2: (8.720, 0.205, 1391.0)}

#: Table 4.4.4: the thesis's least-squares motor parameters.
TABLE_4_4_4 = {
    1: MotorParams(J=5.1e-5, R=0.0929, L=1.66e-3, beta=3.23e-6, k_e=0.4517, k_t=6.06e-3),
    2: MotorParams(J=5.1e-5, R=0.1846, L=3.63e-4, beta=1.059e-5, k_e=0.4667, k_t=0.0768),
}


@dataclass(frozen=True)
class Prototype:
    """The second-order prototype of eq. 4.40 with 1-sigma uncertainties.

    ``G(s) = k omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)``.
    """

    k: float
    zeta: float
    omega_n: float
    sigma_k: float = 0.0
    sigma_zeta: float = 0.0
    sigma_omega_n: float = 0.0

    def response(self, omega: np.ndarray) -> np.ndarray:
        """``G(j omega)`` of eq. 4.40."""
        s = 1j * np.asarray(omega, dtype=float)
        wn = self.omega_n
        return self.k * wn**2 / (s**2 + 2 * self.zeta * wn * s + wn**2)

    def as_tuple(self) -> tuple[float, float, float]:
        """``(k, zeta, omega_n)``."""
        return self.k, self.zeta, self.omega_n


def prototype_of(m: MotorParams) -> Prototype:
    """Gain, damping and natural frequency of a motor's eq. 4.39, by eq. 4.41.

    ``k = k_t / (k_e k_t + R beta)``, ``omega_n^2 = (k_e k_t + R beta) / (L J)``,
    ``2 zeta omega_n = (R J + L beta) / (L J)``.
    """
    a0 = m.k_e * m.k_t + m.R * m.beta
    wn = math.sqrt(a0 / (m.L * m.J))
    return Prototype(m.k_t / a0, (m.R * m.J + m.L * m.beta) / (2 * m.L * m.J * wn), wn)


def motor_response(m: MotorParams, omega: np.ndarray) -> np.ndarray:
    """Speed per voltage ``Omega / V`` at ``s = j omega``, eq. 4.39."""
    s = 1j * np.asarray(omega, dtype=float)
    return m.k_t / (
        m.L * m.J * s**2 + (m.R * m.J + m.L * m.beta) * s + m.k_e * m.k_t + m.R * m.beta
    )


def speed_step_shape(tau: np.ndarray, zeta: float, omega_n: float) -> np.ndarray:
    """Unit-gain speed step response of the prototype, eq. 4.46 with ``k = 1``."""
    tau = np.asarray(tau, dtype=float)
    rt = math.sqrt(1.0 - zeta * zeta)
    wd = omega_n * rt
    decay = np.exp(-zeta * omega_n * tau)
    out = 1.0 - decay * (np.cos(wd * tau) + zeta / rt * np.sin(wd * tau))
    return np.where(tau > 0, out, 0.0)


def position_step_shape(tau: np.ndarray, zeta: float, omega_n: float) -> np.ndarray:
    """Unit-gain position step response of the prototype, eq. 4.48 with ``k = 1``."""
    tau = np.asarray(tau, dtype=float)
    rt = math.sqrt(1.0 - zeta * zeta)
    wd = omega_n * rt
    c = 2.0 * zeta / omega_n
    decay = np.exp(-zeta * omega_n * tau)
    out = (
        tau
        - c
        + c
        * decay
        * (np.cos(wd * tau) - (1 - 2 * zeta * zeta) / (2 * zeta * rt) * np.sin(wd * tau))
    )
    return np.where(tau > 0, out, 0.0)


def zoh_correction(omega: np.ndarray, dt: float) -> np.ndarray:
    """Fundamental of a held input relative to its samples, ``sinc(w dt/2) e^(j w dt/2)``.

    A row's voltage is held over the period ending at its time stamp, so the motor
    sees, at the forcing frequency, the sampled sine scaled by ``sinc`` and half a
    period earlier than the time stamps say. Dividing a measured ratio by this factor
    gives the continuous transfer function.
    """
    x = np.asarray(omega, dtype=float) * dt / 2
    return np.sinc(x / np.pi) * np.exp(1j * x)


# ------------------------------------------------------------------ recorded run


@dataclass(frozen=True)
class MotorRun:
    """One motor's record: time [s], applied voltage [V], shaft angle [rad]."""

    t: np.ndarray
    v: np.ndarray
    theta: np.ndarray


# ------------------------------------------------------------------ segmentation


@dataclass(frozen=True)
class Plateau:
    """Samples ``start..stop-1`` at one constant voltage."""

    start: int
    stop: int
    level: float


@dataclass(frozen=True)
class HarmonicSegment:
    """Samples ``start..stop-1`` of a harmonic input at ``omega`` [rad/s]."""

    start: int
    stop: int
    omega: float


def segment_run(
    t: np.ndarray, v: np.ndarray, *, min_plateau: float = 0.2, tol: float = 1e-6
) -> tuple[list[Plateau], list[HarmonicSegment]]:
    """Split a run into constant-voltage plateaus and harmonic segments.

    A plateau is a run of at least ``min_plateau`` seconds whose voltage does not
    change by more than ``tol`` V from sample to sample (the applied command, as the
    run CSVs hold it). Between plateaus, a stretch with at least four zero crossings is
    a harmonic segment; its frequency comes from the crossings and is refined by a
    sine fit (eq. 4.50 with the frequency free).
    """
    dt = sample_period(t)
    same = np.concatenate([[False], np.abs(np.diff(v)) <= tol])
    plateaus: list[Plateau] = []
    n = v.size
    k = 0
    min_len = max(2, round(min_plateau / dt))
    while k < n:
        j = k + 1
        while j < n and same[j]:
            j += 1
        if j - k >= min_len:
            plateaus.append(Plateau(k, j, float(np.mean(v[k:j]))))
        k = j
    harmonics: list[HarmonicSegment] = []
    bounds = [0, *[b for p in plateaus for b in (p.start, p.stop)], n]
    for a, b in zip(bounds[::2], bounds[1::2], strict=True):
        if b - a < 8:
            continue
        seg = v[a:b] - np.mean(v[a:b])
        crossings = np.flatnonzero(np.signbit(seg[1:]) != np.signbit(seg[:-1]))
        if crossings.size < 4:
            continue
        half = (crossings[-1] - crossings[0]) * dt / (crossings.size - 1)
        omega = _refine_frequency(t[a:b], v[a:b], math.pi / half)
        harmonics.append(HarmonicSegment(a, b, omega))
    return plateaus, harmonics


def _refine_frequency(t: np.ndarray, v: np.ndarray, omega0: float) -> float:
    tt = t - t[0]

    def resid(x: np.ndarray) -> np.ndarray:
        X = np.column_stack([np.sin(x[0] * tt), np.cos(x[0] * tt), np.ones_like(tt)])
        return v - X @ linear_fit(X, v)

    sol = least_squares(
        resid,
        [omega0],
        x_scale=[omega0],
        bounds=([0.5 * omega0], [2 * omega0]),
        tr_solver="lsmr",
    )
    return float(sol.x[0])


# ------------------------------------------------------------------ step 1: DC curve


@dataclass(frozen=True)
class DcCurve:
    """The voltage-speed line of eq. 4.42 and the points it was fitted to."""

    voltage: np.ndarray
    speed: np.ndarray
    speed_sigma: np.ndarray
    k_e: float
    sigma_k_e: float


def dc_curve(run: MotorRun, plateaus: Sequence[Plateau], *, settle: float = 0.15) -> DcCurve:
    """Steady speed of each plateau and the slope ``k_e`` of ``V = k_e Omega`` (eq. 4.42).

    The speed is the slope of a straight line through the angle over the plateau's
    second half (after ``settle`` at least): the encoder's angle is exact to a count,
    the speed estimate filtered (sec. 4.4), so the angle is the better witness.
    ``k_e`` is the least-squares slope through the origin of voltage against speed.
    """
    dt = sample_period(run.t)
    volts, speeds, sigmas = [], [], []
    for p in plateaus:
        first = max(p.start + round(settle / dt), (p.start + p.stop) // 2)
        if p.stop - first < 10:
            continue
        tt, th = run.t[first : p.stop], run.theta[first : p.stop]
        X = np.column_stack([tt - tt.mean(), np.ones_like(tt)])
        coef = linear_fit(X, th)
        resid = th - X @ coef
        var = float(resid @ resid) / max(tt.size - 2, 1)
        # Quantisation floor: a count is never resolved better than 1/sqrt(12) of it.
        count = resolution(run.theta[p.start : p.stop])
        var = max(var, count**2 / 12.0)
        volts.append(p.level)
        speeds.append(coef[0])
        sigmas.append(math.sqrt(var / float(X[:, 0] @ X[:, 0])))
    V, W, S = np.array(volts), np.array(speeds), np.array(sigmas)
    moving = np.abs(V) > 0
    if np.count_nonzero(moving) < 2:
        raise IdentificationError(
            "the DC curve needs at least two constant non-zero voltage plateaus "
            f"(found {np.count_nonzero(moving)})"
        )
    Vm, Wm = V[moving], W[moving]
    k_e = float(Vm @ Wm / (Wm @ Wm))
    resid = Vm - k_e * Wm
    dof = max(Vm.size - 1, 1)
    sigma = math.sqrt(float(resid @ resid) / dof / float(Wm @ Wm))
    return DcCurve(V, W, S, k_e, sigma)


# ------------------------------------------------------------------ step 2: steps


@dataclass(frozen=True)
class StepFit:
    """One step fitted with eq. 4.46 (speed) or 4.48 (position)."""

    kind: str
    t0: float
    delta_v: float
    prototype: Prototype
    tau: np.ndarray
    data: np.ndarray
    model: np.ndarray


def _speed_from_angle(t: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Central difference of the angle: zero phase, gain ``sin(w dt)/(w dt)``."""
    return np.gradient(theta, t)


def _fit_step(
    kind: str, tau: np.ndarray, y: np.ndarray, delta_v: float
) -> tuple[Prototype, np.ndarray]:
    shape = speed_step_shape if kind == "speed" else position_step_shape

    def design(zeta: float, wn: float) -> np.ndarray:
        cols = [np.ones_like(tau), shape(tau, zeta, wn)]
        if kind == "position":
            cols.insert(1, tau)
        return np.column_stack(cols)

    # Variable projection on a grid for a start, then all parameters together.
    best = (math.inf, 0.3, 100.0)
    for zeta in (0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 0.9):
        for wn in np.geomspace(10.0, 1e4, 61):
            X = design(zeta, wn)
            coef = linear_fit(X, y)
            r = y - X @ coef
            cost = float(r @ r)
            if cost < best[0]:
                best = (cost, zeta, float(wn))
    _, zeta0, wn0 = best
    coef0 = linear_fit(design(zeta0, wn0), y)
    x0 = np.concatenate([[zeta0, wn0], coef0])

    def resid(x: np.ndarray) -> np.ndarray:
        return design(x[0], x[1]) @ x[2:] - y

    lo = np.full(x0.size, -np.inf)
    hi = np.full(x0.size, np.inf)
    lo[:2], hi[:2] = (0.005, 1.0), (0.995, 1e5)
    scale = np.maximum(np.abs(x0), 1e-3)
    sol = least_squares(resid, x0, bounds=(lo, hi), x_scale=scale, tr_solver="lsmr")
    cov = least_squares_covariance(sol)
    gain = sol.x[-1] / delta_v
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    proto = Prototype(
        k=float(gain),
        zeta=float(sol.x[0]),
        omega_n=float(sol.x[1]),
        sigma_k=float(sig[-1] / abs(delta_v)),
        sigma_zeta=float(sig[0]),
        sigma_omega_n=float(sig[1]),
    )
    return proto, design(sol.x[0], sol.x[1]) @ sol.x[2:]


def step_fits(
    run: MotorRun,
    plateaus: Sequence[Plateau],
    *,
    window: float = 0.3,
    min_fraction: float = 0.75,
) -> list[StepFit]:
    """Fit every large voltage step with eq. 4.48 (position) and eq. 4.46 (speed).

    A step is a jump between two adjacent plateaus of at least ``min_fraction`` of the
    largest such jump (the thesis's top-speed reversals). The fit window is the first
    ``window`` seconds of the new plateau; time runs from the step, which happens at
    the start of the period the new voltage is held over. The gain of a step fit is
    its amplitude per volt of step: eq. 4.45's ambiguity is gone once the step size is
    known, though the thesis takes its gain from the frequency response only.
    """
    dt = sample_period(run.t)
    jumps = [(a, b) for a, b in itertools.pairwise(plateaus) if b.start == a.stop]
    if not jumps:
        return []
    largest = max(abs(b.level - a.level) for a, b in jumps)
    speed = _speed_from_angle(run.t, run.theta)
    fits: list[StepFit] = []
    for a, b in jumps:
        dv = b.level - a.level
        if abs(dv) < min_fraction * largest or largest == 0:
            continue
        stop = min(b.stop, b.start + round(window / dt))
        t_step = run.t[b.start] - dt
        # Include the last sample before the step so the start is anchored.
        idx = slice(b.start - 1, stop)
        tau = run.t[idx] - t_step
        for kind, y in (("position", run.theta[idx]), ("speed", speed[idx])):
            proto, model = _fit_step(kind, tau, y, dv)
            fits.append(StepFit(kind, float(t_step), float(dv), proto, tau, y, model))
    return fits


def aggregate(prototypes: Sequence[Prototype]) -> Prototype:
    """Mean of several fits (Table 4.4.2 aggregates the three steps).

    The 1-sigma is that of one fit, as the table's standard deviation: the spread of
    the fits (sample standard deviation), or their own fit uncertainty where that is
    larger (identical runs of an emulation spread by less than their noise allows).
    """
    if not prototypes:
        raise IdentificationError("no fits to aggregate")
    values = np.array([p.as_tuple() for p in prototypes], dtype=float)
    fit_sigma = np.array(
        [(p.sigma_k, p.sigma_zeta, p.sigma_omega_n) for p in prototypes], dtype=float
    )
    mean = values.mean(axis=0)
    own = np.sqrt(np.mean(fit_sigma**2, axis=0))
    spread = values.std(axis=0, ddof=1) if len(prototypes) > 1 else np.zeros(3)
    sigma = np.maximum(spread, own)
    return Prototype(*map(float, mean), *map(float, sigma))


# ------------------------------------------------------------------ step 3: harmonics


@dataclass(frozen=True)
class HarmonicPoint:
    """One segment's analysis: the transfer function at its forcing frequency."""

    omega: float
    response: complex
    sigma_rel: float
    t: np.ndarray
    speed: np.ndarray
    filtered: np.ndarray
    voltage: np.ndarray
    speed_fit: tuple[float, float]
    voltage_fit: tuple[float, float]


def harmonic_point(
    run: MotorRun, seg: HarmonicSegment, *, settle: float = 0.5
) -> HarmonicPoint | None:
    """Transfer function at one forcing frequency (eq. 4.49-4.50).

    The first ``settle`` seconds (the transient) are dropped and the rest cut to whole
    periods; the speed is band-passed at the forcing frequency (:func:`narrowband`)
    and fitted with eq. 4.50, the voltage fitted unfiltered ("extremely clean"). The
    ratio is corrected for the central difference's gain and for the held input
    (:func:`zoh_correction`). Returns None when less than one whole period is left.
    """
    dt = sample_period(run.t)
    w = seg.omega
    first = seg.start + round(settle / dt)
    period = 2 * math.pi / w
    cycles = int((seg.stop - first) * dt / period)
    if cycles < 1:
        return None
    stop = first + round(cycles * period / dt)
    if stop > seg.stop:
        stop = seg.stop
    speed_all = _speed_from_angle(run.t[seg.start : seg.stop], run.theta[seg.start : seg.stop])
    speed = speed_all[first - seg.start : stop - seg.start]
    t = run.t[first:stop]
    v = run.v[first:stop]
    filtered = narrowband(speed - speed.mean(), cycles)
    A_w, phi_w, _, _, _ = sine_fit(t, filtered, w)
    A_v, phi_v, _, sA_v, _ = sine_fit(t, v, w)
    # Uncertainty from the unfiltered speed: the filter hides the noise it removes.
    A_raw, _, _, sA_raw, sphi_raw = sine_fit(t, speed, w)
    diff_gain = math.sin(w * dt) / (w * dt) if w * dt > 1e-9 else 1.0
    ratio = (A_w / A_v) * complex(math.cos(phi_w - phi_v), math.sin(phi_w - phi_v))
    H = ratio / diff_gain / complex(zoh_correction(np.array([w]), dt)[0])
    rel = math.hypot(sA_raw / max(A_raw, 1e-300), sA_v / max(A_v, 1e-300))
    rel = math.hypot(rel, sphi_raw)
    return HarmonicPoint(
        omega=w,
        response=H,
        sigma_rel=rel,
        t=t,
        speed=speed,
        filtered=filtered + speed.mean(),
        voltage=v,
        speed_fit=(A_w, phi_w),
        voltage_fit=(A_v, phi_v),
    )


@dataclass(frozen=True)
class FrequencyResponse:
    """The experimental transfer function (Fig. 4.4.18-4.4.19)."""

    omega: np.ndarray
    response: np.ndarray
    sigma_rel: np.ndarray


def fit_prototype(frf: FrequencyResponse) -> Prototype:
    """Fit eq. 4.40 to the frequency response (Table 4.4.2, "Frequency Response").

    Weighted complex least squares (each point by its 1-sigma); the covariance is
    scaled by the residual variance. The start is the low-frequency gain, the -90
    degree phase crossing (else the magnitude peak) and 0.3 damping.
    """
    w, H, rel = frf.omega, frf.response, frf.sigma_rel
    if w.size < 3:
        raise IdentificationError(f"the prototype fit needs 3 or more frequencies, got {w.size}")
    order = np.argsort(w)
    w, H, rel = w[order], H[order], rel[order]
    sig = np.maximum(rel, 1e-4) * np.abs(H)
    k0 = float(np.abs(H[0]))
    phase = np.unwrap(np.angle(H))
    below = np.flatnonzero(phase < -math.pi / 2)
    wn0 = float(w[below[0]]) if below.size else float(w[np.argmax(np.abs(H))]) * 1.5

    def resid(x: np.ndarray) -> np.ndarray:
        e = (Prototype(x[0], x[1], x[2]).response(w) - H) / sig
        return np.concatenate([e.real, e.imag])

    # A few starts: the damping and the natural frequency can sit far from the guess.
    best: OptimizeResult | None = None
    for zeta0 in (0.1, 0.3, 0.6):
        for scale in (0.7, 1.0, 1.5):
            x0 = np.array([k0, zeta0, wn0 * scale])
            sol = least_squares(
                resid, x0, bounds=([0, 1e-3, 1e-3], [np.inf, 5.0, np.inf]), x_scale=x0
            )
            if best is None or sol.cost < best.cost:
                best = sol
    assert best is not None
    sol = best
    cov = least_squares_covariance(sol)
    s = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Prototype(*map(float, sol.x), *map(float, s))


# ------------------------------------------------------------------ step 4: target


@dataclass(frozen=True)
class Target:
    """The target prototype (Table 4.4.3) and where each number came from."""

    prototype: Prototype
    sources: dict[str, str]


def choose_target(methods: dict[str, Prototype]) -> Target:
    """Combine the methods' prototypes into the target of Table 4.4.3.

    The gain comes from the frequency response, as in the thesis (eq. 4.45: a step fit
    cannot separate gain from step size). Damping and natural frequency each come from
    the method that determines them best (smallest relative 1-sigma): where the
    thesis judged by eye (motor 1: damping from the speed steps, motor 2: natural
    frequency from the position steps), the data's own uncertainties decide here.
    """
    if "frequency" not in methods:
        raise IdentificationError("the target needs the frequency response (its gain)")
    chosen = {"k": "frequency"}

    def rel(p: Prototype, name: str) -> float:
        v = getattr(p, name)
        s = getattr(p, "sigma_" + name)
        return s / abs(v) if v and s > 0 else math.inf

    for name in ("zeta", "omega_n"):
        finite = {m: rel(p, name) for m, p in methods.items()}
        chosen[name] = min(finite, key=lambda m: finite[m])
    f = methods["frequency"]
    z = methods[chosen["zeta"]]
    o = methods[chosen["omega_n"]]
    proto = Prototype(f.k, z.zeta, o.omega_n, f.sigma_k, z.sigma_zeta, o.sigma_omega_n)
    return Target(proto, chosen)


# ------------------------------------------------------------------ step 5: parameters


@dataclass(frozen=True)
class MotorFit:
    """Least-squares motor parameters (Table 4.4.4) with 1-sigma uncertainties.

    ``prior_ratio[name]`` is the posterior 1-sigma over the 1-sigma the anchor or prior
    gave that parameter: near 1, the data said nothing about it.
    """

    params: MotorParams
    sigma: dict[str, float]
    prototype: Prototype
    anchor: tuple[str, float, float]
    beta_prior: tuple[float, float]
    prior_ratio: dict[str, float]


_FITTED = ("R", "L", "beta", "k_t")


def fit_motor_parameters(
    target: Prototype,
    k_e: float,
    J: float,
    *,
    sigma_k_e: float | None = None,
    anchor: tuple[str, float, float] = ("R", TABLE_4_4_1.R, 0.5),
    beta_prior: tuple[float, float] = (TABLE_4_4_1.beta, TABLE_4_4_1.beta),
    initial: MotorParams = TABLE_4_4_1,
) -> MotorFit:
    """Least-squares ``R, L, beta, k_t`` of eq. 4.41 against a target prototype.

    Residuals, each over its 1-sigma: the prototype's gain, damping and natural
    frequency (1 % where the target gives none); the DC curve; the anchor; the ``beta``
    prior. Two directions are invisible to voltage-to-speed data, and the last two
    residuals pin them:

    * eq. 4.39 is unchanged when ``R, L, k_t`` are multiplied by one factor (the
      current is never measured), so without the anchor there is no unique solution
      (the thesis's "underdetermined");
    * at steady speed ``V = (k_e + R beta / k_t) Omega``: the DC curve of eq. 4.42
      measures that sum, not ``k_e``, so ``k_e`` is fitted too, against the DC slope
      through that sum, and ``beta`` is held by its prior.

    Parameters
    ----------
    target : Prototype
    k_e : float
        The DC curve's slope (eq. 4.42).
    J : float
        Rotor inertia, nominal (the driver cannot change it).
    sigma_k_e : float, optional
        1-sigma of the DC slope; 0.1 % of it by default.
    anchor : (name, value, relative sigma)
        One of ``"R"``, ``"L"``, ``"k_t"`` with its value and relative 1-sigma: a
        measured resistance, for instance. The default is Table 4.4.1's resistance
        with a 50 % 1-sigma (the driver changes it, sec. 4.4).
    beta_prior : (value, sigma)
        Prior on ``beta`` [N m s].
    initial : MotorParams
        Start of the iteration (``k_e`` starts at the DC slope).

    Returns
    -------
    MotorFit
        ``params.k_e`` is the fitted electric constant (the DC slope less
        ``R beta / k_t``).
    """
    name, a_value, a_rel = anchor
    if name not in ("R", "L", "k_t"):
        raise IdentificationError(f"the anchor must be R, L or k_t, got {name!r}")
    if not (a_value > 0 and a_rel > 0):
        raise IdentificationError(f"the anchor {name} needs a positive value and sigma")
    b_value, b_sigma = beta_prior
    if not (b_sigma > 0 and b_value >= 0):
        raise IdentificationError("the beta prior needs a value >= 0 and a positive sigma")
    s_dc = sigma_k_e if sigma_k_e and sigma_k_e > 0 else 1e-3 * k_e
    goal = np.array(target.as_tuple())
    sig = np.array([target.sigma_k, target.sigma_zeta, target.sigma_omega_n])
    sig = np.where(sig > 0, sig, 0.01 * np.abs(goal))
    a_index = _FITTED.index(name)
    x0 = np.array([initial.R, initial.L, max(initial.beta, 1e-9), initial.k_t, k_e])
    x0[a_index] = a_value
    scale = np.abs(x0)

    def resid(x: np.ndarray) -> np.ndarray:
        R, L, beta, k_t, ke = x
        proto = prototype_of(MotorParams(J, R, L, beta, ke, k_t))
        return np.concatenate(
            [
                (np.array(proto.as_tuple()) - goal) / sig,
                [
                    (ke + R * beta / k_t - k_e) / s_dc,
                    (x[a_index] - a_value) / (a_rel * a_value),
                    (beta - b_value) / b_sigma,
                ],
            ]
        )

    lo = 1e-9 * scale
    lo[2] = 0.0
    sol = least_squares(resid, x0, bounds=(lo, np.inf), x_scale=scale, xtol=1e-15, ftol=1e-15)
    cov = least_squares_covariance(sol, scale_by_residual=False)
    s = np.sqrt(np.maximum(np.diag(cov), 0.0))
    R, L, beta, k_t, ke = map(float, sol.x)
    fitted = MotorParams(J, R, L, beta, ke, k_t)
    sigma = dict(zip((*_FITTED, "k_e"), map(float, s), strict=True))
    ratio = {name: sigma[name] / (a_rel * a_value), "beta": sigma["beta"] / b_sigma}
    return MotorFit(fitted, sigma, prototype_of(fitted), anchor, beta_prior, ratio)


# ------------------------------------------------------------------ the whole procedure


@dataclass(frozen=True)
class MotorIdentification:
    """Everything sec. 4.4 produces for one motor-driver pair."""

    dc: DcCurve
    steps: list[StepFit]
    harmonics: list[HarmonicPoint]
    frf: FrequencyResponse
    methods: dict[str, Prototype]
    target: Target
    fit: MotorFit
    notes: list[str] = field(default_factory=list)

    def estimates(self) -> dict[str, tuple[float, float, str]]:
        """Name -> (value, 1-sigma, unit) of every reported estimate."""
        out: dict[str, tuple[float, float, str]] = {
            "dc.k_e": (self.dc.k_e, self.dc.sigma_k_e, "V s/rad"),
        }
        for method, p in self.methods.items():
            out[f"{method}.k"] = (p.k, p.sigma_k, "rad/s/V")
            out[f"{method}.zeta"] = (p.zeta, p.sigma_zeta, "-")
            out[f"{method}.omega_n"] = (p.omega_n, p.sigma_omega_n, "rad/s")
        t = self.target.prototype
        out["target.k"] = (t.k, t.sigma_k, "rad/s/V")
        out["target.zeta"] = (t.zeta, t.sigma_zeta, "-")
        out["target.omega_n"] = (t.omega_n, t.sigma_omega_n, "rad/s")
        units = {"R": "ohm", "L": "H", "beta": "N m s", "k_t": "N m/A", "k_e": "V s/rad"}
        for name in (*_FITTED, "k_e"):
            out[name] = (getattr(self.fit.params, name), self.fit.sigma[name], units[name])
        out["J"] = (self.fit.params.J, 0.0, "kg m^2")
        return out


def identify_motor(
    run: MotorRun,
    *,
    J: float = TABLE_4_4_1.J,
    anchor: tuple[str, float, float] = ("R", TABLE_4_4_1.R, 0.5),
    beta_prior: tuple[float, float] = (TABLE_4_4_1.beta, TABLE_4_4_1.beta),
    settle: float = 0.5,
    step_window: float = 0.3,
    progress: Progress | None = None,
) -> MotorIdentification:
    """Sec. 4.4 on one motor's record: DC curve, steps, frequency response, parameters.

    Parameters
    ----------
    run : MotorRun
    J : float
        Nominal rotor inertia [kg m^2] (Table 4.4.1).
    anchor, beta_prior
        See :func:`fit_motor_parameters`.
    settle : float
        Transient dropped at the start of each harmonic segment [s].
    step_window : float
        Length of each step fit [s].
    progress : callable, optional
        Told about each harmonic segment.

    Returns
    -------
    MotorIdentification

    Raises
    ------
    IdentificationError
        No DC plateaus, fewer than three harmonic segments, or a non-uniform time base.
    """
    notes: list[str] = []
    plateaus, segments = segment_run(run.t, run.v)
    if progress:
        progress(f"{len(plateaus)} constant-voltage plateaus, {len(segments)} harmonic segments")
    dc = dc_curve(run, plateaus)
    steps = step_fits(run, plateaus, window=step_window)
    points: list[HarmonicPoint] = []
    for i, seg in enumerate(segments):
        if progress:
            progress(f"harmonic segment {i + 1}/{len(segments)}: {seg.omega:.4g} rad/s")
        point = harmonic_point(run, seg, settle=settle)
        if point is None:
            notes.append(f"segment at {seg.omega:.4g} rad/s shorter than one period after settling")
            continue
        points.append(point)
    if len(points) < 3:
        raise IdentificationError(
            f"the frequency response needs at least 3 harmonic segments, found {len(points)}"
        )
    frf = FrequencyResponse(
        np.array([p.omega for p in points]),
        np.array([p.response for p in points]),
        np.array([p.sigma_rel for p in points]),
    )
    methods: dict[str, Prototype] = {}
    for kind in ("position", "speed"):
        fits = [s.prototype for s in steps if s.kind == kind]
        if fits:
            methods[kind] = aggregate(fits)
    if not steps:
        notes.append("no reversal steps found: the step methods are missing")
    methods["frequency"] = fit_prototype(frf)
    if progress:
        progress("least squares for R, L, beta, k_t")
    target = choose_target(methods)
    fit = fit_motor_parameters(
        target.prototype,
        dc.k_e,
        J,
        sigma_k_e=dc.sigma_k_e,
        anchor=anchor,
        beta_prior=beta_prior,
    )
    if fit.prior_ratio["beta"] > 0.5:
        notes.append(
            "beta is not determined by the data (its 1-sigma is "
            f"{fit.prior_ratio['beta']:.0%} of the prior's): the value is the prior's"
        )
    return MotorIdentification(dc, steps, list(points), frf, methods, target, fit, notes)


# ------------------------------------------------------------------ moved names

#: Public names that moved out of this module -> the module that holds them now.
_MOVED: dict[str, str] = {
    "simulate_motor": "pendulab.identify.motor_experiment",
    "MotorProtocol": "pendulab.identify.motor_experiment",
    "QUICK_PROTOCOL": "pendulab.identify.motor_experiment",
    "emulate_motor_experiment": "pendulab.identify.motor_experiment",
    "motor_figures": "pendulab.identify.motor_figures",
}


__getattr__ = moved_names(__name__, _MOVED)
