"""Identification procedures at full length: run time and estimate against truth.

Run: ``.venv/bin/python bench/identification.py [--repeats 3]``

Each row emulates the seed's whole experiment (the default protocol of
``pendulab identify <procedure> --emulate``) and runs the procedure on it, without
the report. It prints the median wall time of the emulation and of the procedure, and
the largest relative error of the named estimates against the emulated truth. The
emulation column, one simulation of the experiment, is the yardstick for the
procedure, whose fits simulate it many times over.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pendulab.identify import furuta as ifu
from pendulab.identify import motor as im
from pendulab.identify import motor_experiment as ime
from pendulab.identify import pendulum as ip
from pendulab.plant import params

Case = tuple[Callable[[], Any], Callable[[Any], Any], Callable[[Any], float]]


def motor_case(motor: int) -> Case:
    truth = im.MotorParams.from_hbridge(params.load("hbridge-thesis"), motor)

    def emulate() -> Any:
        return ime.emulate_motor_experiment(truth, ime.MotorProtocol())

    def identify(run: Any) -> Any:
        return im.identify_motor(run, J=truth.J, anchor=("R", truth.R, 0.01))

    def error(res: Any) -> float:
        p = res.fit.params
        return max(abs(getattr(p, n) / getattr(truth, n) - 1) for n in ("L", "k_t", "k_e"))

    return emulate, identify, error


def damping_case() -> Case:
    p = params.load("pendulum-thesis")

    def emulate() -> Any:
        return ip.emulate_free_swings(p, coulomb=1e-4)

    def identify(run: Any) -> Any:
        return ip.identify_damping(run, p)

    def error(res: Any) -> float:
        return max(abs(res.c_p_coulomb_model / p.c_p - 1), abs(res.tau_c / 1e-4 - 1))

    return emulate, identify, error


def validation_case() -> Case:
    p = params.load("hbridge-thesis")

    def emulate() -> Any:
        return ip.emulate_validation_run(p, ip.zeroing_voltage_sequence())

    def identify(run: Any) -> Any:
        return ip.validate_models(run, p)

    def error(res: Any) -> float:
        best = res.scores[-1]
        return 1 - best.fit["theta_p"] / 100  # the truth's own model on the pendulum

    return emulate, identify, error


def ekf_case() -> Case:
    p = params.load("furuta-table33")

    def emulate() -> Any:
        return [ifu.emulate_free_swing(p, b0, seed=1 + i) for i, b0 in enumerate((1.09, -1.09))]

    def identify(runs: Any) -> Any:
        return ifu.identify_ekf(runs, p)

    def error(res: Any) -> float:
        return max(abs(res.C1 / p.C1 - 1), abs(res.Kf1 / p.Kf1 - 1))

    return emulate, identify, error


def pulse_case() -> Case:
    p = params.load("furuta-table33")

    def emulate() -> Any:
        return ifu.emulate_pulses(p)

    def identify(runs: Any) -> Any:
        return ifu.identify_pulses(runs, p)

    def error(res: Any) -> float:
        return max(abs(res.values[n] / getattr(p, n) - 1) for n in ifu.PULSE_PARAMETERS)

    return emulate, identify, error


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cases = {
        "motor 1 (sec. 4.4: L, k_t, k_e)": motor_case(1),
        "motor 2 (sec. 4.4: L, k_t, k_e)": motor_case(2),
        "damping, viscous + Coulomb truth (sec. 4.5: c_p, tau_c)": damping_case(),
        "validation (sec. 4.6: 1 - pendulum fit of the truth's model)": validation_case(),
        "furuta-ekf (sec. 3.2: C1, Kf1)": ekf_case(),
        "furuta-pulse (sec. 3.3: J0, C0, Kf0, Ku)": pulse_case(),
    }
    print(f"median of {args.repeats} runs after one warm-up (numba compiled)\n")
    print("| procedure | emulation [s] | procedure [s] | largest relative error |")
    print("|---|---:|---:|---:|")
    for name, (emulate, identify, error) in cases.items():
        run = emulate()
        identify(run)  # warm-up
        t_emu, t_id, errors = [], [], []
        for _ in range(args.repeats):
            te, run = timed(emulate)
            ti, res = timed(lambda run=run, identify=identify: identify(run))
            t_emu.append(te)
            t_id.append(ti)
            errors.append(error(res))
        print(
            f"| {name} | {statistics.median(t_emu):.2f} | {statistics.median(t_id):.2f} "
            f"| {np.max(errors):.2%} |"
        )


if __name__ == "__main__":
    main()
