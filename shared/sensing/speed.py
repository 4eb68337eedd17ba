"""Angular speed from incremental-encoder counts (seed 000 ch. 3).

Every estimator takes the counter readings of one control tick (typically 20 samples at
20 kHz per 1 ms tick) and returns the speed valid at the tick's last sample:

* ``"frequency"``: eq. 3.1, the digital derivative between consecutive pulses.
* ``"period"``: eq. 3.2, the slope over the last 110 pulses.
* ``"hybrid"``: eq. 3.3 / sec. 3.4, the moving average with a floating window of 2 to
  120 pulses chosen by a lookup table on the last estimate, with the "use what is
  available" start-up rule and the 0.3 s zero-speed timeout of sec. 3.6. This is the
  thesis's estimator.
* ``"tracking"``: a three-state Kalman filter (angle, speed, acceleration) run on every
  sample of the count stream, in the spirit of the observer-based estimators of seed 000
  ref. [5]. It uses the facts the pulse methods use (a count change marks an edge
  passing within the last sample period; no change means the shaft is still inside the
  current count and has not travelled a full count since the last edge), but weighs
  them against a motion model instead of dividing by a quantised time difference. It is
  the default: several times less error than the hybrid on the thesis's test, with a
  lag of tens of microseconds instead of milliseconds (``bench/speed_estimation.py``).

A *pulse* (sec. 3.2) is a sample at which the counter reading differs from the one
before; its time is the sample time, so its timing carries the 1/20 kHz quantisation the
thesis discusses.

The offline test of sec. 3.2-3.5 (the 0-500 rpm profile, the estimators run on an
emulated encoder and scored, the calibration of the hybrid's lookup table of sec. 3.4)
is :mod:`pendulab.sensing.speed_evaluation`.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numba
import numpy as np
from pendulab._compat import moved_names

RPM = 2.0 * math.pi / 60.0
"""One revolution per minute in rad/s."""

#: Zero-speed timeout of the real-time implementation [s] (sec. 3.6).
ZERO_SPEED_TIMEOUT = 0.3

#: Window of the period-based estimator [pulses] (eq. 3.2).
PERIOD_WINDOW = 110

#: Upper speed bound [rpm] of each section of the hybrid's lookup table but the last
#: (sec. 3.4 divides 0-500 rpm into sections; the thesis does not print its bounds).
HYBRID_SECTION_EDGES_RPM: tuple[float, ...] = (
    5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 60.0, 80.0, 100.0, 150.0, 200.0, 250.0, 300.0,
    350.0, 400.0, 450.0,
)  # fmt: skip

#: Window [pulses] of each section, one more entry than the edges (the last covers
#: speeds above 450 rpm). The output of
#: :func:`pendulab.sensing.speed_evaluation.calibrate_window_table` on
#: ``thesis_speed_profile(seed=1)`` read by ``QuadratureEncoder(seed=1)``: a profile and
#: a code wheel other than the ones the tests and the benchmark score on (seed 0), so
#: the score is not fitted to its own test.
HYBRID_WINDOWS: tuple[int, ...] = (2, 2, 2, 2, 2, 2, 3, 4, 8, 12, 20, 30, 40, 60, 70, 100, 100)


@runtime_checkable
class SpeedEstimator(Protocol):
    """What the state estimators need from a speed estimator."""

    counts_per_rev: int

    def update(self, t: np.ndarray, counts: np.ndarray) -> float:
        """Consume one tick of samples; return the speed [rad/s] valid at ``t[-1]``."""
        ...

    def reset(self) -> None:
        """Forget all history; the next sample starts a new acquisition."""
        ...


# ---------------------------------------------------------------------------------------
# Pulse-window estimators: eq. 3.1, 3.2 and 3.3 are one formula with different windows.
# ---------------------------------------------------------------------------------------

# Slots of the packed kernel state (one float and one int array keep the call cheap).
_F_ESTIMATE, _F_LAST_PULSE_TIME, _F_START_TIME = 0, 1, 2
_I_STARTED, _I_LAST_COUNT, _I_PULSES, _I_START_COUNT = 0, 1, 2, 3


@numba.njit(cache=True)
def _pulse_window_kernel(
    t: np.ndarray,
    counts: np.ndarray,
    pulse_times: np.ndarray,
    pulse_counts: np.ndarray,
    fstate: np.ndarray,
    istate: np.ndarray,
    section_edges: np.ndarray,
    section_windows: np.ndarray,
    reference_from_start: bool,
    zero_speed_timeout: float,
    rad_per_count: float,
) -> float:
    """Advance a pulse-window estimator over one tick of samples, in place.

    ``pulse_times``/``pulse_counts`` form a ring buffer of the latest pulses, long enough
    for the largest window plus one. The speed is recomputed only at a pulse (sec. 3.6:
    a change in position is the trigger) and held in between, then zeroed once no pulse
    has come for ``zero_speed_timeout``.
    """
    capacity = pulse_times.size
    first = 0
    if istate[_I_STARTED] == 0:
        # The first sample of an acquisition is its reference; it is not a pulse.
        istate[_I_STARTED] = 1
        istate[_I_LAST_COUNT] = counts[0]
        istate[_I_PULSES] = 0
        istate[_I_START_COUNT] = counts[0]
        fstate[_F_ESTIMATE] = 0.0
        fstate[_F_LAST_PULSE_TIME] = t[0]
        fstate[_F_START_TIME] = t[0]
        first = 1
    for i in range(first, t.size):
        count = counts[i]
        if count != istate[_I_LAST_COUNT]:
            n = istate[_I_PULSES]
            pulse_times[n % capacity] = t[i]
            pulse_counts[n % capacity] = count
            n += 1
            istate[_I_PULSES] = n
            istate[_I_LAST_COUNT] = count
            fstate[_F_LAST_PULSE_TIME] = t[i]
            # Lookup table on the last estimate (sec. 3.4, "a simple if-loop", sec. 3.6).
            speed = abs(fstate[_F_ESTIMATE])
            window = section_windows[section_windows.size - 1]
            for j in range(section_edges.size):
                if speed < section_edges[j]:
                    window = section_windows[j]
                    break
            if window <= n - 1:
                # eq. 3.3 (eq. 3.1 for a window of 1, eq. 3.2 for 110).
                old = (n - 1 - window) % capacity
                fstate[_F_ESTIMATE] = (
                    (count - pulse_counts[old]) * rad_per_count / (t[i] - pulse_times[old])
                )
            elif reference_from_start:
                # Too few pulses, and the missing ones read as the acquisition's start:
                # the start-up drift of the plain period method (sec. 3.3).
                fstate[_F_ESTIMATE] = (
                    (count - istate[_I_START_COUNT])
                    * rad_per_count
                    / (t[i] - fstate[_F_START_TIME])
                )
            elif n >= 2:
                # "Use the maximum memory available" (sec. 3.4): the oldest pulse kept.
                # Here n <= window < capacity, so nothing has been overwritten yet.
                fstate[_F_ESTIMATE] = (
                    (count - pulse_counts[0]) * rad_per_count / (t[i] - pulse_times[0])
                )
        elif t[i] - fstate[_F_LAST_PULSE_TIME] > zero_speed_timeout:
            # No pulse for too long: the shaft is taken to stand still (sec. 3.6).
            fstate[_F_ESTIMATE] = 0.0
    return fstate[_F_ESTIMATE]


class PulseWindowEstimator:
    """Slope over the last ``k`` pulses with ``k`` from a speed lookup table (eq. 3.3).

    The frequency, period and hybrid estimators are this class with different tables;
    use them through :func:`make_speed_estimator` or the subclasses.

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts per revolution (2000 for the HEDL-5640-A13 with x4 decoding).
    section_edges : sequence of float
        Ascending upper speed bounds [rad/s] of the table's sections but the last.
    section_windows : sequence of int
        Window [pulses] per section; one entry more than ``section_edges``.
    reference_from_start : bool
        While fewer pulses than the window exist: if true, the first sample of the
        acquisition stands in for the missing pulses (the plain period method, with its
        start-up drift); if false, the oldest pulse kept is used (the hybrid's rule).
    zero_speed_timeout : float
        Time without a pulse after which the speed reads zero [s] (sec. 3.6).
    """

    def __init__(
        self,
        counts_per_rev: int,
        section_edges: tuple[float, ...] | list[float] | np.ndarray,
        section_windows: tuple[int, ...] | list[int] | np.ndarray,
        *,
        reference_from_start: bool = False,
        zero_speed_timeout: float = ZERO_SPEED_TIMEOUT,
    ) -> None:
        if counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev}")
        edges = np.asarray(section_edges, dtype=np.float64).reshape(-1)
        windows = np.asarray(section_windows, dtype=np.int64).reshape(-1)
        if windows.size != edges.size + 1:
            raise ValueError(
                f"need one window more than section edges, got {windows.size} windows for "
                f"{edges.size} edges"
            )
        if np.any(windows < 1):
            raise ValueError(f"windows must be at least 1 pulse, got {windows.tolist()}")
        if np.any(np.diff(edges) <= 0.0):
            raise ValueError("section edges must be strictly ascending")
        if not zero_speed_timeout > 0.0:
            raise ValueError(f"zero_speed_timeout must be positive, got {zero_speed_timeout}")
        self.counts_per_rev = int(counts_per_rev)
        self.section_edges = edges
        self.section_windows = windows
        self.reference_from_start = bool(reference_from_start)
        self.zero_speed_timeout = float(zero_speed_timeout)
        self._rad_per_count = 2.0 * math.pi / self.counts_per_rev
        capacity = int(windows.max()) + 1
        self._pulse_times = np.zeros(capacity)
        self._pulse_counts = np.zeros(capacity, dtype=np.int64)
        self._fstate = np.zeros(3)
        self._istate = np.zeros(4, dtype=np.int64)

    def reset(self) -> None:
        """Forget all pulses; the next sample starts a new acquisition."""
        self._istate[:] = 0
        self._fstate[:] = 0.0

    def update(self, t: np.ndarray, counts: np.ndarray) -> float:
        """Consume one tick of samples.

        Parameters
        ----------
        t : numpy.ndarray, shape (n,)
            Increasing sample times [s], continuing the previous call's.
        counts : numpy.ndarray of int64, shape (n,)
            Counter readings at those times.

        Returns
        -------
        float
            Speed estimate [rad/s] valid at ``t[-1]``.
        """
        return _pulse_window_kernel(
            t,
            counts,
            self._pulse_times,
            self._pulse_counts,
            self._fstate,
            self._istate,
            self.section_edges,
            self.section_windows,
            self.reference_from_start,
            self.zero_speed_timeout,
            self._rad_per_count,
        )

    @property
    def pulses(self) -> int:
        """Pulses seen since the last reset."""
        return int(self._istate[_I_PULSES])


@numba.njit(cache=True)
def _pulse_window_bank_kernel(
    t: np.ndarray,
    counts: np.ndarray,
    pulse_times: np.ndarray,
    pulse_counts: np.ndarray,
    fstate: np.ndarray,
    istate: np.ndarray,
    section_edges: np.ndarray,
    section_windows: np.ndarray,
    reference_from_start: bool,
    zero_speed_timeout: float,
    rad_per_count: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`_pulse_window_kernel` for each row (encoder) of ``counts``, into ``out``."""
    for k in range(counts.shape[0]):
        out[k] = _pulse_window_kernel(
            t,
            counts[k],
            pulse_times[k],
            pulse_counts[k],
            fstate[k],
            istate[k],
            section_edges,
            section_windows,
            reference_from_start,
            zero_speed_timeout,
            rad_per_count[k],
        )


class PulseWindowBank:
    """Several pulse-window estimators of one table, advanced together by one call.

    The same arithmetic as each estimator's own :meth:`PulseWindowEstimator.update`
    (the same kernel, row by row), for the encoders of one rig read in the same tick:
    one call from Python instead of one per encoder (the call's argument checks cost
    about as much as the kernel's work on a tick of samples). The estimators keep
    working on their own: their state arrays become rows of the bank's, so an
    estimator's :meth:`~PulseWindowEstimator.reset` or ``update`` and the bank's
    ``update`` see the same state.

    Parameters
    ----------
    estimators : sequence of PulseWindowEstimator
        Of one class and table (section edges and windows, start rule, zero-speed
        timeout); their counts per revolution may differ.

    Raises
    ------
    ValueError
        The estimators do not share a table.
    """

    def __init__(self, estimators: list[PulseWindowEstimator] | tuple[PulseWindowEstimator, ...]):
        if not estimators:
            raise ValueError("a bank needs at least one estimator")
        first = estimators[0]
        for e in estimators:
            same = (
                type(e) is type(first)
                and np.array_equal(e.section_edges, first.section_edges)
                and np.array_equal(e.section_windows, first.section_windows)
                and e.reference_from_start == first.reference_from_start
                and e.zero_speed_timeout == first.zero_speed_timeout
            )
            if not same:
                raise ValueError("the estimators of a bank must share one table")
        self.estimators = tuple(estimators)
        self._pulse_times = np.stack([e._pulse_times for e in estimators])
        self._pulse_counts = np.stack([e._pulse_counts for e in estimators])
        self._fstate = np.stack([e._fstate for e in estimators])
        self._istate = np.stack([e._istate for e in estimators])
        for k, e in enumerate(estimators):
            e._pulse_times = self._pulse_times[k]
            e._pulse_counts = self._pulse_counts[k]
            e._fstate = self._fstate[k]
            e._istate = self._istate[k]
        self._rad_per_count = np.array([e._rad_per_count for e in estimators])
        self._table = (
            first.section_edges,
            first.section_windows,
            first.reference_from_start,
            first.zero_speed_timeout,
        )

    def update(self, t: np.ndarray, counts: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Consume one tick of samples of every encoder; speeds [rad/s] into ``out``.

        ``t`` as for :meth:`PulseWindowEstimator.update`; ``counts`` int64 of shape
        ``(len(estimators), t.size)``; ``out`` float of ``len(estimators)``.
        """
        edges, windows, from_start, timeout = self._table
        _pulse_window_bank_kernel(
            t,
            counts,
            self._pulse_times,
            self._pulse_counts,
            self._fstate,
            self._istate,
            edges,
            windows,
            from_start,
            timeout,
            self._rad_per_count,
            out,
        )
        return out


class FrequencySpeedEstimator(PulseWindowEstimator):
    """Digital derivative between consecutive pulses, eq. 3.1 (sec. 3.2).

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts per revolution.
    zero_speed_timeout : float
        Time without a pulse after which the speed reads zero [s] (sec. 3.6).
    """

    def __init__(self, counts_per_rev: int, *, zero_speed_timeout: float = ZERO_SPEED_TIMEOUT):
        super().__init__(counts_per_rev, (), (1,), zero_speed_timeout=zero_speed_timeout)


class PeriodSpeedEstimator(PulseWindowEstimator):
    """Slope over a fixed number of pulses, eq. 3.2 (sec. 3.3).

    Until ``window`` pulses exist the acquisition's first sample takes the place of the
    missing ones, which reproduces the start-up drift the thesis reports.

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts per revolution.
    window : int
        Pulses in the window (110 in eq. 3.2).
    zero_speed_timeout : float
        Time without a pulse after which the speed reads zero [s] (sec. 3.6).
    """

    def __init__(
        self,
        counts_per_rev: int,
        *,
        window: int = PERIOD_WINDOW,
        zero_speed_timeout: float = ZERO_SPEED_TIMEOUT,
    ) -> None:
        super().__init__(
            counts_per_rev,
            (),
            (window,),
            reference_from_start=True,
            zero_speed_timeout=zero_speed_timeout,
        )


class HybridSpeedEstimator(PulseWindowEstimator):
    """Moving average with a floating window, eq. 3.3 (sec. 3.4, 3.6): the thesis's method.

    The window for each new pulse comes from a lookup table on the last estimate; when
    it asks for more pulses than have been seen, the oldest one is used ("maximum memory
    available"); a pulse-free 0.3 s sets the speed to zero.

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts per revolution.
    section_edges_rpm : sequence of float
        Ascending upper speed bounds [rpm] of the table's sections but the last.
    windows : sequence of int
        Window [pulses] per section, 2 to 120 in the thesis; one more than the edges.
    zero_speed_timeout : float
        Time without a pulse after which the speed reads zero [s] (sec. 3.6).
    """

    def __init__(
        self,
        counts_per_rev: int,
        *,
        section_edges_rpm: tuple[float, ...] | list[float] = HYBRID_SECTION_EDGES_RPM,
        windows: tuple[int, ...] | list[int] = HYBRID_WINDOWS,
        zero_speed_timeout: float = ZERO_SPEED_TIMEOUT,
    ) -> None:
        super().__init__(
            counts_per_rev,
            np.asarray(section_edges_rpm, dtype=float) * RPM,
            windows,
            zero_speed_timeout=zero_speed_timeout,
        )


# ---------------------------------------------------------------------------------------
# Tracking estimator: a small Kalman filter on the count stream.
# ---------------------------------------------------------------------------------------

# Slots of the packed filter state: x = (angle, speed, acceleration) in counts, counts/s,
# counts/s^2, then the symmetric covariance P, then bookkeeping.
_X_P, _X_V, _X_A = 0, 1, 2
_P00, _P01, _P02, _P11, _P12, _P22 = 3, 4, 5, 6, 7, 8
_K_LAST_TIME, _K_STARTED, _K_LAST_COUNT, _K_LAST_EDGE_TIME = 9, 10, 11, 12
_TRACKING_STATE_SIZE = 13

#: Variance of a position known only to lie within one count [counts^2]: what the
#: counter alone says, so the filter's position variance never exceeds it.
_POSITION_VARIANCE_CAP = 1.0 / 12.0


@numba.njit(cache=True, inline="always")
def _scalar_update(
    x0: float,
    x1: float,
    x2: float,
    p00: float,
    p01: float,
    p02: float,
    p11: float,
    p12: float,
    p22: float,
    h0: float,
    h1: float,
    h2: float,
    z: float,
    r: float,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Kalman update of the 3-state filter by one scalar measurement ``z = H x + v``.

    ``H = (h0, h1, h2)``, ``var(v) = r``; returns the updated ``x`` and upper triangle
    of ``P``.
    """
    ph0 = h0 * p00 + h1 * p01 + h2 * p02
    ph1 = h0 * p01 + h1 * p11 + h2 * p12
    ph2 = h0 * p02 + h1 * p12 + h2 * p22
    inv_s = 1.0 / (h0 * ph0 + h1 * ph1 + h2 * ph2 + r)
    innovation = z - (h0 * x0 + h1 * x1 + h2 * x2)
    k0 = ph0 * inv_s
    k1 = ph1 * inv_s
    k2 = ph2 * inv_s
    return (
        x0 + k0 * innovation,
        x1 + k1 * innovation,
        x2 + k2 * innovation,
        p00 - k0 * ph0,
        p01 - k0 * ph1,
        p02 - k0 * ph2,
        p11 - k1 * ph1,
        p12 - k1 * ph2,
        p22 - k2 * ph2,
    )


@numba.njit(cache=True)
def _tracking_kernel(
    t: np.ndarray,
    counts: np.ndarray,
    s: np.ndarray,
    jerk_psd: float,
    reference_speed: float,
    floor_speed: float,
    edge_variance: float,
    edge_spacing_max: float,
    bound_variance: float,
    speed_bound_spread: float,
    initial_speed_variance: float,
    initial_acceleration_variance: float,
    manoeuvre_threshold: float,
) -> float:
    """Run the tracking Kalman filter over one tick of samples, in place; speed in counts/s.

    Model: constant acceleration driven by white jerk. Its density is ``jerk_psd``
    [counts^2/s^5] at ``reference_speed`` and scales with the square of the estimated
    speed, held at ``floor_speed`` or above. Measurements, per sample:

    * the counter moved up to ``n``: edge ``n`` passed during the last sample period, so
      the angle half a period ago was ``n`` (edge placement error ``edge_variance``,
      plus the timing spread ``(v dt)^2 / 12`` of a uniformly placed crossing);
    * it moved down to ``n``: likewise with edge ``n + 1``;
    * it did not move but the predicted angle left ``[n, n + 1]``: the nearer bound,
      with ``bound_variance``;
    * it did not move and the angle variance has grown past that of a uniform spread
      over one count (1/12): the count's middle with that variance, so that the filter
      never knows the angle worse than the counter does;
    * it has not moved for ``T`` since the last edge although the speed estimate would
      have carried the shaft across the next edge (``|v| T > edge_spacing_max``): the
      speed is pulled to ``edge_spacing_max / T`` with a spread of
      ``speed_bound_spread`` of that value. This is the bound a pulse-timing method
      has while it waits for the next pulse; it brings the estimate to zero at
      standstill and takes the place of the hybrid's fixed 0.3 s timeout.

    Otherwise the filter coasts on its model. An edge whose normalised innovation
    squared exceeds ``manoeuvre_threshold`` inflates the covariance first (see the
    loop). Speed and acceleration variances are capped at their priors; with the
    count's-middle rule this keeps a long standstill from growing the covariance without
    bound. The covariance is kept as six scalars: a 3x3 filter is cheaper unrolled than
    with small-array allocations in the loop.
    """
    first = 0
    if s[_K_STARTED] == 0.0:
        s[_K_STARTED] = 1.0
        s[_K_LAST_TIME] = t[0]
        s[_K_LAST_EDGE_TIME] = t[0]
        s[_K_LAST_COUNT] = counts[0]
        s[_X_P] = counts[0] + 0.5  # the middle of the count's interval
        s[_X_V] = 0.0
        s[_X_A] = 0.0
        s[_P00] = _POSITION_VARIANCE_CAP
        s[_P01] = 0.0
        s[_P02] = 0.0
        s[_P11] = initial_speed_variance
        s[_P12] = 0.0
        s[_P22] = initial_acceleration_variance
        first = 1
    x0, x1, x2 = s[_X_P], s[_X_V], s[_X_A]
    p00, p01, p02, p11, p12, p22 = s[_P00], s[_P01], s[_P02], s[_P11], s[_P12], s[_P22]
    last_time = s[_K_LAST_TIME]
    last_count = s[_K_LAST_COUNT]
    last_edge_time = s[_K_LAST_EDGE_TIME]
    for i in range(first, t.size):
        dt = t[i] - last_time
        last_time = t[i]
        dt2 = dt * dt
        dt3 = dt2 * dt
        h = 0.5 * dt2
        # Jerk density scaled with the speed: a slowly creeping shaft is not expected to
        # manoeuvre like one reversing from 500 rpm, and at low speed, where edges are
        # far apart, an agile model would wander between them.
        scale = max(abs(x1), floor_speed) / reference_speed
        q = jerk_psd * scale * scale
        # Predict: x <- F x, P <- F P F' + Q, F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]].
        x0 += dt * x1 + h * x2
        x1 += dt * x2
        r00 = p00 + dt * p01 + h * p02
        r01 = p01 + dt * p11 + h * p12
        r02 = p02 + dt * p12 + h * p22
        r11 = p11 + dt * p12
        r12 = p12 + dt * p22
        p00 = r00 + dt * r01 + h * r02 + q * dt3 * dt2 / 20.0
        p01 = r01 + dt * r02 + q * dt2 * dt2 / 8.0
        p02 = r02 + q * dt3 / 6.0
        p11 = r11 + dt * r12 + q * dt3 / 3.0
        p12 = r12 + q * dt2 / 2.0
        p22 = p22 + q * dt
        # Never less sure of speed and acceleration than at the start: a long standstill
        # brings no edges, and the variances would otherwise grow without bound. Scaling
        # a row and column together keeps P positive semi-definite and the correlations.
        if p11 > initial_speed_variance:
            g = math.sqrt(initial_speed_variance / p11)
            p11 = initial_speed_variance
            p01 *= g
            p12 *= g
        if p22 > initial_acceleration_variance:
            g = math.sqrt(initial_acceleration_variance / p22)
            p22 = initial_acceleration_variance
            p02 *= g
            p12 *= g
        count = counts[i]
        if count != last_count:
            # An edge: at the middle of the sample period the angle was on it.
            edge = float(count) if count > last_count else float(count + 1)
            r = edge_variance + x1 * x1 * dt2 / 12.0
            h1 = -0.5 * dt
            h2 = 0.125 * dt2
            # Manoeuvre detection: an edge far outside what the model predicts (normalised
            # innovation squared above the threshold) means the shaft did something the
            # jerk model does not expect, e.g. a start from rest or a voltage step. The
            # covariance is then inflated to bring the innovation to about the threshold, so
            # the filter trusts the new edge instead of its stale motion model.
            ph0 = p00 + h1 * p01 + h2 * p02
            ph1 = p01 + h1 * p11 + h2 * p12
            ph2 = p02 + h1 * p12 + h2 * p22
            innovation = edge - (x0 + h1 * x1 + h2 * x2)
            predicted_variance = ph0 + h1 * ph1 + h2 * ph2
            nis = innovation * innovation / (predicted_variance + r)
            if nis > manoeuvre_threshold:
                inflation = nis / manoeuvre_threshold
                p00 *= inflation
                p01 *= inflation
                p02 *= inflation
                p11 *= inflation
                p12 *= inflation
                p22 *= inflation
            x0, x1, x2, p00, p01, p02, p11, p12, p22 = _scalar_update(
                x0, x1, x2, p00, p01, p02, p11, p12, p22, 1.0, h1, h2, edge, r
            )
            last_edge_time = t[i] - 0.5 * dt
            last_count = count
        else:
            if x0 < count or x0 > count + 1:
                bound = float(count) if x0 < count else float(count + 1)
                x0, x1, x2, p00, p01, p02, p11, p12, p22 = _scalar_update(
                    x0, x1, x2, p00, p01, p02, p11, p12, p22, 1.0, 0.0, 0.0, bound, bound_variance
                )
            elif p00 > _POSITION_VARIANCE_CAP:
                # Less sure of the angle than the counter itself: take the count's middle
                # with its uniform spread, which is what the counter says.
                x0, x1, x2, p00, p01, p02, p11, p12, p22 = _scalar_update(
                    x0,
                    x1,
                    x2,
                    p00,
                    p01,
                    p02,
                    p11,
                    p12,
                    p22,
                    1.0,
                    0.0,
                    0.0,
                    count + 0.5,
                    _POSITION_VARIANCE_CAP,
                )
            since_edge = t[i] - last_edge_time
            if abs(x1) * since_edge > edge_spacing_max:
                limit = math.copysign(edge_spacing_max / since_edge, x1)
                x0, x1, x2, p00, p01, p02, p11, p12, p22 = _scalar_update(
                    x0,
                    x1,
                    x2,
                    p00,
                    p01,
                    p02,
                    p11,
                    p12,
                    p22,
                    0.0,
                    1.0,
                    0.0,
                    limit,
                    (speed_bound_spread * limit) ** 2,
                )
    s[_X_P], s[_X_V], s[_X_A] = x0, x1, x2
    s[_P00], s[_P01], s[_P02], s[_P11], s[_P12], s[_P22] = p00, p01, p02, p11, p12, p22
    s[_K_LAST_TIME] = last_time
    s[_K_LAST_COUNT] = last_count
    s[_K_LAST_EDGE_TIME] = last_edge_time
    return x1


class TrackingSpeedEstimator:
    """Kalman tracking filter of angle, speed and acceleration on every count sample.

    Where the pulse methods difference two quantised pulse times, this filter predicts
    the angle with a constant-acceleration model and corrects it at every sample: by an
    edge's position when the count changes, by the count's bounds when the prediction
    leaves them, by the pulse-timing bound on the speed when an edge is overdue, by
    nothing otherwise. Its gain follows the evidence: high right after a long pulse-free
    stretch, low at high speed where nearly every sample brings an edge. The triple
    integrator follows speed ramps without the lag of a window.

    Two adaptations keep one tuning usable from standstill to 500 rpm. The jerk density
    scales with the square of the speed: a shaft creeping at a few rpm is not expected
    to manoeuvre like one reversing from 500 rpm, and an agile model would wander
    between its sparse edges. And an edge far from the prediction (a start from rest, a
    voltage step) inflates the covariance before it is used, so the filter follows the
    edges rather than its model until the model catches up.

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts per revolution.
    jerk_psd : float
        Density of the white jerk that drives the model at ``reference_speed_rpm``
        [rad^2/s^5]; larger follows faster manoeuvres and passes more quantisation
        noise. The default was chosen on the 0.2-2 Hz, 500 rpm profiles of
        :func:`pendulab.sensing.speed_evaluation.thesis_speed_profile` (seeds other than
        the scored one), a 0.5-5 Hz band, speed steps, creeping and standstill
        (``bench/speed_estimation.py``).
    reference_speed_rpm : float
        Speed at which the jerk density is ``jerk_psd`` [rpm]; it scales with the square
        of the estimated speed.
    floor_speed_rpm : float
        Speed below which the jerk density stops shrinking [rpm].
    pulse_width_error_deg : float
        Largest edge displacement [electrical degrees] (+/-5 for the HEDL-5640-A13,
        sec. 3.1); taken as uniform, so its variance is ``(e/90)^2 / 3`` counts^2, and
        consecutive edges are at most ``1 + 2 e/90`` counts apart.
    bound_variance : float
        Variance [counts^2] of the pseudo-measurement that pulls a prediction back into
        the current count.
    speed_bound_spread : float
        Relative spread of the pulse-timing speed bound.
    initial_speed_std : float
        Prior spread of the speed at the first sample [rad/s]; also its cap.
    initial_acceleration_std : float
        Prior spread of the acceleration at the first sample [rad/s^2]; also its cap.
    manoeuvre_threshold : float
        Normalised innovation squared of an edge above which the covariance is inflated
        (4: a two-sigma surprise).
    """

    def __init__(
        self,
        counts_per_rev: int,
        *,
        jerk_psd: float = 3.0e4,
        reference_speed_rpm: float = 500.0,
        floor_speed_rpm: float = 1.0,
        pulse_width_error_deg: float = 5.0,
        bound_variance: float = 1.0 / 12.0,
        speed_bound_spread: float = 0.3,
        initial_speed_std: float = 60.0,
        initial_acceleration_std: float = 1.0e3,
        manoeuvre_threshold: float = 4.0,
    ) -> None:
        if counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev}")
        if not jerk_psd > 0.0:
            raise ValueError(f"jerk_psd must be positive, got {jerk_psd}")
        if not 0.0 < floor_speed_rpm <= reference_speed_rpm:
            raise ValueError(
                "need 0 < floor_speed_rpm <= reference_speed_rpm, got "
                f"{floor_speed_rpm}, {reference_speed_rpm}"
            )
        if not 0.0 <= pulse_width_error_deg < 45.0:
            raise ValueError(
                f"pulse_width_error_deg must be in [0, 45), got {pulse_width_error_deg}"
            )
        if not (bound_variance > 0.0 and speed_bound_spread > 0.0):
            raise ValueError("bound_variance and speed_bound_spread must be positive")
        if not manoeuvre_threshold > 0.0:
            raise ValueError(f"manoeuvre_threshold must be positive, got {manoeuvre_threshold}")
        self.counts_per_rev = int(counts_per_rev)
        counts_per_rad = self.counts_per_rev / (2.0 * math.pi)
        # The filter works in counts, where the measurement noise is a fixed number.
        self._jerk_psd = float(jerk_psd) * counts_per_rad**2
        self._reference_speed = reference_speed_rpm * RPM * counts_per_rad
        self._floor_speed = floor_speed_rpm * RPM * counts_per_rad
        max_offset = pulse_width_error_deg / 90.0  # counts, as in encoders.py
        self._edge_variance = max_offset**2 / 3.0
        self._edge_spacing_max = 1.0 + 2.0 * max_offset
        self._bound_variance = float(bound_variance)
        self._speed_bound_spread = float(speed_bound_spread)
        self._initial_speed_variance = (initial_speed_std * counts_per_rad) ** 2
        self._initial_acceleration_variance = (initial_acceleration_std * counts_per_rad) ** 2
        self._manoeuvre_threshold = float(manoeuvre_threshold)
        self._rad_per_count = 1.0 / counts_per_rad
        self._state = np.zeros(_TRACKING_STATE_SIZE)

    def reset(self) -> None:
        """Forget the filter state; the next sample initialises it at rest."""
        self._state[:] = 0.0

    def update(self, t: np.ndarray, counts: np.ndarray) -> float:
        """Consume one tick of samples.

        Parameters
        ----------
        t : numpy.ndarray, shape (n,)
            Increasing sample times [s], continuing the previous call's.
        counts : numpy.ndarray of int64, shape (n,)
            Counter readings at those times.

        Returns
        -------
        float
            Speed estimate [rad/s] valid at ``t[-1]``.
        """
        speed = _tracking_kernel(
            t,
            counts,
            self._state,
            self._jerk_psd,
            self._reference_speed,
            self._floor_speed,
            self._edge_variance,
            self._edge_spacing_max,
            self._bound_variance,
            self._speed_bound_spread,
            self._initial_speed_variance,
            self._initial_acceleration_variance,
            self._manoeuvre_threshold,
        )
        return speed * self._rad_per_count

    @property
    def angle(self) -> float:
        """Filtered shaft angle at the last sample [rad] (counter zero reads 0.5 count)."""
        return float(self._state[_X_P]) * self._rad_per_count

    @property
    def acceleration(self) -> float:
        """Filtered acceleration at the last sample [rad/s^2]."""
        return float(self._state[_X_A]) * self._rad_per_count


# ---------------------------------------------------------------------------------------
# Registry.
# ---------------------------------------------------------------------------------------

_ESTIMATORS: dict[str, type] = {
    "frequency": FrequencySpeedEstimator,
    "period": PeriodSpeedEstimator,
    "hybrid": HybridSpeedEstimator,
    "tracking": TrackingSpeedEstimator,
}

#: Names accepted by :func:`make_speed_estimator`.
ESTIMATOR_NAMES: tuple[str, ...] = tuple(_ESTIMATORS)

#: The estimator the rigs' state estimators use: lower error than the thesis's hybrid at
#: lower lag (``bench/speed_estimation.py``).
DEFAULT_ESTIMATOR: str = "tracking"


def make_speed_estimator(name: str, counts_per_rev: int, **options: Any) -> SpeedEstimator:
    """Build a speed estimator by name.

    Parameters
    ----------
    name : str
        One of :data:`ESTIMATOR_NAMES`.
    counts_per_rev : int
        Encoder counts per revolution.
    **options
        Keyword arguments of the estimator's class.

    Returns
    -------
    SpeedEstimator
    """
    try:
        cls = _ESTIMATORS[name]
    except KeyError:
        raise ValueError(
            f"unknown speed estimator {name!r}; choose one of {ESTIMATOR_NAMES}"
        ) from None
    return cls(counts_per_rev, **options)


# ---------------------------------------------------------------------------------------
# Old names of the evaluation tools (deprecated).
# ---------------------------------------------------------------------------------------

#: Names that moved to :mod:`pendulab.sensing.speed_evaluation`; the old names here go
#: in the next release.
_MOVED_TO_EVALUATION = frozenset(
    {
        "CALIBRATION_WINDOWS",
        "RELATIVE_ERROR_FLOOR",
        "alignment_lag",
        "calibrate_window_table",
        "evaluate",
        "integrate_speed",
        "relative_error",
        "run_estimator",
        "simulate",
        "thesis_speed_profile",
    }
)


__getattr__ = moved_names(
    __name__, dict.fromkeys(_MOVED_TO_EVALUATION, "pendulab.sensing.speed_evaluation")
)
