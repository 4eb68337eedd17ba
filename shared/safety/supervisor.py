"""The supervisor's rules: modes, zeroing, soft limits and watchdogs (seed 000 ch. 6).

Everything here is a plain class driven by explicit inputs and an explicit ``now``;
``services/supervisor.py`` wires it to Zenoh. The supervisor is the only source of
actuator commands (seed 000 sec. 6.1: "both the limits and saturation block and the
zeroing block can send voltage to the motors", and the limits block overrides always).

Safety rules, in the order they apply to every command:

1. Not armed (a latched fault or e-stop) or in ``idle``: zero.
2. A moving mode needs a fresh state and, except for zeroing, a fresh request from the
   controller made for this tick and this mode; a missing one is a latched fault.
3. After zeroing, the soft-limit envelope (5 % of each axis length inside the limit
   switches, sec. 6.4) removes any part of the command that would move the carriage
   further out, and passes the rest (Tables 6.4.1-6.4.2), always.
4. Final clamp to the supply voltage (24.4 V) or the PWM saturation (6900 counts).

A fault latches: nothing moves until an explicit re-arm, which returns to ``idle``.

The parts live in their own modules of :mod:`pendulab.safety`, and every name of theirs
that this module held is still importable from it: :mod:`~pendulab.safety.limits` (the
soft limits), :mod:`~pendulab.safety.zeroing` (cart and pendulum zeroing),
:mod:`~pendulab.safety.modes` (the rigs' mode tables) and
:mod:`~pendulab.safety.state_file` (persistence). This module keeps
:class:`SafetySettings` and :class:`Supervisor`, the mode state machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pendulab.plant import hbridge
from pendulab.safety.limits import (
    Envelope,
    SoftLimits,
    cart_dynamics,
    cart_velocity_gain,
    nearest_in_half_planes,
    table_6_4_1_direction,
)
from pendulab.safety.modes import FURUTA_MODES, HBRIDGE_MODES
from pendulab.safety.state_file import (
    STATE_KEYS,
    StateFileError,
    load_state_file,
    parse_persistent,
    save_state_file,
)
from pendulab.safety.zeroing import (
    PENDULUM_HIGH_STOP,
    PENDULUM_LOW_STOP,
    RPM,
    ZEROING_WARN_RPM,
    CartMeasurement,
    CartZeroing,
    ZeroingResult,
)
from pendulab.wire.messages import MODES, Request, State, Status

__all__ = [
    "FURUTA_MODES",
    "HBRIDGE_MODES",
    "PENDULUM_HIGH_STOP",
    "PENDULUM_LOW_STOP",
    "REQUEST_LEAD_TICKS",
    "RPM",
    "STATE_KEYS",
    "ZEROING_WARN_RPM",
    "CartMeasurement",
    "CartZeroing",
    "Envelope",
    "SafetySettings",
    "SoftLimits",
    "StateFileError",
    "Supervisor",
    "ZeroingResult",
    "cart_dynamics",
    "cart_velocity_gain",
    "load_state_file",
    "nearest_in_half_planes",
    "parse_persistent",
    "save_state_file",
    "table_6_4_1_direction",
]

#: How far ahead of the latest state a controller's request is kept [ticks]. A
#: controller reads the same states as the supervisor and, when the estimator sends a
#: burst of them (its first readings, taken while it was still starting), answers up to
#: a few hundred ticks before the supervisor has read them; those answers are the ones
#: the supervisor needs when it gets there. Seen: 130-200 ticks at a rig's start.
REQUEST_LEAD_TICKS = 1000
#: After a re-arm, how long readings that still show the acquisition's watchdog tripped
#: are taken as sent before it re-armed [s], unless one shows it clear first (or two
#: state timeouts, if longer: lockstep's stretched ones). Time, not ticks: a loop that
#: is tripped runs on without waiting for commands, and a backlog at a slow estimator
#: (seen after its restart on a loaded machine) brings hundreds of its old ticks late.
REARM_GRACE_S = 0.5


@dataclass(frozen=True)
class SafetySettings:
    """Limits and timeouts of the supervisor.

    Parameters
    ----------
    rig : {"hbridge", "furuta"}
    command_limit : float
        Final clamp: supply voltage (24.4 V, Table 4.6.1) or PWM saturation (6900).
    soft_margin : float
        Soft-limit margin as a fraction of each axis length (sec. 6.4: 5 %).
    state_timeout, request_timeout : float
        Watchdogs on state freshness and on the controller's request [s].
    max_request_age : int
        Oldest controller request still applied, in ticks behind the latest state. In
        real time the request for a tick may arrive after the next state (the four-hop
        loop takes about as long as a period here); holding the last request for a
        tick or two is the computation delay of any digital controller. Older than
        that, the controller is silent: the fault latches and the output is zero, so a
        dead controller means 0 V within ``max_request_age + 1`` ticks.
    mode_entry_grace : int
        Ticks after entering a mode during which a missing request gives zero output
        instead of a fault (the controller learns the mode from the status message; one
        entered at a given tick it switches to itself, and the grace is then only a
        safety net).
    balance_window : float
        In ``inverted`` the pendulum must stay within this of upright [rad]; beyond it
        the balance has failed and the rig is stopped (fault) before it thrashes on a
        stop.
    catch_window : float
        ``inverted`` is refused unless the pendulum is within this of upright [rad].
    pendulum_zeroing : {"rest", "stops"}
        Pendulum zeroing method (see :class:`CartZeroing`).
    soft_restore_rate : float
        How fast a carriage whose stop point is past a soft limit is brought back
        inside [1/s] (:class:`SoftLimits` ``restore_rate``).
    """

    rig: str
    command_limit: float
    soft_margin: float = 0.05
    state_timeout: float = 0.005
    request_timeout: float = 0.003
    balance_window: float = math.radians(30.0)
    catch_window: float = math.radians(10.0)
    max_request_age: int = 2
    mode_entry_grace: int = 100
    pendulum_zeroing: str = "rest"
    soft_restore_rate: float = 60.0


@dataclass
class Supervisor:
    """Mode state machine and the rules that make every actuator command.

    Inputs arrive through ``on_state``, ``on_request`` and the ``operator_*`` methods;
    :meth:`command` returns the command for the latest state's tick. ``persistent()`` /
    ``restore()`` carry zeroing results and the mode across a restart. After a crash
    the supervisor comes back latched (it cannot know what happened meanwhile),
    remembers the mode it was in, and moves nothing until re-armed; after a clean stop
    (the file says so) it comes back idle and armed, zeroing kept.

    A mode may be asked for at a given tick (:meth:`request_mode` ``at_tick``): it is
    then entered with the first state of that tick or later, before that tick's
    command is made, so that a scripted run in lockstep enters it at the same
    simulated moment every time.
    """

    settings: SafetySettings
    params: Any
    zeroing_speed_rpm: float = 100.0
    mode: str = "idle"
    armed: bool = True
    fault: str = ""
    refusal: str = ""
    last_mode: str = "idle"
    zeroing: ZeroingResult | None = None
    setpoint: tuple[float, float] = (0.0, 0.0)
    soft_active: tuple[str, ...] = ()
    state: State | None = None
    state_time: float = -math.inf
    _requests: dict[int, Request] = field(default_factory=dict)
    #: The last sequence number of each publisher of requests (its header's ``src``).
    _request_seqs: dict[str, int] = field(default_factory=dict)
    tick: int = -1
    epoch: int | None = None
    changes: int = 0
    late_requests: int = 0
    rejected_states: int = 0
    _mode_tick: int = -(10**9)
    #: The tick of the first reading since the last re-arm that showed the acquisition's
    #: watchdog clear (None: none yet), and when the first state after the re-arm came
    #: (None: none yet; the grace runs from there, not from a state before a gap).
    _clear_since_rearm: int | None = None
    _rearm_time: float | None = -math.inf
    #: A mode waiting for its tick (``""``: none) and that tick.
    pending_mode: str = ""
    pending_tick: int = -1
    _procedure: CartZeroing | None = None
    _limits: SoftLimits | None = None
    _gain: np.ndarray | None = None
    _coast: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.settings.rig == "hbridge":
            self._gain, self._coast = cart_dynamics(self.params)

    def _soft_limits(self, axis_lengths: tuple[float, ...]) -> SoftLimits:
        """The soft-limit envelope of a zeroing's axis lengths (sec. 6.4)."""
        assert self._gain is not None and len(axis_lengths) == 2
        return SoftLimits(
            self._gain,
            Envelope.from_axis_lengths(
                (axis_lengths[0], axis_lengths[1]), self.settings.soft_margin
            ),
            coast=self._coast,
            restore_rate=self.settings.soft_restore_rate,
        )

    # -- modes -------------------------------------------------------------------------

    @property
    def modes(self) -> tuple[str, ...]:
        """The modes of this rig."""
        return HBRIDGE_MODES if self.settings.rig == "hbridge" else FURUTA_MODES

    @property
    def zeroed(self) -> bool:
        """Zeroing has completed (and the encoders have not restarted since)."""
        return self.zeroing is not None

    def _pendulum_from_upright(self) -> float | None:
        if self.state is None:
            return None
        angle = self.state.x[5] if self.settings.rig == "hbridge" else self.state.x[1]
        return abs(math.remainder(angle - math.pi, 2.0 * math.pi))

    def why_not(self, mode: str) -> str:
        """Empty if ``mode`` may be entered now, else the reason in words."""
        if mode not in self.modes:
            return f"{mode} is not a mode of the {self.settings.rig} rig"
        if not self.armed:
            return f"fault latched ({self.fault}): re-arm first"
        if mode == "idle":
            return ""
        if self.state is None:
            return "no state from the estimator yet"
        if mode == "zeroing":
            return ""
        if not self.zeroed:
            return f"{mode} needs zeroing first"
        if mode == "inverted":
            off = self._pendulum_from_upright()
            if off is not None and off > self.settings.catch_window:
                return (
                    f"pendulum is {math.degrees(off):.0f} deg from upright; inverted "
                    f"needs it within {math.degrees(self.settings.catch_window):.0f} deg"
                )
        return ""

    def allowed_modes(self) -> tuple[str, ...]:
        """Modes that may be entered now."""
        return tuple(m for m in self.modes if not self.why_not(m))

    def request_mode(self, mode: str, at_tick: int = -1) -> bool:
        """Operator asks for ``mode``; refused with a visible reason if not allowed.

        Any earlier request still waiting for its tick is cancelled.

        Parameters
        ----------
        mode : str
        at_tick : int
            Enter the mode with the first state of this tick or later (:meth:`on_state`),
            where it is checked again (:meth:`why_not`) and refused then if it is not
            allowed; -1, or a tick not after the latest state's, enters it now. Only
            what no tick can change (a mode the rig has not, a latched fault) refuses a
            later entry at once: whether the rig is zeroed or the pendulum upright is
            judged at the tick.

        Returns
        -------
        bool
            Entered, or waiting for its tick.
        """
        self._cancel_pending()
        later = at_tick > self.tick
        if mode not in MODES:
            reason = f"unknown mode {mode!r}"
        elif later:
            reason = self._why_never(mode)
        else:
            reason = self.why_not(mode)
        if reason:
            self.refusal = f"{mode} refused: {reason}"
            self.changes += 1
            return False
        self.refusal = ""
        if later:
            self.pending_mode, self.pending_tick = mode, at_tick
            self.changes += 1
        else:
            self._enter(mode)
        return True

    def _why_never(self, mode: str) -> str:
        """What refuses ``mode`` whatever the tick: the part of :meth:`why_not` that no
        state can change before the operator does something."""
        if mode not in self.modes:
            return f"{mode} is not a mode of the {self.settings.rig} rig"
        if not self.armed:
            return f"fault latched ({self.fault}): re-arm first"
        return ""

    def _cancel_pending(self) -> None:
        if self.pending_mode:
            self.pending_mode, self.pending_tick = "", -1
            self.changes += 1

    def _enter(self, mode: str) -> None:
        self.mode = mode
        self._mode_tick = self.tick
        if mode != "idle":
            self.last_mode = mode
        self._procedure = None
        if mode == "zeroing" and self.settings.rig == "hbridge":
            self.zeroing = None
            self._limits = None
            self._procedure = CartZeroing(
                self.params,
                self.zeroing_speed_rpm,
                self.settings.command_limit,
                pendulum_method=self.settings.pendulum_zeroing,
            )
        elif mode == "zeroing":  # Furuta: the pot is absolute; the arm zeroes where it is
            assert self.state is not None
            raw_arm = self.state.motors[0] if self.state.motors else self.state.x[0]
            self.zeroing = ZeroingResult((float(raw_arm), 0.0), (), 0.0)
            self.mode = "idle"
        self.changes += 1

    def trip(self, reason: str) -> None:
        """Latch a fault: zero output until re-armed."""
        if self.armed or not self.fault:
            self.fault = reason[:200]  # Status.fault's length (longer: refused on receipt)
        self.armed = False
        if self.mode != "fault":
            self.last_mode = self.mode if self.mode != "idle" else self.last_mode
        self.mode = "fault"
        self._procedure = None
        self._cancel_pending()
        self.changes += 1

    def estop(self, reason: str = "operator e-stop") -> None:
        """Emergency stop (a fault with the given reason)."""
        self.trip(f"e-stop: {reason}")

    def rearm(self) -> None:
        """Clear a latched fault; the rig stays idle until a mode is chosen."""
        self._clear_since_rearm, self._rearm_time = None, None
        self._cancel_pending()  # re-arm means idle until a mode is chosen again
        self.armed = True
        self.fault = ""
        self.refusal = ""
        self.mode = "idle"
        self.changes += 1

    def set_zeroing_speed(self, rpm: float) -> None:
        """Operator's zeroing speed [rpm] (applies to the next zeroing)."""
        self.zeroing_speed_rpm = float(rpm)
        self.changes += 1

    def set_setpoint(self, x: float, y: float) -> bool:
        """Servo set-point in the zeroed frame; refused outside the soft envelope."""
        if self._limits is not None:
            e = self._limits.envelope
            if abs(x) > e.soft_x or abs(y) > e.soft_y:
                self.refusal = (
                    f"set-point ({x:.3f}, {y:.3f}) m is outside the soft envelope "
                    f"(+/-{e.soft_x:.3f}, +/-{e.soft_y:.3f}) m"
                )
                self.changes += 1
                return False
        self.setpoint = (float(x), float(y))
        self.refusal = ""
        self.changes += 1
        return True

    # -- inputs ------------------------------------------------------------------------

    def state_problem(self, state: State) -> str:
        """Why ``state`` cannot be used on this rig, or ``""``.

        The wire format bounds every length loosely (one ``State`` type serves both
        rigs); the rules below index fixed entries, so a state of the other rig's shape
        would otherwise raise in the middle of a tick.
        """
        rig = self.settings.rig
        if state.rig != rig:
            return f"{state.rig} state on the {rig} rig"
        n = 6 if rig == "hbridge" else 4
        if len(state.x) != n:
            return f"state has {len(state.x)} entries, the {rig} rig {n}"
        if rig == "hbridge" and len(state.motors) != 6:
            return f"state has {len(state.motors)} raw motor readings, the hbridge rig 6"
        if rig == "hbridge" and len(state.switches) not in (0, 2):
            return f"state has {len(state.switches)} switch banks, the hbridge rig 2"
        return ""

    def on_state(self, state: State, now: float, *, checked: bool = False) -> bool:
        """Take the estimator's state for a new tick.

        ``checked``: the caller has just had :meth:`state_problem` say ``""`` for this
        state (the service's shell asks first, to count a refusal in its health), so
        it is not asked twice a tick.

        Returns
        -------
        bool
            False, and nothing changes, if the state does not fit the rig
            (:meth:`state_problem`).
        """
        if not checked and self.state_problem(state):
            self.rejected_states += 1
            return False
        if self.epoch is not None and state.epoch != self.epoch:
            # The ticks start again from zero: a tick asked for means nothing now, and
            # nor does a request for a tick of the earlier run.
            self._cancel_pending()
            self._requests.clear()
            # So does the first clear reading after a re-arm: the new run's trips count.
            self._clear_since_rearm, self._rearm_time = None, -math.inf
            if self.zeroed:
                # The encoder counters restarted: positions no longer mean what zeroing
                # found.
                self.zeroing = None
                self._limits = None
                self.trip("acquisition restarted: encoder counts lost, zero again")
        self.epoch = state.epoch
        self.state = state
        self.state_time = now
        self.tick = state.tick
        self._prune_requests()
        # The acquisition's own watchdog latched 0 V. After a re-arm, the readings of the
        # ticks before the acquisition had it (this supervisor's next command carries it
        # there) still carry the old flag, and a backlog may bring them late: a flag
        # counts for a tick after the first clear reading, or once the grace is over
        # (an acquisition that cannot re-arm, its board refusing, say).
        clear_tick = self._clear_since_rearm
        if self._rearm_time is None:
            self._rearm_time = now
        if not state.watchdog_tripped:
            if clear_tick is None:
                self._clear_since_rearm = state.tick
        elif self.armed and (
            (clear_tick is not None and state.tick > clear_tick)
            or now - self._rearm_time > max(REARM_GRACE_S, 2 * self.settings.state_timeout)
        ):
            # In the acquisition's words (its watchdog's, or the I/O board's fault).
            why = state.trip_reason[:150] or "no actuator command in time"
            self.trip(f"acquisition watchdog tripped ({why}): re-arm")
        if self.pending_mode and state.tick >= self.pending_tick:
            # Entered here, before this tick's command is made: the controller switches
            # its law on this same state, so the first request in the mode is this
            # tick's whatever the pace of the messages.
            self.request_mode(self.pending_mode)
        return True

    def on_request(self, request: Request, seq: int | None = None, src: str = "") -> None:
        """Take a controller request (its header's ``seq`` and ``src``, when known).

        Requests are kept by tick for a few ticks: the controller may answer tick
        ``k + 1`` before this supervisor has read state ``k + 1``, and the request for
        ``k`` must not be lost to it. Requests ahead of the latest state are kept up to
        :data:`REQUEST_LEAD_TICKS`: a controller reads the same states and may run
        that far ahead while this supervisor works through a burst of them.

        A publisher whose sequence numbers start again has restarted (the order check
        before this one passes such a message only with a newer timestamp). A
        controller that restarts in a mode the controller commands trips the rig: its
        laws start afresh (filters, the swing-up's phase), and a restart is a fault until
        an explicit re-arm, as a restarted supervisor's is. In real time the silence of
        the restart trips it first (:attr:`SafetySettings.max_request_age`); in lockstep the
        waits for a request are stretched (``config.LOCKSTEP_MIN_REQUEST_WAIT``) and a
        controller back within three of them (1.1 s here) would otherwise go unseen.
        """
        if seq is not None:
            last = self._request_seqs.get(src)
            self._request_seqs[src] = seq
            if last is not None and seq <= last and self.needs_request:
                self.trip(f"controller restarted (was {self.mode}): re-arm to continue")
                return
        if request.tick < self.tick - self.settings.max_request_age - 8:
            return  # older than any the command could use (:meth:`_prune_requests`)
        self._requests[request.tick] = request
        # The old ones leave as the ticks advance (:meth:`on_state`); here only a
        # controller running too far ahead needs the pruning.
        if len(self._requests) > REQUEST_LEAD_TICKS:
            self._prune_requests()

    def _prune_requests(self) -> None:
        # The ticks of one encoder epoch only grow (a restart of the counters clears
        # them, :meth:`on_state`): requests leave from the front once too old, in the
        # order they came, one a tick; one too far ahead is a controller's error.
        requests = self._requests
        floor = self.tick - self.settings.max_request_age - 8
        while requests and next(iter(requests)) < floor:
            del requests[next(iter(requests))]
        if len(requests) > REQUEST_LEAD_TICKS:
            ceiling = self.tick + REQUEST_LEAD_TICKS
            for t in [t for t in requests if t > ceiling]:
                del requests[t]
            while len(requests) > REQUEST_LEAD_TICKS:  # out of order: the oldest go
                del requests[min(requests)]

    @property
    def request(self) -> Request | None:
        """The newest request for the latest state's tick or earlier."""
        current = self._requests.get(self.tick)
        if current is not None:
            return current  # the usual case, asked several times a tick: no scan
        ticks = [t for t in self._requests if t <= self.tick]
        return self._requests[max(ticks)] if ticks else None

    # -- outputs -----------------------------------------------------------------------

    @property
    def needs_request(self) -> bool:
        """The present mode's command comes from the controller."""
        return self.armed and self.mode not in ("idle", "zeroing", "fault")

    def has_request(self) -> bool:
        """The controller's request for the latest tick, in the present mode, is here."""
        r = self.request
        return r is not None and r.tick == self.tick and r.mode == self.mode

    def usable_request(self) -> bool:
        """A request in the present mode at most ``max_request_age`` ticks old, made
        since the mode was entered, is here.

        A request from before (the same mode left and entered again within a few
        ticks) was computed for the last time in that mode, not for this one.
        """
        return self._usable(self.request)

    def _usable(self, r: Request | None) -> bool:
        """:meth:`usable_request` for ``r`` (the command looks the request up once)."""
        return (
            r is not None
            and r.mode == self.mode
            and r.tick >= self._mode_tick
            and 0 <= self.tick - r.tick <= self.settings.max_request_age
        )

    def _controller_took_the_mode(self) -> bool:
        """Whether the controller has answered in the present mode since it was entered."""
        r = self.request
        return r is not None and r.mode == self.mode and r.tick >= self._mode_tick

    def check_timeouts(self, now: float) -> None:
        """Trip on a stale state while moving (call it periodically)."""
        moving = self.armed and self.mode not in ("idle", "fault")
        if moving and now - self.state_time > self.settings.state_timeout:
            self.trip(
                f"state stale for {1e3 * (now - self.state_time):.1f} ms (estimator or "
                "acquisition silent)"
            )

    def command(self, now: float) -> tuple[np.ndarray, str]:
        """The actuator command for the latest tick and why it is what it is.

        Call once per state, after the request for that tick arrived or its wait
        (``request_timeout``) ran out. :meth:`command_values` is the same command as
        plain floats (what the actuator message carries).
        """
        u, reason = self.command_values(now)
        return np.array(u, dtype=float), reason

    def command_values(self, now: float) -> tuple[tuple[float, ...], str]:
        """:meth:`command` with the command as a tuple of floats.

        The service sends it as it is: the usual tick (a request passed on, well
        inside the soft limits) then builds no array at all.
        """
        n = 2 if self.settings.rig == "hbridge" else 1
        zeros = (0.0,) * n
        self.check_timeouts(now)
        if not self.armed:
            return zeros, f"fault: {self.fault}"
        if self.state is None or self.mode == "idle":
            return zeros, "idle"
        self._check_state_faults()
        if not self.armed:
            return zeros, f"fault: {self.fault}"
        if self.mode == "zeroing":
            u = self._zeroing_step(now)
            reason = "zeroing" if self.armed else f"fault: {self.fault}"
            limit = self.settings.command_limit
            return tuple(np.clip(u, -limit, limit).tolist()), reason
        request = self.request
        if not self._usable(request):
            # The controller learns of a new mode from the status, a few ticks later;
            # its requests from an earlier stay in the same mode do not count (seen: a
            # re-arm to idle and back to inverted within three ticks latched "controller
            # silent" on the last request of the earlier stay).
            if (
                self.tick - self._mode_tick <= self.settings.mode_entry_grace
                and not self._controller_took_the_mode()
            ):
                return zeros, "waiting for the controller to take the mode"
            last = "none" if request is None else str(request.tick)
            self.trip(
                f"controller silent: no {self.mode} request since tick {last} (now {self.tick})"
            )
            return zeros, f"fault: {self.fault}"
        assert request is not None
        if request.tick != self.tick or request.mode != self.mode:  # not has_request()
            self.late_requests += 1
        if len(request.u) != n:
            self.trip(
                f"controller sent {len(request.u)} commands, the {self.settings.rig} rig has {n}"
            )
            return zeros, f"fault: {self.fault}"
        reason = "pass"
        limit = self.settings.command_limit
        # Clamped on plain floats (min/max as np.minimum/np.maximum: a NaN stays NaN,
        # which the message's own check then refuses); NumPy's per-call cost on two
        # numbers is most of the supervisor's tick.
        clamped = tuple([min(max(float(v), -limit), limit) for v in request.u])
        if self._limits is None:
            return clamped, reason
        x, y, xd, yd = self._cart()
        active = self._limits.active(x, y, xd, yd)
        if active != self.soft_active:
            self.changes += 1
        self.soft_active = active
        if not active:
            return clamped, reason
        u, active = self._limits.apply(np.array(clamped), x, y, xd, yd)
        reason = "soft limit " + ",".join(active)
        # Scale rather than clip what the limits made of it: clipping one component
        # turns the vector, and could turn it outward again.
        peak = float(np.max(np.abs(u)))
        if peak > limit:
            u = np.clip(u * (limit / peak), -limit, limit)  # clip: rounding only
        return tuple(u.tolist()), reason

    def _cart(self) -> tuple[float, float, float, float]:
        """Carriage position and speed in the zeroed frame, from the raw motor angles."""
        assert self.state is not None and self.zeroing is not None
        m = self.state.motors
        x, y = hbridge.cart_from_motor_angles(m[0], m[1], self.params.r_w1)
        xd, yd = hbridge.cart_from_motor_angles(m[3], m[4], self.params.r_w1)
        return x - self.zeroing.origin[0], y - self.zeroing.origin[1], xd, yd

    def _check_state_faults(self) -> None:
        assert self.state is not None
        sw = self.state.switches
        # Two banks or none (state_problem): each compared, not any() over a generator
        # (a third of the cost, every tick), and not max() (a NaN first would hide the
        # other bank).
        hit = len(sw) == 2 and (sw[0] > 0.5 or sw[1] > 0.5)
        if self.settings.rig == "hbridge" and self.mode != "zeroing" and hit:
            bank = "X_min/Y_min" if sw[0] > 0.5 else "X_max/Y_max"
            self.trip(f"limit switch hit ({bank} bank)")
            return
        if self.mode == "inverted":
            off = self._pendulum_from_upright()
            if off is not None and off > self.settings.balance_window:
                self.trip(
                    f"pendulum fell: {math.degrees(off):.0f} deg from upright (window "
                    f"{math.degrees(self.settings.balance_window):.0f} deg)"
                )

    def _zeroing_step(self, now: float) -> np.ndarray:
        assert self.state is not None and self._procedure is not None
        m = self.state.motors
        x, y = hbridge.cart_from_motor_angles(m[0], m[1], self.params.r_w1)
        sw = self.state.switches or (0.0, 0.0)
        meas = CartMeasurement(
            t=now,
            x=x,
            y=y,
            omega1=m[3],
            omega2=m[4],
            low_switch=sw[0] > 0.5,
            high_switch=sw[1] > 0.5,
            pendulum_angle=m[2],
            pendulum_speed=m[5],
        )
        u = self._procedure.step(meas)
        if self._procedure.failed:
            self.trip(self._procedure.failed)
        elif self._procedure.result is not None:
            self.zeroing = self._procedure.result
            self._limits = self._soft_limits(self.zeroing.axis_lengths)
            self._procedure = None
            self.mode = "idle"
            self.changes += 1
        return u

    def status(self) -> Status:
        """The status message."""
        z = self.zeroing
        proc = self._procedure
        warning = ""
        if self.zeroing_speed_rpm > ZEROING_WARN_RPM:
            warning = (
                f"zeroing speed {self.zeroing_speed_rpm:.0f} rpm is above "
                f"{ZEROING_WARN_RPM:.0f} rpm: axis lengths lose accuracy (switch delay)"
            )
        if proc is not None and proc.instruction:
            warning = proc.instruction
        return Status(
            mode=self.mode,
            armed=self.armed,
            fault=self.fault,
            refusal=self.refusal,
            zeroing_phase=proc.phase if proc is not None else ("done" if z else ""),
            zeroing_progress=proc.progress if proc is not None else (1.0 if z else 0.0),
            zeroed=z is not None,
            axis_lengths=tuple(z.axis_lengths) if z else (),
            zeroing_speed_rpm=self.zeroing_speed_rpm,
            soft_limits=self.soft_active,
            allowed_modes=self.allowed_modes(),
            setpoint=self.setpoint,
            origin=tuple(z.origin) if z else (),
            pendulum_zero=z.pendulum_zero if z else 0.0,
            warning=warning,
            last_mode=self.last_mode,
            tick=self.tick,
            pending_mode=self.pending_mode,
            pending_tick=self.pending_tick,
        )

    # -- persistence -------------------------------------------------------------------

    def persistent(self, *, clean_stop: bool = False) -> dict[str, Any]:
        """What survives a restart (zeroing results, mode, settings, encoder epoch).

        Parameters
        ----------
        clean_stop : bool
            Whether this is the supervisor's last word before a clean stop. Every
            file written while it runs says ``false``, so that one left behind by a
            crash (kill -9, power loss) reads as a crash.
        """
        z = self.zeroing
        return {
            "mode": self.mode if self.mode != "fault" else self.last_mode,
            "zeroing_speed_rpm": self.zeroing_speed_rpm,
            "setpoint": list(self.setpoint),
            "epoch": self.epoch,
            "zeroing": None
            if z is None
            else {
                "origin": list(z.origin),
                "axis_lengths": list(z.axis_lengths),
                "pendulum_zero": z.pendulum_zero,
            },
            "clean_stop": clean_stop,
        }

    def restore(self, saved: dict[str, Any]) -> None:
        """Resume from :meth:`persistent`'s output: zeroing kept.

        After a clean stop the rig comes back idle and armed; otherwise (a crash, or a
        file from before ``clean_stop`` existed) latched, remembering the mode it was
        in.

        Raises
        ------
        StateFileError
            ``saved`` is not what :meth:`persistent` writes (:func:`parse_persistent`);
            nothing has changed then.
        """
        checked = parse_persistent(saved, self.settings.rig)
        self.zeroing_speed_rpm = checked["zeroing_speed_rpm"]
        self.setpoint = checked["setpoint"]
        self.epoch = checked["epoch"]
        self.zeroing = checked["zeroing"]
        self._limits = None
        if self.zeroing is not None and self.settings.rig == "hbridge":
            self._limits = self._soft_limits(self.zeroing.axis_lengths)
        self.last_mode = checked["mode"]
        if checked["clean_stop"]:
            # Stopped on purpose (the operator, the launcher): no fault for anyone to
            # acknowledge, and idle, since nobody has asked for motion since. What
            # happened to the rig meanwhile still latches it from the first state: a
            # new encoder epoch, the acquisition's tripped watchdog.
            self.mode = "idle"
            self.changes += 1
            return
        self.trip(f"supervisor restarted (was {self.last_mode}): re-arm to continue")
