"""Model-discrepancy diagnosis: where the nominal model misses a run, and which effect it lacks.

``pendulab diagnose RUN --rig R --params P`` (``docs/diagnose.md``):

1. **Simulate** the nominal model with the run's recorded inputs from the run's
   initial state (positions from the first samples, speeds from a Savitzky-Golay
   derivative); residual = measured - simulated, per measured channel; fit % =
   ``100 (1 - NRMSE)`` with ``NRMSE = |y - y_sim| / |y - mean(y)|`` (MATLAB's
   ``compare``). The zero of the angle gravity acts on (an encoder's zero is never
   exactly the hanging position, and a counter sits half a count below the shaft on
   average) is fitted with it, as a nuisance parameter.
2. **Localise**: the run is cut into back-to-back windows, each simulated from the
   measured state at its start (so an unstable or chaotic model cannot run away); the
   half-second stretches holding most of this windowed residual are the time windows.
   The operating conditions (near-zero speed, direction reversals, input off, small
   and large inputs, after input steps, large accelerations, high speed) are judged
   on the equation error (measured minus modelled acceleration at the measured state),
   which, unlike a simulated output, does not accumulate: a condition holding a larger
   share of it than of the time is where the model's forces are wrong.
3. **Name the effect**: every (effect, location) of :mod:`pendulab.augment` that is
   meaningful on the rig is fitted on the first part of the run (windowed output
   error, bounded least squares from the best point of a coarse grid, the gravity
   angle's zero refitted with it), scored by BIC (``N ln(RSS/N) + k ln N``) and AIC,
   and confirmed on the held-out rest of the run. The answer is ``none`` unless a
   candidate lowers the BIC by :attr:`Settings.evidence` and removes, on the held-out
   part, both a fraction :attr:`Settings.min_heldout_gain` of the nominal residual
   energy and more than the sensors' noise energy; of those that do, the lowest BIC
   wins.
4. **Augment**: the winner is added to the parameter set and written as a parameter
   file with an ``[[augment]]`` table (:func:`pendulab.augment.write_model`).
5. **Show the gap shrink**: fit % per channel before and after, plots of measured vs
   nominal vs augmented and of the residuals, the JSON result and an HTML report.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pendulab import augment
from pendulab.augment import AugmentedModel, Effect
from pendulab.params import ParameterError
from pendulab.runs import CHANNEL_UNITS, Run

#: Length of the windows each simulated from the measured state [s], per rig.
DEFAULT_WINDOW = {"pendulum": 2.0, "furuta": 1.0, "hbridge": 1.0}
#: Span of the Savitzky-Golay fit that smooths the angles and takes their speeds [s].
SMOOTHING_SPAN = 0.06

#: The measured channel whose absolute angle gravity sees (its zero is fitted).
GRAVITY_CHANNEL = {"pendulum": 0, "furuta": 1, "hbridge": 2}
#: Largest gravity-angle offset the fit considers [rad], and its unit in the solver.
MAX_ZERO = 0.05
ZERO_UNIT = 0.01

#: Level bands of :func:`excitation`, and its quiet start [s].
STRATA = 4
LEAD_IN = 0.5

#: Which effects each operating condition points to, for the report's wording.
CONDITION_HINTS = {
    "near-zero speed": ("stiction", "coulomb_friction"),
    "direction reversal": ("backlash", "coulomb_friction", "stiction"),
    "high speed": ("viscous_damping",),
    "large acceleration": ("inertia_mismatch",),
    "input off": ("coulomb_friction", "viscous_damping"),
    "small input": ("input_deadband",),
    "large input": ("input_saturation", "gain_nonlinearity"),
    "after an input step": ("actuation_delay", "inertia_mismatch"),
}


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
        Sign of each channel's last clear motion (:func:`pendulab.augment.motion_directions`).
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
    angles = _savgol(y, dt, 0)
    speeds = _savgol(y, dt, 1)
    accelerations = _savgol(y, dt, 2)
    valid = np.ones_like(y, dtype=bool)
    if rig == "furuta" and settings.exclude_blind_zone:
        from pendulab.encoders import Potentiometer

        pot = Potentiometer()
        half = 0.5 * math.radians(pot.blind_zone_deg + 10.0)
        off = np.remainder(y[:, 1] - pot.blind_zone_centre + math.pi, 2 * math.pi) - math.pi
        valid[:, 1] = np.abs(off) > half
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


# ------------------------------------------------------------------------- localisation


@dataclass(frozen=True)
class Condition:
    """An operating condition and the share of the residual it holds."""

    name: str
    subject: str
    time_share: float
    energy_share: float

    @property
    def concentration(self) -> float:
        """Energy share over time share (1: the residual is spread evenly)."""
        return self.energy_share / self.time_share if self.time_share > 0 else 0.0

    @property
    def label(self) -> str:
        """``"<condition> (<subject>)"``."""
        return f"{self.name} ({self.subject})"


def _expand(mask: np.ndarray, before: int, after: int) -> np.ndarray:
    out = mask.copy()
    idx = np.flatnonzero(mask)
    for shift in range(-before, after + 1):
        j = np.clip(idx + shift, 0, mask.size - 1)
        out[j] = True
    return out


def condition_masks(prep: Prepared) -> dict[tuple[str, str], np.ndarray]:
    """Boolean masks of the operating conditions, keyed by (condition, subject)."""
    run, dt = prep.run, prep.run.sample_period
    n = len(run)
    masks: dict[tuple[str, str], np.ndarray] = {}
    reach = max(1, round(0.03 / dt))
    for j, name in enumerate(run.measured_names):
        v, a = prep.speeds[:, j], prep.accelerations[:, j]
        top = np.percentile(np.abs(v), 95)
        if top <= 1e-12:
            continue
        masks[("near-zero speed", name)] = np.abs(v) < 0.05 * top
        moving = np.abs(v) > 0.05 * top
        sign = np.sign(v) * moving
        # A reversal: the sign of a clearly moving joint flips (ignoring the slow part).
        last = sign.copy()
        for k in range(1, n):
            if last[k] == 0:
                last[k] = last[k - 1]
        flips = np.zeros(n, dtype=bool)
        flips[1:] = (last[1:] * last[:-1]) < 0
        masks[("direction reversal", name)] = _expand(flips, 2 * reach, 2 * reach)
        masks[("high speed", name)] = np.abs(v) > 0.6 * top
        masks[("large acceleration", name)] = np.abs(a) > np.percentile(np.abs(a), 80)
    for i, name in enumerate(run.input_names):
        u = prep.inputs[:, i]
        peak = float(np.max(np.abs(u)))
        if peak == 0:
            continue
        masks[("input off", name)] = np.abs(u) <= 1e-9 * peak
        masks[("small input", name)] = (np.abs(u) > 1e-9 * peak) & (np.abs(u) < 0.15 * peak)
        masks[("large input", name)] = np.abs(u) >= 0.6 * peak
        steps = np.zeros(n, dtype=bool)
        steps[1:] = np.abs(np.diff(u)) > 0.05 * peak
        masks[("after an input step", name)] = _expand(steps, 0, 2 * reach)
    return masks


def equation_error(model: AugmentedModel, prep: Prepared, zero: float = 0.0) -> np.ndarray:
    """Measured minus modelled acceleration of each channel, at every sample.

    The model's acceleration is taken at the measured (smoothed) state with the
    command in force around the sample; unlike a simulated output's residual it does
    not accumulate, so it shows where the model's force balance is wrong.

    Returns
    -------
    numpy.ndarray, shape (n, n_measured)
    """
    angles = _zeroed(prep, zero)
    states = model.state_from(angles, prep.speeds)
    u = prep.inputs
    if u.shape[1]:
        # Row k's command acts before t_k, row k+1's after it: the smoothed
        # acceleration at t_k sees both.
        u = 0.5 * (u + np.vstack([u[1:], u[-1:]]))
    return prep.accelerations - model.drive_speeds(model.derivatives(states, u))


def localise(
    prep: Prepared,
    sim: np.ndarray,
    covered: np.ndarray,
    equation: np.ndarray | None = None,
) -> dict[str, Any]:
    """Where the nominal model disagrees: operating conditions, channels and time.

    Parameters
    ----------
    prep : Prepared
    sim, covered : numpy.ndarray
        From :func:`simulate_windows` of the nominal model over all windows.
    equation : numpy.ndarray, optional
        :func:`equation_error` of the nominal model; the operating conditions are judged
        on it (each channel divided by the RMS of its measured acceleration) when given,
        else on the windowed residual.

    Returns
    -------
    dict
        ``conditions`` (list of :class:`Condition`, most concentrated first),
        ``channels`` (share of the windowed residual energy per channel), ``windows``
        (the half-second windows holding most of it), ``energy`` (windowed residual
        energy per sample, for the plots).
    """
    r = (prep.y - sim) / prep.scale
    r[~prep.valid] = 0.0
    r[~covered] = 0.0
    energy = np.sum(r * r, axis=1)
    total = float(np.sum(energy)) or 1.0
    if equation is not None:
        spread = np.sqrt(np.mean(prep.accelerations**2, axis=0))
        e = equation / np.where(spread > 0, spread, 1.0)
        e[~prep.valid] = 0.0
        judged = np.sum(e * e, axis=1) * covered
    else:
        judged = energy
    judged_total = float(np.sum(judged)) or 1.0
    conditions = []
    for (name, subject), mask in condition_masks(prep).items():
        mask = mask & covered
        share_t = float(np.mean(mask[covered])) if covered.any() else 0.0
        if share_t < 0.02 or share_t > 0.9:
            continue
        share_e = float(np.sum(judged[mask])) / judged_total
        conditions.append(Condition(name, subject, share_t, share_e))
    conditions.sort(key=lambda c: c.concentration, reverse=True)
    channels = {
        name: float(np.sum(r[:, j] ** 2)) / total for j, name in enumerate(prep.run.measured_names)
    }
    t = prep.run.t
    width = 0.5
    bins = np.floor((t - t[0]) / width).astype(int)
    per_bin = np.bincount(bins, weights=energy)
    order = np.argsort(per_bin)[::-1][:3]
    windows = [
        {
            "start": float(t[0] + b * width),
            "stop": float(min(t[-1], t[0] + (b + 1) * width)),
            "energy_share": float(per_bin[b] / total),
        }
        for b in sorted(order)
        if per_bin[b] > 0
    ]
    return {"conditions": conditions, "channels": channels, "windows": windows, "energy": energy}


def describe_localisation(loc: dict[str, Any], prep: Prepared) -> str:
    """The localisation in words."""
    lines = []
    channels = sorted(loc["channels"].items(), key=lambda kv: kv[1], reverse=True)
    share = ", ".join(f"{name} {value:.0%}" for name, value in channels)
    lines.append(f"Share of the nominal model's windowed residual energy by channel: {share}.")
    lines.append(
        "Operating conditions are judged on the equation error (measured minus modelled "
        "acceleration at the measured state), which does not accumulate over a window."
    )
    strong = [c for c in loc["conditions"] if c.concentration >= 1.5][:4]
    if strong:
        parts = [
            f"{c.label}: {c.time_share:.0%} of the time, {c.energy_share:.0%} of the residual "
            f"energy ({c.concentration:.1f}x)"
            for c in strong
        ]
        lines.append("The residual concentrates at " + "; ".join(parts) + ".")
        hints = []
        for c in strong:
            hints.extend(h for h in CONDITION_HINTS.get(c.name, ()) if h not in hints)
        lines.append("Effects that act there: " + ", ".join(hints) + ".")
    else:
        lines.append(
            "The residual is spread evenly over the operating conditions (no condition holds "
            "1.5 times its share of the time)."
        )
    if loc["windows"]:
        spans = ", ".join(
            f"{w['start']:.1f}-{w['stop']:.1f} s ({w['energy_share']:.0%})" for w in loc["windows"]
        )
        lines.append(f"Half-second windows holding most of it: {spans}.")
    return "\n\n".join(lines)


# ------------------------------------------------------------------------- candidates


@dataclass(frozen=True)
class Candidate:
    """One fitted candidate effect and its scores."""

    effect: Effect
    k: int
    rss: float
    n: int
    aic: float
    bic: float
    delta_bic: float
    heldout_rss: float
    heldout_gain: float
    heldout_removed_over_noise: float
    confirmed: bool
    evaluations: int
    zero: float
    cpu_seconds: float

    def as_dict(self, rig: str) -> dict[str, Any]:
        """JSON form."""
        return {
            "effect": self.effect.name,
            "location": self.effect.location,
            "parameters": self.effect.values,
            "units": self.effect.units(rig, self.effect.location),
            "k": self.k,
            "aic": self.aic,
            "bic": self.bic,
            "delta_bic": self.delta_bic,
            "heldout_gain": self.heldout_gain,
            "heldout_removed_over_noise": self.heldout_removed_over_noise,
            "confirmed": self.confirmed,
            "evaluations": self.evaluations,
            "zero_offset": self.zero,
            "cpu_seconds": self.cpu_seconds,
        }


def _information(rss: float, n: int, k: int) -> tuple[float, float]:
    base = n * math.log(max(rss, 1e-300) / n)
    return base + 2 * k, base + k * math.log(n)


@dataclass
class _Coding:
    """Maps an effect's parameters to the least-squares variables and back."""

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray

    @classmethod
    def of(cls, effect: type[Effect], rig: str, location: str, params: Any) -> _Coding:
        bounds = effect.bounds(rig, location, params)
        grids = effect.grids()
        names = effect.parameter_names()
        lower = np.array([bounds[n][0] for n in names], dtype=float)
        upper = np.array([bounds[n][1] for n in names], dtype=float)
        log = np.array([grids[n] == "log" for n in names])
        # A log-coded parameter stops at 1e-4 of its range: zero in all but name.
        lower = np.where(log, np.maximum(lower, 1e-4 * upper), lower)
        return cls(names, lower, upper, log)

    def encode(self, values: np.ndarray) -> np.ndarray:
        span = self.upper - self.lower
        safe = np.where(self.log, np.maximum(values, 1e-300), 1.0)
        return np.where(self.log, np.log(safe), (values - self.lower) / span)

    def decode(self, z: np.ndarray) -> np.ndarray:
        span = self.upper - self.lower
        return np.where(self.log, np.exp(z), self.lower + z * span)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.encode(self.lower), self.encode(self.upper)

    def grid(self, points: int) -> list[np.ndarray]:
        """First guesses: ``points`` along a single parameter; for several, two per
        decade along log-coded ones (at least three) and ``points // 2`` along others."""
        axes = []
        for j in range(len(self.names)):
            if self.log[j]:
                low = max(self.lower[j], 1e-3 * self.upper[j])
                decades = math.log10(self.upper[j] / low)
                m = points if len(self.names) == 1 else max(3, math.ceil(2 * decades) + 1)
                axes.append(np.geomspace(low, self.upper[j], m))
            else:
                m = points if len(self.names) == 1 else max(3, points // 2)
                axes.append(np.linspace(self.lower[j], self.upper[j], m))
        return [np.array(p) for p in itertools.product(*axes)]


def fit_candidate(
    effect: type[Effect],
    location: str,
    nominal: AugmentedModel,
    prep: Prepared,
    settings: Settings,
    reference: dict[str, float],
) -> Candidate:
    """Fit one (effect, location) on the training windows and score it.

    Parameters
    ----------
    effect : type of Effect
    location : str
    nominal : AugmentedModel
        The model the effect is added to.
    prep : Prepared
    settings : Settings
    reference : dict
        The nominal model's ``rss``, ``n``, ``aic``, ``bic``, ``heldout_rss``,
        ``noise_energy`` and fitted ``zero``.

    Returns
    -------
    Candidate
    """
    from scipy.optimize import least_squares

    started = time.process_time()
    rig = nominal.rig
    coding = _Coding.of(effect, rig, location, nominal.params)
    count = 0
    zero0 = reference["zero"]

    def model_of(values: np.ndarray) -> AugmentedModel:
        return nominal.with_effect(effect(location, *map(float, values)))

    def train_residuals(z: np.ndarray, zero: float) -> np.ndarray:
        nonlocal count
        count += 1
        return residuals(model_of(coding.decode(z)), prep, "train", zero).ravel()

    # First guesses over a coarse grid with the nominal model's zero, then bounded least
    # squares on the effect's parameters and the zero together.
    best_z, best_cost = None, math.inf
    for values in coding.grid(settings.grid_points):
        z = coding.encode(values)
        cost = float(np.sum(train_residuals(z, zero0) ** 2))
        if cost < best_cost:
            best_z, best_cost = z, cost
    assert best_z is not None
    lo, hi = coding.bounds()
    lo = np.append(lo, -MAX_ZERO / ZERO_UNIT)
    hi = np.append(hi, MAX_ZERO / ZERO_UNIT)
    x0 = np.clip(np.append(best_z, zero0 / ZERO_UNIT), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    solution = least_squares(
        lambda x: train_residuals(x[:-1], ZERO_UNIT * x[-1]),
        x0,
        bounds=(lo, hi),
        diff_step=1e-3,
        max_nfev=settings.max_nfev,
        method="trf",
    )
    x = solution.x if float(np.sum(solution.fun**2)) <= best_cost else np.append(best_z, zero0)
    values, zero = coding.decode(x[:-1]), ZERO_UNIT * float(x[-1])
    fitted = model_of(values)
    r = residuals(fitted, prep, "train", zero).ravel()
    # k counts the effect's parameters and the zero, as the nominal model's score does
    # its zero: the difference in k is the effect's parameter count.
    rss, n, k = float(np.sum(r * r)), r.size, len(coding.names) + 1
    aic, bic = _information(rss, n, k)
    hold = residuals(fitted, prep, "holdout", zero).ravel()
    hold_rss = float(np.sum(hold * hold))
    gain = 1.0 - hold_rss / reference["heldout_rss"] if reference["heldout_rss"] > 0 else 0.0
    removed = (reference["heldout_rss"] - hold_rss) / reference["noise_energy"]
    delta = bic - reference["bic"]
    confirmed = (
        delta < -settings.evidence
        and gain >= settings.min_heldout_gain
        and removed > settings.noise_factor
    )
    return Candidate(
        fitted.effects[-1],
        k - 1,
        rss,
        n,
        aic,
        bic,
        delta,
        hold_rss,
        gain,
        removed,
        confirmed,
        count,
        zero,
        time.process_time() - started,
    )


# ------------------------------------------------------------------------- result


@dataclass
class Diagnosis:
    """Everything the diagnosis found (see :meth:`as_json`)."""

    rig: str
    source: str
    params_source: str
    nominal: AugmentedModel
    augmented: AugmentedModel
    winner: Candidate | None
    candidates: list[Candidate]
    fit_before: dict[str, float]
    fit_after: dict[str, float]
    windowed_fit_before: dict[str, float]
    windowed_fit_after: dict[str, float]
    localisation: dict[str, Any]
    prep: Prepared
    sim_before: np.ndarray
    sim_after: np.ndarray
    settings: Settings
    seconds: float
    reference: dict[str, float] = field(default_factory=dict)

    @property
    def effect(self) -> str:
        """The winner's name, or ``"none"``."""
        return self.winner.effect.name if self.winner else "none"

    def as_json(self) -> dict[str, Any]:
        """``{"effect", "location", "parameters", "fit_before", "fit_after", "candidates"...}``."""
        w = self.winner
        loc = self.localisation
        return {
            "effect": self.effect,
            "location": w.effect.location if w else None,
            "parameters": w.effect.values if w else {},
            "units": w.effect.units(self.rig, w.effect.location) if w else {},
            "fit_before": self.fit_before,
            "fit_after": self.fit_after,
            "windowed_fit_before": self.windowed_fit_before,
            "windowed_fit_after": self.windowed_fit_after,
            "candidates": [c.as_dict(self.rig) for c in self.candidates],
            "rig": self.rig,
            "run": self.source,
            "params": self.params_source,
            "localisation": {
                "conditions": [
                    {
                        "condition": c.name,
                        "subject": c.subject,
                        "time_share": c.time_share,
                        "energy_share": c.energy_share,
                        "concentration": c.concentration,
                    }
                    for c in loc["conditions"]
                ],
                "channels": loc["channels"],
                "windows": loc["windows"],
            },
            "nominal": self.reference,
            "settings": dataclasses.asdict(self.settings),
            "seconds": self.seconds,
        }


def _by_channel(names: tuple[str, ...], values: np.ndarray) -> dict[str, float]:
    return {n: round(float(v), 3) for n, v in zip(names, values, strict=True)}


def diagnose(
    run: Run,
    params: Any,
    *,
    rig: str | None = None,
    settings: Settings = Settings(),
    params_source: str = "",
    progress: Any = None,
) -> Diagnosis:
    """Diagnose a run against the nominal model of its rig (steps 1-3 and 5).

    Parameters
    ----------
    run : Run
    params : parameter dataclass, or AugmentedModel
        The nominal model's parameters (a model with effects already switched on is
        taken as the nominal one).
    rig : str, optional
        Default the run's.
    settings : Settings
    params_source : str
        Where the parameters came from, for the result.
    progress : callable, optional
        Called with a line of text as each candidate is fitted.

    Returns
    -------
    Diagnosis
    """
    started = time.perf_counter()
    rig = rig or run.rig
    nominal = params if isinstance(params, AugmentedModel) else AugmentedModel(rig, params)
    prep = prepare(run, rig, settings)
    names = run.measured_names
    zero0 = fit_zero(nominal, prep, settings)
    sim_before = simulate_free(nominal, prep, zero0)
    windowed, covered = simulate_windows(nominal, prep, "all", zero0)
    loc = localise(prep, windowed, covered, equation_error(nominal, prep, zero0))
    r_train = residuals(nominal, prep, "train", zero0).ravel()
    r_hold = residuals(nominal, prep, "holdout", zero0).ravel()
    hold_idx = prep.samples("holdout")
    noise_energy = float(np.sum(((prep.noise / prep.scale) ** 2)[None, :] * prep.valid[hold_idx]))
    rss0, n0 = float(np.sum(r_train**2)), r_train.size
    aic0, bic0 = _information(rss0, n0, 1)
    reference = {
        "rss": rss0,
        "n": n0,
        "aic": aic0,
        "bic": bic0,
        "heldout_rss": float(np.sum(r_hold**2)),
        "noise_energy": max(noise_energy, 1e-300),
        "zero": zero0,
    }
    results = []
    present = {(e.name, e.location) for e in nominal.effects}
    for effect, location in augment.candidates(rig):
        if (effect.name, location) in present:
            continue
        cand = fit_candidate(effect, location, nominal, prep, settings, reference)
        results.append(cand)
        if progress is not None:
            progress(
                f"{effect.name:18s} {location:18s} dBIC {cand.delta_bic:11.1f}  "
                f"held-out gain {cand.heldout_gain:6.1%}"
            )
    results.sort(key=lambda c: c.bic)
    confirmed = [c for c in results if c.confirmed]
    winner = confirmed[0] if confirmed else None
    augmented = nominal.with_effect(winner.effect) if winner else nominal
    sim_after = simulate_free(augmented, prep, winner.zero) if winner else sim_before
    windowed_after = (
        simulate_windows(augmented, prep, "all", winner.zero)[0] if winner else windowed
    )
    cov = prep.valid & covered[:, None]
    return Diagnosis(
        rig=rig,
        source=run.source,
        params_source=params_source,
        nominal=nominal,
        augmented=augmented,
        winner=winner,
        candidates=results,
        fit_before=_by_channel(names, fit_percent(prep.y, sim_before, prep.valid)),
        fit_after=_by_channel(names, fit_percent(prep.y, sim_after, prep.valid)),
        windowed_fit_before=_by_channel(names, fit_percent(prep.y, windowed, cov)),
        windowed_fit_after=_by_channel(names, fit_percent(prep.y, windowed_after, cov)),
        localisation=loc,
        prep=prep,
        sim_before=sim_before,
        sim_after=sim_after,
        settings=settings,
        seconds=time.perf_counter() - started,
        reference=reference,
    )


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars made plain and non-finite numbers made ``None``."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def nrmse(fit: dict[str, float]) -> float:
    """Mean over channels of ``1 - fit/100`` (the NRMSE behind a fit % table)."""
    return float(np.mean([1.0 - v / 100.0 for v in fit.values()]))


# ------------------------------------------------------------------------- output


def summary_text(d: Diagnosis) -> str:
    """The result in a few lines, for the terminal."""
    lines = [f"run {d.source}: {d.rig}, {len(d.prep.run)} samples, {d.prep.run.duration:.2f} s"]
    if d.winner:
        lines.append(f"missing effect: {d.winner.effect.describe(d.rig)}")
        lines.append(
            f"  BIC {d.winner.delta_bic:+.1f} against the nominal model; held-out residual "
            f"energy -{d.winner.heldout_gain:.0%}"
        )
    else:
        lines.append("missing effect: none (no candidate explains clearly more than noise)")
    lines.append("fit % per channel (simulation from the initial state): before -> after")
    for name in d.fit_before:
        lines.append(f"  {name:9s} {d.fit_before[name]:8.2f} -> {d.fit_after[name]:8.2f}")
    lines.append("candidates (best BIC first):")
    for c in d.candidates[:5]:
        mark = "*" if c is d.winner else " "
        lines.append(
            f" {mark}{c.effect.name:18s} {c.effect.location:18s} dBIC {c.delta_bic:11.1f}  "
            f"held-out gain {c.heldout_gain:7.1%}"
        )
    lines.append(f"({d.seconds:.1f} s)")
    return "\n".join(lines)


def write_augmented(d: Diagnosis, path: Path) -> Path:
    """Write the augmented model (the winner added) as a parameter file (step 4)."""
    what = d.winner.effect.describe(d.rig) if d.winner else "no effect found"
    description = f"{d.params_source or 'nominal'} + {what} (pendulab diagnose {d.source})"
    return augment.write_model(d.augmented, path, description=description, nominal=d.nominal.params)


def _figures(d: Diagnosis) -> list[tuple[str, Any]]:
    from pendulab.report import new_figure

    run, prep = d.prep.run, d.prep
    t = run.t
    names = run.measured_names
    label = d.winner.effect.describe(d.rig) if d.winner else "no augmentation"
    figures = []
    fig, axes = new_figure(len(names), 1, sharex=True, height=2.4)
    axes = np.atleast_1d(axes)
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        ax.plot(t, prep.y[:, j], color="black", lw=1.0, label="measured")
        ax.plot(t, d.sim_before[:, j], color="tab:red", lw=0.9, ls="--", label="nominal")
        if d.winner:
            ax.plot(t, d.sim_after[:, j], color="tab:blue", lw=0.9, label="augmented")
        ax.set_ylabel(f"{name} [{CHANNEL_UNITS.get(name, '')}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    figures.append(
        (f"Measured, nominal and augmented ({label}), simulated from the initial state.", fig)
    )
    fig, axes = new_figure(len(names), 1, sharex=True, height=2.2)
    axes = np.atleast_1d(axes)
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        ax.plot(t, prep.y[:, j] - d.sim_before[:, j], color="tab:red", lw=0.8, label="nominal")
        if d.winner:
            ax.plot(
                t, prep.y[:, j] - d.sim_after[:, j], color="tab:blue", lw=0.8, label="augmented"
            )
        ax.set_ylabel(f"{name} residual")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    figures.append(("Residuals (measured - simulated) before and after the augmentation.", fig))
    loc = d.localisation
    fig, ax = new_figure(1, 1, height=2.6)
    ax.plot(t, loc["energy"], color="tab:gray", lw=0.6)
    for w in loc["windows"]:
        ax.axvspan(w["start"], w["stop"], color="tab:orange", alpha=0.25)
    split = t[prep.stops[prep.train][-1] - 1]
    ax.axvline(split, color="black", lw=0.8, ls=":")
    ax.text(split, ax.get_ylim()[1] * 0.9, " held out", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("normalised residual energy")
    ax.grid(alpha=0.3)
    figures.append(
        (
            f"Nominal model, re-started from the measured state every {prep.window:g} s: "
            "residual energy per sample; shaded, the half-second windows holding most of it.",
            fig,
        )
    )
    conditions = loc["conditions"][:12]
    if conditions:
        fig, ax = new_figure(1, 1, height=0.3 * len(conditions) + 1.2)
        ax.barh([c.label for c in conditions][::-1], [c.concentration for c in conditions][::-1])
        ax.axvline(1.0, color="black", lw=0.8)
        ax.set_xlabel("residual energy share / time share")
        figures.append(("Where the nominal residual concentrates, by operating condition.", fig))
    shown = d.candidates[:12]
    fig, axes = new_figure(1, 2, height=0.3 * len(shown) + 1.4)
    labels = [f"{c.effect.name} @ {c.effect.location}" for c in shown][::-1]
    colours = [
        "tab:blue" if c is d.winner else "lightsteelblue" if c.confirmed else "tab:gray"
        for c in shown
    ][::-1]
    axes[0].barh(labels, [-c.delta_bic for c in shown][::-1], color=colours)
    axes[0].set_xscale("symlog", linthresh=10.0)
    axes[0].set_xlabel("BIC decrease vs nominal")
    axes[1].barh(labels, [100 * c.heldout_gain for c in shown][::-1], color=colours)
    axes[1].set_yticklabels([])
    axes[1].axvline(100 * d.settings.min_heldout_gain, color="black", lw=0.8, ls=":")
    axes[1].set_xlabel("held-out residual energy removed [%]")
    figures.append(
        (
            "Candidates, best BIC at the top: dark blue the winner, light blue the others that "
            "pass the held-out confirmation, grey those that do not.",
            fig,
        )
    )
    return figures


def write_report(d: Diagnosis, directory: Path, augmented_file: Path | None = None) -> Path:
    """Write the HTML report (words, tables and figures); return its ``index.html``."""
    from pendulab.report import write_html_report

    prep = d.prep
    summary = []
    if d.winner:
        w = d.winner
        summary.append(f"Missing effect: {w.effect.describe(d.rig)}.")
        summary.append(
            f"It lowers the BIC by {-w.delta_bic:.1f} against the nominal model on the "
            f"fitting part and removes {w.heldout_gain:.0%} of the residual energy on the "
            f"held-out part ({w.heldout_removed_over_noise:.1f} times the sensors' noise energy)."
        )
    else:
        summary.append(
            "Missing effect: none. No candidate lowers the BIC by "
            f"{d.settings.evidence:g} and removes at least {d.settings.min_heldout_gain:.0%} of "
            "the held-out residual energy and more than the noise: the nominal model explains "
            "this run down to the sensors' noise, or the run does not excite what is missing."
        )
    if augmented_file is not None:
        summary.append(f"Augmented parameter file: {augmented_file}")
    fit_rows = ["| channel | fit % before | fit % after | windowed before | windowed after |"]
    fit_rows.append("|---|---|---|---|---|")
    for name in d.fit_before:
        fit_rows.append(
            f"| {name} | {d.fit_before[name]:.2f} | {d.fit_after[name]:.2f} | "
            f"{d.windowed_fit_before[name]:.2f} | {d.windowed_fit_after[name]:.2f} |"
        )
    cand_rows = [
        "| rank | effect | location | parameters | k | dBIC | dAIC | held-out gain | confirmed |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for rank, c in enumerate(d.candidates, start=1):
        units = c.effect.units(d.rig, c.effect.location)
        values = "; ".join(f"{n} = {v:.4g} {units[n]}" for n, v in c.effect.values.items())
        cand_rows.append(
            f"| {rank} | {c.effect.name} | {c.effect.location} | {values} | {c.k} | "
            f"{c.delta_bic:.1f} | {c.aic - d.reference['aic']:.1f} | "
            f"{100 * c.heldout_gain:.1f} % | "
            f"{'yes' if c.confirmed else 'no'} |"
        )
    train_end = float(prep.run.t[prep.stops[prep.train][-1] - 1])
    method = (
        f"Run: {d.source} ({len(prep.run)} samples, {prep.run.duration:.2f} s, sample period "
        f"{1e3 * prep.run.sample_period:.3g} ms). Parameters: {d.params_source or 'given'}.\n\n"
        f"Fit % = 100 (1 - NRMSE), NRMSE = |y - y_sim| / |y - mean(y)|. 'Before' and 'after' "
        "simulate from the run's initial state with the recorded inputs; 'windowed' restarts "
        f"from the measured state every {prep.window:g} s.\n\n"
        f"Candidates are fitted on the windows up to {train_end:.2f} s and confirmed on the "
        f"rest. Scores use {d.reference['n']} normalised residuals (each channel divided by "
        "its typical excursion within a window); BIC = N ln(RSS/N) + k ln N."
    )
    sections = [
        ("Result", "\n\n".join(summary)),
        ("Fit per channel", "\n".join(fit_rows)),
        ("Where the nominal model disagrees", describe_localisation(d.localisation, prep)),
        ("Candidates", "\n".join(cand_rows)),
        ("Method", method),
    ]
    title = f"pendulab diagnose: {Path(d.source).name} ({d.rig})"
    return write_html_report(Path(directory), title, sections, _figures(d))


# ------------------------------------------------------------------------- excitation


def excitation(
    rig: str,
    params: Any,
    duration: float,
    period: float,
    seed: int,
    *,
    largest: float | None = None,
    smallest: float | None = None,
) -> np.ndarray:
    """Doublet command sequence that exercises every effect of the library.

    After a quiet :data:`LEAD_IN` (the run starts at rest, so the first window's
    initial state is exact), each segment holds a level, then its negative for as
    long, then nothing: the
    doublets keep the arm (or carriage) near where it started, the levels are spread
    log-uniformly from small (dead band, stiction) to large (saturation, gain
    nonlinearity), the steps show delays and inertia, the sign changes backlash, and
    the pauses let friction bring the joint to rest.

    Parameters
    ----------
    rig : {"furuta", "hbridge"}
    params : parameter dataclass
    duration : float
        Length [s].
    period : float
        Control period [s].
    seed : int
    largest, smallest : float, optional
        Range of the levels (PWM counts or V). Default on the Furuta rig 250 to 1035
        counts (15 % of ``u_max``): the pendulum, almost undamped (eq. 2.7's C1), swings
        up to about 70 degrees under it, and with larger levels goes over the top
        through the potentiometer's blind zone, where the run stops being predictable
        over a window. On the H-bridge 0.3 V to 15 % of ``E``.

    Returns
    -------
    numpy.ndarray, shape (m, n_inputs)
        Command per period (PWM counts or V).
    """
    rng = np.random.default_rng(seed)
    m = round(duration / period)
    if rig == "furuta":
        low, high, n_in = 250.0, 0.15 * params.u_max, 1
    elif rig == "hbridge":
        low, high, n_in = 0.3, 0.15 * params.E, 2
    else:
        raise ValueError("the fixed-pivot pendulum has no input")
    low = smallest if smallest is not None else low
    high = largest if largest is not None else high
    out = np.zeros((m, n_in))
    # Levels are stratified: every run of STRATA doublets takes one level from each
    # of STRATA log-spaced bands, in random order, so that any part of the run (the
    # fitting part as well as the held-out one) sees small and large commands alike.
    edges = np.geomspace(low, high, STRATA + 1)
    bands: list[int] = []
    k = round(LEAD_IN / period)
    while k < m:
        if not bands:
            bands = list(rng.permutation(STRATA))
        band = bands.pop()
        level = math.exp(rng.uniform(math.log(edges[band]), math.log(edges[band + 1])))
        direction = rng.choice([-1.0, 1.0], size=n_in) * (
            np.ones(n_in) if n_in == 1 else rng.uniform(0.3, 1.0, n_in)
        )
        hold = round(rng.uniform(0.12, 0.35) / period)
        rest = round(rng.uniform(0.05, 0.3) / period)
        out[k : k + hold] = level * direction
        out[k + hold : k + 2 * hold] = -level * direction
        k += 2 * hold + rest
    return out
