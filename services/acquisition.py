"""Acquisition: the hardware boundary. Emulates the rig, or drives a real one's I/O board.

Each control period it applies the supervisor's latest actuator command, advances the
backend one period and publishes that period's raw readings on ``sensors``. It takes
actuator commands from the supervisor's key only. Like the HIL watchdog of commercial
rigs it stops on its own: no valid actuator command for ``watchdog_ms``, one that
answers readings older than that, or (a loop this host's clock paces) one command held
on the outputs that long -> 0 V, latched until an operator re-arm
(:mod:`pendulab.safety.watchdog`).

Backends (``acquisition.backend``): ``emulated``, the rig emulated here
(:mod:`pendulab.sensing.emulator`); ``serial``, a rig's I/O board on a serial port
(:class:`pendulab.devices.serial_backend.SerialBackend`, ``docs/hardware.md``), whose
own watchdog gets ``watchdog_ms`` too; a board's fault (its watchdog, its e-stop, the
link lost) trips this watchdog with the board's words, and a re-arm re-arms the board.

Timing: in ``realtime`` a dedicated thread paces the loop on the monotonic clock
(``asyncio`` timers resolve to about a millisecond, too coarse for a 1 kHz loop); in
``lockstep`` the period advances when the actuator command for the period just
published arrives, so a run is deterministic and as fast as the other services allow
(or, with ``[timing] target_realtime_rate``, no faster than that multiple of real time).
If the command does not come within the watchdog time, the watchdog trips and the
rig carries on in real time (at that rate) at 0 V (an unattended rig keeps moving
under gravity).
A board that ticks on its own clock paces the loop instead, in both modes
(``backend.paces_itself``): each step waits for its next frame.

Run: ``python -m pendulab.services.acquisition --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import queue
import secrets
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import anyio
import numpy as np
from pendulab.common.fileio import atomic_write_text
from pendulab.devices.kernel_workers import WorkerPriority
from pendulab.devices.protocol import WatchdogState
from pendulab.devices.serial_backend import (
    DeviceError,
    DeviceUnavailableError,
    SerialBackend,
    describe,
)
from pendulab.plant import params as params_mod
from pendulab.safety.watchdog import CommandWatchdog
from pendulab.sensing.emulator import (
    FurutaEmulator,
    HBridgeEmulator,
    HBridgeGeometry,
    HBridgeRig,
)
from pendulab.services._runtime import Runtime, service_main
from pendulab.wire import config as config_mod
from pendulab.wire.bus import CpuMeter
from pendulab.wire.messages import (
    Actuator,
    Freshness,
    Header,
    OperatorDisturbance,
    OperatorRearm,
    Params,
    Sensors,
)

#: Linear impulse of the seed 001 tap [N s] (furuta_control.tap_impulse).
TAP_IMPULSE = 4.3e-3
#: How often the kernel's workers are looked at again for new ones [s].
KERNEL_WORKERS_REFRESH_S = 5.0
#: How long the acquisition waits for a serial port's path to appear at start [s]: an
#: emulated board makes its link a second or two after its start (its plant compiles),
#: a board on USB appears when it has enumerated.
PORT_WAIT_S = 10.0


class Backend(Protocol):
    """What the acquisition needs of the hardware (or its emulation)."""

    rig: str
    n_inputs: int
    control_period: float

    def step(self, command: np.ndarray) -> Sensors:
        """Hold ``command`` for one period and return that period's readings."""
        ...

    def disturb(self, kind: str, scale: float) -> None:
        """Apply an operator disturbance (emulation only)."""
        ...

    @property
    def sim_time(self) -> float | None:
        """Simulation time, or ``None`` on hardware."""
        ...


class DaqBackend:
    """The slot for a real data-acquisition backend (e.g. NI PXI-6229 counters + AO).

    Implement :class:`Backend`: ``step`` writes the two analogue outputs (seed 000
    sec. 2.3: one motor per DAQ port), waits for the period, and reads the three
    counters at 20 kHz and the two limit-switch banks.
    """

    def __init__(self, *_: Any) -> None:
        raise NotImplementedError(
            "no DAQ backend is implemented yet: acquisition.backend = 'daq' needs a class "
            "implementing pendulab.services.acquisition.Backend for your hardware; use "
            "backend = 'emulated' meanwhile"
        )


@dataclass
class HBridgeBackend:
    """Emulated H-bridge rig: plant, 20 kHz encoders, walls, switches, pendulum stops."""

    rig_model: HBridgeRig
    epoch: int
    rig: str = "hbridge"
    n_inputs: int = 2
    tick: int = -1
    held_angle: float | None = None
    held_at: tuple[float, float] = (0.0, 0.0)
    push: float = 0.0  # the hand's torque towards a stop [N m]

    @property
    def control_period(self) -> float:
        return self.rig_model.emulator.control_period

    @property
    def sim_time(self) -> float:
        return self.rig_model.emulator.t

    def step(self, command: np.ndarray) -> Sensors:
        if self.push:
            impulse = self.push * self.control_period
            self.rig_model.apply_impulse(np.array([0.0, 0.0, impulse]))
        frame, switches = self.rig_model.step(command)
        if self.held_angle is not None:
            # The operator's hand keeps the pendulum still, and with it the carriage: the
            # pendulum's pivot is on the carriage, so a held pendulum holds the carriage.
            z = self.rig_model.emulator.state
            z[5], z[3], z[4] = self.held_angle, self.held_at[0], self.held_at[1]
            z[0] = z[1] = z[2] = 0.0
        self.tick += 1
        return Sensors(
            rig="hbridge",
            tick=self.tick,
            sample_t=tuple(frame.t.tolist()),
            counts=tuple(tuple(row) for row in frame.counts.tolist()),
            switches=switches,
            applied=tuple(float(c) for c in command),
            epoch=self.epoch,
        )

    def snapshot(self) -> dict[str, Any]:
        """Where the emulated rig stands: enough to resume it with the same counts."""
        emu = self.rig_model.emulator
        return {
            "rig": "hbridge",
            "epoch": self.epoch,
            "tick": self.tick,
            "t": float(emu.t),
            "state": [float(v) for v in emu.state],
            "angle_offsets": [float(v) for v in emu.angle_offsets],
            "held_angle": self.held_angle,
            "held_at": list(self.held_at),
        }

    def resume(self, saved: dict[str, Any]) -> None:
        """Continue from :meth:`snapshot` (checked by :func:`parse_rig_state`)."""
        emu = self.rig_model.emulator
        emu.state[:] = saved["state"]
        emu.angle_offsets = np.array(saved["angle_offsets"], dtype=float)
        emu.t = saved["t"]
        self.epoch, self.tick = saved["epoch"], saved["tick"]
        self.held_angle = saved["held_angle"]
        self.held_at = (saved["held_at"][0], saved["held_at"][1])

    def disturb(self, kind: str, scale: float) -> None:
        p = self.rig_model.params
        if kind in ("hold", "lift"):
            # "lift": the operator raises the pendulum upright and holds it there, as
            # before pressing inverted on the real rig (then "release" lets go).
            z = self.rig_model.emulator.state
            angle = math.pi if kind == "lift" else float(z[5])
            self.held_angle, self.held_at = angle, (float(z[3]), float(z[4]))
        elif kind == "release":
            self.held_angle, self.push = None, 0.0
        elif kind in ("push_low", "push_high"):
            # Twice the pendulum's largest gravity torque: it reaches and stays on the stop.
            self.held_angle = None
            self.push = (-2.0 if kind == "push_low" else 2.0) * p.m_p * p.g * p.l_p
        elif kind == "tap":
            # The tap of seed 001 sec. 1.2 (5 g on a 15 cm thread from 30 degrees,
            # 4.3e-3 N s: see furuta_control.tap_impulse), here struck on the bob at l_p.
            self.rig_model.apply_impulse(np.array([0.0, 0.0, scale * TAP_IMPULSE * p.l_p]))


@dataclass
class FurutaBackend:
    """Emulated Furuta rig: plant, arm encoder, potentiometer."""

    emulator: FurutaEmulator
    epoch: int
    rig: str = "furuta"
    n_inputs: int = 1
    tick: int = -1

    @property
    def control_period(self) -> float:
        return self.emulator.control_period

    @property
    def sim_time(self) -> float:
        return self.emulator.t

    def step(self, command: np.ndarray) -> Sensors:
        frame = self.emulator.step(float(command[0]))
        self.tick += 1
        return Sensors(
            rig="furuta",
            tick=self.tick,
            sample_t=(frame.t,),
            counts=((frame.arm_counts,),),
            analog=(frame.pendulum_angle,),
            applied=(float(command[0]),),
            epoch=self.epoch,
        )

    def snapshot(self) -> dict[str, Any]:
        """Where the emulated rig stands (the encoder counts follow from the arm angle)."""
        return {
            "rig": "furuta",
            "epoch": self.epoch,
            "tick": self.tick,
            "t": float(self.emulator.t),
            "state": [float(v) for v in self.emulator.state],
        }

    def resume(self, saved: dict[str, Any]) -> None:
        """Continue from :meth:`snapshot` (checked by :func:`parse_rig_state`)."""
        self.emulator.state[:] = saved["state"]
        self.emulator.t = saved["t"]
        self.epoch, self.tick = saved["epoch"], saved["tick"]

    def disturb(self, kind: str, scale: float) -> None:
        if kind != "tap":
            return  # the Furuta pendulum swings itself up: no hand needed
        from pendulab.control.furuta import tap_impulse

        self.emulator.apply_impulse(
            scale * tap_impulse(self.emulator.params, beta=float(self.emulator.state[1]))
        )


class RigStateError(ValueError):
    """A saved emulated-rig file is unusable; the message names the field."""


def rig_state_file(rt: Runtime) -> Path:
    """Where the emulated rig is kept across a clean stop."""
    return config_mod.state_path(rt.cfg, rt.cfg.acquisition.state_file, "emulated-rig")


def parse_rig_state(saved: Any, rig: str, where: str) -> dict[str, Any]:
    """Check what :meth:`HBridgeBackend.snapshot` (or the Furuta's) wrote.

    Raises
    ------
    RigStateError
        Naming the field that is missing or wrong.
    """
    if not isinstance(saved, dict):
        raise RigStateError(f"{where}: not a JSON object")
    if saved.get("rig") != rig:
        raise RigStateError(f"{where}: rig is {saved.get('rig')!r}, this rig is {rig!r}")
    sizes = {"state": (6, 8) if rig == "hbridge" else (4,)}
    if rig == "hbridge":
        sizes["angle_offsets"] = (3,)
    for name, allowed in sizes.items():
        value = saved.get(name)
        ok = isinstance(value, list) and len(value) in allowed
        if not ok or not all(isinstance(v, int | float) and math.isfinite(v) for v in value):
            raise RigStateError(f"{where}: {name} must be {allowed[0]} finite numbers")
    for name, lo in (("epoch", 0), ("tick", -1)):
        value = saved.get(name)
        if type(value) is not int or value < lo:
            raise RigStateError(f"{where}: {name} must be an integer >= {lo}")
    if not isinstance(saved.get("t"), int | float) or not math.isfinite(saved["t"]):
        raise RigStateError(f"{where}: t must be a finite number")
    if rig == "hbridge":
        held = saved.get("held_angle")
        if held is not None and (not isinstance(held, int | float) or not math.isfinite(held)):
            raise RigStateError(f"{where}: held_angle must be a number or null")
        at = saved.get("held_at")
        if not (
            isinstance(at, list) and len(at) == 2 and all(isinstance(v, int | float) for v in at)
        ):
            raise RigStateError(f"{where}: held_at must be two numbers")
    return saved


def take_rig_state(rt: Runtime) -> dict[str, Any] | None:
    """The emulated rig a clean stop left, removed from disk (a crash after this start
    must not find it again); ``None`` if there is none or it is unusable (said why)."""
    path = rig_state_file(rt)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        rt.log.error("cannot read %s (%s): the emulated rig powers up afresh", path, exc)
        return None
    with contextlib.suppress(OSError):
        path.unlink()
    try:
        return parse_rig_state(json.loads(text), rt.cfg.rig, str(path))
    except (json.JSONDecodeError, RigStateError) as exc:
        rt.log.error("%s: the emulated rig powers up afresh", exc)
        return None


def open_serial_backend(rt: Runtime) -> SerialBackend:
    """The I/O board on ``acquisition.port``, connected, checked and armed.

    The board's watchdog gets ``watchdog_ms``. A lockstep emulator of a board trips on
    wall time while it waits for the services: in lockstep timing it gets the time
    stretched as the host's watchdogs are (``config.LOCKSTEP_TIMEOUT_SCALE``), up to the
    longest it announces (1 s on the emulator).

    Raises
    ------
    DeviceUnavailableError
        Nothing answers at the port.
    DeviceMismatchError
        The board speaks another protocol version or does not fit the rig; the message
        names the port and both sides.
    """
    cfg = rt.cfg
    acq = cfg.acquisition
    p = params_mod.load(cfg.params_name, rig=cfg.rig)
    # The supervisor's final clamp: E (Table 4.6.1) or u_max (seed 001 sec. 5.2); the
    # board's outputs must reach it.
    limit = p.E if cfg.rig == "hbridge" else p.u_max
    backend = SerialBackend(
        config_mod.serial_port(cfg), cfg.rig, control_period=cfg.control_period,
        command_limit=limit, baudrate=acq.baud, watchdog_ms=acq.watchdog_ms,
    )  # fmt: skip
    caps = backend.caps
    assert caps is not None  # connected, or it raised
    if caps.lockstep and cfg.timeout_scale > 1.0:
        stretched = round(acq.watchdog_ms * cfg.timeout_scale)
        backend.watchdog_ms = min(stretched, caps.watchdog_max_ms)
        backend.frame_timeout = 1e-3 * backend.watchdog_ms + cfg.control_period
        if not backend.rearm():
            backend.close()
            raise DeviceUnavailableError(
                backend.fault or f"device {backend.port} is gone: it did not take the re-arm"
            )
    rt.log.info(
        "serial backend: %s at %s, %d baud, its watchdog %d ms, %s receive path%s",
        describe(caps), backend.port, acq.baud, backend.watchdog_ms,
        "compiled" if backend.decoder == "c" else "Python (no C core library here)",
        f" ({backend.fault})" if backend.fault else "",
    )  # fmt: skip
    return backend


async def wait_for_port(rt: Runtime, timeout: float = PORT_WAIT_S) -> None:
    """Wait for the serial port's path to exist (an emulated board's link, a board
    still enumerating), answering signals meanwhile.

    Raises
    ------
    DeviceUnavailableError
        Still absent after ``timeout`` [s].
    """
    port = config_mod.serial_port(rt.cfg)
    if os.path.exists(port):
        return
    rt.log.info("waiting up to %.0f s for %s to appear", timeout, port)
    deadline = time.monotonic() + timeout
    while not os.path.exists(port):
        if time.monotonic() >= deadline:
            raise DeviceUnavailableError(
                f"no device at {port}: the path did not appear within {timeout:.0f} s (board "
                "unplugged, another port, or its emulator not started)"
            )
        await anyio.sleep(0.05)


def make_backend(rt: Runtime) -> Backend:
    """The configured backend, with the emulated rig at its power-up state."""
    cfg = rt.cfg
    acq = cfg.acquisition
    if acq.backend == "daq":
        return DaqBackend(cfg)  # type: ignore[return-value]
    if acq.backend == "serial":
        return open_serial_backend(rt)
    p, augment_tables = params_mod.load_with_augment(cfg.params_name, rig=cfg.rig)
    epoch = secrets.randbits(31)  # identifies this run of the counters
    angle = math.radians(acq.start_angle_deg)
    emulator_class: Any = HBridgeEmulator if cfg.rig == "hbridge" else FurutaEmulator
    if augment_tables:
        # A parameter file written by `pendulab diagnose` (or by hand) with effects of the
        # library switched on: the emulated rig runs them
        # (shared/sensing/augmented.py, shared/sensing/augmented_emulators.py).
        from pendulab.sensing import augmented as augment
        from pendulab.sensing.augmented_emulators import emulator_for

        model = augment.load_model(cfg.params_name, rig=cfg.rig)
        p = model.params

        def emulator_class(_params: Any, **kwargs: Any) -> Any:
            return emulator_for(model, **kwargs)

        rt.log.info(
            "emulating with %s", ", ".join(type(e).__name__ for e in model.effects) or "none"
        )
    if cfg.rig == "hbridge":
        emu = emulator_class(
            p,
            state=np.array([0.0, 0.0, 0.0, acq.start_x, acq.start_y, angle]),
            control_period=cfg.control_period,
        )
        geometry = HBridgeGeometry(
            travel_x=acq.travel_x, travel_y=acq.travel_y, switch_delay=acq.switch_delay_ms / 1e3
        )
        backend: HBridgeBackend | FurutaBackend = HBridgeBackend(HBridgeRig(emu, geometry), epoch)
        if acq.hold_pendulum:
            backend.held_angle, backend.held_at = angle, (acq.start_x, acq.start_y)
    else:
        emu_f = emulator_class(
            p, state=np.array([0.0, angle, 0.0, 0.0]), control_period=cfg.control_period
        )
        backend = FurutaBackend(emu_f, epoch)
    saved = take_rig_state(rt)
    if saved is not None and augment_tables:
        rt.log.warning("not resuming: an augmented emulator's effects keep state of their own")
    elif saved is not None:
        backend.resume(saved)
        rt.log.info(
            "resumed the emulated rig where the clean stop left it (tick %d, encoder epoch %d)",
            saved["tick"], saved["epoch"],
        )  # fmt: skip
    return backend


class LatencyStats:
    """Sensor publish -> actuator receipt for the same tick, over the last minute.

    A histogram per second of 10 us bins up to 10 ms (longer ones in the last bin, their
    maximum kept exactly), so that adding a sample is a few integer operations and the
    summary sums 60 small histograms. Sorting a minute of samples instead (60 000 of
    them) held the interpreter for milliseconds five times a second, and the tick
    thread, waiting for it, missed its deadlines (1.4 % of the ticks here).

    Parameters
    ----------
    window : int
        Seconds kept.
    bin_s, top_s : float
        Bin width and the start of the last (open) bin [s].
    """

    def __init__(self, window: int = 60, bin_s: float = 1e-5, top_s: float = 0.01) -> None:
        self.bin_s = bin_s
        self.bins = round(top_s / bin_s) + 1
        self.counts = np.zeros((window, self.bins), dtype=np.int64)
        self.maxima = np.zeros(window)
        self.second = -1
        self.late = 0
        # The present second's histogram and maximum as a Python list and float: a
        # sample a tick then costs a list increment, where the same on a NumPy row (two
        # scalar index operations) cost several microseconds of the loop's thread. Put
        # into its row of ``counts`` when the second ends.
        self._current = [0] * self.bins
        self._current_max = 0.0

    def add(self, latency: float, now: float) -> None:
        """One sample [s] at monotonic time ``now``."""
        second = int(now)
        if second != self.second:
            self._next_second(second)
        self._current[min(int(latency / self.bin_s), self.bins - 1)] += 1
        if latency > self._current_max:
            self._current_max = latency

    def _next_second(self, second: int) -> None:
        window = len(self.maxima)
        if self.second >= 0:
            row = self.second % window
            self.counts[row] = self._current
            self.maxima[row] = self._current_max
        # Clear the slots of the seconds that passed without samples, and this one's.
        for s in range(max(self.second + 1, second - window + 1), second + 1):
            self.counts[s % window] = 0
            self.maxima[s % window] = 0.0
        self._current = [0] * self.bins
        self._current_max = 0.0
        self.second = second

    def summary(self) -> dict[str, float]:
        """p50, p99 and maximum over the window [us] (percentiles to a bin's upper edge)."""
        current = self._current  # the tick thread may start a new second meanwhile
        hist = self.counts.sum(axis=0) + np.asarray(current, dtype=np.int64)
        n = int(hist.sum())
        if n == 0:
            return {}
        cumulative = np.cumsum(hist)
        top = max(float(self.maxima.max()), self._current_max)

        def percentile(q: float) -> float:
            index = int(np.searchsorted(cumulative, q * n))
            if index >= self.bins - 1:
                return top * 1e6  # in the open last bin: its largest is the bound
            return min((index + 1) * self.bin_s, top) * 1e6

        return {
            "latency_p50_us": percentile(0.5),
            "latency_p99_us": percentile(0.99),
            "latency_max_us": top * 1e6,
            "latency_samples": float(n),
        }


class ActuatorInput:
    """The latest valid actuator command, written as it arrives, read per tick.

    It arrives on Zenoh's thread from a supervisor in another process, or on this
    process's tick thread itself when the supervisor shares the process (local
    delivery: then the command is here before the tick's put returns).
    """

    def __init__(self, rt: Runtime, n_inputs: int) -> None:
        self._rt = rt
        self._n = n_inputs
        self._lock = threading.Lock()
        #: The latest command's outputs as the message carries them (a tuple: made an
        #: array once, by :meth:`snapshot`, not once here and copied there).
        self.command: tuple[float, ...] = (0.0,) * n_inputs
        self.tick = -1
        self.received_at = -math.inf
        #: When the readings the latest command answers went out (the watchdog's
        #: second clock, :mod:`pendulab.safety.watchdog`).
        self.answers_sent_at = -math.inf
        self.arrived = threading.Event()
        self.publish_times: dict[int, float] = {}
        self.latency = LatencyStats()
        #: The supervisor's re-arm mark of the last command (None before the first).
        self.rearm_mark: int | None = None
        #: Called (on the command's thread) when an armed command carries a new re-arm
        #: mark: the supervisor was re-armed by an operator (the loop re-arms then).
        self.on_rearm: Callable[[], None] | None = None

    def on_actuator(self, header: Header, msg: Actuator) -> None:
        """A supervised command (from the supervisor only)."""
        if header.src != "supervisor":
            self._rt.counters.drop("source", f"actuator command from {header.src!r}")
            return
        if len(msg.u) != self._n:
            self._rt.counters.drop("shape", f"{len(msg.u)} commands for {self._n} inputs")
            return
        now = time.monotonic()
        mark, forward = self.rearm_mark, False
        if msg.rearm_mark != mark:
            self.rearm_mark = msg.rearm_mark
            # Not the first command seen (a new process's watchdog is not latched), nor
            # the unmarked commands of a supervisor that started again: an operator's
            # re-arm at the supervisor, forwarded on the stream this service watches.
            forward = msg.armed and msg.rearm_mark != 0 and mark is not None
        with self._lock:
            self.command = msg.u if msg.armed else (0.0,) * self._n
            sent = self.publish_times.pop(msg.tick, None)
            if sent is not None:
                self.answers_sent_at = sent
            elif msg.tick != self.tick:  # readings this run did not publish (or long gone)
                self.answers_sent_at = now
            self.tick = msg.tick
            self.received_at = now
        if sent is not None:
            self.latency.add(now - sent, now)
        if forward and self.on_rearm is not None:
            self.on_rearm()  # before ``arrived``: the loop takes it before this command
        if not self.arrived.is_set():
            self.arrived.set()

    def unanswered_since(self, answered: int, fallback: float) -> float:
        """When the first readings after tick ``answered`` went out (the watchdog's
        first clock); ``fallback`` when this run has no record of them."""
        times = self.publish_times
        sent = times.get(answered + 1)  # the usual case: the next tick's
        if sent is not None:
            return sent
        with self._lock:  # the commands' thread pops from it
            return min((t for k, t in times.items() if k > answered), default=fallback)

    def snapshot(self) -> tuple[tuple[float, ...], int, float, float]:
        """The command (the message's tuple), its tick, when it arrived and when the
        readings it answers went out."""
        with self._lock:
            return self.command, self.tick, self.received_at, self.answers_sent_at


class Loop:
    """The tick loop, run on its own thread."""

    def __init__(self, rt: Runtime, backend: Backend, actuator: ActuatorInput) -> None:
        self.rt = rt
        self.backend = backend
        self.actuator = actuator
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.stop = threading.Event()
        self.watchdog_s = rt.cfg.timeout_scale * rt.cfg.acquisition.watchdog_ms / 1e3
        self.watchdog = CommandWatchdog(self.watchdog_s)
        self.overruns = 0
        self.pub = rt.publisher(rt.keys.sensors)
        self.error: BaseException | None = None
        #: CPU of the backend's step (the emulated plant; a DAQ's driver on hardware).
        self.plant = CpuMeter()
        #: The whole loop in this process: the tick's messages go to the observers
        #: together at its end (:meth:`pendulab.wire.bus.LocalBus.defer_puts`), and
        #: their CPU is reported apart.
        self.hold_observers = rt.loop_is_local
        self.observers = CpuMeter()
        #: When the backend returned the readings just published (a device-paced loop
        #: waits for their command until a period after it).
        self.stepped_at = -math.inf
        #: When the outputs now on the motors were applied (the step began; never, for
        #: 0 V: holding it is no hazard), and whether the watchdog judges that too: only
        #: while this host's clock paces the loop (:mod:`pendulab.safety.watchdog`,
        #: "outputs held"). The first tick's chain may take tens of milliseconds while
        #: the outputs are still 0 V; that is no stall.
        self.applied_at = math.inf
        self.host_paced = False
        #: Whether the command :meth:`_command` just gave is not 0 V.
        self.holding = False
        self._zero_command = (0.0,) * backend.n_inputs
        #: The health message's line while nothing is wrong: the board, on hardware.
        caps = getattr(backend, "caps", None)
        self.detail = describe(caps) if caps is not None else ""
        rt.detail = self.detail[:200]
        #: The board's watchdog trips counted when it was last armed (which of its
        #: reasons turned its outputs off, :func:`device_fault`).
        self.device_trips = _device_trips(backend)
        #: Before the first command: when a board's re-arm may be tried again [s].
        self.next_unused_rearm = -math.inf
        #: Whether the board was connected at the last tick (to say when it is back).
        self.connected = bool(getattr(backend, "connected", True))

    def _handle_events(self) -> None:
        while True:
            try:
                kind, body = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "rearm":
                # The supervisor's forwarded re-arm finds this one done already when
                # the operator's own message came first.
                latched = self.tripped or getattr(self.backend, "needs_rearm", False)
                if body != "supervisor" or latched:
                    self._rearm(body or "operator")
            elif kind == "disturb":
                self.backend.disturb(body.kind, body.scale)

    def _rearm(self, by: str = "operator") -> None:
        """The operator's re-arm (``by`` the operator's message to this service, or
        the supervisor's command after its own): the board first (on this thread, the
        backend's only one), then this watchdog; a board that refuses keeps both
        latched."""
        rearm = getattr(self.backend, "rearm", None)
        if rearm is not None and not rearm():
            why = getattr(self.backend, "fault", "") or "the device refused the re-arm"
            self.rt.log.warning("re-arm refused: %s; the outputs stay 0", why)
            self._trip(why)
            return
        self.device_trips = _device_trips(self.backend)
        self.watchdog.rearm()
        self.rt.detail = self.detail[:200]
        self.rt.log.info("watchdog re-armed (by the %s)", by)

    def _rearm_unused(self, sensors: Sensors) -> Sensors:
        """A board that turned its outputs off before the supervisor's first command.

        This watchdog is not armed yet and nothing but 0 has been sent in this run: the
        trip (the set-up of the other components holding this thread past the board's
        watchdog time, a board plugged in late) latches nothing the operator needs to
        see, and the board is re-armed here (a failed attempt is tried again every half
        second). From the first command on, a trip latches until the operator's re-arm.
        """
        now = time.monotonic()
        rearm = getattr(self.backend, "rearm", None)
        if rearm is None or now < self.next_unused_rearm:
            return sensors
        why = device_fault(self.backend, self.device_trips)
        if not rearm():
            self.next_unused_rearm = now + 0.5
            return sensors
        self.device_trips = _device_trips(self.backend)
        self.rt.log.info("%s before the first command: the board re-armed", why)
        return dataclasses.replace(sensors, watchdog_tripped=False)

    def _connection_changed(self, connected: bool) -> None:
        """A board lost (the fault says so) or found again at its port."""
        self.connected = connected
        # At once, not with the five-a-second summary of the board's counters: the
        # health's detail changes here, and the two must not disagree in one message.
        self.rt.info["device_connected"] = float(connected)
        if not connected:
            return
        caps = getattr(self.backend, "caps", None)
        self.detail = describe(caps) if caps is not None else self.detail
        port = getattr(self.backend, "port", "")
        self.rt.log.info(
            "device %s is back (boot id %s): %s; its outputs stay 0 until an operator re-arm",
            port, getattr(caps, "boot_id", "?"), self.detail,
        )  # fmt: skip
        if self.tripped:
            # The health's detail holds 200 characters: a long port path (a board's
            # /dev/serial/by-id/... name) shortens the reason, never the instruction.
            back = "; device back: re-arm"
            self.rt.detail = f"watchdog tripped: {self.watchdog.reason}"[: 200 - len(back)] + back

    def _trip(self, reason: str, tick: int | None = None) -> None:
        """Latch 0 V for ``reason`` (the watchdog's own or the backend's)."""
        w = self.watchdog
        w.tripped, w.reason = True, reason
        self.rt.detail = f"watchdog tripped: {reason}"[:200]
        if tick is not None:
            self.rt.log.warning(
                "watchdog tripped: %s; 0 V from tick %d until re-armed", reason, tick
            )

    def _publish(self, sensors: Sensors) -> None:
        self.actuator.publish_times[sensors.tick] = time.monotonic()
        if len(self.actuator.publish_times) > 1000:  # commands that never came
            for old in sorted(self.actuator.publish_times)[:500]:
                self.actuator.publish_times.pop(old, None)
        self.pub.put(sensors, sim_t=self.backend.sim_time)
        self.rt.ticks.mark()

    def _command(self, now: float, expected_tick: int) -> np.ndarray:
        command, tick, received, answers_sent = self.actuator.snapshot()
        if tick < 0:
            self.holding = False
            return np.zeros(self.backend.n_inputs)  # no supervisor yet: 0 V, watchdog unarmed
        applied_at = self.applied_at if self.host_paced else None
        if tick >= expected_tick:
            waiting_since = now  # the newest readings are answered: nobody is silent
        else:
            waiting_since = self.actuator.unanswered_since(tick, received)
        # At rest: this command is 0 V and so are the outputs (the last one applied was
        # 0 V), so a stale one changes nothing (the watchdog's second clock).
        at_rest = not self.holding and command == self._zero_command
        if self.watchdog.check(
            now, waiting_since=waiting_since, received_at=received,
            answers_sent_at=answers_sent, applied_at=applied_at, at_rest=at_rest,
        ):  # fmt: skip
            # The ticks go in the log: when the network is gone, nobody else can see them.
            self.rt.log.warning(
                "watchdog tripped: %s (the last for tick %d); 0 V from tick %d until re-armed",
                self.watchdog.reason,
                tick,
                expected_tick + 1,
            )
            self.rt.detail = f"watchdog tripped: {self.watchdog.reason}"[:200]
        if tick != expected_tick:
            self.actuator.latency.late += 1
        if self.watchdog.tripped:
            self.holding = False
            return np.zeros(self.backend.n_inputs)
        # A tuple compared in C: holding 0 V is no hazard (see ``applied_at``).
        self.holding = command != self._zero_command
        return np.array(command, dtype=float)

    @property
    def tripped(self) -> bool:
        return self.watchdog.tripped

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # surfaced by the async side, which then exits
            self.error = exc
            self.rt.log.exception("acquisition loop failed")

    def _await_command(self, tick: int, deadline: float) -> None:
        """Wait for the command answering ``tick`` until ``deadline`` (monotonic [s])."""
        while self.actuator.snapshot()[1] < tick and not self.stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self.actuator.arrived.wait(min(remaining, 0.01))
            self.actuator.arrived.clear()

    def _run(self) -> None:
        period = self.backend.control_period
        lockstep = self.rt.cfg.timing.mode == "lockstep"
        target_rate = self.rt.cfg.timing.target_realtime_rate if lockstep else 0.0
        # The wall time a tick takes at least: the period, or in lockstep at a target
        # real-time rate the period over that rate (a tripped lockstep rig, which awaits
        # no command, ticks on it too).
        wall_period = period / target_rate if target_rate > 0 else period
        sensors = self.backend.step(np.zeros(self.backend.n_inputs))
        self.stepped_at = time.monotonic()
        self._publish(sensors)
        next_deadline = time.monotonic() + wall_period
        while not self.stop.is_set():
            self._handle_events()
            waiting_for_first = self.actuator.snapshot()[1] < 0
            awaits = not self.tripped and not waiting_for_first
            # Read each tick: a board's pacing is known once it is connected.
            device_paced = bool(getattr(self.backend, "paces_itself", False))
            self.host_paced = not (device_paced or lockstep)
            if device_paced:
                # The board's clock is the tick: its next frame is due a period after the
                # one just published. The command answering that one is awaited until
                # then (in lockstep as long as the watchdog lets it), and the step sends
                # it and waits for the frame; nothing sleeps to a deadline of this host.
                if awaits:
                    limit = self.watchdog_s if lockstep else period
                    self._await_command(sensors.tick, self.stepped_at + limit)
            elif lockstep and awaits:
                # Advance when the command for the tick just published arrives.
                self._await_command(sensors.tick, time.monotonic() + self.watchdog_s)
                if target_rate > 0:
                    # Not before the target rate's time for this tick (ticks late on it
                    # are no overruns: nothing real waits for a lockstep rig).
                    next_deadline, _ = _paced(next_deadline, wall_period)
                else:
                    next_deadline = time.monotonic() + period
            else:
                next_deadline, missed = _paced(next_deadline, wall_period)
                self.overruns += missed
            last = sensors.tick
            tick = self._tick_then_flush if self.hold_observers else self._tick
            sensors = self.rt.cpu.call(tick, sensors.tick)  # type: ignore[assignment]
            if device_paced and sensors.tick > last + 1:
                # The board's ticks this loop did not publish (frames it took too late,
                # superseded by a newer one, or lost on the link): its overruns.
                self.overruns += sensors.tick - last - 1

    def _tick_then_flush(self, last_tick: int) -> Sensors:
        """:meth:`_tick` with the observers' copies of its messages held to its end and
        put together (measured apart, as the plant is: inside the same sampled tick)."""
        local = self.rt.local
        assert local is not None
        local.defer_puts()
        try:
            return self._tick(last_tick)
        finally:
            self.observers.call(local.flush_puts)

    def _tick(self, last_tick: int) -> Sensors:
        """Apply the command for ``last_tick``, step one period, publish its readings.

        Measured as the acquisition's CPU per tick; what the put runs in the other
        components of this process (local delivery) is charged to them.
        """
        cmd = self._command(time.monotonic(), last_tick)
        # The emulated plant stands in for the hardware: its cost is reported apart.
        self.applied_at = time.monotonic() if self.holding else math.inf
        sensors: Sensors = self.plant.call(self.backend.step, cmd)  # type: ignore[assignment]
        self.stepped_at = time.monotonic()
        connected = bool(getattr(self.backend, "connected", True))
        if connected != self.connected:
            self._connection_changed(connected)
        if sensors.watchdog_tripped and not self.tripped:
            if self.actuator.snapshot()[1] < 0:
                sensors = self._rearm_unused(sensors)
            else:
                # A board turned its outputs off (its watchdog, its e-stop, the link
                # lost): latched here too, with its words, until an operator re-arm
                # re-arms both.
                self._trip(device_fault(self.backend, self.device_trips), sensors.tick)
        if self.tripped:
            sensors = dataclasses.replace(
                sensors, watchdog_tripped=True, trip_reason=self.watchdog.reason[:200]
            )
        self._publish(sensors)
        info = self.rt.info
        info["watchdog_tripped"] = float(self.tripped)
        info["overruns"] = float(self.overruns)
        info["late_commands"] = float(self.actuator.latency.late)
        info["stale_at_rest_ticks"] = float(self.watchdog.stale_at_rest_ticks)
        info["sim_time"] = float(self.backend.sim_time or 0.0)
        info["tick"] = float(sensors.tick)
        return sensors


def _device_trips(backend: Backend) -> int:
    """The board's watchdog trips as its last STATUS frame counted them (0 without one)."""
    counters = getattr(backend, "counters", None)
    return int(counters.get("device_watchdog_trips", 0)) if counters is not None else 0


def device_fault(backend: Backend, trips_at_arming: int = 0) -> str:
    """Why a backend's readings say its outputs are off, in words naming the board."""
    fault = str(getattr(backend, "fault", ""))
    if fault:
        return fault  # the link lost, the board silent, a refusal: the backend's words
    port = getattr(backend, "port", "")
    if not port:
        return "the backend reports its outputs off"
    if getattr(backend, "device_state", None) == WatchdogState.TRIPPED:
        caps = getattr(backend, "caps", None)
        if _device_trips(backend) > trips_at_arming or caps is None or not caps.estop:
            ms = getattr(backend, "watchdog_ms", 0)
            return f"device {port}: its watchdog tripped (no valid command for {ms} ms)"
        return f"device {port}: its e-stop was pressed (outputs 0 until released and re-armed)"
    if getattr(backend, "needs_rearm", False):
        return f"device {port} needs a re-arm"
    return f"device {port} reports its outputs off"


def device_info(backend: Backend) -> dict[str, float]:
    """A board's link health for the acquisition's health message, names prefixed
    ``device_``: the backend's counters (the board's own counts from its STATUS frames,
    ``device_*`` there, as ``device_board_*``) and its state."""
    counters = getattr(backend, "counters", None)
    if counters is None:
        return {}
    info = {}
    for name, value in dict(counters).items():
        if name.startswith("device_"):
            name = "board_" + name.removeprefix("device_")
        info["device_" + name] = float(value)
    state = getattr(backend, "device_state", None)
    info["device_connected"] = float(bool(getattr(backend, "connected", False)))
    info["device_needs_rearm"] = float(bool(getattr(backend, "needs_rearm", False)))
    info["device_fault"] = float(bool(getattr(backend, "fault", "")))
    info["device_watchdog_state"] = float(state) if state is not None else -1.0
    info["device_watchdog_ms"] = float(getattr(backend, "watchdog_ms", 0))
    return info


def _only_device_errors(exc: BaseException) -> bool:
    if isinstance(exc, DeviceError):
        return True
    if isinstance(exc, BaseExceptionGroup):
        return all(_only_device_errors(e) for e in exc.exceptions)
    return False


def _quiet_device_errors(kind: type[BaseException], exc: BaseException, tb: Any) -> None:
    """The process's exit on a device it cannot use: the log has said it in one line
    naming the port and both sides, a traceback would add nothing."""
    if not _only_device_errors(exc):
        sys.__excepthook__(kind, exc, tb)


def _paced(deadline: float, period: float) -> tuple[float, int]:
    """Sleep until ``deadline``; the next deadline and the periods missed on the way.

    A loop more than a period late takes its schedule up again from now instead of
    hurrying through the periods it missed.
    """
    _sleep_until(deadline)
    now = time.monotonic()
    missed = 0
    if now - deadline > period:
        missed = int((now - deadline) / period)
        deadline = now
    return deadline + period, missed


def _sleep_until(deadline: float) -> None:
    """Sleep until ``deadline`` on the monotonic clock (nanosleep: ~0.1 ms late at most
    here). No busy-waiting: under a real-time scheduling policy a spinning thread would
    keep the other services off the core."""
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


def kernel_workers_for(rt: Runtime) -> WorkerPriority | None:
    """The kernel's unbound workers raised for a serial port read in real time (None
    where that does not apply, or the kernel refused: said once in the log)."""
    acq = rt.cfg.acquisition
    priority = acq.kernel_workers_priority
    if acq.backend != "serial" or rt.cfg.timing.mode != "realtime" or priority == 0:
        return None
    workers = WorkerPriority(priority)
    count = workers.refresh()
    if workers.refused:
        workers.restore()  # any it raised before the kernel refused
        rt.log.info(
            "the kernel's unbound workers, which hand the port's bytes to this process, stay "
            "as they are (%s): under load the board's frames may come late",
            workers.refused,
        )
        return None
    rt.log.info(
        "the kernel's unbound workers (%d now), which hand the port's bytes to this "
        "process, run at SCHED_FIFO %d while it runs (acquisition.kernel_workers_priority)",
        count,
        priority,
    )
    return workers


async def run(rt: Runtime) -> None:
    """The acquisition service."""
    try:
        if rt.cfg.acquisition.backend == "serial":
            await wait_for_port(rt)
        backend = make_backend(rt)
    except DeviceError as exc:
        # One line naming the port and both sides; the process exits with status 1 and
        # the launcher starts it again after its back-off.
        rt.log.error("%s; the acquisition exits", exc)
        sys.excepthook = _quiet_device_errors
        raise
    actuator = ActuatorInput(rt, backend.n_inputs)
    rt.on_message(
        rt.keys.actuator, Actuator, actuator.on_actuator, Freshness(rt.cfg.max_message_age)
    )
    p = params_mod.load(rt.cfg.params_name, rig=rt.cfg.rig)
    params_pub = rt.publisher(rt.keys.params)
    params_pub.put(Params(rig=rt.cfg.rig, name=rt.cfg.params_name, values=dataclasses.asdict(p)))
    operator = rt.inbox(rt.keys.operator("rearm"), rt.keys.operator("disturbance"), capacity=16)
    loop = Loop(rt, backend, actuator)
    workers = kernel_workers_for(rt)
    # Before the command's own tick is applied: the loop takes its events first.
    actuator.on_rearm = lambda: loop.events.put(("rearm", "supervisor"))
    thread = threading.Thread(target=loop.run, name="acquisition-loop", daemon=True)
    # Tells the dashboard whether the disturbance buttons act (they do only in emulation).
    rt.info["emulated"] = float(rt.cfg.acquisition.backend == "emulated")
    rt.ready()
    rt.log.info(
        "%s backend, %s at %.0f Hz, watchdog %.0f ms",
        rt.cfg.rig,
        rt.cfg.timing.mode,
        rt.cfg.timing.rate_hz,
        rt.cfg.acquisition.watchdog_ms,
    )
    next_summary = next_workers = 0.0
    try:
        # The loop ticks once every component of the process is set up: the others'
        # set-up (the laws' design, a few seconds) would take the interpreter from the
        # ticks, and the process's one full collection comes last (Runtime.ready).
        while not rt.process_ready.is_set():
            await anyio.sleep(0.01)
        thread.start()
        if rt.local is not None:
            rt.log.info("ticking: every component of the process is set up")
        while thread.is_alive():
            with anyio.move_on_after(0.2):
                key, payload, _ = await operator.get()
                if key.endswith("/rearm"):
                    if rt.decode(payload, OperatorRearm) is not None:
                        loop.events.put(("rearm", None))
                else:
                    got = rt.decode(payload, OperatorDisturbance)
                    if got is not None:
                        loop.events.put(("disturb", got[1]))
            # Five times a second, not after every operator message: a flood of them must
            # not take the loop's time, nor overflow the operator inbox and push out a
            # genuine re-arm.
            if (now := time.monotonic()) >= next_summary:
                rt.info.update(actuator.latency.summary())
                if math.isfinite(loop.plant.mean_ns):
                    rt.info["plant_us_per_tick"] = loop.plant.mean_ns / 1e3
                if math.isfinite(loop.observers.mean_ns):
                    rt.info["observers_us_per_tick"] = loop.observers.mean_ns / 1e3
                rt.info.update(device_info(backend))
                next_summary = now + 0.2
            if workers is not None and now >= next_workers:
                # The kernel starts workers as its pool needs them: those too.
                workers.refresh()
                rt.info["kernel_workers_raised"] = float(len(workers.raised))
                next_workers = now + KERNEL_WORKERS_REFRESH_S
        if loop.error is not None:
            raise RuntimeError("acquisition loop failed") from loop.error
    finally:
        loop.stop.set()
        if thread.ident is not None:  # started
            thread.join(timeout=2.0)
        if workers is not None:
            workers.restore()
        close = getattr(backend, "close", None)
        if close is not None and not thread.is_alive():
            close()  # the port: the board's watchdog then zeroes its outputs
        # A board keeps its own counts while powered: no rig-state file for hardware.
        snapshot = getattr(backend, "snapshot", None)
        if rt.stop_signal and snapshot is not None and not thread.is_alive():
            # A clean stop: the emulated rig stays where it stands, as a rig whose I/O
            # board stays powered keeps its counts, so a clean restart keeps the zeroing.
            path = rig_state_file(rt)
            try:
                atomic_write_text(path, json.dumps(snapshot(), indent=1))
            except OSError as exc:
                rt.log.error("cannot keep the emulated rig in %s: %s", path, exc)
            else:
                rt.log.info("the emulated rig is kept in %s for the next start", path)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("acquisition", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
