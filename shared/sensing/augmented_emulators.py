"""The rigs' emulators with an augmented model's effects switched on.

:class:`AugmentedFurutaEmulator` and :class:`AugmentedHBridgeEmulator` are the emulators
of :mod:`pendulab.sensing.emulator` (same interface, same sensor streams) whose plant is
an :class:`~pendulab.sensing.augmented.AugmentedModel`: the commands pass the model's
input effects, the dynamics carry its joint and inertia effects, and the encoders read
through its backlash. :func:`emulator_for` builds the one for a model; the acquisition
service runs it for a parameter file with ``[[augment]]`` tables, and
:func:`pendulab.identify.simulate.record_run` records runs from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pendulab.sensing.augmented import AugmentedModel, Effect
from pendulab.sensing.emulator import (
    FurutaEmulator,
    FurutaFrame,
    HBridgeEmulator,
    HBridgeFrame,
    furuta_mass_matrix,
)
from pendulab.sensing.encoders import count_edges

__all__ = ["AugmentedFurutaEmulator", "AugmentedHBridgeEmulator", "emulator_for"]


# ------------------------------------------------------------------------- emulators


#: One window over a two-sample grid (one control period).
_ONE_WINDOW = (np.array([0], dtype=np.int64), np.array([2], dtype=np.int64))


def _history_inputs(
    model: AugmentedModel, times: list[float], commands: list[np.ndarray], edges: np.ndarray
) -> np.ndarray:
    return model.effective_inputs(np.array(times), np.array(commands), edges)


@dataclass
class AugmentedFurutaEmulator(FurutaEmulator):
    """:class:`~pendulab.sensing.emulator.FurutaEmulator` with effects of the library switched on.

    Same interface (``step``, ``read``, ``apply_impulse``, ``state``, ``t``); the plant
    is :class:`AugmentedModel`, the arm encoder reads through the backlash, and the
    command passes the input effects (it keeps the commands of the delay's span).

    Parameters
    ----------
    effects : tuple of Effect
        As in :class:`AugmentedModel`; the rest as for ``FurutaEmulator``.
    """

    effects: tuple[Effect, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        self.model = AugmentedModel("furuta", self.params, tuple(self.effects))
        for effect in self.effects:
            effect.check("furuta", self.params, "emulator")
        self._nsub = max(self._nsub, self.model.substeps(self.control_period))
        self._times = [self.t]
        self._commands = [np.zeros(1)]
        self._keep = 2 + math.ceil(float(np.max(self.model.plant.delay)) / self.control_period)
        self._arm_reading = float(self.state[0])

    def read(self) -> FurutaFrame:
        """Sensor readings of the present state (the arm through the backlash)."""
        counts = int(self.arm_encoder.counts(np.array([self._arm_reading]))[0])
        return FurutaFrame(self.t, counts, self.potentiometer.read(float(self.state[1])))

    def step(self, u: float | np.ndarray) -> FurutaFrame:
        """Hold ``u`` PWM counts for one control period; return the readings at its end."""
        u = float(np.ravel(u)[0]) if np.ndim(u) else float(u)
        dt, nsub = self.control_period, self._nsub
        self._times.append(self.t + dt)
        self._commands.append(np.array([u]))
        del self._times[: -self._keep], self._commands[: -self._keep]
        grid = self.t + dt * np.arange(nsub + 1) / nsub
        edges = np.column_stack([grid[:-1], grid[1:]])
        u_sub = _history_inputs(self.model, self._times, self._commands, edges)
        t = np.array([self.t, self.t + dt])
        states = self.model.integrate(t, u_sub, nsub, self.state, _ONE_WINDOW[0], _ONE_WINDOW[1])
        self.state = states[1].copy()
        b = self.model.plant.play[0]
        half = 0.5 * b
        self._arm_reading = min(max(self._arm_reading, self.state[0] - half), self.state[0] + half)
        self.t += dt
        return self.read()

    def apply_impulse(self, impulse: np.ndarray) -> None:
        """Apply a generalised impulse ``(L_alpha, L_beta)`` [N m s] (``H^-1 L``)."""
        H = furuta_mass_matrix(self.model.plant.params, float(self.state[1]))
        self.state[2:] += np.linalg.solve(H, np.asarray(impulse, dtype=float))


@dataclass
class AugmentedHBridgeEmulator(HBridgeEmulator):
    """:class:`~pendulab.sensing.emulator.HBridgeEmulator` with effects of the library switched on.

    Same interface and 20 kHz encoder stream; the plant is :class:`AugmentedModel`
    (first-order motors, eq. 4.18), integrated with substeps no longer than one encoder
    sample, and the motor encoders read through the belts' backlash.

    Parameters
    ----------
    effects : tuple of Effect
        As in :class:`AugmentedModel`; the rest as for ``HBridgeEmulator``.
    """

    effects: tuple[Effect, ...] = ()

    def __post_init__(self) -> None:
        if self.motor_model != "first":
            raise ValueError("the augmented H-bridge emulator has first-order motors only")
        super().__post_init__()
        self.model = AugmentedModel("hbridge", self.params, tuple(self.effects))
        for effect in self.effects:
            effect.check("hbridge", self.params, "emulator")
        self._per_sample = self.model.substeps(self.control_period / self._n)
        self._times = [self.t]
        self._commands = [np.zeros(2)]
        self._keep = 2 + math.ceil(float(np.max(self.model.plant.delay)) / self.control_period)
        self._readings = self.model.drive_angles(self.state[None, :])[0]

    def step(self, command: np.ndarray | tuple[float, float]) -> HBridgeFrame:
        """Hold ``(v1, v2)`` for one control period; return that period's samples."""
        dt, n, m = self.control_period, self._n, self._per_sample
        self._times.append(self.t + dt)
        self._commands.append(np.array([float(command[0]), float(command[1])]))
        del self._times[: -self._keep], self._commands[: -self._keep]
        t = self.t + dt * np.arange(n + 1) / n
        spans = t[:-1, None] + (dt / n) * (np.arange(m + 1) / m)[None, :]
        edges = np.column_stack([spans[:, :-1].ravel(), spans[:, 1:].ravel()])
        u_sub = _history_inputs(self.model, self._times, self._commands, edges)
        window = (np.array([0], dtype=np.int64), np.array([n + 1], dtype=np.int64))
        states = self.model.integrate(t, u_sub, m, self.state, *window)
        self.state = states[-1].copy()
        angles = self.model.drive_angles(states[1:])
        for j, b in enumerate(self.model.plant.play):
            if b > 0:
                half = 0.5 * b
                y = self._readings[j]
                for k in range(n):
                    y = min(max(y, angles[k, j] - half), angles[k, j] + half)
                    angles[k, j] = y
        self._readings = angles[-1].copy()
        angles = (angles + self.angle_offsets[None, :]).T.copy()
        counts = np.empty((3, n), dtype=np.int64)
        for k, enc in enumerate(self.encoders):
            count_edges(angles[k], enc.counts_per_rev, enc.edge_offsets, counts[k])
        self.t = float(t[-1])
        return HBridgeFrame(t=t[1:], counts=counts)


def emulator_for(model: AugmentedModel, **kwargs: Any) -> Any:
    """An emulator running ``model`` (keyword arguments as for the rig's emulator).

    Returns
    -------
    AugmentedFurutaEmulator or AugmentedHBridgeEmulator

    Raises
    ------
    ValueError
        The fixed-pivot pendulum has no emulator; use
        :func:`pendulab.identify.simulate.record_run`.
    """
    if model.rig == "furuta":
        return AugmentedFurutaEmulator(model.params, effects=model.effects, **kwargs)
    if model.rig == "hbridge":
        return AugmentedHBridgeEmulator(model.params, effects=model.effects, **kwargs)
    raise ValueError(
        "the fixed-pivot pendulum has no emulator; use pendulab.identify.simulate.record_run"
    )
