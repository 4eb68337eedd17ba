"""``pendulab identify <procedure>``: the seeds' identification procedures as commands.

Procedures (docs/identification.md):

* ``motor``: seed 000 sec. 4.4, motor-driver identification of one H-bridge motor;
* ``damping``: seed 000 sec. 4.5, pendulum damping from free swings;
* ``validate``: seed 000 sec. 4.6, models of different order against an open-loop run;
* ``furuta-ekf``: seed 001 sec. 3.2, ``C1, Kf1`` by the joint state-parameter EKF;
* ``furuta-pulse``: seed 001 sec. 3.3, ``J0, C0, Kf0, Ku`` by nonlinear least squares.

Each runs on its own emulated experiment (``--emulate``: the seed's protocol on the
emulated rig, seeded, the truth from ``--params``) or on recorded runs (``--run FILE``,
a run CSV or a logger MCAP file, read by :func:`pendulab.logs.runs.load_run`). It prints the
estimates with their 1-sigma (and the truth when emulated), and writes them as JSON
(``--json OUT``) and as an HTML report with PNG figures (``--report DIR``). Progress
goes to stderr.

This module is imported when the command line is built, so it imports nothing heavy at
the top: the procedures (scipy, numba) and matplotlib load when a procedure runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pendulab.plant import params as params_mod
from pendulab.plant.params import ParameterError

PROCEDURES = ("motor", "damping", "validate", "furuta-ekf", "furuta-pulse")

#: Default parameter set per procedure: the emulated truth and, for recorded runs, the
#: known parameters. The Furuta procedures default to Table 3.3 as printed, which holds
#: the seed's identified values (the EKF's C1, Kf1 and the least squares' J0, C0, Kf0,
#: Ku), so an emulated run checks the procedure against the published numbers.
DEFAULT_SETS = {
    "motor": "hbridge-thesis",
    "damping": "pendulum-thesis",
    "validate": "hbridge-thesis",
    "furuta-ekf": "furuta-table33",
    "furuta-pulse": "furuta-table33",
}
RIG_OF = {
    "motor": "hbridge",
    "damping": "pendulum",
    "validate": "hbridge",
    "furuta-ekf": "furuta",
    "furuta-pulse": "furuta",
}
TITLES = {
    "motor": "Motor-driver identification (seed 000 sec. 4.4)",
    "damping": "Pendulum damping from free swings (seed 000 sec. 4.5)",
    "validate": "Model validation on the open-loop zeroing run (seed 000 sec. 4.6)",
    "furuta-ekf": "C1, Kf1 by the extended Kalman filter (seed 001 sec. 3.2)",
    "furuta-pulse": "J0, C0, Kf0, Ku by nonlinear least squares (seed 001 sec. 3.3)",
}


@dataclass
class Outcome:
    """What a procedure hands to the output: estimates, truth, text and figures."""

    estimates: dict[str, tuple[float, float, str]]
    truth: dict[str, float] = field(default_factory=dict)
    experiment: str = ""
    comparison: str = ""
    notes: list[str] = field(default_factory=list)
    figures: Callable[[], list[tuple[str, Any]]] | None = None


def _progress(text: str) -> None:
    print(f"pendulab identify: {text}", file=sys.stderr, flush=True)


def _parse_pairs(text: str | None, option: str) -> dict[str, float]:
    """``NAME=VALUE,NAME=VALUE`` -> dict, or a ParameterError naming the option."""
    if not text:
        return {}
    out: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number):
            raise ParameterError(f"{option} takes NAME=VALUE[,NAME=VALUE...], got {item!r}")
        out[name.strip()] = number
    return out


def _positive(value: float, option: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{option} must be a positive number, got {value!r}")
    return value


def _load_runs(args: argparse.Namespace, rig: str) -> list[Any]:
    from pendulab.logs.runs import load_run

    return [load_run(path, rig) for path in args.run]


def _truth_rows(outcome: Outcome) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for name, (value, sigma, unit) in outcome.estimates.items():
        truth = outcome.truth.get(name)
        rows.append(
            (
                name,
                f"{value:.5g}",
                f"{sigma:.2g}" if sigma else "-",
                "" if truth is None else f"{truth:.5g}",
                unit,
            )
        )
    return rows


# ------------------------------------------------------------------ procedures


def _parse_anchor(text: str) -> tuple[str, float, float]:
    """``NAME=VALUE[:RELATIVE_SIGMA]`` (1 % when the sigma is left out)."""
    name, sep, rest = text.partition("=")
    value, _, rel = rest.partition(":")
    try:
        anchor = (name.strip(), float(value), float(rel) if rel else 0.01)
    except ValueError:
        anchor = ("", math.nan, math.nan)
    if not sep or not all(math.isfinite(v) and v > 0 for v in anchor[1:]):
        raise ParameterError(f"--anchor takes NAME=VALUE[:RELATIVE_SIGMA], got {text!r}")
    if anchor[0] not in ("R", "L", "k_t"):
        raise ParameterError(f"--anchor: the anchor must be R, L or k_t, got {anchor[0]!r}")
    return anchor


def _motor(args: argparse.Namespace, p: Any) -> Outcome:
    from pendulab.identify import motor as im
    from pendulab.identify import motor_experiment as ime
    from pendulab.identify.motor_figures import motor_figures

    motor = args.motor
    known = im.MotorParams.from_hbridge(p, motor)
    beta_prior = (im.TABLE_4_4_1.beta, im.TABLE_4_4_1.beta)
    if args.beta_prior:
        value, _, sigma = args.beta_prior.partition(":")
        try:
            beta_prior = (float(value), float(sigma) if sigma else float(value))
        except ValueError:
            raise ParameterError(
                f"--beta-prior takes VALUE[:SIGMA], got {args.beta_prior!r}"
            ) from None
    given_anchor = _parse_anchor(args.anchor) if args.anchor else None
    truth: dict[str, float] = {}
    if args.emulate:
        protocol = ime.QUICK_PROTOCOL if args.quick else ime.MotorProtocol()
        _progress(
            f"emulating motor {motor} of {args.params_name}: {len(protocol.frequencies)} "
            f"harmonic segments from {min(protocol.frequencies):g} to "
            f"{max(protocol.frequencies):g} rad/s"
        )
        from pendulab.sensing.encoders import QuadratureEncoder

        run = ime.emulate_motor_experiment(
            known, protocol, encoder=QuadratureEncoder(seed=args.seed)
        )
        # On the emulated rig the resistance is "measured" exactly, as an ohmmeter
        # would on the real one: the anchor that fixes the unobservable scale.
        anchor = ("R", known.R, 0.01)
        source = f"emulated unloaded motor {motor} ({args.params_name}), eq. 4.12"
        proto = im.prototype_of(known)
        truth = {
            # The DC slope is k_e + R beta / k_t (eq. 4.42 at steady speed).
            "dc.k_e": known.k_e + known.R * known.beta / known.k_t,
            "k_e": known.k_e, "R": known.R, "L": known.L,
            "beta": known.beta, "k_t": known.k_t, "J": known.J,
            "frequency.k": proto.k, "frequency.zeta": proto.zeta,
            "frequency.omega_n": proto.omega_n, "target.k": proto.k,
            "target.zeta": proto.zeta, "target.omega_n": proto.omega_n,
            "position.zeta": proto.zeta, "position.omega_n": proto.omega_n,
            "speed.zeta": proto.zeta, "speed.omega_n": proto.omega_n,
            "position.k": proto.k, "speed.k": proto.k,
        }  # fmt: skip
    else:
        (recorded,) = _load_runs(args, "hbridge")[:1]
        run = im.MotorRun(t=recorded.t, v=recorded[f"v{motor}"], theta=recorded[f"theta_m{motor}"])
        anchor = ("R", im.TABLE_4_4_1.R, 0.5)
        source = f"{recorded.source}, motor {motor}"
    if given_anchor is not None:
        anchor = given_anchor
    result = im.identify_motor(
        run, J=known.J, anchor=anchor, beta_prior=beta_prior, progress=_progress
    )
    est = result.estimates()
    a_name, a_value, a_rel = anchor
    experiment = (
        f"{source}: {run.t.size} samples over {run.t[-1] - run.t[0]:.1f} s. "
        f"DC staircase, reversal steps and {len(result.harmonics)} harmonic segments "
        f"of eq. 4.49. Anchor {a_name} = {a_value:.4g} ({a_rel:.0%} 1-sigma); "
        f"beta prior {beta_prior[0]:.3g} +- {beta_prior[1]:.2g} N m s; J = {known.J:.3g} "
        "kg m^2 (nominal). Target taken from: "
        + ", ".join(f"{k} <- {v}" for k, v in result.target.sources.items())
        + "."
    )
    pub = im.TABLE_4_4_3[motor]
    t = result.target.prototype
    comparison = "\n".join(
        [
            "The prototype found here, Table 4.4.3's target for this motor, and the "
            f"prototype of {args.params_name}'s motor {motor} by eq. 4.41. The seed's "
            "records are not published; how its tables 4.4.2-4.4.4 and 4.6.1 relate to "
            "each other is in docs/identification.md.",
            "",
            f"| quantity | here | Table 4.4.3 (target) | {args.params_name} |",
            "|---|---|---|---|",
            f"| gain k [rad/s/V] | {t.k:.4g} | {pub[0]:.4g} | {im.prototype_of(known).k:.4g} |",
            f"| damping ratio | {t.zeta:.4g} | {pub[1]:.4g} | {im.prototype_of(known).zeta:.4g} |",
            f"| natural frequency [rad/s] | {t.omega_n:.5g} | {pub[2]:.5g} | "
            f"{im.prototype_of(known).omega_n:.5g} |",
        ]
    )
    return Outcome(
        est,
        truth,
        experiment,
        comparison,
        result.notes,
        lambda: motor_figures(result, motor=motor),
    )


def _damping(args: argparse.Namespace, p: Any) -> Outcome:
    from pendulab.identify import pendulum as ip
    from pendulab.identify.pendulum import PendulumRun

    window = (5.0, 20.0)
    if args.window:
        try:
            lo, hi = (float(v) for v in args.window.split(","))
        except ValueError:
            raise ParameterError(
                f"--window takes LOW,HIGH in degrees, got {args.window!r}"
            ) from None
        if not 0 < lo < hi:
            raise ParameterError(f"--window needs 0 < LOW < HIGH, got {args.window!r}")
        window = (lo, hi)
    truth: dict[str, float] = {}
    if args.emulate:
        swing_time = 8.0 if args.quick else 20.0
        _progress(
            f"emulating free swings from 15, 25, 45 deg ({swing_time:g} s each), "
            f"{args.params_name}, Coulomb {args.coulomb:g} N m"
        )
        from pendulab.sensing.encoders import QuadratureEncoder

        run = ip.emulate_free_swings(
            p,
            swing_time=swing_time,
            coulomb=args.coulomb,
            encoder=QuadratureEncoder(seed=args.seed),
        )
        source = f"emulated pendulum ({args.params_name}), eq. 4.51"
        truth = {"J_p": p.J_p, "c_p.with_coulomb": p.c_p, "tau_c": args.coulomb}
        if args.coulomb == 0:
            truth.update({"c_p": p.c_p, "c_p.window": p.c_p})
    else:
        (recorded,) = _load_runs(args, "pendulum")[:1]
        run = PendulumRun(recorded.t, recorded["theta"])
        source = recorded.source
    result = ip.identify_damping(
        run, p, window_deg=window, fit_inertia=args.fit_inertia, progress=_progress
    )
    experiment = (
        f"{source}: {run.t.size} samples over {run.t[-1] - run.t[0]:.1f} s, "
        f"{len(result.swings)} free swings found (releases at "
        + ", ".join(f"{s.release_deg:.1f}" for s in result.swings)
        + f" deg). Known: m_p = {p.m_p:g} kg, l_p = {p.l_p:g} m, "
        + ("J_p fitted" if args.fit_inertia else f"J_p = {p.J_p:.4g} kg m^2")
        + f". Operating window {window[0]:g}-{window[1]:g} deg."
    )
    comparison = (
        "Sec. 4.5 chose c_p = 1.3e-4 N m s/rad for the 20-5 deg region (Table 4.6.1 "
        "prints 1.5e-4); the records behind it are not published, so the number itself "
        f"cannot be recomputed. Here: whole swings {result.c_p:.3g}, operating window "
        f"{result.c_p_window:.3g}, with a Coulomb term {result.c_p_coulomb_model:.3g} "
        f"plus tau_c = {result.tau_c:.3g} N m."
    )
    return Outcome(
        result.estimates(),
        truth,
        experiment,
        comparison,
        result.notes,
        lambda: ip.damping_figures(result, run),
    )


def _validate(args: argparse.Namespace, p: Any) -> Outcome:
    from pendulab.identify import pendulum as ip

    if args.emulate:
        truth_name = args.truth or args.params_name
        truth_p = params_mod.load(truth_name, rig="hbridge")
        voltages = ip.zeroing_voltage_sequence(amplitude=args.amplitude)
        _progress(
            f"emulating the open-loop zeroing run on {truth_name} with "
            f"{args.motor_model}-order motors ({voltages.shape[0]} ticks)"
        )
        run = ip.emulate_validation_run(truth_p, voltages, motor_model=args.motor_model)
        source = (
            f"emulated rig ({truth_name}, {args.motor_model}-order motors, nonlinear "
            f"pendulum), Fig. 4.6.5 voltages at {args.amplitude:g} V"
        )
    else:
        (recorded,) = _load_runs(args, "hbridge")[:1]
        run = ip.HBridgeRun(
            recorded.t,
            recorded.inputs,
            recorded["theta_m1"],
            recorded["theta_m2"],
            recorded["theta_p"],
        )
        source = recorded.source
    result = ip.validate_models(run, p, progress=_progress)
    lines = [
        "Fit [%] = 100 (1 - |error| / |record - mean|): 100 is exact, 0 no better than "
        "the record's mean.",
        "",
        "| model | motor 1 speed | motor 1 angle | motor 2 angle | cart x | cart y "
        "| cart y speed | pendulum |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in result.scores:
        f = s.fit
        lines.append(
            f"| {s.name} | {f['omega_m1']:.1f} | {f['theta_m1']:.1f} | {f['theta_m2']:.1f} "
            f"| {f['x']:.1f} | {f['y']:.1f} | {f['y_dot']:.1f} | {f['theta_p']:.1f} |"
        )
    comparison = "\n".join(lines)
    experiment = (
        f"{source}: {run.t.size} samples over {run.t[-1] - run.t[0]:.1f} s. Models "
        f"built from {args.params_name}."
    )
    return Outcome(
        result.estimates(),
        {},
        experiment,
        comparison,
        result.notes,
        lambda: ip.validation_figures(result),
    )


def _furuta_runs(args: argparse.Namespace) -> list[Any]:
    from pendulab.identify.furuta import FurutaRun

    return [FurutaRun(r.t, r["u"], r["alpha"], r["beta"]) for r in _load_runs(args, "furuta")]


def _furuta_ekf(args: argparse.Namespace, p: Any) -> Outcome:
    from pendulab.identify import furuta as ifu

    guess = _parse_pairs(args.guess, "--guess")
    unknown = set(guess) - {"C1", "Kf1"}
    if unknown:
        raise ParameterError(f"--guess names {sorted(unknown)}; the EKF estimates C1, Kf1")
    settings = ifu.EkfSettings(
        scheme=args.scheme,
        cutoff=_positive(args.cutoff, "--cutoff"),
        initial_parameters=(
            guess.get("C1", ifu.APPENDIX_C_GUESS[0]),
            guess.get("Kf1", ifu.APPENDIX_C_GUESS[1]),
        ),
    )
    truth: dict[str, float] = {}
    if args.emulate:
        duration = 6.0 if args.quick else 10.0
        starts = (1.09, -1.09)
        _progress(
            f"emulating free swings from {starts} rad ({duration:g} s, arm {args.arm}), "
            f"{args.params_name}"
        )
        runs = [
            ifu.emulate_free_swing(p, b0, duration=duration, arm=args.arm, seed=args.seed + i)
            for i, b0 in enumerate(starts)
        ]
        source = f"emulated free swings ({args.params_name}, arm {args.arm})"
        truth = {"C1": p.C1, "Kf1": p.Kf1}
        for i in range(len(runs)):
            truth[f"run{i + 1}.C1"] = p.C1
            truth[f"run{i + 1}.Kf1"] = p.Kf1
    else:
        runs = _furuta_runs(args)
        source = ", ".join(args.run)
    result = ifu.identify_ekf(runs, p, settings, progress=_progress)
    experiment = (
        f"{source}: {len(runs)} records. Eq. 3.14 with J1 = J1' + m1 l1^2, scheme "
        f"{settings.scheme}, low-pass {settings.cutoff:g} rad/s (a = "
        f"{_a(settings.cutoff, runs[0].t):.3f}, eq. 3.26) "
        f"{'zero-phase' if settings.zero_phase else 'causal'}; Q = {settings.process_noise:g}, "
        f"R = {settings.measurement_noise:g}, P0 = {settings.initial_covariance:g} "
        "(Appendix C); estimates = means over the last 10 %."
    )
    c1, kf1 = ifu.PUBLISHED_EKF
    comparison = (
        f"Sec. 3.2.4 publishes C1 = {c1:.4g} N m s/rad, Kf1 = {kf1:.4g} N m from the rig's "
        f"records (not published). Here: C1 = {result.C1:.4g} +- {result.sigma_C1:.2g}, "
        f"Kf1 = {result.Kf1:.4g} +- {result.sigma_Kf1:.2g}."
    )
    return Outcome(
        result.estimates(),
        truth,
        experiment,
        comparison,
        result.notes,
        lambda: ifu.ekf_figures(result, p, p if args.emulate else None),
    )


def _a(cutoff: float, t: Any) -> float:
    from pendulab.sensing.estimation import low_pass_coefficient

    return low_pass_coefficient(cutoff, float(t[1] - t[0]))


def _furuta_pulse(args: argparse.Namespace, p: Any) -> Outcome:
    from pendulab.identify import furuta as ifu
    from pendulab.plant import furuta

    guess = _parse_pairs(args.guess, "--guess")
    truth: dict[str, float] = {}
    if args.emulate:
        # The seed's pulses are on the Arduino's 0-255 scale; the rig takes STM32 counts.
        steps = (40, -60) if args.quick else (40, -50, 60, -30)
        protocol = ifu.PulseProtocol(
            amplitudes=tuple(map(ifu.counts_from_8bit_steps, steps)),
            duration=2.0 if args.quick else 2.5,
        )
        _progress(
            f"emulating pulses of {', '.join(f'{a:g}' for a in protocol.amplitudes)} counts "
            f"({', '.join(map(str, steps))} 8-bit steps, {protocol.pulse:g} s) "
            f"on {args.params_name}"
        )
        runs = ifu.emulate_pulses(p, protocol, seed=args.seed)
        validation = (
            []
            if args.quick
            else ifu.emulate_pulses(p, ifu.VALIDATION_PROTOCOL, seed=args.seed + 100)
        )
        source = f"emulated pulse responses ({args.params_name})"
        truth = {n: getattr(p, n) for n in ifu.PULSE_PARAMETERS}
    else:
        runs = _furuta_runs(args)
        validation = []
        if args.validate:
            from pendulab.logs.runs import load_run

            validation = [
                ifu.FurutaRun(r.t, r["u"], r["alpha"], r["beta"])
                for r in (load_run(path, "furuta") for path in args.validate)
            ]
        source = ", ".join(args.run)
    result = ifu.identify_pulses(
        runs, p, initial=guess or None, validation_runs=validation, progress=_progress
    )
    experiment = (
        f"{source}: {len(runs)} records fitted, {len(validation)} for validation. "
        "Initial guess: "
        + ", ".join(f"{k} = {v:.4g}" for k, v in result.initial.items())
        + f". {result.evaluations} model evaluations, final cost {result.cost:.4g}."
    )
    pub = dict(zip(ifu.PULSE_PARAMETERS, ifu.PUBLISHED_PULSE, strict=True))
    lines = ["| parameter | here | 1-sigma | sec. 3.3.1 |", "|---|---|---|---|"]
    for n in ifu.PULSE_PARAMETERS:
        lines.append(f"| {n} | {result.values[n]:.4g} | {result.sigma[n]:.2g} | {pub[n]:.4g} |")
    per_step = result.values["Ku"] * furuta.PWM_ARR / furuta.ARDUINO_PWM_TOP
    lines.append(
        f"\nKu in V per STM32 count; sec. 3.3.1 prints {ifu.PUBLISHED_KU_PER_8BIT_STEP:g} V per "
        f"step of the 8-bit scale (x {furuta.ARDUINO_PWM_TOP}/{furuta.PWM_ARR} = "
        f"{pub['Ku']:.6g} V/count); here {per_step:.4g} V per 8-bit step."
    )
    return Outcome(
        result.estimates(),
        truth,
        experiment,
        "\n".join(lines),
        result.notes,
        lambda: ifu.pulse_figures(result),
    )


_RUNNERS: dict[str, Callable[[argparse.Namespace, Any], Outcome]] = {
    "motor": _motor,
    "damping": _damping,
    "validate": _validate,
    "furuta-ekf": _furuta_ekf,
    "furuta-pulse": _furuta_pulse,
}


# ------------------------------------------------------------------ output


def _number(value: float) -> float | None:
    """A finite float, or None (JSON has no NaN); a 1-sigma of 0 means none is given."""
    return float(value) if math.isfinite(value) else None


def outcome_json(
    procedure: str, args: argparse.Namespace, outcome: Outcome, seconds: float
) -> dict[str, Any]:
    """The document ``--json`` writes."""
    return {
        "procedure": procedure,
        "title": TITLES[procedure],
        "source": "emulated" if args.emulate else list(args.run),
        "params": args.params_name,
        "estimates": {
            name: {"value": _number(value), "sigma": _number(sigma) or None, "unit": unit}
            for name, (value, sigma, unit) in outcome.estimates.items()
        },
        "truth": outcome.truth,
        "notes": outcome.notes,
        "seconds": seconds,
    }


def _print_table(outcome: Outcome) -> None:
    rows = [("estimate", "value", "1-sigma", "truth", "unit"), *_truth_rows(outcome)]
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print(
            "  ".join(
                c.ljust(w) if i in (0, 4) else c.rjust(w)
                for i, (c, w) in enumerate(zip(r, widths, strict=True))
            ).rstrip()
        )
    for note in outcome.notes:
        print(f"note: {note}")


def _write_report(directory: Path, procedure: str, outcome: Outcome) -> Path:
    from pendulab.identify.report import write_html_report

    table = ["| estimate | value | 1-sigma | truth | unit |", "|---|---|---|---|---|"]
    table += [f"| {' | '.join(r)} |" for r in _truth_rows(outcome)]
    sections = [("Experiment", outcome.experiment), ("Estimates", "\n".join(table))]
    if outcome.comparison:
        sections.append(("Against the seed", outcome.comparison))
    if outcome.notes:
        sections.append(("Notes", "\n".join(f"- {n}" for n in outcome.notes)))
    figures = outcome.figures() if outcome.figures else []
    return write_html_report(directory, TITLES[procedure], sections, figures)


def cmd_identify(args: argparse.Namespace) -> int:
    """Run one identification procedure and write its outputs."""
    from pendulab.identify.fitting import IdentificationError

    procedure = args.procedure
    rig = RIG_OF[procedure]
    args.params_name = args.params or DEFAULT_SETS[procedure]
    p = params_mod.load(args.params_name, rig=rig)
    if args.run and len(args.run) > 1 and procedure not in ("furuta-ekf", "furuta-pulse"):
        raise ParameterError(f"identify {procedure} takes one --run file, got {len(args.run)}")
    start = time.perf_counter()
    try:
        outcome = _RUNNERS[procedure](args, p)
    except IdentificationError as exc:
        where = "emulated run" if args.emulate else ", ".join(args.run)
        raise ParameterError(f"identify {procedure}: {where}: {exc}") from None
    seconds = time.perf_counter() - start
    _progress(f"done in {seconds:.1f} s")
    _print_table(outcome)
    if args.json:
        doc = outcome_json(procedure, args, outcome, seconds)
        text = json.dumps(doc, indent=2, allow_nan=False)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n", encoding="utf-8")
            _progress(f"wrote {args.json}")
    if args.report:
        index = _write_report(Path(args.report), procedure, outcome)
        _progress(f"wrote {index}")
    return 0


# ------------------------------------------------------------------ argument parser


def add_identify_parser(sub: Any) -> None:
    """Add ``identify`` and its procedures to the ``pendulab`` subcommands."""
    identify = sub.add_parser(
        "identify",
        help="run one of the seeds' identification procedures (emulated or on a run)",
        description="Each procedure runs on its own emulated experiment (--emulate, the "
        "seed's protocol, seeded, the truth from --params) or on a recorded run (--run "
        "FILE: a run CSV or a logger MCAP file). It prints the estimates with their "
        "1-sigma, and writes JSON (--json) and an HTML report with figures (--report). "
        "See docs/identification.md.",
    )
    procs = identify.add_subparsers(dest="procedure", required=True, metavar="PROCEDURE")
    helps = {
        "motor": "seed 000 sec. 4.4: k_e, step and frequency-response prototypes, R, L, beta, k_t",
        "damping": "seed 000 sec. 4.5: pendulum damping c_p from free swings",
        "validate": "seed 000 sec. 4.6: first/second-order motor, linear/nonlinear pendulum",
        "furuta-ekf": "seed 001 sec. 3.2: C1, Kf1 by the joint state-parameter EKF",
        "furuta-pulse": "seed 001 sec. 3.3: J0, C0, Kf0, Ku by nonlinear least squares",
    }
    for name in PROCEDURES:
        p = procs.add_parser(name, help=helps[name], description=helps[name])
        source = p.add_mutually_exclusive_group(required=True)
        source.add_argument(
            "--emulate", action="store_true", help="run the seed's experiment on the emulated rig"
        )
        source.add_argument(
            "--run",
            action="append",
            metavar="FILE",
            help="recorded run: CSV (docs/formats.md) or logger MCAP"
            + ("; repeat for several records" if name.startswith("furuta") else ""),
        )
        p.add_argument(
            "--params",
            help=f"parameter set: the emulated truth and the known values "
            f"(default {DEFAULT_SETS[name]})",
        )
        p.add_argument("--json", metavar="OUT", help="write the estimates as JSON ('-': stdout)")
        p.add_argument("--report", metavar="DIR", help="write an HTML report with PNG figures")
        p.add_argument(
            "--seed", type=int, default=1, help="seed of the emulated sensors (default 1)"
        )
        p.add_argument(
            "--quick", action="store_true", help="a shorter emulated experiment (for a first look)"
        )
        if name == "motor":
            p.add_argument(
                "--motor", type=int, choices=(1, 2), default=1, help="which motor (default 1)"
            )
            p.add_argument(
                "--anchor",
                metavar="NAME=VALUE[:REL]",
                help="fix the scale eq. 4.39 cannot see: R, L or k_t with its relative "
                "1-sigma (default: the truth's R at 1 %% when emulated, Table 4.4.1's R "
                "at 50 %% on a run)",
            )
            p.add_argument(
                "--beta-prior",
                metavar="VALUE[:SIGMA]",
                help="prior on beta [N m s] (default Table 4.4.1: 9e-6 +- 9e-6)",
            )
        if name == "damping":
            p.add_argument(
                "--coulomb",
                type=float,
                default=0.0,
                metavar="TAU",
                help="emulated truth: add Coulomb friction TAU [N m] (default 0)",
            )
            p.add_argument("--fit-inertia", action="store_true", help="also fit J_p")
            p.add_argument(
                "--window", metavar="LOW,HIGH", help="operating window [deg] (default 5,20)"
            )
        if name == "validate":
            p.add_argument(
                "--truth", help="emulated truth's parameter set (default: the same as --params)"
            )
            p.add_argument(
                "--motor-model",
                choices=("first", "second"),
                default="second",
                help="emulated truth's motor model (default second: eq. 4.12)",
            )
            p.add_argument(
                "--amplitude", type=float, default=2.0, help="zeroing voltage [V] (default 2)"
            )
        if name == "furuta-ekf":
            p.add_argument(
                "--scheme",
                choices=("rk4", "semi-implicit", "explicit"),
                default="rk4",
                help="discrete model: RK4 (default), Appendix A's Euler step, eq. 3.17",
            )
            p.add_argument(
                "--cutoff", type=float, default=45.0, help="low-pass cut-off [rad/s] (default 45)"
            )
            p.add_argument("--guess", metavar="C1=..,Kf1=..", help="initial parameter values")
            p.add_argument(
                "--arm",
                choices=("held", "free"),
                default="held",
                help="emulated experiment: arm held (eq. 3.14 exact) or free",
            )
        if name == "furuta-pulse":
            p.add_argument("--guess", metavar="J0=..,C0=..", help="initial parameter values")
            p.add_argument(
                "--validate",
                action="append",
                metavar="FILE",
                help="a recorded run to simulate with the estimates (not fitted)",
            )
        p.set_defaults(func=cmd_identify, procedure=name)
