"""Output: the terminal summary, the augmented parameter file (step 4), the figures
and the HTML report."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from pendulab.identify.diagnose.iterate import Iteration
from pendulab.identify.diagnose.localisation import describe_localisation
from pendulab.identify.diagnose.result import Diagnosis
from pendulab.logs.runs import CHANNEL_UNITS
from pendulab.sensing import augmented as augment


def _unit(d: Diagnosis, name: str) -> str:
    for f in dataclasses.fields(d.nominal.params):
        if f.name == name:
            return str(f.metadata.get("unit", ""))
    return ""


def moved_lines(d: Diagnosis) -> list[str]:
    """One line per nominal parameter fitted with the winner: set's value -> fitted."""
    lines = []
    for name, (before, after) in d.moved.items():
        ratio = after / before if before else float("nan")
        lines.append(
            f"{name} {before:.4g} -> {after:.4g} {_unit(d, name)} (x{ratio:.3g}, fitted with "
            f"{d.effect})"
        )
    return lines


def summary_text(d: Diagnosis) -> str:
    """The result in a few lines, for the terminal."""
    lines = [f"run {d.source}: {d.rig}, {len(d.prep.run)} samples, {d.prep.run.duration:.2f} s"]
    if d.winner:
        lines.append(f"missing effect: {d.winner.effect.describe(d.rig)}")
        lines.append(
            f"  BIC {d.winner.delta_bic:+.1f} against the nominal model; held-out residual "
            f"energy -{d.winner.heldout_gain:.0%}"
        )
        moved = moved_lines(d)
        if moved:
            lines.append("nominal parameters moved (written in the augmented file):")
            lines += [f"  {line}" for line in moved]
    elif d.refused:
        lines.append(f"missing effect: none ({d.refused})")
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
    if d.moved:
        what += ", " + ", ".join(f"{n} {a:.4g} (was {b:.4g})" for n, (b, a) in d.moved.items())
    description = f"{d.params_source or 'nominal'} + {what} (pendulab diagnose {d.source})"
    return augment.write_model(d.augmented, path, description=description, nominal=d.nominal.params)


def _figures(d: Diagnosis) -> list[tuple[str, Any]]:
    from pendulab.identify.report import new_figure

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
    from pendulab.identify.report import write_html_report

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
        moved = moved_lines(d)
        if moved:
            summary.append(
                "Nominal parameters fitted with it (they trade off against the effect; the "
                "augmented file carries the fitted values):\n\n"
                + "\n".join(f"* {line}" for line in moved)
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
        "| rank | effect | location | parameters | nominal parameters moved | k | dBIC | dAIC "
        "| held-out gain | confirmed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rank, c in enumerate(d.candidates, start=1):
        units = c.effect.units(d.rig, c.effect.location)
        values = "; ".join(f"{n} = {v:.4g} {units[n]}" for n, v in c.effect.values.items())
        moved = "; ".join(f"{n} {b:.4g} -> {a:.4g} {_unit(d, n)}" for n, (b, a) in c.moved.items())
        cand_rows.append(
            f"| {rank} | {c.effect.name} | {c.effect.location} | {values} | {moved or '-'} | "
            f"{c.k} | "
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
        "its typical excursion within a window); BIC = N ln(RSS/N) + k ln N, k counting "
        "the effect's parameters, the nominal parameters fitted with it (a friction with "
        "the joint's viscous coefficient, a dead band or delay with the input gain, an "
        "inertia with the joint's damping; each within 0.1 to 10 times the set's value) "
        "and the gravity zero."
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


# ------------------------------------------------------------------ --iterate


def _found_text(it: Iteration) -> str:
    return ", ".join(e.describe(it.rig) for e in it.found) or "none"


def iteration_summary(it: Iteration) -> str:
    """The passes of ``--iterate`` in a few lines each, then the final model."""
    first = it.passes[0]
    run = first.prep.run
    lines = [f"run {first.source}: {it.rig}, {len(run)} samples, {run.duration:.2f} s"]
    lines.append(
        "pass  effect named                                   NRMSE before -> after  "
        "shrink  cumulative"
    )
    for number, (d, g) in enumerate(zip(it.passes, it.pass_gaps(), strict=True), 1):
        what = d.winner.effect.describe(it.rig) if d.winner else "none"
        if d.winner and not it.added(number):
            what = f"(not added) {what}"
        lines.append(
            f"{number:4d}  {what:45s}  {g['gap_before']:7.4f} -> {g['gap_after']:7.4f}  "
            f"x{g['shrink']:<5.3g}  x{g['cumulative_shrink']:.3g}"
        )
        if d.winner:
            for line in moved_lines(d):
                lines.append(f"{'':6s}{line}")
    stop = {
        "none": "none found",
        "no_gain": "the last effect widened the gap",
        "max_passes": f"--max-passes {len(it.passes)} reached",
    }[it.stopped]
    lines.append(f"stopped: {stop}")
    how = "refitted together" if it.refitted else "as found"
    lines.append(f"final model ({how}): {_found_text(it)}")
    for name, (before, after) in it.moved.items():
        lines.append(f"  {name} {before:.4g} -> {after:.4g} {_set_unit(it, name)}")
    lines.append("fit % per channel (simulation from the initial state): nominal -> final")
    for name in first.fit_before:
        lines.append(f"  {name:9s} {first.fit_before[name]:8.2f} -> {it.fit_final[name]:8.2f}")
    lines.append(
        f"gap (NRMSE) {it.gap_before:.4f} -> {it.gap_final:.4f}: x{it.shrink:.3g} cumulative"
    )
    if it.rechecks:
        lines.append("each effect taken out of the final model again (held-out gap):")
        for c in it.rechecks:
            lines.append(
                f"  {c.effect.name:18s} {c.effect.location:18s} removes {c.gain:6.1%} of the "
                f"held-out residual energy without it ({c.removed_over_noise:.1f}x noise): "
                f"{'holds' if c.holds else 'NO LONGER HOLDS'}"
            )
    for w in it.warnings:
        lines.append(f"warning: {w}")
    lines.append(f"({it.seconds:.1f} s)")
    return "\n".join(lines)


def _set_unit(it: Iteration, name: str) -> str:
    for f in dataclasses.fields(it.nominal.params):
        if f.name == name:
            return str(f.metadata.get("unit", ""))
    return ""


def write_iteration_augmented(it: Iteration, path: Path) -> Path:
    """Write the final model (every effect found) as a parameter file."""
    first = it.passes[0]
    what = _found_text(it)
    if it.moved:
        what += ", " + ", ".join(f"{n} {a:.4g} (was {b:.4g})" for n, (b, a) in it.moved.items())
    description = (
        f"{first.params_source or 'nominal'} + {what} (pendulab diagnose --iterate "
        f"{first.source}, {len(it.passes)} passes)"
    )
    return augment.write_model(it.final, path, description=description, nominal=it.nominal.params)


def _iteration_figure(it: Iteration) -> tuple[str, Any]:
    from pendulab.identify.diagnose.data import fit_zero, simulate_free
    from pendulab.identify.report import new_figure

    first = it.passes[0]
    prep, run = first.prep, first.prep.run
    sim = simulate_free(it.final, prep, fit_zero(it.final, prep, first.settings))
    names = run.measured_names
    fig, axes = new_figure(len(names), 1, sharex=True, height=2.4)
    axes = np.atleast_1d(axes)
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        ax.plot(run.t, prep.y[:, j], color="black", lw=1.0, label="measured")
        ax.plot(run.t, first.sim_before[:, j], color="tab:red", lw=0.9, ls="--", label="nominal")
        ax.plot(run.t, sim[:, j], color="tab:blue", lw=0.9, label="final")
        ax.set_ylabel(f"{name} [{CHANNEL_UNITS.get(name, '')}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return (
        f"Measured, nominal and final model ({_found_text(it)}), simulated from the initial state.",
        fig,
    )


def write_iteration_report(
    it: Iteration, directory: Path, augmented_file: Path | None = None
) -> Path:
    """Write the HTML report of ``--iterate``: ``DIR/index.html`` with the passes, the
    final model and the re-checks, and each pass's own report in ``DIR/pass-N/``."""
    from pendulab.identify.report import write_html_report

    directory = Path(directory)
    first = it.passes[0]
    rows = [
        "| pass | effect named | BIC decrease | held-out gain | NRMSE before | NRMSE after "
        "| shrink | cumulative | report |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for number, (d, g) in enumerate(zip(it.passes, it.pass_gaps(), strict=True), 1):
        index = write_report(d, directory / f"pass-{number}")
        w = d.winner
        what = w.effect.describe(it.rig) if w else "none"
        if w and not it.added(number):
            what += " (not added: widens the gap)"
        rows.append(
            f"| {number} | {what} | "
            f"{-w.delta_bic if w else 0:.1f} | {100 * w.heldout_gain if w else 0:.1f} % | "
            f"{g['gap_before']:.4f} | {g['gap_after']:.4f} | x{g['shrink']:.3g} | "
            f"x{g['cumulative_shrink']:.3g} | {index.relative_to(directory)} |"
        )
    stop = {
        "none": "no further effect found (none)",
        "no_gain": "an effect that widened the gap simulated from the initial state",
        "max_passes": "the pass limit",
    }[it.stopped]
    result = [
        f"Effects found, in the order named: {_found_text(it)}. Stopped at {stop}.",
        f"Gap (NRMSE, simulated from the initial state): {it.gap_before:.4f} with the nominal "
        f"model, {it.gap_final:.4f} with the final one, x{it.shrink:.3g} cumulative.",
    ]
    if it.refitted:
        result.append(
            "The effects' parameters and the nominal parameters they moved were refitted "
            "together on the fitting part after the last pass."
        )
    if it.moved:
        result.append(
            "Nominal parameters the final model changes:\n\n"
            + "\n".join(
                f"* {n} {b:.4g} -> {a:.4g} {_set_unit(it, n)}" for n, (b, a) in it.moved.items()
            )
        )
    if augmented_file is not None:
        result.append(f"Augmented parameter file (every effect found): {augmented_file}")
    for w in it.warnings:
        result.append(f"Warning: {w}.")
    fit_rows = ["| channel | fit % nominal | fit % final |", "|---|---|---|"]
    for name in first.fit_before:
        fit_rows.append(f"| {name} | {first.fit_before[name]:.2f} | {it.fit_final[name]:.2f} |")
    check_rows = [
        "| effect | location | held-out residual energy with / without | x noise | holds |",
        "|---|---|---|---|---|",
    ]
    for c in it.rechecks:
        check_rows.append(
            f"| {c.effect.name} | {c.effect.location} | {c.heldout_rss_with:.4g} / "
            f"{c.heldout_rss_without:.4g} | {c.removed_over_noise:.1f} | "
            f"{'yes' if c.holds else 'no'} |"
        )
    sections = [
        ("Result", "\n\n".join(result)),
        ("Passes", "\n".join(rows)),
        ("Fit per channel", "\n".join(fit_rows)),
        (
            "Each effect taken out of the final model again",
            "An effect holds if the held-out residual energy without it is larger by the "
            f"{first.settings.min_heldout_gain:.0%} and the noise margin a new effect must "
            "clear.\n\n" + "\n".join(check_rows),
        ),
    ]
    title = f"pendulab diagnose --iterate: {Path(first.source).name} ({it.rig})"
    return write_html_report(directory, title, sections, [_iteration_figure(it)])
