"""Runs simulated from a model: what the logger would record from a rig that behaves
like an augmented model (:class:`pendulab.sensing.augmented.AugmentedModel`), its
sensors' errors included. The diagnosis's tests and benchmark make their runs here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pendulab.logs.runs import from_arrays
from pendulab.sensing.augmented import AugmentedModel
from pendulab.sensing.augmented_emulators import emulator_for
from pendulab.sensing.encoders import Potentiometer, QuadratureEncoder


def record_run(
    model: AugmentedModel,
    x0: Sequence[float],
    *,
    period: float,
    commands: np.ndarray | None = None,
    n_samples: int | None = None,
    seed: int = 0,
) -> Any:
    """A run as the logger would record it from a rig that behaves like ``model``.

    The Furuta and H-bridge rigs run in their emulators (:func:`emulator_for`) with
    their sensors: the arm encoder (5200 counts per arm turn) and the noisy, 12-bit
    potentiometer; three 500-line encoders with seeded pulse-width errors. The
    fixed-pivot pendulum is integrated with substeps four times finer than the
    diagnosis uses and read by a 500-line encoder.

    Parameters
    ----------
    model : AugmentedModel
    x0 : sequence of float
        Initial state.
    period : float
        Sample (control) period [s].
    commands : numpy.ndarray, shape (m, n_inputs), optional
        Command ``k`` held over period ``k``; the run then has ``m + 1`` rows, the first
        at ``t = 0`` with a zero command (nothing applied yet). Not for the pendulum.
    n_samples : int, optional
        Rows of a pendulum run (it has no inputs).
    seed : int
        Seed of the sensors' errors and noise.

    Returns
    -------
    pendulab.logs.runs.Run
    """
    if model.rig == "pendulum":
        if n_samples is None:
            raise ValueError("a pendulum run needs n_samples")
        t = period * np.arange(n_samples)
        nsub = 4 * model.substeps(period)
        states = model.simulate(t, np.zeros((n_samples, 0)), np.asarray(x0), nsub=nsub)
        encoder = QuadratureEncoder(seed=seed)
        theta = encoder.counts(states[:, 0]) * encoder.rad_per_count
        return from_arrays("pendulum", t, source="recorded", theta=theta)
    if commands is None:
        raise ValueError(f"a {model.rig} run needs commands")
    commands = np.atleast_2d(np.asarray(commands, dtype=float).reshape(len(commands), -1))
    rows = commands.shape[0] + 1
    t = period * np.arange(rows)
    applied = np.vstack([np.zeros((1, commands.shape[1])), commands])
    if model.rig == "furuta":
        emu = emulator_for(
            model,
            state=np.asarray(x0, dtype=float),
            control_period=period,
            arm_encoder=QuadratureEncoder(lines_per_rev=1300, seed=seed),
            potentiometer=Potentiometer(seed=seed + 1),
        )
        frames = [emu.read()] + [emu.step(u[0]) for u in commands]
        rad = 2.0 * math.pi / emu.arm_encoder.counts_per_rev
        alpha = np.array([f.arm_counts for f in frames]) * rad
        beta = np.unwrap([f.pendulum_angle for f in frames])
        return from_arrays("furuta", t, source="recorded", u=applied[:, 0], alpha=alpha, beta=beta)
    emu = emulator_for(
        model,
        state=np.asarray(x0, dtype=float),
        control_period=period,
        encoders=tuple(QuadratureEncoder(seed=seed + k) for k in range(3)),
    )
    z0 = emu.model.drive_angles(emu.state[None, :])[0]
    first = np.array([e.counts(np.array([a]))[0] for e, a in zip(emu.encoders, z0, strict=True)])
    counts = np.vstack([first] + [emu.step(v).counts[:, -1] for v in commands])
    angles = counts * (2.0 * math.pi / emu.encoders[0].counts_per_rev)
    return from_arrays(
        "hbridge",
        t,
        source="recorded",
        v1=applied[:, 0],
        v2=applied[:, 1],
        theta_m1=angles[:, 0],
        theta_m2=angles[:, 1],
        theta_p=angles[:, 2],
    )
