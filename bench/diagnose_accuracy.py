"""Diagnosis accuracy: ``pendulab diagnose`` on a seeded family of truth-simulator runs.

Run: ``.venv/bin/python bench/diagnose_accuracy.py [--runs 40] [--held-out] [--markdown]``

Each run is made by the independent truth simulator (``tests/truthsim``) with a case
of :data:`CASES` hidden (single effects of the library on each rig, two-effect pairs,
and runs with nothing hidden), written as a user's files and read back; single-effect
and ``none`` runs are diagnosed once, pairs with ``--iterate``. Run ``i`` takes case
``i mod len(CASES)`` and seed ``base + i``: the cases are ordered so that a small
``--runs`` already spans the three rigs, a pair and ``none`` runs. ``--held-out``
takes a second family of seeds (base 1000 instead of 100) that was not looked at
while the diagnosis was tuned; ``--seed-base N`` another one (a family made fresh
after a change that was designed looking at the held-out runs).

Printed: per run the truth, what was named, the gap (NRMSE) shrink and parameter
errors; then the confusion table (rows: each hidden effect at its location, or
``none``; columns: what the diagnosis named for it), the false positives on ``none``
runs, the median gap shrink and the median and worst fitted-parameter error per
effect. ``--markdown`` prints the tables as Markdown (for docs/diagnose.md). A run the
truth simulator cannot make (``truthsim.SimulationError``: its stick-slip events did not
settle) is listed as not generated, not replaced by another seed; the rates are over
the runs that were made.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import truthsim  # tests/ is on the path (just above)
from pendulab.identify.diagnose import diagnose, diagnose_iteratively, nrmse
from pendulab.logs.runs import load_run
from pendulab.plant import params
from pendulab.sensing.augmented import InertiaMismatch
from truthsim.writer import write

#: (rig, hidden effects in truthsim's ``name:location=...,p=v`` form). The values are
#: docs/diagnose.md's test values; the order interleaves rigs, pairs and ``none``.
CASES: list[tuple[str, tuple[str, ...]]] = [
    (
        "furuta",
        ("coulomb_friction:location=arm,F_c=0.02", "actuation_delay:location=amplifier,tau=0.02"),
    ),
    ("pendulum", ("coulomb_friction:location=pendulum bearing,F_c=1e-3",)),
    ("furuta", ()),
    ("furuta", ("input_deadband:location=amplifier,d=350",)),
    ("hbridge", ("coulomb_friction:location=cart X,F_c=3",)),
    ("pendulum", ()),
    ("furuta", ("actuation_delay:location=amplifier,tau=0.02",)),
    (
        "furuta",
        ("input_deadband:location=amplifier,d=350", "inertia_mismatch:location=arm,delta=1e-3"),
    ),
    ("pendulum", ("inertia_mismatch:location=pendulum,delta=1e-4",)),
    ("hbridge", ()),
    ("furuta", ("input_saturation:location=amplifier,u_sat=600",)),
    ("pendulum", ("viscous_damping:location=pendulum bearing,c=4e-4",)),
    ("furuta", ("backlash:location=arm gearbox,b=0.04",)),
    (
        "pendulum",
        (
            "coulomb_friction:location=pendulum bearing,F_c=5e-4",
            "inertia_mismatch:location=pendulum,delta=4e-5",
        ),
    ),
    ("furuta", ("gain_nonlinearity:location=amplifier,k=1.0",)),
    ("pendulum", ("stiction:location=pendulum bearing,F_s=4e-3,v_s=0.2",)),
    ("furuta", ("stiction:location=arm,F_s=0.06,v_s=0.3",)),
    ("hbridge", ("input_deadband:location=motors,d=0.4",)),
]
#: Run length per rig [s] (truthsim's defaults are 10, 8 and 6 s).
DURATION = {"pendulum": 8.0, "furuta": 8.0, "hbridge": 6.0}
#: First seed of the tuning family and of the held-out one.
BASE_SEED, HELD_OUT_SEED = 100, 1000


@dataclass
class Outcome:
    """One run's truth and diagnosis."""

    index: int
    seed: int
    rig: str
    truth: list[str]
    named: list[str]
    shrink: float
    errors: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    cpu: float = 0.0


def _key(name: str, location: str) -> str:
    return f"{name} @ {location}"


def _relative_errors(rig: str, truth: list[dict], found: list, nominal) -> dict[str, float]:
    """Fitted vs true parameter of each hidden effect that was named at its place
    (an inertia change as the error of the total inertia, set's value + delta)."""
    errors = {}
    by_key = {_key(e.name, e.location): e for e in found}
    for t in truth:
        key = _key(t["effect"], t["location"])
        if key not in by_key:
            continue
        fitted = by_key[key].values
        for name, true in t["parameters"].items():
            got = fitted[name]
            if t["effect"] == "inertia_mismatch":
                base = getattr(nominal, InertiaMismatch(t["location"], 0.0).parameter(rig))
                true, got = true + base, got + base
                name = f"{name} (total)"
            errors[f"{key}: {name}"] = (got - true) / true if true else float("nan")
    return errors


def run_case(index: int, seed: int, directory: Path, seconds: float | None = None) -> Outcome:
    """Generate, write, read back and diagnose run ``index`` of the family
    (``seconds`` long, or the rig's :data:`DURATION`)."""
    rig, effects = CASES[index % len(CASES)]
    recorded = truthsim.generate(
        rig, [truthsim.parse(e) for e in effects], seed=seed, duration=seconds or DURATION[rig]
    )
    paths = write(recorded, directory, f"run{index}")
    truth = json.loads(paths["truth"].read_text(encoding="utf-8"))["effects"]
    run = load_run(paths["run"], rig)
    nominal = params.load(paths["params"])
    started = time.process_time()
    warnings: list[str] = []
    if len(effects) > 1:
        it = diagnose_iteratively(run, nominal, params_source=str(paths["params"]))
        found = it.found
        shrink = it.shrink
        warnings = it.warnings
    else:
        d = diagnose(run, nominal, params_source=str(paths["params"]))
        found = [d.winner.effect] if d.winner else []
        after = nrmse(d.fit_after)
        shrink = nrmse(d.fit_before) / after if after > 0 else float("inf")
    return Outcome(
        index=index,
        seed=seed,
        rig=rig,
        truth=[_key(t["effect"], t["location"]) for t in truth] or ["none"],
        named=[_key(e.name, e.location) for e in found] or ["none"],
        shrink=shrink,
        errors=_relative_errors(rig, truth, found, nominal),
        warnings=warnings,
        cpu=time.process_time() - started,
    )


def confusion(outcomes: list[Outcome]) -> dict[str, Counter]:
    """Rows: each hidden effect (or ``none``); columns: what was named for it.

    A hidden effect named at its place counts on the diagonal; else it is paired with
    one named effect that matches no hidden one (``none`` if there is none left).
    Named effects left over after that are counted in the row's ``(extra)`` column.
    """
    table: dict[str, Counter] = defaultdict(Counter)
    for o in outcomes:
        spare = [n for n in o.named if n not in o.truth and n != "none"]
        for t in o.truth:
            if t in o.named:
                table[t][t] += 1
            elif spare:
                table[t][spare.pop(0)] += 1
            else:
                table[t]["none"] += 1
        for n in spare:
            table[o.truth[0]]["(extra)"] += 1
            table[o.truth[0]][n] += 0
    return table


def _rows(headers: list[str], body: list[list[str]], markdown: bool) -> list[str]:
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        return lines + ["| " + " | ".join(r) + " |" for r in body]
    widths = [max(len(h), *(len(r[j]) for r in body)) for j, h in enumerate(headers)]
    fmt = "  ".join(f"{{:{w}s}}" for w in widths)
    return [fmt.format(*headers)] + [fmt.format(*r) for r in body]


def report(outcomes: list[Outcome], markdown: bool, family: str) -> str:
    """The per-run list and the summary tables."""
    out = [f"family: {family}, {len(outcomes)} runs"]
    per_run = [
        [
            str(o.index),
            str(o.seed),
            o.rig,
            " + ".join(o.truth),
            " + ".join(o.named),
            f"x{o.shrink:.3g}",
            "; ".join(f"{k.split(': ')[-1]} {100 * v:+.1f} %" for k, v in o.errors.items()) or "-",
            f"{o.cpu:.0f}",
        ]
        for o in outcomes
    ]
    out += ["", "Runs:"] if not markdown else [""]
    out += _rows(
        ["run", "seed", "rig", "hidden", "named", "gap shrink", "parameter error", "CPU s"],
        per_run,
        markdown,
    )
    table = confusion(outcomes)
    columns = sorted({c for row in table.values() for c in row} - {"none", "(extra)"})
    columns += ["none", "(extra)"]
    body = [
        [truth, *(str(table[truth][c]) if table[truth][c] else "." for c in columns)]
        for truth in sorted(table)
    ]
    out += ["", "Confusion (rows hidden, columns named):"] if not markdown else [""]
    out += _rows(["hidden \\ named", *columns], body, markdown)
    nones = [o for o in outcomes if o.truth == ["none"]]
    fp = [o for o in nones if o.named != ["none"]]
    effect_runs = [o for o in outcomes if o.truth != ["none"]]
    correct = [o for o in effect_runs if sorted(o.named) == sorted(o.truth)]
    shrinks = [o.shrink for o in effect_runs]
    errs: dict[str, list[float]] = defaultdict(list)
    for o in outcomes:
        for k, v in o.errors.items():
            errs[k].append(v)
    out.append("")
    out.append(
        f"false positives on none runs: {len(fp)} of {len(nones)}"
        + (f" ({', '.join(' + '.join(o.named) for o in fp)})" if fp else "")
    )
    out.append(f"runs with exactly the hidden effects named: {len(correct)} of {len(effect_runs)}")
    if shrinks:
        out.append(
            f"median gap shrink on runs with hidden effects: x{statistics.median(shrinks):.3g}"
        )
    if errs:
        body = [
            [
                k,
                str(len(v)),
                f"{100 * statistics.median(abs(x) for x in v):.1f} %",
                f"{100 * max(v, key=abs):+.1f} %",
            ]
            for k, v in sorted(errs.items())
        ]
        out += ["", "Fitted-parameter errors (named at the right place):"] if not markdown else [""]
        out += _rows(["effect: parameter", "runs", "median abs. error", "worst"], body, markdown)
    warned = [(o.index, w) for o in outcomes for w in o.warnings]
    for index, w in warned:
        out.append(f"run {index}: warning: {w}")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=40, help="runs in the family (default 40)")
    parser.add_argument(
        "--held-out", action="store_true", help="the second family of seeds (base 1000)"
    )
    parser.add_argument(
        "--seed-base", type=int, default=None,
        help="first seed of another family (a fresh one, not looked at before)",
    )  # fmt: skip
    parser.add_argument(
        "--seconds", type=float, default=None,
        help="length of every run [s] (default 8, 6 on the H-bridge)",
    )  # fmt: skip
    parser.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    if args.seconds is not None and not args.seconds >= 2.0:
        parser.error(f"--seconds must be at least 2, got {args.seconds}")
    base = HELD_OUT_SEED if args.held_out else BASE_SEED
    if args.seed_base is not None:
        base = args.seed_base
    outcomes = []
    not_generated: list[str] = []
    started = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            try:
                o = run_case(i, base + i, Path(tmp), args.seconds)
            except truthsim.SimulationError as exc:
                # The truth simulator could not make this run (its stick-slip events
                # did not settle): no run to diagnose. Said, not replaced by another
                # seed, and the rates below are over the runs that were made.
                rig, effects = CASES[i % len(CASES)]
                line = f"run {i} (seed {base + i}, {rig}, {' + '.join(effects) or 'none'}): {exc}"
                not_generated.append(line)
                print(f"  {line}", file=sys.stderr, flush=True)
                continue
            outcomes.append(o)
            print(
                f"  run {i}: {' + '.join(o.truth)} -> {' + '.join(o.named)} ({o.cpu:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    kind = {BASE_SEED: "tuning", HELD_OUT_SEED: "held-out"}.get(base, "fresh")
    family = f"{kind} seeds {base}-{base + args.runs - 1}"
    if args.seconds is not None:
        family += f", {args.seconds:g} s runs"
    print(report(outcomes, args.markdown, family))
    if not_generated:
        print(f"\nnot generated by the truth simulator ({len(not_generated)} of {args.runs}):")
        for line in not_generated:
            print(f"- {line}")
    print(f"\n(CPU {time.process_time() - started:.0f} s)")


if __name__ == "__main__":
    main()
