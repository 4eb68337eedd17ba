"""Augmented models: the rigs' nominal models with effects they leave out switched on.

The nominal models (``pendulum``: eq. 4.51 of seed 000; ``furuta``: eq. 2.17 of seed
001; ``hbridge``: eq. 4.21 of seed 000) describe friction as viscous (plus the Furuta
rig's smoothed Coulomb terms, eq. 2.16), the actuators as linear and instantaneous, and
the transmission as rigid. Seed 001 sec. 3.5 names what it suspects is missing on its
rig: an amplifier whose gain grows with the duty cycle, and static friction at the
joints. The library of such effects, each a frozen dataclass with physical parameters
and a ``location`` (where it acts), is :mod:`pendulab.plant.effects`; its names are
re-exported here. This module holds :class:`AugmentedModel`, a rig model with any of
them switched on, which the diagnosis fits and parameter files carry (``[[augment]]``
tables, :func:`load_model`, :func:`write_model`). The emulators that run such a model
(``AugmentedFurutaEmulator``, ``AugmentedHBridgeEmulator``, ``emulator_for``) are
:mod:`pendulab.sensing.augmented_emulators`. A run recorded from such a model, as the
logger would write it, is :func:`pendulab.identify.simulate.record_run`.

How each effect enters the model:

* **joint forces** (``coulomb_friction``, ``stiction``, ``viscous_damping``): a
  generalised force ``Q_j`` at joint ``j`` is added to the right-hand side through the
  inverse inertia matrix (``M(q)^-1 Q``: eq. 4.51's ``1/J_p``, eq. 2.17's ``H(q)^-1``,
  eq. 4.10/4.21's carriage-pendulum coupling), exactly where the seeds' own viscous
  terms act. The sign of the speed is smoothed as in eq. 2.16, ``tanh(v / v_eps)``,
  with ``v_eps`` = :data:`SIGN_SPEED_ROTARY` or :data:`SIGN_SPEED_LINEAR`.
* **input maps** (``actuation_delay``, ``input_deadband``, ``gain_nonlinearity``,
  ``input_saturation``, applied in that order): the recorded command, held over each
  period, is delayed, then passed through the dead band, the size-dependent gain and
  the clamp before it reaches the model's input. The delay shifts the held command in
  continuous time (each integration substep sees the mean of the shifted signal), so
  a delay need not be a whole number of periods.
* **inertia** (``inertia_mismatch``): adds ``delta`` to a parameter of the set
  (``J_p``, ``J0``, ``J1_cm`` or the carriage mass ``m_x``).
* **backlash**: lost motion of width ``b`` between a joint and its encoder (seed 001
  Table 3.2: the arm encoder sits on the motor, behind the 20:1 gearbox; seed 000: the
  motor encoders read the carriage through the belts). The encoder shaft is dragged by
  the joint once the play is taken up and stays put while the joint moves back through
  it: the play (hysteresis) operator on the measured angle. The simplification: the
  dynamics are unchanged (the motor side is taken as massless and held by its own
  friction), only the reading moves.

The state and input conventions are the nominal models': pendulum ``(theta,
theta_dot)``; Furuta ``(alpha, beta, alpha_dot, beta_dot)``, input PWM counts;
H-bridge ``(x_dot, y_dot, theta_p_dot, x, y, theta_p)``, inputs ``(v1, v2)`` [V].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numba
import numpy as np
from pendulab._compat import moved_names
from pendulab.common.fileio import atomic_write_text
from pendulab.plant import furuta, hbridge, pendulum
from pendulab.plant.effects import (
    EFFECTS,
    INERTIA_LOCATIONS,
    INPUT_LOCATIONS,
    JOINT_SPEED_STATE,
    JOINTS,
    LINEAR_JOINTS,
    MAX_DELAY,
    MEASURED,
    PLAY_LOCATIONS,
    RIGS,
    SIGN_SPEED_LINEAR,
    SIGN_SPEED_ROTARY,
    VISCOUS_PARAMETER,
    ActuationDelay,
    Backlash,
    CoulombFriction,
    Effect,
    GainNonlinearity,
    InertiaMismatch,
    InputDeadband,
    InputSaturation,
    Stiction,
    ViscousDamping,
    candidates,
    effects_from_toml,
    eparam,
    input_scale,
    joint_scale,
    library_table,
)
from pendulab.plant.params import ParameterError

#: The models' names and, for this module's callers, the effect library's.
__all__ = [
    "EFFECTS",
    "INERTIA_LOCATIONS",
    "INPUT_LOCATIONS",
    "JOINTS",
    "JOINT_SPEED_STATE",
    "MAX_DELAY",
    "MAX_SUBSTEP",
    "MEASURED",
    "PLAY_LOCATIONS",
    "RIGS",
    "SIGN_SPEED_LINEAR",
    "SIGN_SPEED_ROTARY",
    "STIFF_SPEEDS",
    "VISCOUS_PARAMETER",
    "ActuationDelay",
    "AugmentedModel",
    "Backlash",
    "CoulombFriction",
    "Effect",
    "GainNonlinearity",
    "InertiaMismatch",
    "InputDeadband",
    "InputSaturation",
    "Plant",
    "Stiction",
    "ViscousDamping",
    "candidates",
    "effects_from_toml",
    "eparam",
    "fold",
    "input_scale",
    "joint_scale",
    "library_table",
    "load_model",
    "motion_directions",
    "to_toml",
    "write_model",
]

_RIG_CODE = {"pendulum": 0, "furuta": 1, "hbridge": 2}

#: Within this many smoothed-sign widths of rest a dry friction is stiff: tanh has
#: left 2e-4 of its slope at 5 widths.
STIFF_SPEEDS = 5.0
#: Longest integration substep per rig [s]; shorter when a stiff friction needs it.
MAX_SUBSTEP = {"pendulum": 1e-3, "furuta": 1.25e-3, "hbridge": 1e-3}

_N_STATES = {"pendulum": 2, "furuta": 4, "hbridge": 6}
_N_INPUTS = {"pendulum": 0, "furuta": 1, "hbridge": 2}


# ------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def _friction(v: float, fc: float, fs: float, vs: float, cv: float, eps: float) -> float:
    """Coulomb + Stribeck + viscous force opposing the speed ``v``."""
    if fc == 0.0 and fs == 0.0:
        return -cv * v
    r = v / vs
    return -(fc + fs * np.exp(-r * r)) * np.tanh(v / eps) - cv * v


@numba.njit(cache=True)
def _rhs(
    rig: int,
    x: np.ndarray,
    u: np.ndarray,
    c: np.ndarray,
    fr: np.ndarray,
    eps: np.ndarray,
    out: np.ndarray,
) -> None:
    """Nominal right-hand side plus the joint forces ``fr`` through ``M(q)^-1``."""
    if rig == 0:
        pendulum.rhs(x, 0.0, c, out)
        out[1] += _friction(x[1], fr[0, 0], fr[0, 1], fr[0, 2], fr[0, 3], eps[0]) / c[0]
    elif rig == 1:
        furuta.rhs(x, u[0], c, out)
        ta = _friction(x[2], fr[0, 0], fr[0, 1], fr[0, 2], fr[0, 3], eps[0])
        tp = _friction(x[3], fr[1, 0], fr[1, 1], fr[1, 2], fr[1, 3], eps[1])
        if ta != 0.0 or tp != 0.0:
            m1, l0, l1, J1c, J0 = c[0], c[1], c[2], c[3], c[4]
            s, co = np.sin(x[1]), np.cos(x[1])
            h11 = J0 + m1 * l0 * l0 + m1 * l1 * l1 * s * s  # H(q) of eq. 2.17
            h12 = m1 * l0 * l1 * co
            h22 = J1c + m1 * l1 * l1
            det = h11 * h22 - h12 * h12
            out[2] += (h22 * ta - h12 * tp) / det
            out[3] += (h11 * tp - h12 * ta) / det
    else:
        hbridge.rhs(x, u[0], u[1], c, out)
        fx = _friction(x[0], fr[0, 0], fr[0, 1], fr[0, 2], fr[0, 3], eps[0])
        fy = _friction(x[1], fr[1, 0], fr[1, 1], fr[1, 2], fr[1, 3], eps[1])
        tp = _friction(x[2], fr[2, 0], fr[2, 1], fr[2, 2], fr[2, 3], eps[2])
        if fx != 0.0 or fy != 0.0 or tp != 0.0:
            # Inertia matrix of eq. 4.10 in (x, y, theta_p): eq. 4.21's c_x, c_y, c_p
            # terms are exactly M^-1 of such forces.
            Mx, My, J, m = c[0], c[1], c[2], c[3]
            mc = m * np.cos(x[5])
            det = Mx * J - mc * mc
            out[0] += (J * fx - mc * tp) / det
            out[1] += fy / My
            out[2] += (Mx * tp - mc * fx) / det


@numba.njit(cache=True)
def _rk4(
    rig: int,
    x: np.ndarray,
    u: np.ndarray,
    c: np.ndarray,
    fr: np.ndarray,
    eps: np.ndarray,
    h: float,
    k1: np.ndarray,
    k2: np.ndarray,
    k3: np.ndarray,
    k4: np.ndarray,
    tmp: np.ndarray,
) -> bool:
    """One RK4 step of ``h`` in place, ``k1`` already evaluated at ``x``; False (and
    ``x`` unchanged) if the state would leave the finite numbers."""
    nx = x.size
    for i in range(nx):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    _rhs(rig, tmp, u, c, fr, eps, k2)
    for i in range(nx):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    _rhs(rig, tmp, u, c, fr, eps, k3)
    for i in range(nx):
        tmp[i] = x[i] + h * k3[i]
    _rhs(rig, tmp, u, c, fr, eps, k4)
    for i in range(nx):
        tmp[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not np.isfinite(tmp[i]) or abs(tmp[i]) > 1e9:
            return False
    for i in range(nx):
        x[i] = tmp[i]
    return True


@numba.njit(cache=True)
def _integrate(
    rig: int,
    t: np.ndarray,
    u_sub: np.ndarray,
    nsub: int,
    micro: int,
    c: np.ndarray,
    fr: np.ndarray,
    eps: np.ndarray,
    speed_index: np.ndarray,
    stiff_speed: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    x0s: np.ndarray,
    out: np.ndarray,
) -> None:
    """RK4 over windows of the sample grid ``t``, each from its own initial state.

    Window ``w`` covers samples ``starts[w] .. stops[w] - 1`` and starts from
    ``x0s[w]``; interval ``k`` (from ``t[k-1]`` to ``t[k]``) takes ``nsub`` substeps,
    substep ``s`` with the input ``u_sub[(k - 1) nsub + s]``. A substep in which a
    joint with dry friction is, or may come, within ``stiff_speed`` of rest is taken
    as ``micro`` shorter steps: the smoothed sign is stiff only there. A state that
    leaves the finite numbers stays at its last finite value (the residual says so).
    """
    nx = x0s.shape[1]
    x = np.empty(nx)
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    tmp = np.empty(nx)
    for w in range(starts.size):
        for i in range(nx):
            x[i] = x0s[w, i]
            out[starts[w], i] = x[i]
        alive = True
        for k in range(starts[w] + 1, stops[w]):
            if alive:
                h = (t[k] - t[k - 1]) / nsub
                for s in range(nsub):
                    u = u_sub[(k - 1) * nsub + s]
                    _rhs(rig, x, u, c, fr, eps, k1)
                    stiff = False
                    if micro > 1:
                        for j in range(stiff_speed.size):
                            q = speed_index[j]
                            if abs(x[q]) < stiff_speed[j] + abs(k1[q]) * h:
                                stiff = True
                    if not stiff:
                        alive = _rk4(rig, x, u, c, fr, eps, h, k1, k2, k3, k4, tmp)
                    else:
                        for m in range(micro):
                            if m > 0:
                                _rhs(rig, x, u, c, fr, eps, k1)
                            alive = _rk4(rig, x, u, c, fr, eps, h / micro, k1, k2, k3, k4, tmp)
                            if not alive:
                                break
                    if not alive:
                        break
            for i in range(nx):
                out[k, i] = x[i]


@numba.njit(cache=True)
def _derivatives(
    rig: int, X: np.ndarray, U: np.ndarray, c: np.ndarray, fr: np.ndarray, eps: np.ndarray
) -> np.ndarray:
    """The right-hand side at each row of ``X`` with the inputs ``U``."""
    out = np.empty_like(X)
    row = np.empty(X.shape[1])
    for k in range(X.shape[0]):
        _rhs(rig, X[k], U[k], c, fr, eps, row)
        out[k] = row
    return out


@numba.njit(cache=True)
def _play(
    drive: np.ndarray,
    b: float,
    starts: np.ndarray,
    stops: np.ndarray,
    offsets: np.ndarray,
    carry: bool,
) -> np.ndarray:
    """Play operator of width ``b`` over windows.

    The output follows ``drive`` once it is more than ``b/2`` away. Window ``w``
    starts with the encoder ``offsets[w]`` from the joint (``drive`` was started
    there); with ``carry``, a window that begins where the previous one ended takes
    the previous window's final offset instead (the play is not measured, so it is
    carried from the simulation) and its joint is shifted to keep the reading.
    """
    out = drive.copy()
    half = 0.5 * b
    last = 0.0
    for w in range(starts.size):
        shift = 0.0
        if carry and w > 0 and stops[w - 1] == starts[w]:
            shift = offsets[w] - last
        y = drive[starts[w]] + offsets[w]
        for k in range(starts[w], stops[w]):
            x = drive[k] + shift
            y = min(max(y, x - half), x + half)
            out[k] = y
        k = stops[w] - 1
        last = out[k] - (drive[k] + shift)
    return out


# ------------------------------------------------------------------------- models


@dataclass
class Plant:
    """The packed form of a model, what the kernels and input maps read (and the
    effects switch themselves on in: :class:`pendulab.plant.effects.PackedPlant`).

    Attributes
    ----------
    rig : str
    params : parameter dataclass
        The set with the inertia effects applied.
    friction : numpy.ndarray, shape (n_joints, 4)
        Per joint: Coulomb ``F_c``, Stribeck ``F_s``, ``v_s``, viscous ``c``.
    deadband, saturation, gain, delay : numpy.ndarray, shape (n_inputs,)
        Per input: dead band, clamp (``inf`` for none), gain change ``k``, delay [s].
    play : numpy.ndarray, shape (n_measured,)
        Backlash width per measured channel [rad].
    """

    rig: str
    params: Any
    friction: np.ndarray
    deadband: np.ndarray
    saturation: np.ndarray
    gain: np.ndarray
    delay: np.ndarray
    play: np.ndarray

    @classmethod
    def nominal(cls, rig: str, params: Any) -> Plant:
        """The plant with no effect switched on."""
        nj, ni = len(JOINTS[rig]), _N_INPUTS[rig]
        friction = np.zeros((nj, 4))
        friction[:, 2] = 1.0  # a Stribeck speed, unused while F_s = 0
        return cls(
            rig,
            params,
            friction,
            np.zeros(ni),
            np.full(ni, np.inf),
            np.zeros(ni),
            np.zeros(ni),
            np.zeros(len(MEASURED[rig])),
        )


def _coefficients(rig: str, params: Any) -> np.ndarray:
    if rig == "pendulum":
        return pendulum.coefficients(params)
    if rig == "furuta":
        return furuta.coefficients(params)
    return hbridge.coefficients(params)


def _inverse_mass_diagonal(rig: str, params: Any) -> np.ndarray:
    """Largest diagonal entries of ``M(q)^-1`` per joint (how fast a force acts)."""
    c = _coefficients(rig, params)
    if rig == "pendulum":
        return np.array([1.0 / c[0]])
    if rig == "furuta":
        m1, l0, l1, J1c, J0 = c[0], c[1], c[2], c[3], c[4]
        h11, h12, h22 = J0 + m1 * l0 * l0, m1 * l0 * l1, J1c + m1 * l1 * l1
        det = h11 * h22 - h12 * h12
        return np.array([h22 / det, h11 / det])
    Mx, My, J, m = c[0], c[1], c[2], c[3]
    det = Mx * J - m * m
    return np.array([J / det, 1.0 / My, Mx / det])


@dataclass(frozen=True)
class AugmentedModel:
    """A rig's nominal model with effects of the library switched on.

    Parameters
    ----------
    rig : str
        ``"pendulum"``, ``"furuta"`` or ``"hbridge"``.
    params : parameter dataclass
        The rig's parameter set (:func:`pendulab.plant.params.load`).
    effects : tuple of Effect
        Switched-on effects; none gives the nominal model.
    """

    rig: str
    params: Any
    effects: tuple[Effect, ...] = ()

    def __post_init__(self) -> None:
        if self.rig not in RIGS:
            raise ParameterError(f"unknown rig {self.rig!r}; expected one of {', '.join(RIGS)}")
        seen = set()
        for effect in self.effects:
            key = (effect.name, effect.location)
            if key in seen:
                raise ParameterError(f"{effect.name} at {effect.location!r} given twice")
            seen.add(key)

    def with_effect(self, effect: Effect) -> AugmentedModel:
        """This model with one more effect."""
        return AugmentedModel(self.rig, self.params, (*self.effects, effect))

    @cached_property
    def plant(self) -> Plant:
        """The packed plant (effects applied in order)."""
        plant = Plant.nominal(self.rig, self.params)
        for effect in self.effects:
            effect.apply(plant)
        return plant

    @cached_property
    def _packed(self) -> tuple[np.ndarray, np.ndarray]:
        c = _coefficients(self.rig, self.plant.params)
        eps = np.array(
            [
                SIGN_SPEED_LINEAR if joint in LINEAR_JOINTS else SIGN_SPEED_ROTARY
                for joint in JOINTS[self.rig]
            ]
        )
        return c, eps

    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return _N_STATES[self.rig]

    def max_substeps(self) -> tuple[float, float]:
        """Longest stable RK4 substeps for this model [s]: everywhere, and near rest.

        The smoothed sign makes a dry friction of size ``F`` act like a damper of
        ``F / v_eps`` near zero speed; its time constant ``v_eps / (F M^-1_jj)`` must
        be resolved there (and a viscous ``c``'s, ``1 / (c M^-1_jj)``, everywhere).

        Returns
        -------
        coarse : float
        near_rest : float
        """
        plant = self.plant
        _, eps = self._packed
        inv = _inverse_mass_diagonal(self.rig, plant.params)
        coarse = MAX_SUBSTEP[self.rig]
        for j in range(len(JOINTS[self.rig])):
            rate = abs(plant.friction[j, 3]) * inv[j]
            if rate > 0:
                coarse = min(coarse, 0.4 / rate)
        fine = coarse
        for j in range(len(JOINTS[self.rig])):
            fc, fs, _, cv = plant.friction[j]
            rate = ((fc + fs) / eps[j] + abs(cv)) * inv[j]
            if rate > 0:
                fine = min(fine, 0.4 / rate)
        return coarse, fine

    # -- inputs ---------------------------------------------------------------

    def effective_inputs(
        self, knot_t: np.ndarray, knot_u: np.ndarray, edges: np.ndarray
    ) -> np.ndarray:
        """The input the model sees over each substep, after the input effects.

        Parameters
        ----------
        knot_t : numpy.ndarray, shape (n,)
            Times at which each recorded command's period ends.
        knot_u : numpy.ndarray, shape (n, n_inputs)
            Command ``k`` is held over ``(knot_t[k-1], knot_t[k]]``; the first one also
            before ``knot_t[0]``.
        edges : numpy.ndarray, shape (m, 2)
            Start and end of each substep.

        Returns
        -------
        numpy.ndarray, shape (m, max(n_inputs, 1))
        """
        plant = self.plant
        ni = _N_INPUTS[self.rig]
        if ni == 0:
            return np.zeros((edges.shape[0], 1))
        out = np.empty((edges.shape[0], ni))
        width = edges[:, 1] - edges[:, 0]
        for i in range(ni):
            u = knot_u[:, i]
            tau = plant.delay[i]
            if tau == 0.0:
                # Without a delay each substep lies inside one held period.
                idx = np.searchsorted(knot_t, edges[:, 1] - 1e-12 * width, side="left")
                out[:, i] = u[np.clip(idx, 0, u.size - 1)]
                continue
            # Integral of the held command, piecewise linear; before the first knot the
            # first command is held. The mean over a substep of the command delayed by
            # tau is then a difference of two interpolations: exact and continuous in tau.
            lead = tau + 1.0
            knots = np.concatenate(([knot_t[0] - lead], knot_t))
            cumulative = np.concatenate(([-u[0] * lead, 0.0], np.cumsum(u[1:] * np.diff(knot_t))))
            a = np.interp(edges[:, 0] - tau, knots, cumulative)
            b = np.interp(edges[:, 1] - tau, knots, cumulative)
            out[:, i] = (b - a) / width
        return self.input_maps(out)

    def input_maps(self, u: np.ndarray) -> np.ndarray:
        """Dead band, size-dependent gain and clamp, applied to (delayed) commands.

        Parameters
        ----------
        u : numpy.ndarray, shape (m, n_inputs)

        Returns
        -------
        numpy.ndarray, shape (m, n_inputs)
        """
        plant = self.plant
        out = np.array(u, dtype=float)
        full = input_scale(self.rig, self.params)
        for i in range(_N_INPUTS[self.rig]):
            v = out[:, i]
            if plant.deadband[i] > 0:
                v = np.sign(v) * np.maximum(np.abs(v) - plant.deadband[i], 0.0)
            if plant.gain[i] != 0:
                v = v * (1.0 + plant.gain[i] * np.abs(v) / full)
            if np.isfinite(plant.saturation[i]):
                v = np.clip(v, -plant.saturation[i], plant.saturation[i])
            out[:, i] = v
        return out

    # -- simulation -----------------------------------------------------------

    def substeps(self, dt: float) -> int:
        """Substeps per sample interval ``dt``."""
        return max(1, math.ceil(dt / self.max_substeps()[0] - 1e-9))

    def micro_steps(self, h: float) -> int:
        """Steps a substep of ``h`` is cut into near a dry-friction joint's rest."""
        return max(1, math.ceil(h / self.max_substeps()[1] - 1e-9))

    def simulate(
        self,
        t: np.ndarray,
        inputs: np.ndarray,
        x0s: np.ndarray,
        starts: np.ndarray | None = None,
        stops: np.ndarray | None = None,
        *,
        nsub: int | None = None,
    ) -> np.ndarray:
        """States along ``t`` with the recorded inputs, over one or several windows.

        Parameters
        ----------
        t : numpy.ndarray, shape (n,)
            Sample times.
        inputs : numpy.ndarray, shape (n, n_inputs)
            Row ``k`` held over ``(t[k-1], t[k]]`` (the run CSV's convention).
        x0s : numpy.ndarray, shape (n_windows, n_states) or (n_states,)
            Initial state of each window.
        starts, stops : numpy.ndarray of int, optional
            Sample ranges of the windows; default one window over the whole of ``t``.
        nsub : int, optional
            Substeps per sample interval (default from :meth:`substeps`).

        Returns
        -------
        numpy.ndarray, shape (n, n_states)
            Samples outside every window are left as zeros.
        """
        t = np.asarray(t, dtype=float)
        x0s = np.atleast_2d(np.asarray(x0s, dtype=float))
        if starts is None or stops is None:
            starts, stops = np.array([0]), np.array([t.size])
        if nsub is None:
            nsub = self.substeps(float(np.max(np.diff(t))))
        inputs = np.asarray(inputs, dtype=float).reshape(t.size, -1)
        if _N_INPUTS[self.rig] == 0:
            u_sub = np.zeros(((t.size - 1) * nsub, 1))
        elif not np.any(self.plant.delay):
            # Without a delay every substep of interval k sees the command of row k.
            u_sub = self.input_maps(np.repeat(inputs[1:], nsub, axis=0))
        else:
            frac = np.arange(nsub + 1) / nsub
            spans = t[:-1, None] + np.diff(t)[:, None] * frac[None, :]
            edges = np.stack([spans[:, :-1].ravel(), spans[:, 1:].ravel()], axis=1)
            u_sub = self.effective_inputs(t, inputs, edges)
        return self.integrate(t, u_sub, nsub, x0s, starts, stops)

    def integrate(
        self,
        t: np.ndarray,
        u_sub: np.ndarray,
        nsub: int,
        x0s: np.ndarray,
        starts: np.ndarray,
        stops: np.ndarray,
    ) -> np.ndarray:
        """:meth:`simulate` with the substep inputs already computed
        (:meth:`effective_inputs`, ``nsub`` rows per sample interval)."""
        c, eps = self._packed
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, self.n_states))
        h = float(np.max(np.diff(t))) / nsub
        friction = self.plant.friction
        dry = (friction[:, 0] + friction[:, 1]) > 0
        _integrate(
            _RIG_CODE[self.rig],
            t,
            np.ascontiguousarray(u_sub, dtype=float),
            int(nsub),
            self.micro_steps(h),
            c,
            friction,
            eps,
            np.array(JOINT_SPEED_STATE[self.rig], dtype=np.int64),
            np.where(dry, STIFF_SPEEDS * eps, 0.0),
            np.asarray(starts, dtype=np.int64),
            np.asarray(stops, dtype=np.int64),
            np.atleast_2d(np.asarray(x0s, dtype=float)),
            out,
        )
        return out

    def derivatives(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """State derivatives at given states and commands (the input effects applied,
        except the delay, which needs the command history).

        Parameters
        ----------
        states : numpy.ndarray, shape (n, n_states)
        inputs : numpy.ndarray, shape (n, n_inputs)

        Returns
        -------
        numpy.ndarray, shape (n, n_states)
        """
        states = np.ascontiguousarray(np.atleast_2d(states), dtype=float)
        if _N_INPUTS[self.rig] == 0:
            u = np.zeros((states.shape[0], 1))
        else:
            u = self.input_maps(np.asarray(inputs, dtype=float).reshape(states.shape[0], -1))
        c, eps = self._packed
        return _derivatives(
            _RIG_CODE[self.rig], states, np.ascontiguousarray(u), c, self.plant.friction, eps
        )

    def drive_angles(self, states: np.ndarray) -> np.ndarray:
        """The measured channels before backlash (the joints' own angles), ``(n, n_meas)``."""
        if self.rig == "pendulum":
            return states[:, :1].copy()
        if self.rig == "furuta":
            return states[:, :2].copy()
        r = self.params.r_w1
        th1, th2 = hbridge.motor_angles_from_cart(states[:, 3], states[:, 4], r)
        return np.column_stack([th1, th2, states[:, 5]])

    def drive_speeds(self, states: np.ndarray) -> np.ndarray:
        """Time derivatives of :meth:`drive_angles`."""
        if self.rig == "pendulum":
            return states[:, 1:2].copy()
        if self.rig == "furuta":
            return states[:, 2:4].copy()
        r = self.params.r_w1
        th1, th2 = hbridge.motor_angles_from_cart(states[:, 0], states[:, 1], r)
        return np.column_stack([th1, th2, states[:, 2]])

    def state_from(self, angles: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """States from measured-channel angles and their speeds (rows are samples)."""
        angles, speeds = np.atleast_2d(angles), np.atleast_2d(speeds)
        if self.rig == "pendulum":
            return np.column_stack([angles[:, 0], speeds[:, 0]])
        if self.rig == "furuta":
            return np.column_stack([angles[:, 0], angles[:, 1], speeds[:, 0], speeds[:, 1]])
        r = self.params.r_w1
        x, y = hbridge.cart_from_motor_angles(angles[:, 0], angles[:, 1], r)
        xd, yd = hbridge.cart_from_motor_angles(speeds[:, 0], speeds[:, 1], r)
        return np.column_stack([xd, yd, speeds[:, 2], x, y, angles[:, 2]])

    def play_offsets(self, directions: np.ndarray) -> np.ndarray:
        """Where each encoder sits in its play when a window starts, ``(n_w, n_meas)``.

        Parameters
        ----------
        directions : numpy.ndarray, shape (n_w, n_measured)
            Sign of each joint's last clear motion before the window (0: none seen).
            A joint that moved forward has dragged its encoder behind it by half the
            play, and the encoder stays there while the joint rests; with no motion
            seen the encoder is taken at the play's centre.
        """
        directions = np.atleast_2d(directions)
        return -0.5 * self.plant.play[None, :] * np.sign(directions)

    def measure(
        self,
        states: np.ndarray,
        starts: np.ndarray | None = None,
        stops: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
        *,
        carry: bool = True,
    ) -> np.ndarray:
        """Measured channels of simulated states, backlash applied per window.

        Parameters
        ----------
        states : numpy.ndarray, shape (n, n_states)
        starts, stops : numpy.ndarray of int, optional
            Windows (default one over everything).
        offsets : numpy.ndarray, shape (n_windows, n_measured), optional
            Encoder position in its play at each window's start, as the initial states
            were made with (default centred).
        carry : bool
            A window that starts where the previous one stops inherits its simulated
            play instead of ``offsets`` (see :func:`_play`).

        Returns
        -------
        numpy.ndarray, shape (n, n_measured)
        """
        angles = self.drive_angles(states)
        if starts is None or stops is None:
            starts, stops = np.array([0]), np.array([states.shape[0]])
        starts = np.asarray(starts, dtype=np.int64)
        stops = np.asarray(stops, dtype=np.int64)
        if offsets is None:
            offsets = np.zeros((starts.size, angles.shape[1]))
        for j, b in enumerate(self.plant.play):
            if b > 0:
                angles[:, j] = _play(
                    np.ascontiguousarray(angles[:, j]),
                    b,
                    starts,
                    stops,
                    np.ascontiguousarray(offsets[:, j]),
                    carry,
                )
        return angles

    def initial_states(
        self, angles: np.ndarray, speeds: np.ndarray, directions: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Window initial states whose simulated reading starts at the measured angles.

        Parameters
        ----------
        angles, speeds : numpy.ndarray, shape (n_w, n_measured)
            Measured channels and their speeds at each window's start.
        directions : numpy.ndarray, optional
            See :meth:`play_offsets`; default the sign of ``speeds`` where the joint
            clearly moves.

        Returns
        -------
        states : numpy.ndarray, shape (n_w, n_states)
        offsets : numpy.ndarray, shape (n_w, n_measured)
            The encoders' places in their play (pass to :meth:`measure`).
        """
        speeds = np.atleast_2d(speeds)
        if directions is None:
            directions = motion_directions(speeds)
        offsets = self.play_offsets(directions)
        return self.state_from(np.atleast_2d(angles) - offsets, speeds), offsets


def motion_directions(speeds: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """Sign of the last speed beyond ``threshold`` at or before each sample, per column.

    Parameters
    ----------
    speeds : numpy.ndarray, shape (n, m)
    threshold : float
        Speed that counts as motion [rad/s]; well above the smoothed sign's width.

    Returns
    -------
    numpy.ndarray, shape (n, m)
        -1, +1, or 0 before any motion.
    """
    speeds = np.atleast_2d(speeds)
    sign = np.where(np.abs(speeds) > threshold, np.sign(speeds), 0.0)
    out = np.zeros_like(sign)
    for j in range(sign.shape[1]):
        idx = np.where(sign[:, j] != 0, np.arange(sign.shape[0]), -1)
        last = np.maximum.accumulate(idx)
        out[:, j] = np.where(last >= 0, sign[np.maximum(last, 0), j], 0.0)
    return out


# ------------------------------------------------------------------------- files


def load_model(source: Any, *, rig: str | None = None) -> AugmentedModel:
    """Load a parameter file with its ``[[augment]]`` tables (or a plain set).

    Parameters
    ----------
    source : str or Path
        A parameter file or a shipped set's name.
    rig : str, optional
        If given, the file must be for this rig.

    Returns
    -------
    AugmentedModel

    Raises
    ------
    ParameterError
    """
    from pendulab.plant.params import load_with_augment, rig_classes

    p, entries = load_with_augment(source, rig=rig)
    found = {cls: name for name, cls in rig_classes().items()}[type(p)]
    return AugmentedModel(found, p, effects_from_toml(entries, found, p, str(source)))


def fold(model: AugmentedModel) -> AugmentedModel:
    """The same model with viscous and inertia effects moved into the parameter set.

    A ``viscous_damping`` adds to the set's own coefficient at that joint
    (:data:`VISCOUS_PARAMETER`) and an ``inertia_mismatch`` to its inertia, so that
    tools that read only the parameters (``linearize``, ``lqr``, the services) see them.
    """
    changes: dict[str, float] = {}
    kept = []
    for effect in model.effects:
        if isinstance(effect, ViscousDamping):
            name = VISCOUS_PARAMETER[(model.rig, effect.location)]
        elif isinstance(effect, InertiaMismatch):
            name = effect.parameter(model.rig)
        else:
            kept.append(effect)
            continue
        value = effect.c if isinstance(effect, ViscousDamping) else effect.delta
        changes[name] = changes.get(name, getattr(model.params, name)) + value
    return AugmentedModel(model.rig, dataclasses.replace(model.params, **changes), tuple(kept))


def _toml_string(text: str) -> str:
    import json

    return json.dumps(text, ensure_ascii=False)


def to_toml(model: AugmentedModel, *, description: str = "", nominal: Any = None) -> str:
    """A complete parameter file for ``model`` (after :func:`fold`).

    Parameters
    ----------
    model : AugmentedModel
    description : str
        The file's ``description``.
    nominal : parameter dataclass, optional
        The set before the augmentation: changed values are marked with it.

    Returns
    -------
    str
        TOML with ``rig``, ``description``, every parameter and one ``[[augment]]``
        table per remaining effect; :func:`load_model` reads it back to the same
        dynamics, :func:`pendulab.plant.params.load` to the parameters.
    """
    folded = fold(model)
    lines = [
        "# A parameter set with model augmentations (docs/diagnose.md).",
        f'rig = "{model.rig}"',
    ]
    if description:
        lines.append(f"description = {_toml_string(description)}")
    lines += ["", "[parameters]"]
    for f in dataclasses.fields(folded.params):
        value = getattr(folded.params, f.name)
        note = f"  # [{f.metadata['unit']}]"
        if nominal is not None and getattr(nominal, f.name) != value:
            note += f" was {getattr(nominal, f.name)!r} in the nominal set"
        lines.append(f"{f.name} = {value!r}{note}")
    for effect in folded.effects:
        units = effect.units(model.rig, effect.location)
        lines += [
            "",
            "[[augment]]",
            f'effect = "{effect.name}"',
            f"location = {_toml_string(effect.location)}",
        ]
        lines += [f"{n} = {v!r}  # [{units[n]}]" for n, v in effect.values.items()]
    return "\n".join(lines) + "\n"


def write_model(
    model: AugmentedModel, path: Any, *, description: str = "", nominal: Any = None
) -> Any:
    """Write :func:`to_toml` to ``path``; return the path."""
    from pathlib import Path

    path = Path(path)
    atomic_write_text(path, to_toml(model, description=description, nominal=nominal))
    return path


# ------------------------------------------------------------------------- old names

#: Names that moved to :mod:`pendulab.sensing.augmented_emulators`; the old names here go
#: in the next release.
_MOVED_TO_EMULATORS = frozenset(
    {"AugmentedFurutaEmulator", "AugmentedHBridgeEmulator", "emulator_for"}
)


__getattr__ = moved_names(
    __name__, dict.fromkeys(_MOVED_TO_EMULATORS, "pendulab.sensing.augmented_emulators")
)
