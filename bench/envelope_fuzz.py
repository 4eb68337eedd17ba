"""The supervisor's soft limits against many random and adversarial controllers.

Run: ``.venv/bin/python bench/envelope_fuzz.py [--cases 10000] [--seed 1]``

Each case puts the emulated H-bridge carriage somewhere inside the soft limits (half of
them within 5 cm of one, some in a corner), and replays a voltage sequence of 0.3-1 s
that ignores the state: full voltage into a wall or a corner, random steps at a random
switching rate, chatter, noise, sweeps, oscillation at the pendulum's resonance,
full voltage along a limit (``tests/fuzzing.py``). The chain is the services': rig with
switches and walls, the estimator's counts-to-state path, the real supervisor core in
simple mode. It prints, per pattern and motor model, the cases, the failures (a switch
reached, the frame hit, a fault, a command out of range) and the smallest distance to
a switch, and writes them for ``docs/reliability.md``
(``artifacts/reliability/<--name>.json``, see ``tests/reliability.py``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import fuzzing  # noqa: E402
import reliability  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run the batch; exit status 1 if any case broke the envelope."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--min-ticks", type=int, default=300, help="shortest case [ticks of 1 ms]")
    ap.add_argument("--max-ticks", type=int, default=1000, help="longest case [ticks of 1 ms]")
    ap.add_argument(
        "--second-order",
        type=float,
        default=0.2,
        help="fraction of cases on the second-order motor model (eq. 4.12)",
    )
    ap.add_argument("--name", default="envelope-fuzz-bench", help="record name")
    args = ap.parse_args(argv)
    started = time.perf_counter()
    results = fuzzing.run_cases(
        args.cases,
        seed=args.seed,
        ticks=(args.min_ticks, args.max_ticks),
        second_order=args.second_order,
    )
    elapsed = time.perf_counter() - started
    summary = fuzzing.summary(results)
    by_model = {}
    for model in ("first", "second"):
        rs = [r for r in results if r.case.motor_model == model]
        if rs:
            by_model[model] = {
                "cases": len(rs),
                "failures": sum(not r.ok for r in rs),
                "min_switch_margin_mm": min(1e3 * r.switch_margin for r in rs),
            }
    source = f"bench/envelope_fuzz.py --cases {args.cases} --seed {args.seed}"
    extra = {
        "seed": args.seed,
        "case_ticks": [args.min_ticks, args.max_ticks],
        "seconds": round(elapsed, 1),
        "summary": summary,
        "by_motor_model": by_model,
        "failed_cases": [
            {"index": r.case.index, "pattern": r.case.pattern, "model": r.case.motor_model,
             "start": r.case.start, "switch_margin_mm": 1e3 * r.switch_margin, "fault": r.fault}
            for r in results if not r.ok
        ][:50],
    }  # fmt: skip
    out = reliability.record(args.name, fuzzing.reliability_rows(results, source), **extra)
    print(f"{summary['cases']} cases, {summary['ticks']} ticks in {elapsed:.0f} s")
    print(f"{'pattern':<12} {'cases':>6} {'failed':>6} {'reached soft':>12} {'min margin':>11}")
    for name, row in sorted(summary["by_pattern"].items()):  # type: ignore[attr-defined]
        print(f"{name:<12} {row['cases']:>6} {row['failures']:>6} {row['reached_soft']:>12} "
              f"{row['min_switch_margin_mm']:>8.2f} mm")  # fmt: skip
    for model, row in by_model.items():
        print(f"motor model {model}: {row['cases']} cases, {row['failures']} failed, "
              f"smallest distance to a switch {row['min_switch_margin_mm']:.2f} mm")  # fmt: skip
    print(f"written {out}")
    return 1 if summary["failures"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
