"""Start points from physics: where a rig's own identification answers the question a
candidate asks, its answer is one of the candidate's first guesses.

A local optimiser finds an inertia ten times the set's only from near it: the output
error of a swing is periodic in its phase, so a frequency off by a third has the
model swinging against the data within a window. On a free swing the frequency is in
the spectrum and the inertia follows from it; the viscous and Coulomb terms are what
``pendulab identify damping`` measures (seed 000 sec. 4.5), so its pieces, not a
second method, give their start: the viscous fit of eq. 4.51
(:func:`pendulab.identify.pendulum.fit_swing`, with the inertia for an inertia
mismatch), and for Coulomb friction the equivalent viscous damping of each cycle
against amplitude (:func:`pendulab.identify.pendulum.log_decrement`), which is
``c + 4 F_c / (pi omega A)`` for viscous plus Coulomb friction: a straight line in
``1 / A`` whose intercept is ``c`` and slope gives ``F_c``. (The viscous + Coulomb
fit of the swing would answer too, but it iterates long when there is no Coulomb
friction, and most runs have none.)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pendulab.identify.diagnose.data import Prepared
from pendulab.identify.fitting import IdentificationError
from pendulab.sensing.augmented import AugmentedModel, Effect


def swing_frequency(t: np.ndarray, theta: np.ndarray) -> float:
    """The dominant angular frequency of a swing [rad/s] (peak of the spectrum).

    The mean is removed and the record zero-padded eight times; the peak is refined
    by a parabola through its three bins.
    """
    y = theta - np.mean(theta)
    n = 8 * y.size
    spectrum = np.abs(np.fft.rfft(y * np.hanning(y.size), n))
    spectrum[0] = 0.0
    k = int(np.argmax(spectrum))
    if 0 < k < spectrum.size - 1:
        a, b, c = spectrum[k - 1], spectrum[k], spectrum[k + 1]
        denom = a - 2 * b + c
        k = k + (0.5 * (a - c) / denom if denom != 0 else 0.0)
    dt = float(np.median(np.diff(t)))
    return 2.0 * math.pi * k / (n * dt)


def pendulum_inertia_from_swing(t: np.ndarray, theta: np.ndarray, weight: float) -> float:
    """``J_p`` about the pivot from a free swing's frequency (eq. 4.51 undamped).

    ``omega0^2 = m_p l_p g / J_p`` for small swings; a swing of amplitude ``A`` is
    slower by ``pi / (2 K(sin(A / 2)))`` (the complete elliptic integral), which at the
    tests' 1.2 rad release is 10 %. ``A`` is taken as ``sqrt(2)`` times the RMS angle,
    the amplitude of a sine of that RMS.
    """
    from scipy.special import ellipk

    omega = swing_frequency(t, theta)
    amplitude = min(math.sqrt(2.0) * float(np.std(theta)), 3.0)
    omega0 = omega * 2.0 * float(ellipk(math.sin(0.5 * amplitude) ** 2)) / math.pi
    return weight / omega0**2


def coulomb_from_decrement(
    t: np.ndarray, theta: np.ndarray, J_p: float
) -> tuple[float, float] | None:
    """``(c_p, F_c)`` from the decrement of the longest free swing in a record.

    Per cycle, ``c_eq = 2 J_p ln(A_i / A_(i+2)) / (t_(i+2) - t_i)``
    (:func:`pendulab.identify.pendulum.log_decrement`); with viscous ``c`` and Coulomb
    ``F_c`` friction the loss per cycle is ``pi c omega A^2 + 4 F_c A`` (energy), so
    ``c_eq = c + 4 F_c / (pi omega A)``, fitted by least squares in ``c`` and ``F_c``.
    ``None`` without a swing of at least four cycles.
    """
    from pendulab.identify.pendulum import find_swings, log_decrement

    swings = find_swings(t, theta)
    if not swings:
        return None
    swing = max(swings, key=lambda s: s.stop - s.start)
    decrement = log_decrement(swing, J_p)
    A, T = swing.amplitudes[1:], swing.peak_times[1:]
    if A.size < 8 or decrement.c_equivalent.size != A.size - 2:
        return None
    omega = 2.0 * math.pi / (T[2:] - T[:-2])
    x = 4.0 / (math.pi * omega * decrement.amplitude)
    X = np.column_stack([np.ones_like(x), x])
    (c, F_c), *_ = np.linalg.lstsq(X, decrement.c_equivalent, rcond=None)
    if not (math.isfinite(c) and math.isfinite(F_c)):
        return None
    return max(float(c), 0.0), max(float(F_c), 0.0)


def physics_starts(
    effect: type[Effect], location: str, nominal: AugmentedModel, prep: Prepared
) -> list[dict[str, float]]:
    """First guesses for ``effect`` from the rig's identification methods.

    Parameters
    ----------
    effect : type of Effect
    location : str
    nominal : AugmentedModel
    prep : Prepared

    Returns
    -------
    list of dict
        Each maps the effect's parameter names and coupled nominal parameter names to
        values (missing names: the grid's); empty where no method applies.
    """
    if nominal.rig != "pendulum" or effect.name not in (
        "coulomb_friction",
        "viscous_damping",
        "inertia_mismatch",
    ):
        return []
    from pendulab.identify.pendulum import fit_swing

    # The fitting part only: the held-out part must stay unseen.
    end = int(prep.stops[prep.train][-1])
    t, theta = prep.run.t[:end], prep.y[:end, 0]
    p = nominal.params
    try:
        if effect.name == "coulomb_friction":
            found = coulomb_from_decrement(t, theta, p.J_p)
            return [] if found is None else [{"c_p": found[0], "F_c": found[1]}]
        if effect.name == "viscous_damping":
            fit = fit_swing(t, theta, p)
            return [{"c": fit.c_p - p.c_p}]
        J = pendulum_inertia_from_swing(t, theta, p.m_p * p.l_p * p.g)
        fit = fit_swing(t, theta, dataclasses.replace(p, J_p=J), fit_inertia=True)
    except (IdentificationError, ValueError, FloatingPointError):
        return []
    starts = [{"delta": J - p.J_p}]
    if math.isfinite(fit.J_p) and fit.J_p > 0:
        starts.append({"delta": fit.J_p - p.J_p, "c_p": fit.c_p})
    return starts
