"""The result: :class:`Diagnosis`, :func:`diagnose` (the workflow's steps 1-3 and 5)
and the helpers for its JSON form and fit tables."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pendulab.identify.diagnose.candidates import (
    Candidate,
    _information,
    confirms,
    fit_candidate,
    moved_json,
)
from pendulab.identify.diagnose.data import (
    Prepared,
    Settings,
    fit_percent,
    fit_zero,
    prepare,
    residuals,
    simulate_free,
    simulate_windows,
)
from pendulab.identify.diagnose.localisation import equation_error, localise
from pendulab.logs.runs import Run
from pendulab.sensing import augmented as augment
from pendulab.sensing.augmented import AugmentedModel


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
    #: Why the best confirmed candidate was not named after all (``""``: it was, or
    #: there was none): see ``require_gap_shrink`` of :func:`diagnose`.
    refused: str = ""

    @property
    def effect(self) -> str:
        """The winner's name, or ``"none"``."""
        return self.winner.effect.name if self.winner else "none"

    @property
    def moved(self) -> dict[str, tuple[float, float]]:
        """The nominal parameters fitted with the winner: name -> (set's value, fitted)."""
        return dict(self.winner.moved) if self.winner else {}

    def as_json(self) -> dict[str, Any]:
        """``{"effect", "location", "parameters", "fit_before", "fit_after", "candidates"...}``."""
        w = self.winner
        loc = self.localisation
        return {
            "effect": self.effect,
            "location": w.effect.location if w else None,
            "parameters": w.effect.values if w else {},
            "units": w.effect.units(self.rig, w.effect.location) if w else {},
            "nominal_parameters": moved_json(self.moved, self.augmented),
            "fit_before": self.fit_before,
            "fit_after": self.fit_after,
            "windowed_fit_before": self.windowed_fit_before,
            "windowed_fit_after": self.windowed_fit_after,
            "candidates": [c.as_dict(self.rig) for c in self.candidates],
            "refused": self.refused,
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
    settings: Settings = Settings(),  # noqa: B008 (Settings is frozen)
    params_source: str = "",
    progress: Any = None,
    also: tuple[str, ...] = (),
    require_gap_shrink: bool = True,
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
    also : tuple of str
        Nominal parameters every candidate is fitted with besides its own coupled ones
        (``--iterate``: those the earlier passes moved).
    require_gap_shrink : bool
        Name the confirmed winner only if it also shrinks the gap simulated from the
        initial state (the NRMSE behind the fit table); else the answer is ``none``
        and :attr:`Diagnosis.refused` says why. ``--iterate`` applies the same rule to
        its later passes after their joint refit, and passes ``False`` for them.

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
    moved_fits: dict[tuple[str, ...], dict[str, float]] = {}
    for effect, location in augment.candidates(rig):
        if (effect.name, location) in present:
            continue
        cand = fit_candidate(effect, location, nominal, prep, settings, reference, moved_fits, also)
        results.append(cand)
        if progress is not None:
            progress(
                f"{effect.name:18s} {location:18s} dBIC {cand.delta_bic:11.1f}  "
                f"held-out gain {cand.heldout_gain:6.1%}"
            )
    results.sort(key=lambda c: c.bic)
    winner = choose_winner(results, reference, settings)
    # The winner's model carries the nominal parameters fitted with it.
    augmented = nominal
    if winner is not None:
        augmented = winner.model or nominal.with_effect(winner.effect)
    sim_after = simulate_free(augmented, prep, winner.zero) if winner else sim_before
    fit_before = _by_channel(names, fit_percent(prep.y, sim_before, prep.valid))
    fit_after = _by_channel(names, fit_percent(prep.y, sim_after, prep.valid))
    refused = ""
    if winner is not None and require_gap_shrink and nrmse(fit_after) >= nrmse(fit_before):
        # Confirmed on the held-out windows, each simulated from its own measured state,
        # yet the model simulated from the run's initial state drifts further from it:
        # the candidate explains short stretches, not the run. A `none` run of the
        # fresh family 9000-9039 (seed 9038) was named a viscous damping at the arm
        # this way, its gap widened 1 / 0.51 times; of some 390 runs diagnosed, one
        # other named run widened its gap (4022, its friction named, gap x0.61, so
        # failing the shrink target anyway).
        refused = (
            f"{winner.effect.describe(rig)} was confirmed on the held-out windows but "
            f"widens the gap simulated from the initial state ({nrmse(fit_before):.4g} -> "
            f"{nrmse(fit_after):.4g}): not named"
        )
        winner, augmented, sim_after, fit_after = None, nominal, sim_before, fit_before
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
        fit_before=fit_before,
        fit_after=fit_after,
        windowed_fit_before=_by_channel(names, fit_percent(prep.y, windowed, cov)),
        windowed_fit_after=_by_channel(names, fit_percent(prep.y, windowed_after, cov)),
        localisation=loc,
        prep=prep,
        sim_before=sim_before,
        sim_after=sim_after,
        settings=settings,
        seconds=time.perf_counter() - started,
        reference=reference,
        refused=refused,
    )


def choose_winner(
    ranked: list[Candidate], reference: dict[str, float], settings: Settings
) -> Candidate | None:
    """The confirmed candidate with the lowest BIC, unless one refused only against its
    moved parameters alone explains the held-out part far better.

    The test against the moved parameters alone (:func:`~pendulab.identify.diagnose.
    candidates.fit_candidate`) keeps an effect from being named on the strength of the
    nominal parameters fitted with it; an effect that moves none is not held to it. With
    two effects in a run, a refitted gain alone can explain more than any one effect
    does, and then every coupled candidate is refused while an uncoupled one that
    explains far less is named (a Furuta run with arm friction and a delay: the delay
    left 6.7 of held-out residual energy, `Ku` refitted alone 4.1, and a stiction 56.9
    was named). So a candidate that passes every test against the nominal model but
    that one overrules the winner when it removes the confirmation's own share
    (:attr:`Settings.min_heldout_gain`) of the winner's held-out residual energy, by
    more than the noise margin; of several, the one that leaves the least. ``ranked``
    is sorted by BIC; the candidate named is returned marked confirmed.
    """
    confirmed = [c for c in ranked if c.confirmed]
    if not confirmed:
        return None
    winner = confirmed[0]
    refused_over_moved = [
        c
        for c in ranked
        if not c.confirmed
        and c.moved
        and confirms(c.delta_bic, c.heldout_gain, c.heldout_removed_over_noise, settings)
    ]
    better = [
        c
        for c in refused_over_moved
        if c.heldout_rss <= (1.0 - settings.min_heldout_gain) * winner.heldout_rss
        and winner.heldout_rss - c.heldout_rss > settings.noise_factor * reference["noise_energy"]
    ]
    if not better:
        return winner
    chosen = min(better, key=lambda c: c.heldout_rss)
    named = dataclasses.replace(chosen, confirmed=True)
    ranked[ranked.index(chosen)] = named
    return named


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
