"""The whole loop: diagnose, add the effect, diagnose again, until ``none``
(``pendulab diagnose --iterate``, docs/diagnose.md "Several effects").

Each pass is :func:`~pendulab.identify.diagnose.result.diagnose` with the model the
pass before augmented as its nominal one, so it looks for one effect more. An effect
named early absorbs part of one not yet named (a friction level fitted without the
delay that also slows the arm), so after the last pass every effect found is refitted
together with the nominal parameters they moved (:func:`refit_jointly`), and each is
re-confirmed by taking it out of the final model again: the held-out residual energy
must grow by the same fraction and noise margin the diagnosis asks of a new effect
(:func:`recheck`). One that no longer holds is kept in the model but reported.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pendulab.identify.diagnose.candidates import (
    Candidate,
    _Coding,
    confirms,
    fit_candidate,
    held_out,
    moved_json,
)
from pendulab.identify.diagnose.data import (
    MAX_ZERO,
    ZERO_UNIT,
    Prepared,
    Settings,
    fit_percent,
    fit_zero,
    residuals,
    simulate_free,
    simulate_windows,
)
from pendulab.identify.diagnose.result import Diagnosis, _by_channel, diagnose, jsonable, nrmse
from pendulab.logs.runs import Run
from pendulab.plant.effects import COUPLED_RATIO
from pendulab.sensing.augmented import AugmentedModel, Effect

#: Passes ``--iterate`` runs at most when not told (``--max-passes``).
DEFAULT_MAX_PASSES = 4
#: In a pass after the first, this many of the best candidates by BIC (and the pass's
#: own winner) are refitted together with the effects found before them and scored
#: again; the pass's winner is chosen among them (:func:`fitted_together`).
JOINT_CONTENDERS = 4


@dataclass(frozen=True)
class Recheck:
    """One found effect taken out of the final model again (held-out part)."""

    effect: Effect
    heldout_rss_with: float
    heldout_rss_without: float
    gain: float
    removed_over_noise: float
    holds: bool

    def as_dict(self, rig: str) -> dict[str, Any]:
        """JSON form."""
        return {
            "effect": self.effect.name,
            "location": self.effect.location,
            "parameters": self.effect.values,
            "units": self.effect.units(rig, self.effect.location),
            "heldout_rss_with": self.heldout_rss_with,
            "heldout_rss_without": self.heldout_rss_without,
            "heldout_gain": self.gain,
            "heldout_removed_over_noise": self.removed_over_noise,
            "holds": self.holds,
        }


@dataclass
class Iteration:
    """The passes of ``diagnose --iterate`` and the final model (see :meth:`as_json`)."""

    passes: list[Diagnosis]
    nominal: AugmentedModel
    final: AugmentedModel
    refitted: bool
    fit_final: dict[str, float]
    rechecks: list[Recheck]
    #: ``"none"``, ``"max_passes"``, or ``"no_gain"`` (the last pass's effect widened
    #: the gap simulated from the initial state and was not added).
    stopped: str
    seconds: float
    warnings: list[str] = field(default_factory=list)

    @property
    def rig(self) -> str:
        return self.nominal.rig

    @property
    def found(self) -> list[Effect]:
        """The effects found, in the order they were named, with their final values."""
        return list(self.final.effects[len(self.nominal.effects) :])

    @property
    def effects(self) -> list[str]:
        """The names of the effects found, in order."""
        return [e.name for e in self.found]

    @property
    def gap_before(self) -> float:
        """NRMSE of the nominal model (the first pass's 'before')."""
        return nrmse(self.passes[0].fit_before)

    @property
    def gap_final(self) -> float:
        """NRMSE of the final model (all effects found, refitted together)."""
        return nrmse(self.fit_final)

    @property
    def shrink(self) -> float:
        """Cumulative gap shrink: nominal NRMSE over the final model's."""
        return _ratio(self.gap_before, self.gap_final)

    @property
    def moved(self) -> dict[str, tuple[float, float]]:
        """Nominal parameters the final model changed: name -> (set's value, final)."""
        out = {}
        for f in dataclasses.fields(self.nominal.params):
            before = getattr(self.nominal.params, f.name)
            after = getattr(self.final.params, f.name)
            if before != after:
                out[f.name] = (float(before), float(after))
        return out

    def added(self, number: int) -> bool:
        """Whether pass ``number`` (from 1) added its effect to the model."""
        d = self.passes[number - 1]
        return d.winner is not None and not (
            self.stopped == "no_gain" and number == len(self.passes)
        )

    def pass_gaps(self) -> list[dict[str, float]]:
        """Per pass: NRMSE before and after, the pass's shrink and the cumulative one."""
        first = self.gap_before
        rows = []
        for d in self.passes:
            before, after = nrmse(d.fit_before), nrmse(d.fit_after)
            rows.append(
                {
                    "gap_before": before,
                    "gap_after": after,
                    "shrink": _ratio(before, after),
                    "cumulative_shrink": _ratio(first, after),
                }
            )
        return rows

    def as_json(self) -> dict[str, Any]:
        """``{"passes": [per-pass diagnosis + gaps], "final": {...}, "effects", ...}``."""
        passes = []
        for number, (d, gaps) in enumerate(zip(self.passes, self.pass_gaps(), strict=True), 1):
            passes.append({"pass": number, "added": self.added(number), **gaps, **d.as_json()})
        rig = self.rig
        return {
            "iterate": True,
            "rig": rig,
            "effects": self.effects,
            "stopped": self.stopped,
            "passes": passes,
            "final": {
                "effects": [
                    {
                        "effect": e.name,
                        "location": e.location,
                        "parameters": e.values,
                        "units": e.units(rig, e.location),
                    }
                    for e in self.found
                ],
                "nominal_parameters": moved_json(self.moved, self.final),
                "refitted_jointly": self.refitted,
                "fit_before": self.passes[0].fit_before,
                "fit_after": self.fit_final,
                "gap_before": self.gap_before,
                "gap_after": self.gap_final,
                "cumulative_shrink": self.shrink,
                "rechecks": [r.as_dict(rig) for r in self.rechecks],
            },
            "warnings": self.warnings,
            "seconds": self.seconds,
        }


def _ratio(before: float, after: float) -> float:
    return before / after if after > 0 else math.inf


def _heldout(model: AugmentedModel, prep: Prepared, settings: Settings) -> float:
    zero = fit_zero(model, prep, settings)
    r = residuals(model, prep, "holdout", zero).ravel()
    return float(np.sum(r * r))


def refit_jointly(
    model: AugmentedModel,
    nominal: AugmentedModel,
    prep: Prepared,
    settings: Settings,
) -> AugmentedModel:
    """The effects ``model`` adds to ``nominal`` and the nominal parameters they trade
    off against, fitted together (and the gravity zero) on the training windows.

    Started from the values the passes found, so this is a local polish, not a search:
    the passes' grids did the searching. Each effect's parameters keep the coding and
    range of the diagnosis (:class:`~.candidates._Coding`); each coupled nominal
    parameter stays within :data:`COUPLED_RATIO` of the *nominal* set's value, as in a
    single pass. Accepted only if it does not worsen the held-out residual energy.

    Returns
    -------
    AugmentedModel
        The refitted model, or ``model`` itself when the refit is not accepted.
    """
    from scipy.optimize import least_squares

    rig = model.rig
    base = len(nominal.effects)
    found = model.effects[base:]
    if not found:
        return model
    codings = []
    for e in found:
        full = _Coding.of(type(e), rig, e.location, model.params)
        n = full.n_effect
        codings.append(
            _Coding(
                full.names[:n],
                n,
                full.lower[:n],
                full.upper[:n],
                full.offset[:n],
                full.log[:n],
                full.nominal[:n],
            )
        )
    coupled: list[str] = []
    for e in found:
        for name in type(e).coupled(rig, e.location):
            if name not in coupled and getattr(nominal.params, name) > 0:
                coupled.append(name)
    ref = np.array([float(getattr(nominal.params, n)) for n in coupled])
    low, high = (math.log(r) for r in COUPLED_RATIO)

    def model_of(x: np.ndarray) -> AugmentedModel:
        effects, at = [], 0
        for e, c in zip(found, codings, strict=True):
            values = c.decode(x[at : at + c.n_effect])
            effects.append(type(e)(e.location, *map(float, values)))
            at += c.n_effect
        moved = dict(zip(coupled, map(float, ref * np.exp(x[at : at + len(coupled)])), strict=True))
        params = dataclasses.replace(model.params, **moved) if moved else model.params
        return AugmentedModel(rig, params, (*nominal.effects, *effects))

    x0, lo, hi = [], [], []
    for e, c in zip(found, codings, strict=True):
        values = c.clip(np.array([e.values[n] for n in c.names]))
        a, b = c.bounds()
        x0.append(c.encode(values))
        lo.append(a)
        hi.append(b)
    start = np.array([float(getattr(model.params, n)) for n in coupled])
    x0.append(np.log(start / ref))
    lo.append(np.full(len(coupled), low))
    hi.append(np.full(len(coupled), high))
    zero0 = fit_zero(model, prep, settings)
    x0.append(np.array([zero0 / ZERO_UNIT]))
    lo.append(np.array([-MAX_ZERO / ZERO_UNIT]))
    hi.append(np.array([MAX_ZERO / ZERO_UNIT]))
    x0_all, lo_all, hi_all = np.concatenate(x0), np.concatenate(lo), np.concatenate(hi)
    margin = 1e-9 * (hi_all - lo_all)
    x0_all = np.clip(x0_all, lo_all + margin, hi_all - margin)

    def train(x: np.ndarray) -> np.ndarray:
        return residuals(model_of(x[:-1]), prep, "train", ZERO_UNIT * x[-1]).ravel()

    start_cost = float(np.sum(train(x0_all) ** 2))
    solution = least_squares(
        train,
        x0_all,
        bounds=(lo_all, hi_all),
        diff_step=1e-3,
        max_nfev=settings.max_nfev,
        method="trf",
    )
    if float(np.sum(solution.fun**2)) >= start_cost:
        return model
    refitted = model_of(solution.x[:-1])
    if _heldout(refitted, prep, settings) > _heldout(model, prep, settings):
        return model
    return refitted


def _rescored(c: Candidate, d: Diagnosis, nominal: AugmentedModel, settings: Settings) -> Candidate:
    """``c`` refitted with the effects found before it (:func:`refit_jointly`) and
    scored again against the pass's reference, with the same tests as in the pass."""
    prep, ref = d.prep, d.reference
    model = c.model or d.nominal.with_effect(c.effect)
    joint = refit_jointly(model, nominal, prep, settings)
    zero = fit_zero(joint, prep, settings)
    r = residuals(joint, prep, "train", zero).ravel()
    rss, n = float(r @ r), r.size
    # The same penalty as in the pass: the earlier effects' parameters were paid for
    # in their own passes, and this only lets them settle with the new one.
    fit_term = c.n * math.log(max(c.rss, 1e-300) / c.n)
    base = n * math.log(max(rss, 1e-300) / n)
    aic, bic = base + (c.aic - fit_term), base + (c.bic - fit_term)
    hold_rss, gain, removed = held_out(joint, prep, zero, ref)
    delta = bic - ref["bic"]
    # It must still earn its place beyond the nominal parameters it moves, as in the pass.
    confirmed = confirms(delta, gain, removed, settings) and (
        math.isnan(c.moved_delta_bic) or c.moved_delta_bic < -settings.evidence
    )
    moved = {
        f.name: (float(getattr(d.nominal.params, f.name)), float(getattr(joint.params, f.name)))
        for f in dataclasses.fields(joint.params)
        if getattr(joint.params, f.name) != getattr(d.nominal.params, f.name)
    }
    return dataclasses.replace(
        c, effect=joint.effects[-1], rss=rss, n=n, aic=aic, bic=bic, delta_bic=delta,
        heldout_rss=hold_rss, heldout_gain=gain, heldout_removed_over_noise=removed,
        confirmed=confirmed, zero=zero, moved=moved, model=joint,
    )  # fmt: skip


def _same(a: Candidate, b: Candidate) -> bool:
    return (a.effect.name, a.effect.location) == (b.effect.name, b.effect.location)


def best_over_the_whole_run(contenders: list[Candidate]) -> Candidate | None:
    """The contender that leaves the least residual energy over the whole run: the
    fitting part (``rss``) and the held-out part (``heldout_rss``) together.

    Each has passed the in-sample evidence. Where their in-sample fits are close the
    held-out part, which none was fitted to, tells them apart; where they are not, the
    fitting part's seven windows of an 8 s run outweigh the held-out part's three.
    """
    return min(contenders, key=lambda c: c.rss + c.heldout_rss) if contenders else None


def fitted_together(d: Diagnosis, nominal: AugmentedModel, settings: Settings) -> Diagnosis:
    """A later pass with its best candidates refitted together with the effects found
    before them; the winner is the best of those that still pass the pass's tests.

    A pass fits each candidate with the earlier effects held at what they were fitted
    to without it. An effect found first absorbs part of one not yet named: a delay
    fitted alone to a run with a delay and arm friction came out 30-45 % short with the
    gain lowered, and in the next pass the friction then removed only 22 % of the
    held-out residual (under the 30 % asked: not named), or a dead band in its place
    fitted the rest better. Refitted with the delay, the friction explains what the
    short delay left. Each of the :data:`JOINT_CONTENDERS` best candidates by BIC (and
    the pass's winner) is refitted so (:func:`refit_jointly`: the effects, the nominal
    parameters they trade off against, the zero) and scored again against the same
    reference (the model of the pass before), with the same evidence, held-out gain
    and noise margin. Of those that pass, the one that leaves the least residual
    energy over the whole run, fitting and held-out parts together, wins, and its
    jointly fitted model is the pass's model. Not BIC alone: once fitted together, the
    contenders' in-sample fits can be close, and a dead band in a friction's place won
    on BIC by 56 while removing 33 % of the held-out residual against the friction's
    39 %. Not the held-out part alone either: its three windows of an 8 s run can favour
    a contender that fits the other seven far worse (a gain non-linearity at its bound
    leaving 0.462 of held-out residual against the friction's 0.562, and 0.881 of the
    fitting part's against 0.473).
    """
    ranked = sorted(
        (c for c in d.candidates if c.delta_bic < -settings.evidence), key=lambda c: c.bic
    )
    contenders = ranked[:JOINT_CONTENDERS]
    if d.winner is not None and all(c is not d.winner for c in contenders):
        contenders.append(d.winner)
    if not contenders:
        return d
    # Each contender that moved nominal parameters is also fitted without them. Where
    # the fitting part barely shows the effect, its coupled parameters can run to
    # their bounds: a heavier Furuta arm behind a fitted dead band came out with C0 at a
    # tenth of the set's and made the held-out residual 2.8 times worse, while the
    # inertia alone removed most of it. The held-out part, as below, chooses.
    alone = [
        fit_candidate(type(c.effect), c.effect.location, d.nominal, d.prep, settings,
                      d.reference, coupled=False)
        for c in contenders
        if c.moved
    ]  # fmt: skip
    contenders += [c for c in alone if c.delta_bic < -settings.evidence]
    rescored = {id(c): _rescored(c, d, nominal, settings) for c in contenders}
    held = [rescored[id(c)] for c in contenders if rescored[id(c)].confirmed]
    winner = best_over_the_whole_run(held)
    # The report's table: one row per (effect, location), the winner's own form.
    shown = [rescored.get(id(c), c) for c in d.candidates]
    if winner is not None and any(winner is rescored.get(id(c)) for c in alone):
        shown = [winner if _same(c, winner) else c for c in shown]
    candidates = sorted(shown, key=lambda c: c.bic)
    if winner is None:
        return dataclasses.replace(d, candidates=candidates, winner=None, augmented=d.nominal,
                                   fit_after=d.fit_before, sim_after=d.sim_before,
                                   windowed_fit_after=d.windowed_fit_before)  # fmt: skip
    augmented = winner.model
    assert augmented is not None
    prep = d.prep
    names = prep.run.measured_names
    sim_after = simulate_free(augmented, prep, winner.zero)
    windowed, covered = simulate_windows(augmented, prep, "all", winner.zero)
    cov = prep.valid & covered[:, None]
    return dataclasses.replace(
        d, candidates=candidates, winner=winner, augmented=augmented, sim_after=sim_after,
        fit_after=_by_channel(names, fit_percent(prep.y, sim_after, prep.valid)),
        windowed_fit_after=_by_channel(names, fit_percent(prep.y, windowed, cov)),
    )  # fmt: skip


def recheck(
    model: AugmentedModel,
    nominal: AugmentedModel,
    prep: Prepared,
    settings: Settings,
    noise_energy: float,
) -> list[Recheck]:
    """Take each effect ``model`` adds to ``nominal`` out again and score the held-out gap.

    The effect still holds if, without it, the held-out residual energy is larger by
    the fraction (:attr:`Settings.min_heldout_gain`) and the noise margin
    (:attr:`Settings.noise_factor` times ``noise_energy``) a new effect must clear.
    """
    base = len(nominal.effects)
    with_all = _heldout(model, prep, settings)
    out = []
    for i, effect in enumerate(model.effects[base:], start=base):
        without = AugmentedModel(
            model.rig, model.params, model.effects[:i] + model.effects[i + 1 :]
        )
        rss = _heldout(without, prep, settings)
        gain = 1.0 - with_all / rss if rss > 0 else 0.0
        removed = (rss - with_all) / noise_energy
        holds = gain >= settings.min_heldout_gain and removed > settings.noise_factor
        out.append(Recheck(effect, with_all, rss, gain, removed, holds))
    return out


def diagnose_iteratively(
    run: Run,
    params: Any,
    *,
    rig: str | None = None,
    settings: Settings = Settings(),  # noqa: B008 (Settings is frozen)
    max_passes: int = DEFAULT_MAX_PASSES,
    params_source: str = "",
    progress: Any = None,
) -> Iteration:
    """Diagnose, add the effect found and diagnose again, until ``none`` or ``max_passes``.

    Parameters
    ----------
    run : Run
    params : parameter dataclass, or AugmentedModel
        The nominal model (an augmented one: its effects are part of it).
    rig : str, optional
    settings : Settings
    max_passes : int
        At least 1.
    params_source : str
    progress : callable, optional
        Called with a line of text per pass and per candidate.

    Returns
    -------
    Iteration
    """
    import time

    if max_passes < 1:
        raise ValueError(f"max_passes must be at least 1, got {max_passes}")
    started = time.perf_counter()
    rig = rig or run.rig
    nominal = params if isinstance(params, AugmentedModel) else AugmentedModel(rig, params)
    passes: list[Diagnosis] = []
    warnings: list[str] = []
    current = nominal
    stopped = "max_passes"
    for number in range(1, max_passes + 1):
        if progress is not None:
            progress(f"pass {number}: {len(current.effects)} effect(s) in the nominal model")
        source = params_source if number == 1 else f"pass {number - 1}'s augmented model"
        # The nominal parameters an earlier effect moved were fitted without the effect
        # this pass looks for (a gain lowered to stand for a friction not yet named):
        # every candidate is fitted with them again.
        also = tuple(
            f.name
            for f in dataclasses.fields(nominal.params)
            if getattr(current.params, f.name) != getattr(nominal.params, f.name)
        )
        d = diagnose(
            run,
            current,
            rig=rig,
            settings=settings,
            params_source=source,
            progress=progress,
            also=also,
            # The later passes are held to it below, after their joint refit.
            require_gap_shrink=number == 1,
        )
        if number > 1:
            d = fitted_together(d, nominal, settings)
        passes.append(d)
        if d.winner is None:
            stopped = "none"
            if d.refused:
                warnings.append(f"pass {number}'s {d.refused}")
            break
        # After the first pass the model already fits: a further effect must also
        # shrink the gap simulated from the initial state, not only the windowed
        # residual (a 10 s Furuta run, seed 3: after the delay and the arm friction, an
        # inertia change at the pendulum with its damping at the bound, confirmed on the
        # held-out windows, took the free simulation's NRMSE from 0.014 to 0.032).
        if number > 1 and nrmse(d.fit_after) >= nrmse(d.fit_before):
            stopped = "no_gain"
            warnings.append(
                f"pass {number}'s {d.winner.effect.describe(rig)} was confirmed on the "
                f"held-out windows but widens the gap simulated from the initial state "
                f"({nrmse(d.fit_before):.4g} -> {nrmse(d.fit_after):.4g}): not added"
            )
            break
        current = d.augmented
    first = passes[0]
    prep = first.prep
    refitted = current
    if len(current.effects) > len(nominal.effects) + 1:
        # One effect alone was fitted with everything else it trades off against in
        # its own pass; with two or more, the earlier ones were fitted without the later.
        refitted = refit_jointly(current, nominal, prep, settings)
    zero = fit_zero(refitted, prep, settings)
    sim = simulate_free(refitted, prep, zero)
    fit_final = _by_channel(run.measured_names, fit_percent(prep.y, sim, prep.valid))
    checks = recheck(refitted, nominal, prep, settings, first.reference["noise_energy"])
    warnings += [
        f"{c.effect.name} at {c.effect.location} no longer holds in the final model: "
        f"it removes only {c.gain:.0%} of the held-out residual energy of the model "
        f"without it ({c.removed_over_noise:.1f} times the noise energy)"
        for c in checks
        if not c.holds
    ]
    if stopped == "max_passes" and len(passes) == max_passes:
        warnings.append(
            f"stopped after {max_passes} passes without reaching none: more may be missing"
        )
    return Iteration(
        passes=passes,
        nominal=nominal,
        final=refitted,
        refitted=refitted is not current,
        fit_final=fit_final,
        rechecks=checks,
        stopped=stopped,
        seconds=time.perf_counter() - started,
        warnings=warnings,
    )


__all__ = [
    "DEFAULT_MAX_PASSES",
    "Iteration",
    "Recheck",
    "diagnose_iteratively",
    "fitted_together",
    "jsonable",
    "recheck",
    "refit_jointly",
]
