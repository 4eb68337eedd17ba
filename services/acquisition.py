"""Acquisition: the hardware boundary. Emulates the rig (or, one day, drives a DAQ).

Each control period it applies the supervisor's latest actuator command, advances the
backend one period and publishes that period's raw readings on ``sensors``. It takes
actuator commands from the supervisor's key only. Like the HIL watchdog of commercial
rigs it stops on its own: no valid actuator command for ``watchdog_ms`` -> 0 V,
latched until an operator re-arm.

Timing: in ``realtime`` a dedicated thread paces the loop on the monotonic clock
(``asyncio`` timers resolve to about a millisecond, too coarse for a 1 kHz loop); in
``lockstep`` the period advances when the actuator command for the period just
published arrives, so a run is deterministic and as fast as the other services allow.
If the command does not come within the watchdog time, the watchdog trips and the
rig carries on in real time at 0 V (an unattended rig keeps moving under gravity).

Run: ``python -m pendulab.services.acquisition --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import dataclasses
import math
import queue
import secrets
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import anyio
import numpy as np
from pendulab import params as params_mod
from pendulab.emulator import (
    FurutaEmulator,
    HBridgeEmulator,
    HBridgeGeometry,
    HBridgeRig,
)
from pendulab.messages import (
    Actuator,
    Freshness,
    OperatorDisturbance,
    OperatorRearm,
    Params,
    Sensors,
)
from pendulab.services._runtime import Runtime, service_main

#: Linear impulse of the seed 001 tap [N s] (furuta_control.tap_impulse).
TAP_IMPULSE = 4.3e-3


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

    def disturb(self, kind: str, scale: float) -> None:
        if kind != "tap":
            return  # the Furuta pendulum swings itself up: no hand needed
        from pendulab.furuta_control import tap_impulse

        self.emulator.apply_impulse(
            scale * tap_impulse(self.emulator.params, beta=float(self.emulator.state[1]))
        )


def make_backend(rt: Runtime) -> Backend:
    """The configured backend, with the emulated rig at its power-up state."""
    cfg = rt.cfg
    acq = cfg.acquisition
    if acq.backend == "daq":
        return DaqBackend(cfg)  # type: ignore[return-value]
    p, augment_tables = params_mod.load_with_augment(cfg.params_name, rig=cfg.rig)
    epoch = secrets.randbits(31)  # identifies this run of the counters
    angle = math.radians(acq.start_angle_deg)
    emulator_class: Any = HBridgeEmulator if cfg.rig == "hbridge" else FurutaEmulator
    if augment_tables:
        # A parameter file written by `pendulab diagnose` (or by hand) with effects of the
        # library switched on: the emulated rig runs them (shared/augment.py).
        from pendulab import augment

        model = augment.load_model(cfg.params_name, rig=cfg.rig)
        p = model.params

        def emulator_class(_params: Any, **kwargs: Any) -> Any:
            return augment.emulator_for(model, **kwargs)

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
        backend = HBridgeBackend(HBridgeRig(emu, geometry), epoch)
        if acq.hold_pendulum:
            backend.held_angle, backend.held_at = angle, (acq.start_x, acq.start_y)
        return backend
    emu_f = emulator_class(
        p, state=np.array([0.0, angle, 0.0, 0.0]), control_period=cfg.control_period
    )
    return FurutaBackend(emu_f, epoch)


@dataclass
class LatencyStats:
    """Sensor publish -> actuator receipt for the same tick, over the last 60 s."""

    samples: deque[float] = field(default_factory=lambda: deque(maxlen=60_000))
    late: int = 0

    def summary(self) -> dict[str, float]:
        if not self.samples:
            return {}
        a = np.fromiter(self.samples, dtype=float)
        return {
            "latency_p50_us": float(np.percentile(a, 50) * 1e6),
            "latency_p99_us": float(np.percentile(a, 99) * 1e6),
            "latency_max_us": float(a.max() * 1e6),
            "latency_samples": float(a.size),
        }


class ActuatorInput:
    """The latest valid actuator command, written from Zenoh's thread, read per tick."""

    def __init__(self, rt: Runtime, n_inputs: int) -> None:
        self._rt = rt
        self._n = n_inputs
        self._lock = threading.Lock()
        self._fresh = Freshness(rt.cfg.max_message_age)
        self.command = np.zeros(n_inputs)
        self.tick = -1
        self.received_at = -math.inf
        self.arrived = threading.Event()
        self.publish_times: dict[int, float] = {}
        self.latency = LatencyStats()

    def on_sample(self, _key: str, payload: bytes) -> None:
        got = self._rt.decode(payload, Actuator, self._fresh)
        if got is None:
            return
        header, msg = got
        if header.src != "supervisor":
            self._rt.counters.drop("source", f"actuator command from {header.src!r}")
            return
        if len(msg.u) != self._n:
            self._rt.counters.drop("shape", f"{len(msg.u)} commands for {self._n} inputs")
            return
        now = time.monotonic()
        with self._lock:
            self.command = np.array(msg.u, dtype=float) if msg.armed else np.zeros(self._n)
            self.tick = msg.tick
            self.received_at = now
            sent = self.publish_times.pop(msg.tick, None)
        if sent is not None:
            self.latency.samples.append(now - sent)
        self.arrived.set()

    def snapshot(self) -> tuple[np.ndarray, int, float]:
        with self._lock:
            return self.command.copy(), self.tick, self.received_at


class Loop:
    """The tick loop, run on its own thread."""

    def __init__(self, rt: Runtime, backend: Backend, actuator: ActuatorInput) -> None:
        self.rt = rt
        self.backend = backend
        self.actuator = actuator
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.stop = threading.Event()
        self.watchdog_s = rt.cfg.timeout_scale * rt.cfg.acquisition.watchdog_ms / 1e3
        self.tripped = False
        self.trip_reason = ""
        self.overruns = 0
        self.pub = rt.publisher(rt.keys.sensors)
        self.error: BaseException | None = None

    def _handle_events(self) -> None:
        while True:
            try:
                kind, body = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "rearm":
                self.tripped = False
                self.trip_reason = ""
                self.rt.log.info("watchdog re-armed")
            elif kind == "disturb":
                self.backend.disturb(body.kind, body.scale)

    def _publish(self, sensors: Sensors) -> None:
        self.actuator.publish_times[sensors.tick] = time.monotonic()
        if len(self.actuator.publish_times) > 1000:  # commands that never came
            for old in sorted(self.actuator.publish_times)[:500]:
                self.actuator.publish_times.pop(old, None)
        self.pub.put(sensors, sim_t=self.backend.sim_time)
        self.rt.ticks.mark()

    def _command(self, now: float, expected_tick: int) -> np.ndarray:
        cmd, tick, received = self.actuator.snapshot()
        if tick < 0:
            return np.zeros(self.backend.n_inputs)  # no supervisor yet: 0 V, watchdog unarmed
        if not self.tripped and now - received > self.watchdog_s:
            self.tripped = True
            self.trip_reason = f"no actuator command for {1e3 * (now - received):.0f} ms"
            # The ticks go in the log: when the network is gone, nobody else can see them.
            self.rt.log.warning(
                "watchdog tripped: %s (the last for tick %d); 0 V from tick %d until re-armed",
                self.trip_reason,
                tick,
                expected_tick + 1,
            )
        if tick != expected_tick:
            self.actuator.latency.late += 1
        return np.zeros(self.backend.n_inputs) if self.tripped else cmd

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # surfaced by the async side, which then exits
            self.error = exc
            self.rt.log.exception("acquisition loop failed")

    def _run(self) -> None:
        period = self.backend.control_period
        lockstep = self.rt.cfg.timing.mode == "lockstep"
        sensors = self.backend.step(np.zeros(self.backend.n_inputs))
        self._publish(sensors)
        next_deadline = time.monotonic() + period
        while not self.stop.is_set():
            self._handle_events()
            waiting_for_first = self.actuator.snapshot()[1] < 0
            if lockstep and not self.tripped and not waiting_for_first:
                # Advance when the command for the tick just published arrives.
                deadline = time.monotonic() + self.watchdog_s
                while self.actuator.snapshot()[1] < sensors.tick and not self.stop.is_set():
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    self.actuator.arrived.wait(min(remaining, 0.01))
                    self.actuator.arrived.clear()
                next_deadline = time.monotonic() + period
            else:
                _sleep_until(next_deadline)
                now = time.monotonic()
                if now - next_deadline > period:
                    self.overruns += int((now - next_deadline) / period)
                    next_deadline = now
                next_deadline += period
            cmd = self._command(time.monotonic(), sensors.tick)
            sensors = self.backend.step(cmd)
            if self.tripped:
                sensors = dataclasses.replace(sensors, watchdog_tripped=True)
            self._publish(sensors)
            self.rt.info.update(
                {
                    "watchdog_tripped": float(self.tripped),
                    "overruns": float(self.overruns),
                    "late_commands": float(self.actuator.latency.late),
                    "sim_time": float(self.backend.sim_time or 0.0),
                    "tick": float(sensors.tick),
                }
            )


def _sleep_until(deadline: float) -> None:
    """Sleep until ``deadline`` on the monotonic clock (nanosleep: ~0.1 ms late at most
    here). No busy-waiting: under a real-time scheduling policy a spinning thread would
    keep the other services off the core."""
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


async def run(rt: Runtime) -> None:
    """The acquisition service."""
    backend = make_backend(rt)
    actuator = ActuatorInput(rt, backend.n_inputs)
    rt.latest(rt.keys.actuator, actuator.on_sample)
    p = params_mod.load(rt.cfg.params_name, rig=rt.cfg.rig)
    params_pub = rt.publisher(rt.keys.params)
    params_pub.put(Params(rig=rt.cfg.rig, name=rt.cfg.params_name, values=dataclasses.asdict(p)))
    operator = rt.inbox(rt.keys.operator("rearm"), rt.keys.operator("disturbance"), capacity=16)
    loop = Loop(rt, backend, actuator)
    thread = threading.Thread(target=loop.run, name="acquisition-loop", daemon=True)
    thread.start()
    # Tells the dashboard whether the disturbance buttons act (they do only in emulation).
    rt.info["emulated"] = float(rt.cfg.acquisition.backend != "daq")
    rt.ready()
    rt.log.info(
        "%s backend, %s at %.0f Hz, watchdog %.0f ms",
        rt.cfg.rig,
        rt.cfg.timing.mode,
        rt.cfg.timing.rate_hz,
        rt.cfg.acquisition.watchdog_ms,
    )
    next_summary = 0.0
    try:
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
            # The latency summary sorts up to a minute of samples (a few ms): five times a
            # second, not after every operator message, or a flood of them would overflow
            # the operator inbox and push out a genuine re-arm.
            if (now := time.monotonic()) >= next_summary:
                rt.info.update(actuator.latency.summary())
                next_summary = now + 0.2
        if loop.error is not None:
            raise RuntimeError("acquisition loop failed") from loop.error
    finally:
        loop.stop.set()
        thread.join(timeout=2.0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("acquisition", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
