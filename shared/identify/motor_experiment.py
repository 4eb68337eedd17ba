"""The experiment of seed 000 sec. 4.4 run on an emulated motor.

The protocol of the thesis as a voltage sequence (:class:`MotorProtocol`: the DC
staircase of constant-voltage plateaus, the reversal steps and the harmonic segments of
eq. 4.49), the exact zero-order-hold simulation of one unloaded motor of eq. 4.12
(:func:`simulate_motor`), and the recorded run it yields, read by a quadrature encoder
(:func:`emulate_motor_experiment`, returning a :class:`pendulab.identify.motor.MotorRun`).
The identification procedure itself and the motor model are in
:mod:`pendulab.identify.motor`.

Units: angles in rad, speeds in rad/s, voltages in V. A run's row ``k`` holds the
voltage applied over the sample period that ends at ``t[k]`` and the angle read at
``t[k]``, as in the run CSVs (docs/formats.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from pendulab.identify.motor import HARMONIC_AMPLITUDE, MotorParams, MotorRun
from pendulab.sensing.encoders import QuadratureEncoder
from scipy.linalg import expm


@numba.njit(cache=True)
def _zoh_run(Ad: np.ndarray, Bd: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``x[k] = Ad x[k-1] + Bd v[k]`` from rest; ``out[k]`` is the angle ``x[k][0]``."""
    n = Ad.shape[0]
    x = np.zeros(n)
    nxt = np.zeros(n)
    out[0] = 0.0
    for k in range(1, v.size):
        for i in range(n):
            acc = Bd[i] * v[k]
            for j in range(n):
                acc += Ad[i, j] * x[j]
            nxt[i] = acc
        for i in range(n):
            x[i] = nxt[i]
        out[k] = x[0]


def simulate_motor(m: MotorParams, v: np.ndarray, dt: float) -> np.ndarray:
    """Shaft angle of an unloaded motor under held voltages, eq. 4.12, exactly.

    States ``(theta, omega, i)``: ``L di/dt = v - R i - k_e omega``, ``J domega/dt =
    k_t i - beta omega`` (eq. 4.12 prints ``+beta omega``; friction opposes motion, as
    in :func:`pendulab.plant.hbridge.rhs_second_order`). The voltage is piecewise constant,
    so the zero-order-hold discretisation is exact.

    Parameters
    ----------
    m : MotorParams
    v : numpy.ndarray
        ``v[k]`` is held over the period ending at ``k dt``; ``v[0]`` is not used.
    dt : float

    Returns
    -------
    numpy.ndarray
        ``theta[k]`` at ``k dt`` [rad], from rest at zero.
    """
    A = np.array(
        [[0.0, 1.0, 0.0], [0.0, -m.beta / m.J, m.k_t / m.J], [0.0, -m.k_e / m.L, -m.R / m.L]]
    )
    B = np.array([0.0, 0.0, 1.0 / m.L])
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = B
    E = expm(M * dt)
    out = np.empty(v.size)
    _zoh_run(
        np.ascontiguousarray(E[:3, :3]), np.ascontiguousarray(E[:3, 3]), np.asarray(v, float), out
    )
    return out


@dataclass(frozen=True)
class MotorProtocol:
    """The seed's experiment on one motor-driver pair (sec. 4.4), as a voltage sequence.

    Parameters
    ----------
    dc_levels : sequence of float
        Voltages of the DC curve, each held ``hold`` seconds (Fig. 4.4.1: the whole
        +/-24 V range).
    step_voltage : float
        The reversal steps go from ``+step_voltage`` to ``-step_voltage`` and back
        (top speed to top speed, "repeated three times").
    steps : int
    hold : float
        Length of each plateau [s].
    frequencies : sequence of float
        Forcing frequencies of eq. 4.49 [rad/s].
    amplitude : float
        Harmonic amplitude [V] (7.32 V in eq. 4.49).
    settle : float
        Time at the start of each harmonic segment left for the transient [s].
    cycles : int
        Fewest whole periods per harmonic segment after ``settle``.
    min_cycle_time : float
        Shortest analysed part of a harmonic segment [s] (more periods at high
        frequency, where the encoder's quantisation is coarse against the amplitude).
    gap : float
        Zero-voltage pause between parts [s].
    dt : float
        Sample period [s] (the rig's 1 kHz tick).
    """

    dc_levels: Sequence[float] = tuple(float(v) for v in range(-24, 25, 4))
    step_voltage: float = 24.0
    steps: int = 3
    hold: float = 0.6
    frequencies: Sequence[float] = (
        0.1, 0.3, 1.0, 3.0, 10.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0, 170.0,
        180.0, 190.0, 200.0, 220.0, 250.0, 300.0, 350.0, 400.0, 500.0, 600.0,
    )  # fmt: skip
    amplitude: float = HARMONIC_AMPLITUDE
    settle: float = 0.5
    cycles: int = 3
    min_cycle_time: float = 2.0
    gap: float = 0.3
    dt: float = 1e-3

    def voltages(self) -> np.ndarray:
        """The voltage column: ``v[k]`` held over the period ending at ``k dt``."""
        dt = self.dt
        parts: list[np.ndarray] = [np.zeros(round(self.gap / dt))]
        n_hold = round(self.hold / dt)
        for level in self.dc_levels:
            parts.append(np.full(n_hold, level))
        sign = 1.0
        parts.append(np.full(n_hold, sign * self.step_voltage))
        for _ in range(self.steps):
            sign = -sign
            parts.append(np.full(n_hold, sign * self.step_voltage))
        parts.append(np.zeros(round(self.gap / dt)))
        for w in self.frequencies:
            period = 2 * math.pi / w
            n_cycles = max(self.cycles, math.ceil(self.min_cycle_time / period))
            n = round((self.settle + n_cycles * period) / dt)
            # The command for a period is computed at its start (k - 1) dt.
            tk = dt * np.arange(n)
            parts.append(self.amplitude * np.sin(w * tk))
            parts.append(np.zeros(round(self.gap / dt)))
        return np.concatenate(parts)


#: A short protocol for tests: a coarse frequency grid, short plateaus.
QUICK_PROTOCOL = MotorProtocol(
    dc_levels=(-24.0, -12.0, 0.0, 12.0, 24.0),
    hold=0.4,
    frequencies=(5.0, 20.0, 60.0, 120.0, 160.0, 180.0, 200.0, 250.0, 400.0, 600.0),
    cycles=3,
    min_cycle_time=0.6,
    settle=0.3,
)


def emulate_motor_experiment(
    truth: MotorParams,
    protocol: MotorProtocol = MotorProtocol(),
    *,
    encoder: QuadratureEncoder | None = None,
) -> MotorRun:
    """Run the protocol on an emulated unloaded motor read by a 500-line encoder.

    Sec. 4.4 identifies each motor-driver pair unloaded, so the emulation is the single
    motor of eq. 4.12 with the parameters of one motor of an H-bridge set, not the
    whole rig: the carriage, belt and pendulum would only add the load the thesis
    removes. The angle is what the counter reads (2000 counts per turn, seeded
    pulse-width errors, :class:`pendulab.sensing.encoders.QuadratureEncoder`).
    """
    v = protocol.voltages()
    theta = simulate_motor(truth, v, protocol.dt)
    enc = encoder or QuadratureEncoder(seed=1)
    measured = enc.counts(theta) * enc.rad_per_count
    return MotorRun(t=protocol.dt * np.arange(v.size), v=v, theta=measured)
