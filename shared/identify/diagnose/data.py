"""Settings and data preparation (smoothing, noise, windows, the held-out split) and
simulation of a model against a run (windowed and free), residuals, the gravity
angle's zero and fit %."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pendulab.logs.runs import Run
from pendulab.plant.params import ParameterError
from pendulab.sensing import augmented as augment
from pendulab.sensing.augmented import AugmentedModel

#: Length of the windows each simulated from the measured state [s], per rig.
DEFAULT_WINDOW = {"pendulum": 2.0, "furuta": 1.0, "hbridge": 1.0}
#: Span of the Savitzky-Golay fit that smooths the angles and takes their speeds [s].
SMOOTHING_SPAN = 0.06

#: The measured channel whose absolute angle gravity sees (its zero is fitted).
GRAVITY_CHANNEL = {"pendulum": 0, "furuta": 1, "hbridge": 2}
#: Largest gravity-angle offset the fit considers [rad], and its unit in the solver.
MAX_ZERO = 0.05
ZERO_UNIT = 0.01


@dataclass(frozen=True)
class Settings:
    """Knobs of the diagnosis (the defaults are what the tests and benchmark use).

    Attributes
    ----------
    window : float or None
        Window length [s]; ``None`` for :data:`DEFAULT_WINDOW`.
    holdout : float
        Fraction of the run, at its end, kept for confirmation.
    fit_rate : float
        Residual samples per second and channel that enter the fit and the scores.
    evidence : float
        BIC decrease a candidate needs (10: "very strong" on Kass and Raftery's scale).
    min_heldout_gain : float
        Fraction of the nominal model's held-out residual energy the winner must remove.
    noise_factor : float
        The energy it removes must exceed this many times the held-out noise energy.
    grid_points : int
        First guesses per parameter.
    max_nfev : int
        Least-squares evaluations per candidate after the grid.
    exclude_blind_zone : bool
        Furuta: leave out pendulum readings in the potentiometer's blind zone (seed
        001 sec. 4.1: random readings there).
    """

    window: float | None = None
    holdout: float = 0.3
    fit_rate: float = 100.0
    evidence: float = 10.0
    min_heldout_gain: float = 0.3
    noise_factor: float = 1.0
    grid_points: int = 8
    max_nfev: int = 30
    exclude_blind_zone: bool = True


# ------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Prepared:
    """A run made ready for simulation and fitting.

    Attributes
    ----------
    run : Run
    y : numpy.ndarray, shape (n, n_measured)
        Measured channels.
    angles, speeds, accelerations : numpy.ndarray, shape (n, n_measured)
        Savitzky-Golay smoothed channels and their first two derivatives.
    directions : numpy.ndarray, shape (n, n_measured)
        Sign of each channel's last clear motion
        (:func:`pendulab.sensing.augmented.motion_directions`).
    inputs : numpy.ndarray, shape (n, n_inputs)
    valid : numpy.ndarray of bool, shape (n, n_measured)
        Samples that count in residuals.
    scale : numpy.ndarray, shape (n_measured,)
        Per-channel normalisation of residuals: the RMS excursion of the channel within
        a window (at least ten times its noise).
    noise : numpy.ndarray, shape (n_measured,)
        Per-channel noise RMS: measured minus smoothed.
    starts, stops : numpy.ndarray of int
        The windows.
    train : numpy.ndarray of bool
        Windows of the fitting part (the rest are held out).
    window : float
        Nominal window length [s].
    stride : int
        Every ``stride``-th sample of a window enters the fit (:attr:`Settings.fit_rate`).
    """

    run: Run
    y: np.ndarray
    angles: np.ndarray
    speeds: np.ndarray
    accelerations: np.ndarray
    directions: np.ndarray
    inputs: np.ndarray
    valid: np.ndarray
    scale: np.ndarray
    noise: np.ndarray
    starts: np.ndarray
    stops: np.ndarray
    train: np.ndarray
    window: float
    stride: int

    def windows(self, part: str) -> tuple[np.ndarray, np.ndarray]:
        """``starts, stops`` of the ``"train"``, ``"holdout"`` or ``"all"`` windows."""
        pick = {"train": self.train, "holdout": ~self.train, "all": np.ones_like(self.train)}[part]
        return self.starts[pick], self.stops[pick]

    def samples(self, part: str) -> np.ndarray:
        """Indices of the residual samples of a part (every ``stride``-th, windows' own)."""
        starts, stops = self.windows(part)
        if starts.size == 0:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(
            [np.arange(a, b, self.stride) for a, b in zip(starts, stops, strict=True)]
        )


def _smoothing_span(n: int, dt: float) -> int:
    span = max(5, round(SMOOTHING_SPAN / dt) | 1)
    span = min(span, n - 1 if (n - 1) % 2 else n - 2)
    if span < 5:
        raise ParameterError(f"the run is too short to smooth ({n} samples)")
    return span


def _savgol(y: np.ndarray, dt: float, deriv: int) -> np.ndarray:
    from scipy.signal import savgol_filter

    span = _smoothing_span(y.shape[0], dt)
    return savgol_filter(y, span, 3, deriv=deriv, delta=dt, axis=0, mode="interp")


#: Largest change of a potentiometer reading between samples that is still the
#: pendulum's own motion [rad] (60 rad/s at 200 Hz).
POT_MAX_STEP = 0.3
#: Fewest consecutive mutually consistent readings that count as the pendulum's path:
#: a random blind-zone reading lands within POT_MAX_STEP of the one before with odds
#: of about 1 in 10, so four such steps in a row by chance are about 1 in 10^4.
POT_MIN_RUN = 5


def potentiometer_path(beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Furuta pendulum's path from its potentiometer readings, and which are real.

    In the potentiometer's blind zone the reading is random over the whole turn (seed
    001 sec. 4.1), so most such readings do not even look like the zone, and a record
    unwrapped across it (the run-file format's ``beta``) can gain or lose a whole turn
    there. The pendulum's own readings change by less than :data:`POT_MAX_STEP` from one
    sample to the next, modulo a turn; a random one rarely does. So the path is made of
    the runs of at least :data:`POT_MIN_RUN` readings outside the zone (with a margin)
    that do, each unwrapped within itself and then moved by the whole turns that bring
    its first reading nearest the last one before the gap (the pendulum moves less than
    half a turn while it crosses or turns back inside a 20 degree zone). Readings
    outside those runs are not real; they are replaced by the straight line between
    their neighbours (for the smoothing) and marked so.

    Returns
    -------
    path : numpy.ndarray
        The angle [rad], in the reading's frame, continuous.
    real : numpy.ndarray of bool
        Which readings are the pendulum's own.
    """
    from pendulab.sensing.encoders import Potentiometer

    beta = np.asarray(beta, dtype=float)
    pot = Potentiometer()
    half = 0.5 * math.radians(pot.blind_zone_deg + 10.0)  # the zone and 5 degrees each side
    off = np.remainder(beta - pot.blind_zone_centre + math.pi, 2 * math.pi) - math.pi
    outside = np.abs(off) > half
    step = np.remainder(np.diff(beta) + math.pi, 2 * math.pi) - math.pi
    smooth = (np.abs(step) < POT_MAX_STEP) & outside[:-1] & outside[1:]
    real = np.zeros(beta.size, dtype=bool)
    path = beta.copy()
    k, last = 0, None
    while k < smooth.size:
        if not smooth[k]:
            k += 1
            continue
        end = k
        while end < smooth.size and smooth[end]:
            end += 1
        # readings k..end are consistent step by step
        if end - k + 1 >= POT_MIN_RUN:
            run = beta[k] + np.concatenate(([0.0], np.cumsum(step[k:end])))
            if last is not None:
                run -= 2 * math.pi * round((run[0] - last) / (2 * math.pi))
            path[k : end + 1] = run
            real[k : end + 1] = True
            last = run[-1]
        k = end + 1
    if real.any() and not real.all():
        idx = np.flatnonzero(real)
        path[~real] = np.interp(np.flatnonzero(~real), idx, path[idx])
    return path, real


def _windows(
    n: int, dt: float, per_window: int, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Back-to-back windows of about ``per_window`` samples, starting at quiet moments.

    A window's initial state comes from the smoothed measurement, which is poor at
    the record's ends (the derivative is an extrapolation there) and around a
    direction reversal (a joint crossing its backlash moves while its encoder stands
    still; stiction switches there). So the first window starts where the smoothing
    is centred, and each start moves forward, by up to a quarter window, to the first
    sample with no reversal of any channel within a smoothing span.
    """
    span = _smoothing_span(n, dt)
    flips = np.zeros(n, dtype=bool)
    flips[1:] = np.any(directions[1:] * directions[:-1] < 0, axis=1)
    near = np.convolve(flips.astype(float), np.ones(2 * span + 1), mode="same") > 0
    per_window = max(2, per_window)
    starts = []
    k = span // 2
    while k < n - per_window // 2:
        quiet = np.flatnonzero(~near[k : min(n, k + per_window // 4 + 1)])
        start = k + int(quiet[0]) if quiet.size else k
        starts.append(start)
        k = start + per_window
    begin = np.array(starts, dtype=np.int64)
    end = np.append(begin[1:], n).astype(np.int64)
    return begin, end


def prepare(run: Run, rig: str, settings: Settings = Settings()) -> Prepared:
    """Smooth a run, estimate its noise, cut it into windows, split off the held-out part.

    Parameters
    ----------
    run : Run
    rig : str
    settings : Settings

    Returns
    -------
    Prepared

    Raises
    ------
    ParameterError
        The run is shorter than two windows, or its rig is another.
    """
    if run.rig != rig:
        raise ParameterError(f"{run.source}: a {run.rig} run, not {rig}")
    window = settings.window or DEFAULT_WINDOW[rig]
    dt = run.sample_period
    n = len(run)
    y = run.measured
    if run.duration < 2 * window:
        raise ParameterError(
            f"{run.source}: {run.duration:.3g} s is too short; diagnose needs at least two "
            f"windows of {window:g} s (--window)"
        )
    valid = np.ones_like(y, dtype=bool)
    if rig == "furuta" and settings.exclude_blind_zone:
        y = y.copy()
        y[:, 1], valid[:, 1] = potentiometer_path(y[:, 1])
    angles = _savgol(y, dt, 0)
    speeds = _savgol(y, dt, 1)
    accelerations = _savgol(y, dt, 2)
    noise = np.array(
        [
            np.sqrt(np.mean((y[valid[:, j], j] - angles[valid[:, j], j]) ** 2))
            for j in range(y.shape[1])
        ]
    )
    directions = augment.motion_directions(speeds)
    starts, stops = _windows(n, dt, round(window / dt), directions)
    split = run.t[0] + (1.0 - settings.holdout) * run.duration
    train = run.t[stops - 1] <= split + 0.5 * dt
    if train.all() or not train.any():
        raise ParameterError(
            f"{run.source}: too short to hold out {settings.holdout:.0%} with {window:g} s windows"
        )
    excursion = np.zeros(y.shape[1])
    count = 0
    for a, b in zip(starts, stops, strict=True):
        excursion += np.sum((y[a:b] - y[a]) ** 2, axis=0)
        count += b - a
    scale = np.maximum(np.sqrt(excursion / count), 10.0 * noise)
    scale = np.maximum(scale, 1e-9)
    stride = max(1, round(1.0 / (settings.fit_rate * dt)))
    return Prepared(
        run,
        y,
        angles,
        speeds,
        accelerations,
        directions,
        run.inputs,
        valid,
        scale,
        noise,
        starts,
        stops,
        train,
        window,
        stride,
    )


# ------------------------------------------------------------------------- simulation


def _zeroed(prep: Prepared, zero: float) -> np.ndarray:
    angles = prep.angles.copy()
    angles[:, GRAVITY_CHANNEL[prep.run.rig]] += zero
    return angles


def simulate_windows(
    model: AugmentedModel, prep: Prepared, part: str = "all", zero: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Simulated channels over the windows of a part, each from the measured state.

    Parameters
    ----------
    model : AugmentedModel
    prep : Prepared
    part : {"all", "train", "holdout"}
    zero : float
        The gravity angle's offset: the model's angle is the measured one plus ``zero``
        [rad] (an encoder's zero is never exactly the hanging position, and a counter
        that reads whole counts sits half a count below the shaft on average).

    Returns
    -------
    simulated : numpy.ndarray, shape (n, n_measured)
        In the measurement's frame; zero outside the part's windows.
    covered : numpy.ndarray of bool, shape (n,)
        Samples inside the part's windows.
    """
    starts, stops = prep.windows(part)
    angles = _zeroed(prep, zero)
    x0s, offsets = model.initial_states(
        angles[starts], prep.speeds[starts], prep.directions[starts]
    )
    states = model.simulate(prep.run.t, prep.inputs, x0s, starts, stops)
    covered = np.zeros(len(prep.run), dtype=bool)
    for a, b in zip(starts, stops, strict=True):
        covered[a:b] = True
    sim = model.measure(states, starts, stops, offsets)
    sim[covered, GRAVITY_CHANNEL[prep.run.rig]] -= zero
    return sim, covered


def simulate_free(model: AugmentedModel, prep: Prepared, zero: float = 0.0) -> np.ndarray:
    """Simulated channels over the whole run from its initial state (step 1)."""
    angles = _zeroed(prep, zero)
    x0s, offsets = model.initial_states(angles[:1], prep.speeds[:1], prep.directions[:1])
    states = model.simulate(prep.run.t, prep.inputs, x0s)
    sim = model.measure(states, offsets=offsets)
    sim[:, GRAVITY_CHANNEL[prep.run.rig]] -= zero
    return sim


def residuals(model: AugmentedModel, prep: Prepared, part: str, zero: float = 0.0) -> np.ndarray:
    """Normalised windowed residuals of a part at the fit's samples, ``(m, n_measured)``."""
    sim, _ = simulate_windows(model, prep, part, zero)
    idx = prep.samples(part)
    r = (sim[idx] - prep.y[idx]) / prep.scale
    r[~prep.valid[idx]] = 0.0
    return np.nan_to_num(r, nan=1e3, posinf=1e3, neginf=-1e3)


def fit_zero(model: AugmentedModel, prep: Prepared, settings: Settings) -> float:
    """The gravity angle's offset that fits ``model`` best on the training windows [rad]."""
    from scipy.optimize import least_squares

    solution = least_squares(
        lambda z: residuals(model, prep, "train", ZERO_UNIT * float(z[0])).ravel(),
        np.zeros(1),
        bounds=(-MAX_ZERO / ZERO_UNIT, MAX_ZERO / ZERO_UNIT),
        diff_step=1e-3,
        max_nfev=settings.max_nfev,
    )
    return ZERO_UNIT * float(solution.x[0])


def fit_percent(y: np.ndarray, sim: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """``100 (1 - NRMSE)`` per channel, ``NRMSE = |y - sim| / |y - mean(y)|``."""
    if valid is None:
        valid = np.ones_like(y, dtype=bool)
    out = np.empty(y.shape[1])
    for j in range(y.shape[1]):
        v = valid[:, j]
        spread = np.linalg.norm(y[v, j] - np.mean(y[v, j]))
        err = np.linalg.norm(y[v, j] - sim[v, j])
        out[j] = 100.0 * (1.0 - err / spread) if spread > 0 else (100.0 if err == 0 else -np.inf)
    return out
