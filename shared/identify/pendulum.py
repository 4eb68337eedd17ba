"""Pendulum damping (seed 000 sec. 4.5) and model validation (sec. 4.6).

**Damping.** With the carriage fixed the pendulum obeys eq. 4.51,
``J_p theta'' + c_p theta' + m_p l_p g sin(theta) = M``, with ``J_p, m_p, l_p`` known
(Table 4.5.1) and ``c_p`` the unknown. The thesis releases it from rest at 15, 25 and
45 degrees, simulates eq. 4.52-4.53 from each release and adjusts ``c_p`` until the
model follows the record, choosing the value that fits the 20-5 degree operating
region (``c_p = 1.3e-4``) because the decrement looked linear (Coulomb friction) rather
than exponential. Here, per release:

* the viscous fit of eq. 4.51 over the whole swing and over an amplitude window
  (20-5 degrees by default), the initial angle and speed fitted with it;
* a viscous plus Coulomb fit (``tau_c tanh(k theta' / 2)``, the smooth sign of seed 001
  eq. 2.16), which tells the two kinds of loss apart;
* the equivalent viscous damping of each half cycle from the logarithmic decrement,
  against amplitude: flat for viscous damping, rising at small amplitude for Coulomb.

**Validation.** Sec. 4.6 drives the rig open loop with the programmed zeroing voltages
(Fig. 4.6.5) and compares models of different order with the record: first- or
second-order motors (eq. 4.18 / 4.12) with a linearised (eq. 4.29-4.38) or nonlinear
(eq. 4.21) pendulum. :func:`validate_models` simulates the four on the recorded
voltages and scores motor angles and speeds, carriage positions and speeds, and the
pendulum angle (Fig. 4.6.4-4.6.14).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numba
import numpy as np
from pendulab.identify.fitting import (
    IdentificationError,
    Progress,
    least_squares_covariance,
    linear_fit,
    resolution,
    sample_period,
)
from pendulab.plant import hbridge
from pendulab.plant.hbridge import HBridgeParams
from pendulab.plant.linearize import jacobians
from pendulab.plant.pendulum import PendulumParams
from pendulab.sensing.emulator import HBridgeEmulator, step_hbridge
from pendulab.sensing.encoders import QuadratureEncoder
from scipy.linalg import expm
from scipy.optimize import least_squares

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Release angles of sec. 4.5 [deg].
RELEASE_ANGLES_DEG = (15.0, 25.0, 45.0)
#: The operating region the thesis fitted its damping to [deg] (sec. 4.5).
OPERATING_WINDOW_DEG = (5.0, 20.0)
#: Steepness of the smooth Coulomb sign [s/rad] (seed 001 eq. 2.16's form).
COULOMB_STEEPNESS = 200.0


# ============================================================== sec. 4.5: free swings


@numba.njit(cache=True)
def _swing_rhs(x: np.ndarray, c: np.ndarray, out: np.ndarray) -> None:
    # eq. 4.53 with the g that it drops (seed errata) and a smooth Coulomb term:
    # c = [J_p, c_p, m_p l_p g, tau_c, steepness].
    out[0] = x[1]
    out[1] = (-c[1] * x[1] - c[2] * np.sin(x[0]) - c[3] * np.tanh(0.5 * c[4] * x[1])) / c[0]


@numba.njit(cache=True)
def _simulate_swing(x0: np.ndarray, c: np.ndarray, dt: float, n: int, nsub: int) -> np.ndarray:
    """Angle at ``k dt``, ``k = 0..n-1``, from ``x0 = (theta, theta_dot)`` by RK4."""
    out = np.empty(n)
    x = x0.copy()
    k1 = np.empty(2)
    k2 = np.empty(2)
    k3 = np.empty(2)
    k4 = np.empty(2)
    tmp = np.empty(2)
    h = dt / nsub
    out[0] = x[0]
    for k in range(1, n):
        for _ in range(nsub):
            _swing_rhs(x, c, k1)
            for i in range(2):
                tmp[i] = x[i] + 0.5 * h * k1[i]
            _swing_rhs(tmp, c, k2)
            for i in range(2):
                tmp[i] = x[i] + 0.5 * h * k2[i]
            _swing_rhs(tmp, c, k3)
            for i in range(2):
                tmp[i] = x[i] + h * k3[i]
            _swing_rhs(tmp, c, k4)
            for i in range(2):
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        out[k] = x[0]
    return out


def simulate_swing(
    p: PendulumParams,
    theta0: float,
    omega0: float,
    dt: float,
    n: int,
    *,
    coulomb: float = 0.0,
    steepness: float = COULOMB_STEEPNESS,
    substeps: int = 4,
) -> np.ndarray:
    """Free response of eq. 4.51 (``M = 0``), optionally with Coulomb friction.

    Parameters
    ----------
    p : PendulumParams
    theta0, omega0 : float
        Initial angle [rad] and speed [rad/s].
    dt : float
        Output sample period [s].
    n : int
        Number of samples (the first is the initial angle).
    coulomb : float
        Coulomb friction torque ``tau_c`` [N m].
    steepness : float
        ``k`` of the smooth sign ``tanh(k theta' / 2)``.
    substeps : int
        RK4 steps per sample.

    Returns
    -------
    numpy.ndarray, shape (n,)
    """
    c = np.array([p.J_p, p.c_p, p.m_p * p.l_p * p.g, coulomb, steepness])
    return _simulate_swing(np.array([theta0, omega0], dtype=float), c, dt, n, substeps)


@dataclass(frozen=True)
class PendulumRun:
    """A pendulum record: time [s] and angle from hanging [rad] (carriage fixed)."""

    t: np.ndarray
    theta: np.ndarray


def emulate_free_swings(
    truth: PendulumParams,
    *,
    release_deg: Sequence[float] = RELEASE_ANGLES_DEG,
    swing_time: float = 20.0,
    coulomb: float = 0.0,
    dt: float = 1e-3,
    move_time: float = 1.0,
    hold_time: float = 1.0,
    encoder: QuadratureEncoder | None = None,
) -> PendulumRun:
    """The experiment of sec. 4.5 on an emulated pendulum (Fig. 4.5.1).

    For each release angle the hand moves the pendulum there from wherever the last
    swing left it (a smooth ramp of ``move_time``), holds it ``hold_time``, and lets
    go from rest; the free swing lasts ``swing_time``. The angle is what a 500-line
    encoder reads (2000 counts per turn).
    """
    enc = encoder or QuadratureEncoder(seed=3)
    parts: list[np.ndarray] = []
    here = 0.0
    n_move, n_hold, n_swing = round(move_time / dt), round(hold_time / dt), round(swing_time / dt)
    for deg in release_deg:
        target = math.radians(deg)
        s = np.arange(n_move) / n_move
        parts.append(here + (target - here) * 0.5 * (1 - np.cos(np.pi * s)))
        parts.append(np.full(n_hold, target))
        swing = simulate_swing(truth, target, 0.0, dt, n_swing, coulomb=coulomb)
        parts.append(swing)
        here = float(swing[-1])
    theta = np.concatenate(parts)
    counts = enc.counts(theta)
    return PendulumRun(dt * np.arange(theta.size), counts * enc.rad_per_count)


@dataclass(frozen=True)
class Swing:
    """One free swing found in a record: samples ``start..stop-1``.

    ``peaks`` are the sample indices of its extrema, ``amplitudes`` their sub-sample
    magnitudes [rad] (a parabola through each extremum's neighbourhood).
    """

    start: int
    stop: int
    peaks: np.ndarray
    peak_times: np.ndarray
    amplitudes: np.ndarray


def _peak(t: np.ndarray, y: np.ndarray, i: int, half: int) -> tuple[float, float]:
    """Time and magnitude of the extremum near ``i`` from a parabola over +-``half``.

    Falls back to the sample itself when the parabola's vertex leaves the window.
    """
    a, b = max(i - half, 0), min(i + half + 1, y.size)
    tt = t[a:b] - t[i]
    if tt.size < 3:
        return float(t[i]), float(abs(y[i]))
    c2, c1, c0 = linear_fit(np.column_stack([tt * tt, tt, np.ones_like(tt)]), y[a:b])
    if c2 == 0:
        return float(t[i]), float(abs(y[i]))
    tp = -c1 / (2 * c2)
    if not tt[0] <= tp <= tt[-1]:
        return float(t[i]), float(abs(y[i]))
    return float(t[i] + tp), float(abs(c0 + c1 * tp + c2 * tp * tp))


def find_swings(
    t: np.ndarray,
    theta: np.ndarray,
    *,
    min_amplitude: float = math.radians(1.0),
    min_half_cycles: int = 6,
) -> list[Swing]:
    """Find the free swings in a record (Fig. 4.5.1: swings with positioning between).

    Half cycles are the stretches between zero crossings of the angle, which is
    measured from hanging (docs/formats.md). A swing is a run of half cycles of
    alternating sign, consistent length (within 25 % of their median) and amplitude
    not growing by more than two encoder counts, down to ``min_amplitude``. It starts
    at the release, the last sample within two counts of the held angle (its first
    amplitude), and loses its last half cycle (the hand may take it mid-way).
    """
    sample_period(t)
    y = theta
    sign = np.signbit(y)
    crossings = np.flatnonzero(sign[1:] != sign[:-1]) + 1
    if crossings.size < min_half_cycles + 1:
        return []
    counts_step = resolution(theta, default=1e-3)
    halves = []
    for a, b in itertools.pairwise(crossings):
        i = a + int(np.argmax(np.abs(y[a:b])))
        halves.append((a, b, i, float(abs(y[i]))))
    # The half before the first crossing holds the release.
    first_i = int(np.argmax(np.abs(y[: crossings[0]]))) if crossings[0] > 0 else 0
    halves.insert(0, (0, int(crossings[0]), first_i, float(abs(y[first_i]))))
    swings: list[Swing] = []
    k = 0
    while k < len(halves):
        group = [halves[k]]
        j = k + 1
        while j < len(halves):
            a, b, i, amp = halves[j]
            prev = group[-1]
            lengths = [h[1] - h[0] for h in group[1:]] or [b - a]
            typical = float(np.median(lengths))
            ok_len = abs((b - a) - typical) <= 0.25 * typical + 2
            ok_amp = amp <= prev[3] + 2 * counts_step
            ok_sign = np.sign(y[i]) != np.sign(y[prev[2]])
            if not (ok_len and ok_amp and ok_sign) or amp < min_amplitude:
                break
            group.append(halves[j])
            j += 1
        group = group[:-1]  # the hand may take the last half cycle mid-way
        if len(group) >= min_half_cycles:
            _, _, i0, amp0 = group[0]
            # Release: the last sample still within two counts of the held angle.
            held = np.flatnonzero(np.abs(np.abs(y[i0 : group[0][1]]) - amp0) <= 2 * counts_step)
            start = i0 + int(held[-1]) if held.size else i0
            stop = group[-1][1]
            half = max(2, int(0.125 * np.median([h[1] - h[0] for h in group[1:]])))
            peaks = np.array([h[2] for h in group[1:]])
            pk = [_peak(t, y, int(i), half) for i in peaks]
            swings.append(
                Swing(
                    start=int(start),
                    stop=int(stop),
                    peaks=np.concatenate([[start], peaks]),
                    peak_times=np.array([t[start], *[p[0] for p in pk]]),
                    amplitudes=np.array([amp0, *[p[1] for p in pk]]),
                )
            )
        k = max(j, k + 1)
    return swings


@dataclass(frozen=True)
class DampingFit:
    """One fit of eq. 4.51 to a swing (or to part of it)."""

    model: str
    c_p: float
    sigma_c_p: float
    coulomb: float
    sigma_coulomb: float
    J_p: float
    sigma_J_p: float
    rms: float
    t: np.ndarray
    data: np.ndarray
    fitted: np.ndarray


def fit_swing(
    t: np.ndarray,
    theta: np.ndarray,
    p: PendulumParams,
    *,
    coulomb: bool = False,
    fit_inertia: bool = False,
    c_p0: float | None = None,
    steepness: float = COULOMB_STEEPNESS,
    fit_period: float = 5e-3,
) -> DampingFit:
    """Fit eq. 4.51 to a free swing starting at ``t[0]``.

    Free parameters: ``c_p`` (and ``tau_c`` with ``coulomb``, ``J_p`` with
    ``fit_inertia``), plus the initial angle and speed and the record's zero offset.
    The model is simulated from ``t[0]`` as eq. 4.52-4.53 prescribe (RK4, 0.5 ms
    steps) and compared every ``fit_period`` (a 1 kHz record keeps every fifth sample:
    still over a hundred per period, and a fifth of the linear algebra); 1-sigma from
    the Jacobian and the residual variance (which the encoder's quantisation sets for
    a good model).
    """
    dt_record = sample_period(t)
    stride = max(1, round(fit_period / dt_record))
    theta_all = theta
    t, theta = t[::stride], theta[::stride]
    dt = dt_record * stride
    n = t.size
    nsub = max(1, math.ceil(dt / 5e-4 - 1e-9))
    omega0 = float((theta_all[min(2, n - 1)] - theta_all[0]) / (min(2, n - 1) * dt_record))
    guess_c = c_p0 if c_p0 is not None else max(p.c_p, 1e-7)
    # The recorded zero may sit off the hanging position (a count's floor, the zeroing):
    # an offset is fitted with the initial state.
    names = ["c_p", "theta0", "omega0", "offset"]
    x0 = [guess_c, float(theta[0]), omega0, 0.0]
    scale = [guess_c, 0.01, 0.1, 1e-3]
    lo = [0.0, -np.inf, -np.inf, -np.inf]
    if coulomb:
        tau_guess = 0.05 * p.m_p * p.l_p * p.g * 0.01
        names.append("tau_c")
        x0.append(tau_guess)
        scale.append(tau_guess)
        lo.append(0.0)
    if fit_inertia:
        names.append("J_p")
        x0.append(p.J_p)
        scale.append(p.J_p)
        lo.append(1e-3 * p.J_p)
    index = {name: i for i, name in enumerate(names)}

    def simulate(x: np.ndarray) -> np.ndarray:
        J = x[index["J_p"]] if fit_inertia else p.J_p
        c = np.array(
            [J, x[0], p.m_p * p.l_p * p.g, x[index["tau_c"]] if coulomb else 0.0, steepness]
        )
        return _simulate_swing(np.array([x[1], x[2]]), c, dt, n, nsub) + x[3]

    def resid(x: np.ndarray) -> np.ndarray:
        return simulate(x) - theta

    sol = least_squares(resid, x0, bounds=(lo, np.inf), x_scale=scale, tr_solver="lsmr")
    cov = least_squares_covariance(sol)
    s = np.sqrt(np.maximum(np.diag(cov), 0.0))
    fitted = simulate(sol.x)
    model = "viscous + Coulomb" if coulomb else "viscous"
    return DampingFit(
        model=model,
        c_p=float(sol.x[0]),
        sigma_c_p=float(s[0]),
        coulomb=float(sol.x[index["tau_c"]]) if coulomb else 0.0,
        sigma_coulomb=float(s[index["tau_c"]]) if coulomb else 0.0,
        J_p=float(sol.x[index["J_p"]]) if fit_inertia else p.J_p,
        sigma_J_p=float(s[index["J_p"]]) if fit_inertia else 0.0,
        rms=float(np.sqrt(np.mean((fitted - theta) ** 2))),
        t=t,
        data=theta,
        fitted=fitted,
    )


@dataclass(frozen=True)
class Decrement:
    """Equivalent viscous damping of each half cycle (logarithmic decrement)."""

    amplitude: np.ndarray
    c_equivalent: np.ndarray


def log_decrement(swing: Swing, J_p: float) -> Decrement:
    """``c = 2 J_p ln(A_i / A_(i+2)) / (t_(i+2) - t_i)`` over each full cycle.

    For ``J theta'' + c theta' + ...`` the envelope decays as ``exp(-c t / (2 J))``,
    so each cycle gives one value, plotted against its mean amplitude: viscous damping
    gives a constant, Coulomb friction (a fixed loss per half cycle) a value that grows
    as the amplitude falls (sec. 4.5's "linear decrement"). Extrema of the same sign
    are compared so that an offset of the zero (half a count, say) cancels.
    """
    A, T = swing.amplitudes[1:], swing.peak_times[1:]
    if A.size < 3:
        return Decrement(np.array([]), np.array([]))
    ok = (A[:-2] > 0) & (A[2:] > 0)
    c = 2 * J_p * np.log(A[:-2] / A[2:]) / (T[2:] - T[:-2])
    return Decrement(np.sqrt(A[:-2] * A[2:])[ok], c[ok])


@dataclass(frozen=True)
class SwingResult:
    """The analyses of one release."""

    release_deg: float
    swing: Swing
    viscous: DampingFit
    window: DampingFit | None
    coulomb: DampingFit
    decrement: Decrement


@dataclass(frozen=True)
class DampingIdentification:
    """Sec. 4.5's result: per swing and combined."""

    swings: list[SwingResult]
    c_p: float
    sigma_c_p: float
    c_p_window: float
    sigma_c_p_window: float
    c_p_coulomb_model: float
    sigma_c_p_coulomb_model: float
    tau_c: float
    sigma_tau_c: float
    J_p: float
    sigma_J_p: float
    window_deg: tuple[float, float]
    notes: list[str] = field(default_factory=list)

    def estimates(self) -> dict[str, tuple[float, float, str]]:
        """Name -> (value, 1-sigma, unit)."""
        out = {
            "c_p": (self.c_p, self.sigma_c_p, "N m s/rad"),
            "c_p.window": (self.c_p_window, self.sigma_c_p_window, "N m s/rad"),
            "c_p.with_coulomb": (
                self.c_p_coulomb_model,
                self.sigma_c_p_coulomb_model,
                "N m s/rad",
            ),
            "tau_c": (self.tau_c, self.sigma_tau_c, "N m"),
            "J_p": (self.J_p, self.sigma_J_p, "kg m^2"),
        }
        for i, s in enumerate(self.swings):
            out[f"swing{i + 1}.release"] = (s.release_deg, 0.0, "deg")
            out[f"swing{i + 1}.c_p"] = (s.viscous.c_p, s.viscous.sigma_c_p, "N m s/rad")
        return out


def _combine(values: Sequence[float], sigmas: Sequence[float]) -> tuple[float, float]:
    """Mean of per-swing estimates; 1-sigma of one swing: the spread or the fit's."""
    v = np.asarray(values, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    spread = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return float(v.mean()), max(spread, float(np.sqrt(np.mean(s**2))))


def identify_damping(
    run: PendulumRun,
    p: PendulumParams,
    *,
    window_deg: tuple[float, float] = OPERATING_WINDOW_DEG,
    fit_inertia: bool = False,
    progress: Progress | None = None,
) -> DampingIdentification:
    """Sec. 4.5 on a record of free swings.

    Parameters
    ----------
    run : PendulumRun
    p : PendulumParams
        ``m_p, l_p, g`` and (unless ``fit_inertia``) ``J_p`` are taken as known;
        ``c_p`` is the first guess.
    window_deg : (low, high)
        Amplitude window of the operating-region fit [deg].
    fit_inertia : bool
        Also fit ``J_p`` (sec. 2.4 estimates the inertia from the free response's
        frequency).
    progress : callable, optional

    Returns
    -------
    DampingIdentification

    Raises
    ------
    IdentificationError
        No free swing in the record.
    """
    swings = find_swings(run.t, run.theta)
    if not swings:
        raise IdentificationError(
            "no free swing found in the record (need six or more half cycles of a "
            "decaying oscillation about zero, column 'theta')"
        )
    lo, hi = (math.radians(w) for w in window_deg)
    results: list[SwingResult] = []
    notes: list[str] = []
    for i, sw in enumerate(swings):
        release = math.degrees(sw.amplitudes[0])
        if progress:
            progress(f"swing {i + 1}/{len(swings)} released at {release:.1f} deg")
        t = run.t[sw.start : sw.stop]
        th = run.theta[sw.start : sw.stop]
        viscous = fit_swing(t, th, p, fit_inertia=fit_inertia)
        fit_p = p if not fit_inertia else _with_inertia(p, viscous.J_p)
        coul = fit_swing(t, th, fit_p, coulomb=True, c_p0=viscous.c_p)
        window = None
        inside = np.flatnonzero((sw.amplitudes <= hi) & (sw.amplitudes >= lo))
        if inside.size >= 4:
            a = int(sw.peaks[inside[0]])
            b = int(sw.peaks[inside[-1]])
            if b - a > 10:
                window = fit_swing(run.t[a:b], run.theta[a:b], fit_p, c_p0=viscous.c_p)
        else:
            notes.append(f"swing {i + 1}: fewer than 4 extrema inside {window_deg} deg")
        results.append(
            SwingResult(release, sw, viscous, window, coul, log_decrement(sw, fit_p.J_p))
        )
    c_p, s_c = _combine([r.viscous.c_p for r in results], [r.viscous.sigma_c_p for r in results])
    windowed = [r.window for r in results if r.window is not None]
    if windowed:
        c_w, s_w = _combine([w.c_p for w in windowed], [w.sigma_c_p for w in windowed])
    else:
        c_w, s_w = math.nan, math.nan
    c_c, s_cc = _combine([r.coulomb.c_p for r in results], [r.coulomb.sigma_c_p for r in results])
    tau, s_tau = _combine(
        [r.coulomb.coulomb for r in results], [r.coulomb.sigma_coulomb for r in results]
    )
    if fit_inertia:
        J, s_J = _combine([r.viscous.J_p for r in results], [r.viscous.sigma_J_p for r in results])
    else:
        J, s_J = p.J_p, 0.0
    return DampingIdentification(
        results, c_p, s_c, c_w, s_w, c_c, s_cc, tau, s_tau, J, s_J, tuple(window_deg), notes
    )


def _with_inertia(p: PendulumParams, J_p: float) -> PendulumParams:
    return PendulumParams(m_p=p.m_p, l_p=p.l_p, J_p=J_p, c_p=p.c_p, g=p.g)


def damping_figures(result: DampingIdentification, run: PendulumRun) -> list[tuple[str, Figure]]:
    """Fig. 4.5.1 (the record), 4.5.2-4.5.3 (model against record), the decrement.

    Returns ``(caption, figure)`` pairs.
    """
    from pendulab.identify.report import new_figure

    figs: list[tuple[str, Figure]] = []
    fig, ax = new_figure(width=9.0, height=3.4)
    ax.plot(run.t, np.degrees(run.theta), "k-", lw=0.6)
    for r in result.swings:
        ax.axvline(run.t[r.swing.start], color="r", lw=0.8, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pendulum angle [deg]")
    ax.set_title("Free pendulum response at different initial angles (Fig. 4.5.1)")
    ax.grid(True, alpha=0.3)
    figs.append(("The record, with the releases found marked red (Fig. 4.5.1)", fig))

    n = len(result.swings)
    fig, axes = new_figure(n, 1, width=9.0, height=2.8)
    axes = np.asarray(axes).reshape(n, 1)
    for ax, r in zip(axes[:, 0], result.swings, strict=True):
        tt = r.viscous.t - r.viscous.t[0]
        ax.plot(tt, np.degrees(r.viscous.data), "k-", lw=1.0, label="record")
        ax.plot(
            tt,
            np.degrees(r.viscous.fitted),
            "r--",
            lw=0.9,
            label=f"viscous, c_p = {r.viscous.c_p:.3g}",
        )
        ax.plot(
            tt,
            np.degrees(r.coulomb.fitted),
            "b:",
            lw=0.9,
            label=f"viscous {r.coulomb.c_p:.2g} + Coulomb {r.coulomb.coulomb:.2g} N m",
        )
        if r.window is not None:
            tw = r.window.t - r.viscous.t[0]
            ax.plot(
                tw,
                np.degrees(r.window.fitted),
                "g-",
                lw=0.7,
                alpha=0.7,
                label=f"window fit, c_p = {r.window.c_p:.3g}",
            )
        ax.set_ylabel("angle [deg]")
        ax.set_title(f"release at {r.release_deg:.1f} deg (Fig. 4.5.2-4.5.3)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time from release [s]")
    figs.append(
        (
            "Each swing against eq. 4.51 fitted with viscous damping, with viscous and "
            "Coulomb friction, and over the operating window (Fig. 4.5.2-4.5.3)",
            fig,
        )
    )

    fig, ax = new_figure(width=6.4, height=4.2)
    for r in result.swings:
        d = r.decrement
        ax.plot(np.degrees(d.amplitude), d.c_equivalent, ".", label=f"{r.release_deg:.0f} deg")
    ax.axhline(result.c_p, color="r", ls="--", label=f"viscous fit {result.c_p:.3g}")
    lo, hi = result.window_deg
    ax.axvspan(lo, hi, color="g", alpha=0.1, label="operating window")
    ax.set_xlabel("amplitude [deg]")
    ax.set_ylabel("equivalent c_p [N m s/rad]")
    ax.set_title("Damping per half cycle (logarithmic decrement)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    figs.append(
        (
            "Equivalent viscous damping of each cycle against amplitude: flat for viscous "
            "damping, rising at small amplitude for Coulomb friction",
            fig,
        )
    )
    return figs


# ============================================================== sec. 4.6: validation


def zeroing_voltage_sequence(
    *,
    amplitude: float = 2.0,
    leg: float = 0.8,
    pause: float = 0.4,
    dt: float = 1e-3,
) -> np.ndarray:
    """The programmed open-loop zeroing voltages of Fig. 4.6.5, ``(n, 2)`` [V].

    Sec. 6.3's order (Y then X: to the low limit, to the high limit, back to the
    centre) with the motor direction pairs of Table 6.4.2 (positive voltage is the
    table's clockwise): -Y both clockwise, +Y both counter-clockwise, -X motor 1
    clockwise and motor 2 counter-clockwise, +X the reverse. Both motors get the same
    magnitude, as on the rig (sec. 6.3: "despite being sent input voltages of equal
    magnitude"), so the unequal motors make the carriage drift sideways (Fig. 4.6.4).
    The run starts and ends at rest, with ``pause`` at 0 V between legs.
    """
    legs = [
        ((1, 1), 1), ((-1, -1), 2), ((1, 1), 1),  # -Y, +Y across, back to the centre
        ((1, -1), 1), ((-1, 1), 2), ((1, -1), 1),  # -X, +X across, back to the centre
    ]  # fmt: skip
    n_leg, n_pause = round(leg / dt), round(pause / dt)
    rows = [np.zeros((n_pause, 2))]
    for (s1, s2), length in legs:
        rows.append(np.tile([s1 * amplitude, s2 * amplitude], (length * n_leg, 1)))
        rows.append(np.zeros((n_pause, 2)))
    return np.vstack(rows)


@dataclass(frozen=True)
class HBridgeRun:
    """An H-bridge record (the run CSV's columns, docs/formats.md)."""

    t: np.ndarray
    v: np.ndarray  # (n, 2): applied over the period ending at t[k]
    theta_m1: np.ndarray
    theta_m2: np.ndarray
    theta_p: np.ndarray


def emulate_validation_run(
    truth: HBridgeParams,
    voltages: np.ndarray,
    *,
    motor_model: str = "second",
    dt: float = 1e-3,
) -> HBridgeRun:
    """Drive the emulated rig (:class:`~pendulab.sensing.emulator.HBridgeEmulator`) open loop.

    The rig's three encoders are read at the end of each period, as the run CSVs hold
    them. No walls or switches: sec. 4.6 triggered the limit switches by hand so that
    the carriage never touched anything.
    """
    emu = HBridgeEmulator(truth, control_period=dt, motor_model=motor_model)  # type: ignore[arg-type]
    n = voltages.shape[0]
    counts = np.zeros((3, n), dtype=np.int64)
    for k in range(1, n):
        frame = emu.step(voltages[k])
        counts[:, k] = frame.counts[:, -1]
    scale = np.array([e.rad_per_count for e in emu.encoders])[:, None]
    angles = counts * scale
    return HBridgeRun(dt * np.arange(n), voltages.copy(), angles[0], angles[1], angles[2])


@dataclass(frozen=True)
class Channels:
    """The quantities sec. 4.6 compares, from a record or a model."""

    theta_m1: np.ndarray
    theta_m2: np.ndarray
    omega_m1: np.ndarray
    omega_m2: np.ndarray
    x: np.ndarray
    y: np.ndarray
    x_dot: np.ndarray
    y_dot: np.ndarray
    theta_p: np.ndarray


CHANNEL_UNITS = {
    "theta_m1": "rad", "theta_m2": "rad", "omega_m1": "rad/s", "omega_m2": "rad/s",
    "x": "m", "y": "m", "x_dot": "m/s", "y_dot": "m/s", "theta_p": "rad",
}  # fmt: skip


def channels_from_record(run: HBridgeRun, r_w1: float) -> Channels:
    """Motor and carriage channels of a record: eq. 6.2 for the carriage, central
    differences for the speeds, angles relative to the first sample."""
    th1 = run.theta_m1 - run.theta_m1[0]
    th2 = run.theta_m2 - run.theta_m2[0]
    w1 = np.gradient(th1, run.t)
    w2 = np.gradient(th2, run.t)
    x, y = hbridge.cart_from_motor_angles(th1, th2, r_w1)
    xd, yd = hbridge.cart_from_motor_angles(w1, w2, r_w1)
    return Channels(th1, th2, w1, w2, x, y, xd, yd, run.theta_p.copy())


def _channels_from_states(z: np.ndarray, r_w1: float) -> Channels:
    """Channels from model states ``(n, >= 6)`` in eq. 4.30's order."""
    xd, yd, x, y, tp = z[:, 0], z[:, 1], z[:, 3], z[:, 4], z[:, 5]
    th1, th2 = hbridge.motor_angles_from_cart(x, y, r_w1)  # eq. 4.5
    w1, w2 = hbridge.motor_angles_from_cart(xd, yd, r_w1)  # eq. 4.6
    return Channels(th1, th2, w1, w2, x, y, xd, yd, tp)


MODELS = (
    ("first", "linear"),
    ("first", "nonlinear"),
    ("second", "linear"),
    ("second", "nonlinear"),
)


def model_name(motor: str, pendulum: str) -> str:
    """``"first-order motor, linear pendulum"`` and so on."""
    return f"{motor}-order motor, {pendulum} pendulum"


def simulate_model(
    p: HBridgeParams,
    voltages: np.ndarray,
    dt: float,
    *,
    motor: str,
    pendulum: str,
    theta_p0: float = 0.0,
) -> Channels:
    """One of sec. 4.6's models driven by recorded voltages, from rest.

    ``pendulum="nonlinear"`` integrates eq. 4.21 (with eq. 4.18 or the second-order
    motor of eq. 4.12) with the emulator's RK4 kernel; ``"linear"`` is the model
    linearised about the hanging equilibrium, eq. 4.29-4.38 for first-order motors
    (the real-time state space) and its numerical Jacobian with the currents for
    second-order ones, discretised exactly for the held voltages. Only the pendulum is
    nonlinear in eq. 4.21, so "linear pendulum" is the whole linear model.
    """
    n = voltages.shape[0]
    order = {"first": 1, "second": 2}[motor]
    nz = 6 if order == 1 else 8
    states = np.zeros((n, nz))
    states[0, 5] = theta_p0
    if pendulum == "nonlinear":
        c = hbridge.coefficients(p)
        z = states[0].copy()
        angles = np.empty((3, 1))
        offsets = np.zeros(3)
        nsub = max(1, math.ceil(dt / 2.5e-4 - 1e-9))
        for k in range(1, n):
            step_hbridge(z, voltages[k, 0], voltages[k, 1], c, dt, nsub, order, offsets, angles)
            states[k] = z
    elif pendulum == "linear":
        if order == 1:
            A, B = hbridge.analytic_linear_model(p, "down")
        else:
            c = hbridge.coefficients(p)

            def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
                out = np.empty(8)
                hbridge.rhs_second_order(x, u[0], u[1], c, out)
                return out

            A, B = jacobians(f, np.zeros(8), np.zeros(2))
        M = np.zeros((nz + 2, nz + 2))
        M[:nz, :nz] = A
        M[:nz, nz:] = B
        E = expm(M * dt)
        Ad, Bd = E[:nz, :nz], E[:nz, nz:]
        z = states[0].copy()
        for k in range(1, n):
            z = Ad @ z + Bd @ voltages[k]
            states[k] = z
    else:
        raise ValueError(f"pendulum must be 'linear' or 'nonlinear', got {pendulum!r}")
    return _channels_from_states(states, p.r_w1)


@dataclass(frozen=True)
class ModelScore:
    """How one model follows the record: per channel RMS error and fit [%].

    The fit is ``100 (1 - |y - y_model| / |y - mean(y)|)`` (MATLAB's ``compare``):
    100 is perfect, 0 no better than the record's mean.
    """

    name: str
    rms: dict[str, float]
    fit: dict[str, float]


@dataclass(frozen=True)
class Validation:
    """Sec. 4.6: the record, the models' responses and their scores."""

    t: np.ndarray
    voltages: np.ndarray
    record: Channels
    models: dict[str, Channels]
    scores: list[ModelScore]
    notes: list[str] = field(default_factory=list)

    def estimates(self) -> dict[str, tuple[float, float, str]]:
        """Fit [%] of every model on every channel (no uncertainty: a comparison)."""
        out = {}
        for s in self.scores:
            key = s.name.replace("-order motor, ", "/").replace(" pendulum", "")
            for ch, v in s.fit.items():
                out[f"{key}.{ch}.fit"] = (v, 0.0, "%")
        return out


def score(name: str, record: Channels, model: Channels) -> ModelScore:
    """RMS error and fit of a model's channels against the record's."""
    rms, fit = {}, {}
    for ch in CHANNEL_UNITS:
        y = getattr(record, ch)
        e = y - getattr(model, ch)
        rms[ch] = float(np.sqrt(np.mean(e**2)))
        spread = float(np.linalg.norm(y - y.mean()))
        fit[ch] = float(100.0 * (1.0 - np.linalg.norm(e) / spread)) if spread > 0 else math.nan
    return ModelScore(name, rms, fit)


def validate_models(
    run: HBridgeRun, p: HBridgeParams, *, progress: Progress | None = None
) -> Validation:
    """Simulate the four models of sec. 4.6 on a record's voltages and score them.

    The models start at rest with the record's first pendulum angle; motor angles are
    compared relative to their first sample.
    """
    dt = sample_period(run.t)
    if run.v.ndim != 2 or run.v.shape[1] != 2:
        raise IdentificationError("the validation run needs both voltage columns 'v1', 'v2'")
    notes = []
    record = channels_from_record(run, p.r_w1)
    early = slice(0, min(run.t.size, round(0.05 / dt)))
    if np.ptp(record.theta_p[early]) > math.radians(1.0):
        notes.append("the pendulum was moving at the start; the models start at rest")
    models: dict[str, Channels] = {}
    scores = []
    for motor, pend in MODELS:
        name = model_name(motor, pend)
        if progress:
            progress(f"simulating the {name} model")
        ch = simulate_model(p, run.v, dt, motor=motor, pendulum=pend, theta_p0=run.theta_p[0])
        models[name] = ch
        scores.append(score(name, record, ch))
    return Validation(run.t, run.v, record, models, scores, notes)


_STYLE = {
    model_name("first", "linear"): ("tab:blue", "--"),
    model_name("first", "nonlinear"): ("tab:blue", "-"),
    model_name("second", "linear"): ("tab:red", "--"),
    model_name("second", "nonlinear"): ("tab:red", "-"),
}


def validation_figures(result: Validation) -> list[tuple[str, Figure]]:
    """Fig. 4.6.4-4.6.14: voltages and XY path, motors, carriage, pendulum.

    Returns ``(caption, figure)`` pairs.
    """
    from pendulab.identify.report import new_figure

    t = result.t
    rec = result.record
    figs: list[tuple[str, Figure]] = []

    fig, (ax, ax_xy) = new_figure(1, 2, width=10.0, height=4.0)
    ax.plot(t, result.voltages[:, 0], label="v1")
    ax.plot(t, result.voltages[:, 1], label="v2")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("voltage [V]")
    ax.set_title("Input motor voltages (Fig. 4.6.5)")
    ax.legend()
    ax.grid(True, alpha=0.3)
    ax = ax_xy
    ax.plot(rec.x * 1e3, rec.y * 1e3, "k-", lw=1.6, label="record")
    for name, ch in result.models.items():
        color, ls = _STYLE[name]
        ax.plot(ch.x * 1e3, ch.y * 1e3, color=color, ls=ls, lw=0.9, label=name)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title("Open-loop zeroing, cart XY (Fig. 4.6.4)")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    ax.set_aspect("equal", adjustable="datalim")
    figs.append(("The zeroing voltages and the carriage's path, record and models", fig))

    panels = [
        ("omega_m1", "motor 1 speed [rad/s]", "Fig. 4.6.6", 1.0),
        ("theta_m1", "motor 1 angle [rad]", "Fig. 4.6.7", 1.0),
        ("theta_m2", "motor 2 angle [rad]", "Fig. 4.6.8", 1.0),
        ("y_dot", "cart Y speed [m/s]", "Fig. 4.6.9", 1.0),
        ("y", "cart Y position [mm]", "Fig. 4.6.10", 1e3),
        ("x", "cart X position [mm]", "Fig. 4.6.13", 1e3),
        ("x_dot", "cart X speed [m/s]", "Fig. 4.6.14", 1.0),
        ("theta_p", "pendulum angle [deg]", "Fig. 4.6.11", 180.0 / math.pi),
    ]
    fig, axes = new_figure(4, 2, width=11.0, height=3.0)
    for i, (ax, (ch, label, ref, k)) in enumerate(zip(axes.ravel(), panels, strict=True)):
        ax.plot(t, k * getattr(rec, ch), "k-", lw=1.6, label="record")
        for name, m in result.models.items():
            color, ls = _STYLE[name]
            ax.plot(t, k * getattr(m, ch), color=color, ls=ls, lw=0.9, label=name)
        ax.set_ylabel(label)
        ax.set_title(ref, fontsize=9)
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Models of different order against the record (sec. 4.6)")
    figs.append(
        (
            "Motor, carriage and pendulum channels: record (black) against first-order "
            "(blue) and second-order (red) motors, linear (dashed) and nonlinear (solid) "
            "pendulum",
            fig,
        )
    )
    return figs
