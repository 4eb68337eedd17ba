"""Encoder speed estimation: accuracy on the thesis's test and cost per control tick.

Run: ``.venv/bin/python bench/speed_estimation.py [--repeats 7] [--ticks 2000]``

(a) Accuracy of every estimator on the 0-500 rpm profile of seed 000 sec. 3.2-3.5
    (``thesis_speed_profile()``, 10 s at 20 kHz, ``QuadratureEncoder(seed=0)``, 1 ms
    ticks): mean and standard deviation of the relative error (``relative_error``:
    below 25 rpm relative to 25 rpm), RMS and largest error, and the lag (the shift that
    best aligns estimate and truth). The thesis's figure for its hybrid is printed
    alongside. A second table repeats the mean error on other profiles, a third shows
    how the hybrid's figures move with the definition of the relative error, a fourth
    gives absolute errors at low speed, at standstill and on a start from rest.
(b) Cost per 1 kHz tick of three encoders' worth of 20 kHz samples (three ``update``
    calls of 20 samples), median of ``--repeats`` runs after a JIT warm-up. Baselines in
    the same run: three no-op method calls, and three bare ``np.diff`` +
    ``np.flatnonzero`` on the same arrays (the least any pulse detection costs in numpy).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from pendulab.sensing import speed, speed_evaluation
from pendulab.sensing.encoders import QuadratureEncoder

SAMPLE_RATE = 20000.0
TICK = 1e-3
SAMPLES_PER_TICK = 20


def tiered_profile(duration: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Speed steps between -500 and 500 rpm through a 20 ms first-order lag (fig. 3.6.2)."""
    t = np.arange(round(duration * SAMPLE_RATE)) / SAMPLE_RATE
    levels = np.array([0.0, 200.0, 500.0, -300.0, -50.0, 100.0]) * speed.RPM
    target = levels[np.minimum((t / 0.5).astype(int), levels.size - 1)]
    decay = math.exp(-1.0 / (SAMPLE_RATE * 0.02))
    omega = np.empty_like(target)
    omega[0] = 0.0
    for i in range(1, t.size):
        omega[i] = decay * omega[i - 1] + (1.0 - decay) * target[i]
    return t, omega


def accuracy_table() -> None:
    t, omega = speed_evaluation.thesis_speed_profile()
    encoder = QuadratureEncoder(seed=0)
    print("## (a) Thesis test: 0-500 rpm profile, 10 s at 20 kHz, 1 ms ticks\n")
    print("| estimator | mean rel. error % | sigma % | RMS rad/s | max rad/s | lag ms |")
    print("|---|---:|---:|---:|---:|---:|")
    print("| hybrid, thesis sec. 3.5 | 3.1 | 3.5 | - | - | - |")
    for name in speed.ESTIMATOR_NAMES:
        r = speed_evaluation.evaluate(name, t, omega, encoder)
        print(
            f"| {name} | {100 * r['mean_relative_error']:.2f} | "
            f"{100 * r['std_relative_error']:.2f} | {r['rms_error']:.3f} | "
            f"{r['max_abs_error']:.2f} | {1e3 * r['lag']:.2f} |"
        )

    scenarios: list[tuple[str, tuple[np.ndarray, np.ndarray], int]] = [
        *[(f"seed {s}", speed_evaluation.thesis_speed_profile(seed=s), s) for s in (1, 2, 3, 4)],
        ("0.5-5 Hz band", speed_evaluation.thesis_speed_profile(seed=3, band=(0.5, 5.0)), 3),
        ("tiered steps", tiered_profile(), 0),
    ]
    print("\nMean relative error % (lag ms) on other profiles and code wheels:\n")
    print("| estimator | " + " | ".join(label for label, _, _ in scenarios) + " |")
    print("|---|" + "---:|" * len(scenarios))
    for name in speed.ESTIMATOR_NAMES:
        cells = []
        for _, (ts, ws), seed in scenarios:
            r = speed_evaluation.evaluate(name, ts, ws, QuadratureEncoder(seed=seed))
            cells.append(f"{100 * r['mean_relative_error']:.2f} ({1e3 * r['lag']:.1f})")
        print(f"| {name} | " + " | ".join(cells) + " |")

    print("\nRelative error under other definitions (thesis profile), mean / sigma %:\n")
    print("| estimator | floor 10 rpm | floor 25 rpm (used) | floor 50 rpm | w > 25 rpm only |")
    print("|---|---:|---:|---:|---:|")
    for name in ("hybrid", "tracking"):
        r = speed_evaluation.evaluate(name, t, omega, encoder)
        est, truth = r["estimate"], r["truth"]
        cells = []
        for floor in (10.0, 25.0, 50.0):
            rel = speed_evaluation.relative_error(est, truth, floor * speed.RPM)
            cells.append(f"{100 * rel.mean():.2f} / {100 * rel.std():.2f}")
        fast = np.abs(truth) > 25.0 * speed.RPM
        rel = np.abs(est[fast] - truth[fast]) / np.abs(truth[fast])
        cells.append(f"{100 * rel.mean():.2f} / {100 * rel.std():.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def low_speed_table() -> None:
    """Absolute errors [rpm] where pulses are sparse: creeping, swaying, stopping, starting."""
    encoder = QuadratureEncoder(seed=0)
    t1 = np.arange(round(1.0 * SAMPLE_RATE)) / SAMPLE_RATE
    t2 = np.arange(round(2.0 * SAMPLE_RATE)) / SAMPLE_RATE
    sway = 3.0 * 2.0 * math.pi / 2000 * 2.0 * math.pi * np.cos(2.0 * math.pi * t2)
    stop = 100.0 * speed.RPM * np.clip(1.0 - (t1 - 0.2) / 0.05, 0.0, 1.0)
    rest = 0.5
    t_start = np.arange(round((rest + 0.1) * SAMPLE_RATE)) / SAMPLE_RATE
    start = 100.0 * speed.RPM * (1.0 - np.exp(-np.clip(t_start - rest, 0.0, None) / 0.01))
    cases = [
        ("1 rpm, max", t1, np.full(t1.size, 1.0 * speed.RPM), "max", 0.3, 1.0),
        ("3 rpm, max", t1, np.full(t1.size, 3.0 * speed.RPM), "max", 0.3, 1.0),
        ("+/-3 count sway at 1 Hz, RMS", t2, sway, "rms", 0.0, 2.0),
        ("stop from 100 rpm, max after 50 ms", t1, stop, "max", 0.3, 1.0),
        ("start after 0.5 s rest, RMS of 60 ms", t_start, start, "rms", rest, rest + 0.06),
    ]
    print("\nLow speed and standstill, absolute error [rpm] (a count is 0.18 degrees):\n")
    print("| estimator | " + " | ".join(label for label, *_ in cases) + " |")
    print("|---|" + "---:|" * len(cases))
    for name in speed.ESTIMATOR_NAMES:
        cells = []
        for _, t, omega, kind, t_from, t_to in cases:
            estimator = speed.make_speed_estimator(name, encoder.counts_per_rev)
            t_tick, est, truth = speed_evaluation.simulate(estimator, t, omega, encoder)
            window = (t_tick >= t_from) & (t_tick < t_to)
            err = (est[window] - truth[window]) / speed.RPM
            value = np.max(np.abs(err)) if kind == "max" else np.sqrt(np.mean(err**2))
            cells.append(f"{value:.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def three_encoder_ticks(n_ticks: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sample times and three encoders' counts for ``n_ticks`` ticks (plus a warm-up one)."""
    duration = (n_ticks + 1) * TICK
    t, omega = speed_evaluation.thesis_speed_profile(duration, seed=6)
    counts = [
        QuadratureEncoder(seed=s).counts(speed_evaluation.integrate_speed(t, omega * f))
        for s, f in ((1, 1.0), (2, -0.7), (3, 0.2))
    ]
    return t, counts


class NoOp:
    """A method call that does nothing: the floor of any ``update``."""

    def update(self, t: np.ndarray, counts: np.ndarray) -> float:
        return 0.0


def time_per_tick(update_calls: list, t: np.ndarray, counts: list[np.ndarray], repeats: int):
    """Median wall time of one tick of three ``update`` calls [s]."""
    n_ticks = t.size // SAMPLES_PER_TICK - 1
    windows = [
        (t[a : a + SAMPLES_PER_TICK], [c[a : a + SAMPLES_PER_TICK] for c in counts])
        for a in range(SAMPLES_PER_TICK, (n_ticks + 1) * SAMPLES_PER_TICK, SAMPLES_PER_TICK)
    ]
    # Warm-up: compile or load the kernels, touch the state.
    for call, c in zip(update_calls, counts, strict=True):
        call(t[:SAMPLES_PER_TICK], c[:SAMPLES_PER_TICK])
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for tw, cws in windows:
            for call, cw in zip(update_calls, cws, strict=True):
                call(tw, cw)
        runs.append((time.perf_counter() - start) / len(windows))
    return statistics.median(runs)


def numpy_pulses(t: np.ndarray, counts: np.ndarray) -> float:
    """Bare numpy pulse detection on one tick: what any vectorised method starts with."""
    return float(np.flatnonzero(np.diff(counts)).size)


def timing_table(repeats: int, n_ticks: int) -> None:
    t, counts = three_encoder_ticks(n_ticks)
    baseline_noop = time_per_tick([NoOp().update] * 3, t, counts, repeats)
    baseline_numpy = time_per_tick([numpy_pulses] * 3, t, counts, repeats)
    print(f"\n## (b) Cost per 1 kHz tick, three encoders x 20 samples ({n_ticks} ticks, ", end="")
    print(f"median of {repeats})\n")
    print("| estimator | us per tick | x no-op calls | x np.diff+flatnonzero | budget 50 us |")
    print("|---|---:|---:|---:|---|")
    print(f"| (no-op method) | {1e6 * baseline_noop:.2f} | 1.0 | - | - |")
    print(f"| (np.diff + np.flatnonzero) | {1e6 * baseline_numpy:.2f} | - | 1.0 | - |")
    for name in speed.ESTIMATOR_NAMES:
        estimators = [speed.make_speed_estimator(name, 2000) for _ in counts]
        cost = time_per_tick([e.update for e in estimators], t, counts, repeats)
        verdict = "ok" if cost <= 50e-6 else "OVER"
        print(
            f"| {name} | {1e6 * cost:.2f} | {cost / baseline_noop:.1f} | "
            f"{cost / baseline_numpy:.2f} | {verdict} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timing runs (median)")
    parser.add_argument("--ticks", type=int, default=2000, help="ticks per timing run")
    args = parser.parse_args()
    accuracy_table()
    low_speed_table()
    timing_table(args.repeats, args.ticks)


if __name__ == "__main__":
    main()
