"""Candidate fitting: one (effect, location) fitted on the training windows (coarse grid,
then bounded least squares with the gravity angle's zero), scored by AIC and BIC and
confirmed on the held-out part."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pendulab.identify.diagnose.data import (
    MAX_ZERO,
    ZERO_UNIT,
    Prepared,
    Settings,
    residuals,
)
from pendulab.identify.diagnose.starts import physics_starts
from pendulab.plant.effects import COUPLED_RATIO
from pendulab.sensing.augmented import AugmentedModel, Effect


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
    #: The nominal parameters fitted with the effect: name -> (set's value, fitted).
    moved: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: The fitted model: the nominal one with the moved parameters and the effect.
    model: AugmentedModel | None = None
    #: With moved parameters: the BIC against the nominal model with only those moved
    #: (fitted alone, :func:`fit_moved`), and the share of that model's held-out
    #: residual energy the candidate removes; NaN without.
    moved_delta_bic: float = math.nan
    moved_heldout_gain: float = math.nan

    def as_dict(self, rig: str) -> dict[str, Any]:
        """JSON form."""
        return {
            "effect": self.effect.name,
            "location": self.effect.location,
            "parameters": self.effect.values,
            "units": self.effect.units(rig, self.effect.location),
            "nominal_parameters": moved_json(self.moved, self.model),
            "delta_bic_over_moved": self.moved_delta_bic,
            "heldout_gain_over_moved": self.moved_heldout_gain,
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


def moved_json(moved: dict[str, tuple[float, float]], model: Any) -> dict[str, Any]:
    """``{name: {"nominal", "fitted", "ratio", "unit"}}`` of the moved nominal parameters."""
    units = {}
    if model is not None:
        units = {f.name: f.metadata.get("unit", "") for f in dataclasses.fields(model.params)}
    return {
        name: {
            "nominal": before,
            "fitted": after,
            "ratio": after / before if before else math.nan,
            "unit": units.get(name, ""),
        }
        for name, (before, after) in moved.items()
    }


def _information(rss: float, n: int, k: int) -> tuple[float, float]:
    base = n * math.log(max(rss, 1e-300) / n)
    return base + 2 * k, base + k * math.log(n)


@dataclass
class _Coding:
    """Maps an effect's parameters, and the nominal ones fitted with it, to the
    least-squares variables and back.

    ``names`` holds the effect's parameters, then the coupled nominal ones
    (:meth:`Effect.coupled`, by their set's names; their values are the set's values
    they take). A log-coded variable is ``ln(value + offset)``: ``offset`` is 0 for a
    magnitude, the set's value for a change added to it (``"ratio"`` grid: the
    variable is then the log of the changed value, so that a 10x error is as far from
    the start as a 1/10 one), and 0 for a coupled parameter.
    """

    names: tuple[str, ...]
    n_effect: int
    lower: np.ndarray
    upper: np.ndarray
    offset: np.ndarray
    log: np.ndarray
    nominal: np.ndarray

    @classmethod
    def of(
        cls,
        effect: type[Effect],
        rig: str,
        location: str,
        params: Any,
        also: tuple[str, ...] = (),
        coupled: bool = True,
    ) -> _Coding:
        bounds = effect.bounds(rig, location, params)
        grids = effect.grids()
        offsets = effect.offsets(rig, location, params)
        own = effect.parameter_names()
        # A coupled parameter the set has at zero (no viscous term) has no scale to
        # move by: it stays.
        # ``also``: parameters an earlier pass moved with its own effect, freed again
        # (``--iterate``; they were fitted without this one).
        names: tuple[str, ...] = ()
        if coupled:
            names = effect.coupled(rig, location)
            names += tuple(n for n in also if n not in names)
        coupled_names = tuple(n for n in names if getattr(params, n) > 0)
        base = [float(getattr(params, n)) for n in coupled_names]
        low_ratio, high_ratio = COUPLED_RATIO
        lower = np.array([bounds[n][0] for n in own] + [low_ratio * v for v in base])
        upper = np.array([bounds[n][1] for n in own] + [high_ratio * v for v in base])
        offset = np.array([offsets[n] for n in own] + [0.0] * len(coupled_names))
        log = np.array([grids[n] != "linear" for n in own] + [True] * len(coupled_names))
        # A magnitude stops at 1e-4 of its range: zero in all but name.
        floor = (offset == 0) & log
        lower = np.where(floor, np.maximum(lower, 1e-4 * upper), lower)
        nominal = np.array([0.0] * len(own) + base)
        return cls(own + coupled_names, len(own), lower, upper, offset, log, nominal)

    @property
    def coupled(self) -> tuple[str, ...]:
        return self.names[self.n_effect :]

    def encode(self, values: np.ndarray) -> np.ndarray:
        span = self.upper - self.lower
        safe = np.where(self.log, np.maximum(values + self.offset, 1e-300), 1.0)
        return np.where(self.log, np.log(safe), (values - self.lower) / span)

    def decode(self, z: np.ndarray) -> np.ndarray:
        span = self.upper - self.lower
        return np.where(self.log, np.exp(z) - self.offset, self.lower + z * span)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.encode(self.lower), self.encode(self.upper)

    def clip(self, values: np.ndarray) -> np.ndarray:
        """``values`` moved inside the bounds (a physics start may fall outside)."""
        return np.clip(values, self.lower, self.upper)

    def grid(self, points: int) -> list[np.ndarray]:
        """First guesses over the effect's parameters, the coupled ones at the set's
        values: ``points`` along a single magnitude or linear parameter, four per
        decade of the ratio along a change of a set's value; for several parameters,
        two per decade along log-coded ones (at least three) and ``points // 2`` along
        the others."""
        axes = []
        single = self.n_effect == 1
        for j in range(self.n_effect):
            if self.log[j] and self.offset[j] > 0:
                low, high = self.lower[j] + self.offset[j], self.upper[j] + self.offset[j]
                decades = math.log10(high / low)
                per_decade = 4 if single else 2
                m = max(points if single else 3, math.ceil(per_decade * decades))
                axes.append(np.geomspace(low, high, m) - self.offset[j])
            elif self.log[j]:
                low = max(self.lower[j], 1e-3 * self.upper[j])
                decades = math.log10(self.upper[j] / low)
                m = points if single else max(3, math.ceil(2 * decades) + 1)
                axes.append(np.geomspace(low, self.upper[j], m))
            else:
                m = points if single else max(3, points // 2)
                axes.append(np.linspace(self.lower[j], self.upper[j], m))
        rest = self.nominal[self.n_effect :]
        return [np.concatenate([np.array(p), rest]) for p in itertools.product(*axes)]


def fit_moved(
    names: tuple[str, ...],
    nominal: AugmentedModel,
    prep: Prepared,
    settings: Settings,
    reference: dict[str, float],
) -> dict[str, float]:
    """The nominal model with only the parameters ``names`` fitted (and the zero).

    What a candidate's moved parameters do on their own: a candidate is confirmed only
    if its effect adds to that (a friction fitted with the viscous coefficient must do
    better than the viscous coefficient refitted alone). Each parameter is searched on
    a log scale within :data:`COUPLED_RATIO` of the set's value, from the set's value.

    Returns
    -------
    dict
        ``rss``, ``bic``, ``heldout_rss`` and the fitted ``values`` of ``names``.
    """
    from scipy.optimize import least_squares

    base = np.array([float(getattr(nominal.params, n)) for n in names])
    low, high = (math.log(r) for r in COUPLED_RATIO)

    def model_of(x: np.ndarray) -> AugmentedModel:
        moved = dict(zip(names, map(float, base * np.exp(x[:-1])), strict=True))
        return AugmentedModel(
            nominal.rig, dataclasses.replace(nominal.params, **moved), nominal.effects
        )

    def train(x: np.ndarray) -> np.ndarray:
        return residuals(model_of(x), prep, "train", ZERO_UNIT * x[-1]).ravel()

    lo = np.append(np.full(len(names), low), -MAX_ZERO / ZERO_UNIT)
    hi = np.append(np.full(len(names), high), MAX_ZERO / ZERO_UNIT)
    x0 = np.append(np.zeros(len(names)), reference["zero"] / ZERO_UNIT)
    solution = least_squares(
        train, x0, bounds=(lo, hi), diff_step=1e-3, max_nfev=settings.max_nfev, method="trf"
    )
    x = solution.x
    r = train(x)
    rss = float(np.sum(r * r))
    _, bic = _information(rss, r.size, len(names) + 1)
    hold = residuals(model_of(x), prep, "holdout", ZERO_UNIT * x[-1]).ravel()
    return {
        "rss": rss,
        "bic": bic,
        "heldout_rss": float(np.sum(hold * hold)),
        **{f"value:{n}": float(v) for n, v in zip(names, base * np.exp(x[:-1]), strict=True)},
    }


def held_out(
    model: AugmentedModel, prep: Prepared, zero: float, reference: dict[str, float]
) -> tuple[float, float, float]:
    """The held-out residual energy of ``model``, the share of the reference model's it
    removes, and how many times the held-out noise energy that is."""
    hold = residuals(model, prep, "holdout", zero).ravel()
    hold_rss = float(np.sum(hold * hold))
    gain = 1.0 - hold_rss / reference["heldout_rss"] if reference["heldout_rss"] > 0 else 0.0
    return hold_rss, gain, (reference["heldout_rss"] - hold_rss) / reference["noise_energy"]


def confirms(delta_bic: float, gain: float, removed: float, settings: Settings) -> bool:
    """The tests a candidate passes to be named: the evidence on the fitting part, the
    share of the held-out residual it removes, and the noise margin."""
    return (
        delta_bic < -settings.evidence
        and gain >= settings.min_heldout_gain
        and removed > settings.noise_factor
    )


def fit_candidate(
    effect: type[Effect],
    location: str,
    nominal: AugmentedModel,
    prep: Prepared,
    settings: Settings,
    reference: dict[str, float],
    moved_fits: dict[tuple[str, ...], dict[str, float]] | None = None,
    also: tuple[str, ...] = (),
    coupled: bool = True,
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
    moved_fits : dict, optional
        Cache of :func:`fit_moved` by parameter names, shared between candidates.
    also : tuple of str
        Nominal parameters fitted with the effect besides its own coupled ones (those
        an earlier pass of ``--iterate`` moved).
    coupled : bool
        False: the effect's parameters alone, every nominal one held at the set's value.

    Returns
    -------
    Candidate
    """
    from scipy.optimize import least_squares

    started = time.process_time()
    rig = nominal.rig
    coding = _Coding.of(effect, rig, location, nominal.params, also, coupled=coupled)
    count = 0
    zero0 = reference["zero"]

    n_own = coding.n_effect

    def model_of(values: np.ndarray) -> AugmentedModel:
        own = effect(location, *map(float, values[:n_own]))
        moved = {n: float(v) for n, v in zip(coding.coupled, values[n_own:], strict=True)}
        params = dataclasses.replace(nominal.params, **moved) if moved else nominal.params
        return AugmentedModel(rig, params, (*nominal.effects, own))

    def train_residuals(z: np.ndarray, zero: float) -> np.ndarray:
        nonlocal count
        count += 1
        return residuals(model_of(coding.decode(z)), prep, "train", zero).ravel()

    # First guesses over a coarse grid with the nominal model's zero (the coupled
    # parameters at the set's values), and where the rig's own identification answers
    # the same question, its answer (:mod:`.starts`); then bounded least squares on the
    # effect's and the coupled parameters and the zero together from the best of them.
    guesses = coding.grid(settings.grid_points)
    for start in physics_starts(effect, location, nominal, prep):
        values = np.array(
            [start.get(n, coding.nominal[j]) for j, n in enumerate(coding.names)], dtype=float
        )
        guesses.append(coding.clip(values))
    best_z, best_cost = None, math.inf
    for values in guesses:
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
    if float(np.sum(solution.fun**2)) <= best_cost:
        x = solution.x
    else:
        x = np.append(best_z, zero0 / ZERO_UNIT)
    values, zero = coding.decode(x[:-1]), ZERO_UNIT * float(x[-1])
    fitted = model_of(values)
    r = residuals(fitted, prep, "train", zero).ravel()
    # k counts the effect's and the coupled parameters and the zero, as the nominal
    # model's score does its zero: the difference in k is the parameters added.
    rss, n, k = float(np.sum(r * r)), r.size, len(coding.names) + 1
    aic, bic = _information(rss, n, k)
    hold_rss, gain, removed = held_out(fitted, prep, zero, reference)
    delta = bic - reference["bic"]
    confirmed = confirms(delta, gain, removed, settings)
    # With nominal parameters fitted too, the effect itself must earn its place: the
    # same evidence and held-out gain against the model with only those parameters
    # moved (else an inertia "found" with delta ~ 0 would win on a viscous error by
    # moving the viscous coefficient it is fitted with).
    moved_delta, moved_gain = math.nan, math.nan
    if coding.coupled:
        cache = {} if moved_fits is None else moved_fits
        if coding.coupled not in cache:
            cache[coding.coupled] = fit_moved(coding.coupled, nominal, prep, settings, reference)
        alone = cache[coding.coupled]
        moved_delta = bic - alone["bic"]
        moved_gain = 1.0 - hold_rss / alone["heldout_rss"] if alone["heldout_rss"] > 0 else 0.0
        confirmed = (
            confirmed
            and moved_delta < -settings.evidence
            and moved_gain >= settings.min_heldout_gain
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
        {
            name: (float(coding.nominal[j]), float(values[j]))
            for j, name in enumerate(coding.names)
            if j >= n_own
        },
        fitted,
        moved_delta,
        moved_gain,
    )
