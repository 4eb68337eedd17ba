"""The acquisition backend for a real rig: an I/O board on a serial port (pyserial).

:class:`SerialBackend` has what ``services/acquisition.py``'s ``Backend`` protocol asks
(``rig``, ``n_inputs``, ``control_period``, ``step(command) -> Sensors``, ``disturb``,
``sim_time``) and fills :class:`~pendulab.wire.messages.Sensors` exactly as the emulated
backends do: the same fields in the same units (counter readings per encoder and
sub-sample, sample times in seconds with the last at the end of the tick, the
potentiometer in radians wrapped to (-pi, pi], the switch banks as 0.0/1.0, the outputs
in volts or PWM counts), so the estimator downstream is unchanged. What only a real
link has goes to :attr:`SerialBackend.counters` for the health message: bad bytes,
sequence gaps, late frames, the device's own error counts.

Connect: open the port, HELLO, read CAPABILITIES, refuse another protocol version or a
device that does not fit the rig (:class:`DeviceMismatchError`, naming both sides), then
REARM with the host's watchdog time. A device that vanishes (port gone, reads or writes
failing) is a latched fault in words ("device /dev/ttyACM0 disconnected"): the readings
are held, the outputs treated as 0, and the path is polled; when a device answers there
again the backend reconnects by itself and reports that a re-arm is needed
(:attr:`SerialBackend.needs_rearm`); :meth:`SerialBackend.rearm` sends REARM and clears
the fault. Nothing here raises on bad bytes. No Zenoh: the acquisition service wires it.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import secrets
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import serial
from pendulab.devices.protocol import (
    NO_TICK,
    NO_WRAP_IN_TICK,
    PROTOCOL_VERSION,
    Capabilities,
    Command,
    DeviceIdentity,
    Frame,
    FrameDecoder,
    Hello,
    Rearm,
    Refusal,
    SensorFrame,
    Status,
    StatusCode,
    WatchdogState,
    encode_frame,
)
from pendulab.sensing.emulator import ENCODER_SAMPLE_RATE
from pendulab.sensing.estimation import FurutaStateEstimator, HBridgeStateEstimator
from pendulab.wire.messages import Sensors

_U32 = 0xFFFF_FFFF
#: Bytes asked for per read: some hundred frames of the largest layout.
_READ_SIZE = 65536
#: Default line rate. A USB CDC board ignores it; on a UART the budget of
#: ``docs/hardware.md`` says which rates carry which rig.
DEFAULT_BAUD = 921_600


class DeviceError(RuntimeError):
    """The device cannot be used; the message says which device and why."""


class DeviceUnavailableError(DeviceError):
    """No device answers at the port (cannot open it, or no CAPABILITIES in time)."""


class DeviceMismatchError(DeviceError):
    """The device speaks another protocol version or does not fit the rig."""


def _default(cls: type, name: str) -> Any:
    return next(f.default for f in fields(cls) if f.name == name)


@dataclass(frozen=True)
class RigNeeds:
    """What the host needs of a device for a rig.

    Parameters
    ----------
    rig : {"hbridge", "furuta"}
    tick_s : float
        The control period; the device's tick must be the same.
    encoders : tuple of int
        Counts per revolution of each encoder, as the estimator converts them.
    sub_samples : int
        Encoder samples per tick.
    adcs : tuple of str
        Unit of each ADC channel the estimator reads.
    outputs : tuple of str
        Unit of each output.
    command_limit : float
        Largest ``|u|`` the host commands (the supervisor's final clamp); each output's
        range must hold it.
    switches : int
        Switch inputs the supervisor reads.
    """

    rig: str
    tick_s: float
    encoders: tuple[int, ...]
    sub_samples: int
    adcs: tuple[str, ...]
    outputs: tuple[str, ...]
    command_limit: float
    switches: int


def rig_needs(rig: str, control_period: float, command_limit: float) -> RigNeeds:
    """The needs of ``rig`` as the estimators and the supervisor have them.

    H-bridge: three encoders at the estimator's resolution (2000 counts, seed 000 sec.
    3.1) sampled at 20 kHz (sec. 3.2), two outputs in volts, the two switch banks
    (sec. 2.3). Furuta: the arm encoder (5200 counts per arm revolution, seed 001 Table
    3.2), the potentiometer in radians, one PWM output, read once per tick.
    ``command_limit`` is the supervisor's: ``E`` (Table 4.6.1) or ``u_max`` (sec. 5.2).
    """
    if rig == "hbridge":
        return RigNeeds(
            rig="hbridge",
            tick_s=control_period,
            encoders=tuple(_default(HBridgeStateEstimator, "counts_per_rev")),
            sub_samples=round(control_period * ENCODER_SAMPLE_RATE),
            adcs=(),
            outputs=("V", "V"),
            command_limit=command_limit,
            switches=2,
        )
    if rig == "furuta":
        return RigNeeds(
            rig="furuta",
            tick_s=control_period,
            encoders=(_default(FurutaStateEstimator, "arm_counts_per_rev"),),
            sub_samples=1,
            adcs=("rad",),
            outputs=("pwm",),
            command_limit=command_limit,
            switches=0,
        )
    raise ValueError(f"rig must be 'hbridge' or 'furuta', got {rig!r}")


def check_capabilities(caps: Capabilities, needs: RigNeeds, watchdog_ms: int) -> list[str]:
    """What keeps a device from serving ``needs`` (empty if nothing): each item names
    the device's side and the host's."""
    out: list[str] = []
    if caps.rig != needs.rig:
        out.append(f"it is a {caps.rig!r} board, this host runs the {needs.rig!r} rig")
    if abs(caps.tick_s - needs.tick_s) > 1e-9:
        out.append(
            f"it ticks every {1e3 * caps.tick_s:g} ms, the host's control period is "
            f"{1e3 * needs.tick_s:g} ms"
        )
    have = tuple(e.counts_per_rev for e in caps.encoders)
    if have != needs.encoders:
        out.append(
            f"its encoders have {list(have)} counts/rev, the host needs {list(needs.encoders)}"
        )
    if caps.sub_samples != needs.sub_samples:
        out.append(
            f"it samples the encoders {caps.sub_samples} times a tick, the host needs "
            f"{needs.sub_samples}"
        )
    units = tuple(a.unit for a in caps.adcs)
    if units[: len(needs.adcs)] != needs.adcs:
        out.append(f"its ADC channels are in {list(units)}, the host needs {list(needs.adcs)}")
    units = tuple(o.unit for o in caps.outputs)
    if units != needs.outputs:
        out.append(f"its outputs are in {list(units)}, the host drives {list(needs.outputs)}")
    else:
        for i, o in enumerate(caps.outputs):
            lo, hi = o.limits
            reach = needs.command_limit * (1.0 - 1e-9)  # 24400 x 1 mV is 24.4 V
            if lo > -reach or hi < reach:
                out.append(
                    f"its output {i} spans {lo:g} to {hi:g} {o.unit}, the host commands "
                    f"up to +/-{needs.command_limit:g} {o.unit}"
                )
    if caps.n_switches < needs.switches:
        out.append(f"it has {caps.n_switches} switch inputs, the host reads {needs.switches}")
    if not caps.watchdog_min_ms <= watchdog_ms <= caps.watchdog_max_ms:
        out.append(
            f"its watchdog takes {caps.watchdog_min_ms}-{caps.watchdog_max_ms} ms, the host "
            f"asks for {watchdog_ms} ms"
        )
    return out


def _sensor_decoder(choice: str) -> tuple[str, Callable[[bytes], Frame] | None]:
    """The decoder asked for: its name, and the ``decode`` of a FrameDecoder."""
    if choice not in ("auto", "c", "python"):
        raise ValueError(f"decoder {choice!r} is not one of 'auto', 'c', 'python'")
    if choice == "python":
        return "python", None
    from pendulab.devices.c_core import CCoreUnavailableError, CSensorDecoder

    try:
        return "c", CSensorDecoder()
    except CCoreUnavailableError:
        if choice == "c":
            raise
        return "python", None


def _wrap32(v: int) -> int:
    return ((v + 0x8000_0000) & _U32) - 0x8000_0000


@dataclass
class _Reading:
    """A SENSOR frame unwrapped on receipt: device tick, time and counts in 64 bits."""

    frame: SensorFrame
    dseq: int
    t_end: float
    counts: tuple[tuple[int, ...], ...]
    received: float


#: The counters :attr:`SerialBackend.counters` reports besides the decoder's.
BACKEND_COUNTERS = (
    "sensor_frames",  # SENSOR frames received
    "status_frames",
    "seq_gaps",  # times the device's tick jumped (frames lost on the way)
    "frames_missing",  # ticks missing in those jumps
    "frames_skipped",  # received but superseded before a step took them
    "late_frames",  # arrived more than a tick after the best latency seen (real time)
    "frame_timeouts",  # no SENSOR frame in time: held readings returned
    "commands_sent",
    "outputs_clamped",  # commands outside the device's announced range
    "bad_outputs",  # non-finite commands, sent as 0
    "writes_dropped",  # frames the port's buffer had no room for
    "disconnects",
    "reconnects",
    "refused_connects",  # a device answered at the path but was refused
    "rearms",
    "disturb_ignored",
    "device_crc_errors",  # the device's own counts, from its STATUS frames
    "device_frame_errors",
    "device_bad_commands",
    "device_watchdog_trips",
)


class SerialBackend:
    """An I/O board on a serial port as an acquisition backend.

    Parameters
    ----------
    port : str
        The device path (``/dev/ttyACM0``, or an emulator's link).
    rig : {"hbridge", "furuta"}
    control_period : float
        [s]; the device's tick must match.
    command_limit : float
        The supervisor's final clamp (``E`` or ``u_max``).
    baudrate : int
    watchdog_ms : float
        The device watchdog time asked for in REARM [ms] (``acquisition.watchdog_ms``).
    needs : RigNeeds, optional
        What the device must have; :func:`rig_needs` by default.
    connect_timeout : float
        How long the first connect waits for CAPABILITIES and the arming [s].
    poll_interval : float
        How often a vanished device's path is tried again [s].
    arm : bool
        Send REARM at the first connect (a re-connect always waits for :meth:`rearm`).
    decoder : {"auto", "c", "python"}
        Who decodes the SENSOR frames: the compiled receive path
        (:class:`~pendulab.devices.c_core.CSensorDecoder`, the firmware's own parser),
        the Python one, or the compiled one when its library loads or can be built here
        (``make``, ``gcc``), else Python (``"auto"``). The frames are the same; the
        compiled one costs the host less of each tick. :attr:`decoder` says which.

    Raises
    ------
    DeviceUnavailableError
        Nothing answers at ``port``.
    DeviceMismatchError
        The device speaks another protocol version or does not fit the rig.
    """

    def __init__(
        self,
        port: str,
        rig: str,
        *,
        control_period: float,
        command_limit: float,
        baudrate: int = DEFAULT_BAUD,
        watchdog_ms: float = 20.0,
        needs: RigNeeds | None = None,
        connect_timeout: float = 2.0,
        poll_interval: float = 0.2,
        arm: bool = True,
        decoder: str = "auto",
    ) -> None:
        self.port = port
        self.rig = rig
        self.control_period = control_period
        self.needs = needs or rig_needs(rig, control_period, command_limit)
        self.n_inputs = len(self.needs.outputs)
        self.baudrate = baudrate
        self.watchdog_ms = round(watchdog_ms)
        self.connect_timeout = connect_timeout
        self.poll_interval = poll_interval
        #: Longest wait for the next SENSOR frame before the readings are held and the
        #: device counted silent: its own watchdog time plus a tick.
        self.frame_timeout = 1e-3 * self.watchdog_ms + control_period
        #: The latched fault in words ("" when none); cleared by :meth:`rearm`.
        self.fault = ""
        #: The device came back (or was never armed): outputs stay 0 until :meth:`rearm`.
        self.needs_rearm = not arm
        self.caps: Capabilities | None = None
        #: The device watchdog's state in the last frame received.
        self.device_state: WatchdogState | None = None
        self._ser: serial.Serial | None = None
        #: Which receive path decodes the frames: "c" or "python".
        self.decoder, decode = _sensor_decoder(decoder)
        self._decoder = FrameDecoder(decode=decode)
        self._counts = dict.fromkeys(BACKEND_COUNTERS, 0)
        self._seq = 0  # the host's frame counter (COMMAND and REARM)
        self._tick = -1  # the last Sensors.tick returned
        self._last_sensors: Sensors | None = None
        self._last_poll = -math.inf
        self._last_step = -math.inf
        self._connecting = False
        self._reset_link()
        self._connect(self.connect_timeout)
        if arm:
            why, answered = self._arm()
            if why and not answered:
                self.close()
                raise DeviceUnavailableError(why)
            if why:  # refused (the e-stop is pressed): a fault until an operator re-arm
                self.fault, self.needs_rearm = why, True

    # ------------------------------------------------------------------ health

    @property
    def counters(self) -> dict[str, int]:
        """Link health: the decoder's counts (bad bytes by kind, resyncs), the
        backend's (:data:`BACKEND_COUNTERS`), and ``compiled_decoder`` (1 when the
        compiled receive path decodes the frames)."""
        return {
            **self._decoder.counters, **self._counts,
            "compiled_decoder": int(self.decoder == "c"),
        }  # fmt: skip

    @property
    def paces_itself(self) -> bool:
        """The device's clock paces the ticks (:meth:`step` waits for its next frame), so
        the acquisition's loop calls :meth:`step` back to back. Not so for a lockstep
        emulator, which ticks once per command: its host paces it (in real time, or as
        the commands come)."""
        return self.caps is None or not self.caps.lockstep

    @property
    def connected(self) -> bool:
        """A device is open and answered HELLO."""
        return self._ser is not None

    @property
    def sim_time(self) -> None:
        """Hardware: no simulation time."""
        return None

    def disturb(self, kind: str, scale: float) -> None:
        """Operator disturbances are for emulated rigs; on hardware they are counted."""
        self._counts["disturb_ignored"] += 1

    # ------------------------------------------------------------------ link

    def _reset_link(self) -> None:
        #: Frames received and not yet returned, oldest first (a step takes the newest
        #: and counts the rest as skipped; :meth:`receive` takes them in order).
        self._queue: collections.deque[_Reading] = collections.deque(maxlen=256)
        self._last_rx: _Reading | None = None  # newest frame received
        self._delivered: _Reading | None = None  # last frame a step returned
        self._tick_base: int | None = None
        self._latency_floor = math.inf
        #: Made once a device's layout is known (:meth:`_sensors`): the sub-samples'
        #: times before a tick's last [s], and the switches' values by bank state.
        self._sample_offsets: tuple[float, ...] = ()
        self._offsets_hz = 0.0
        self._switch_values: dict[int, tuple[float, ...]] = {}
        self._acks: dict[int, Status] = {}
        self._hello_reply: Capabilities | DeviceIdentity | None = None
        self._decoder.reset()

    def _open(self) -> serial.Serial:
        try:
            # Non-blocking reads (timeout 0; waits are select()s on the descriptor: a
            # new pyserial timeout reconfigures the port each time it is set).
            ser = serial.Serial(self.port, self.baudrate, timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceUnavailableError(f"cannot open {self.port}: {exc}") from None
        ser.reset_input_buffer()
        os.set_blocking(ser.fileno(), False)
        return ser

    def _connect(self, timeout: float) -> None:
        """Open the port and exchange HELLO; refuse another version or a misfit."""
        ser = self._open()
        self._ser = ser
        self._reset_link()
        self._connecting = True
        nonce = secrets.randbits(32)
        hello = encode_frame(Hello(PROTOCOL_VERSION, nonce))
        deadline = time.monotonic() + timeout
        next_hello = 0.0
        try:
            while True:
                now = time.monotonic()
                if now >= next_hello:
                    self._write(hello)
                    next_hello = now + 0.2
                reply = self._hello_reply
                if reply is not None and reply.nonce == nonce:
                    break
                if now >= deadline or self._ser is None:
                    raise DeviceUnavailableError(
                        f"no device answers at {self.port}: no CAPABILITIES within "
                        f"{1e3 * timeout:.0f} ms of HELLO"
                    )
                self._pump(min(deadline, next_hello) - now)
        except DeviceError:
            self._drop_port()
            raise
        finally:
            self._connecting = False
        if isinstance(reply, DeviceIdentity):
            self._drop_port()
            raise DeviceMismatchError(
                f"device at {self.port} ({reply.device_id!r}, firmware {reply.firmware}) "
                f"speaks serial protocol version {reply.protocol_version}; this host speaks "
                f"version {PROTOCOL_VERSION}: update the firmware or the host"
            )
        assert isinstance(reply, Capabilities)
        problems = check_capabilities(reply, self.needs, self.watchdog_ms)
        if problems:
            self.caps = None
            self._drop_port()
            raise DeviceMismatchError(
                f"device at {self.port} ({reply.device_id!r}, firmware {reply.firmware}) "
                f"does not fit this host's {self.needs.rig} rig: " + "; ".join(problems)
            )
        self.caps = reply

    def _drop_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()

    def close(self) -> None:
        """Close the port (the device's watchdog then stops the outputs)."""
        self._drop_port()

    def _lost(self, why: str) -> None:
        """The device vanished: a latched fault, outputs 0, poll for its return."""
        self._drop_port()
        if self._connecting:
            return  # a connect attempt failing: its caller says why
        self._counts["disconnects"] += 1
        self.needs_rearm = True
        if not self.fault:
            self.fault = f"device {self.port} disconnected ({why})"
        self._last_poll = time.monotonic()

    def _write(self, data: bytes) -> bool:
        """Write a frame without blocking; a full buffer drops it (counted)."""
        ser = self._ser
        if ser is None:
            return False
        try:
            # On the descriptor pyserial opened: its own write with a timeout reports a
            # completed write as timed out when the thread was preempted, and spins
            # without one on a full buffer.
            n = os.write(ser.fileno(), data)
        except BlockingIOError:
            self._counts["writes_dropped"] += 1  # the device does not read: it will trip
            return False
        except (serial.SerialException, OSError) as exc:
            self._lost(f"write failed: {exc}")
            return False
        if n < len(data):
            # The rest is dropped; the next frame's leading delimiter cuts the piece off.
            self._counts["writes_dropped"] += 1
            return False
        return True

    def _pump(self, timeout: float) -> bool:
        """Read what arrives within ``timeout`` [s] and dispatch it; False if nothing."""
        ser = self._ser
        if ser is None:
            return False
        try:
            fd = ser.fd
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not ready:
                return False
            # On the descriptor, non-blocking, all that is there: pyserial's read would
            # ask for the count first and wait in a select of its own (two system calls
            # and about 15 us a tick more).
            data = os.read(fd, _READ_SIZE)
        except BlockingIOError:
            return False
        except (OSError, ValueError, TypeError) as exc:
            self._lost(f"read failed: {exc}")
            return False
        if not data:  # readable and nothing there: the other side hung up
            self._lost("read failed: end of file (the other side hung up)")
            return False
        now = time.monotonic()
        for frame in self._decoder.feed(data):
            self._dispatch(frame, now)
        return True

    def _dispatch(self, frame: Frame, now: float) -> None:
        if isinstance(frame, SensorFrame):
            self._on_sensor(frame, now)
        elif isinstance(frame, Status):
            self._counts["status_frames"] += 1
            c = self._counts
            c["device_crc_errors"] = frame.rx_crc_errors
            c["device_frame_errors"] = frame.rx_frame_errors
            c["device_bad_commands"] = frame.bad_commands
            c["device_watchdog_trips"] = frame.watchdog_trips
            if frame.code in (StatusCode.ARMED, StatusCode.REARM_REFUSED):
                self._acks[frame.ref] = frame
        elif isinstance(frame, Capabilities | DeviceIdentity):
            self._hello_reply = frame
            if self._connecting and isinstance(frame, Capabilities):
                # Frames behind it in this read are in its layout (a misfit is refused
                # right after, and its port dropped).
                self.caps = frame
        # HELLO, COMMAND, REARM from a device: nothing to do with them (counted as frames)

    def _on_sensor(self, f: SensorFrame, now: float) -> None:
        caps = self.caps
        if (
            caps is None
            or len(f.counts) != len(caps.encoders)
            or len(f.applied) != len(caps.outputs)
        ):
            self._decoder.counters["layout_errors"] += 1  # not the announced layout
            return
        self._counts["sensor_frames"] += 1
        prev = self._last_rx
        if prev is None:
            dseq, t_us = f.seq, f.t_us
            rows = [[int(c) for c in row] for row in f.counts]
            for row in rows:  # unwrap within the tick from the first sample
                for j in range(1, len(row)):
                    row[j] = row[j - 1] + _wrap32(row[j] - row[j - 1])
            counts = tuple(map(tuple, rows))
        else:
            step = (f.seq - prev.frame.seq) & _U32
            if step == 0 or step >= 0x8000_0000:
                return  # a repeat (a lockstep device answering a second HELLO) or older
            dseq = prev.dseq + step
            t_us = round(prev.t_end * 1e6) + ((f.t_us - prev.frame.t_us) & _U32)
            if step > 1:
                self._counts["seq_gaps"] += 1
                self._counts["frames_missing"] += step - 1
            unwrapped = []
            # Decoded with deltas of 16 bits or fewer, and rows long enough for the
            # shift below to beat a loop (one encoder sample a tick: the loop).
            narrow = bool(f.counts) and 0 < f.delta_bits < 32 and len(f.counts[0]) > 4
            for row, last in zip(f.counts, prev.counts, strict=True):
                if narrow and -NO_WRAP_IN_TICK <= row[0] <= NO_WRAP_IN_TICK:
                    # No 32-bit wrap inside the tick (the usual case): the first sample
                    # unwrapped from the last one before it shifts the whole row.
                    shift = last[-1] + _wrap32(row[0] - last[-1]) - row[0]
                    unwrapped.append(tuple(map(shift.__add__, row)))
                    continue
                out, c = [], last[-1]
                for raw in row:
                    c += ((raw - c + 0x8000_0000) & _U32) - 0x8000_0000  # _wrap32, inline
                    out.append(c)
                unwrapped.append(tuple(out))
            counts = tuple(unwrapped)
        reading = _Reading(f, dseq, t_us * 1e-6, counts, now)
        self.device_state = f.state
        if not caps.lockstep:
            # Late: later than the best latency seen by more than a tick. The floor
            # creeps up at 100 ppm of a tick per frame to follow a slower device clock.
            latency = now - reading.t_end
            self._latency_floor = min(self._latency_floor + 1e-4 * caps.tick_s, latency)
            if latency > self._latency_floor + caps.tick_s:
                self._counts["late_frames"] += 1
        self._queue.append(reading)
        self._last_rx = reading

    # ------------------------------------------------------------------ arming

    def _arm(self) -> tuple[str, bool]:
        """REARM and wait for the answer: ("", True) when armed, else why not and
        whether the device answered (a refusal) or not."""
        if self._ser is None:
            return f"device {self.port} is not connected", False
        self._seq = (self._seq + 1) & _U32
        seq = self._seq
        if not self._write(encode_frame(Rearm(seq, self.watchdog_ms))):
            return f"device {self.port}: cannot send REARM", False
        deadline = time.monotonic() + self.connect_timeout
        while seq not in self._acks:
            left = deadline - time.monotonic()
            if left <= 0 or self._ser is None:
                why = f"device {self.port} did not answer REARM within {self.connect_timeout:g} s"
                return why, False
            self._pump(left)
        ack = self._acks.pop(seq)
        if ack.code != StatusCode.ARMED:
            known = ack.detail in {int(r) for r in Refusal}
            why = Refusal(ack.detail).name.lower().replace("_", " ") if known else ack.detail
            return f"device {self.port} refused the re-arm: {why}", True
        return "", True

    def rearm(self) -> bool:
        """Arm the device again (after a trip, an e-stop or a reconnect); clears the
        latched fault when the device accepts. False (and the fault says why) if not."""
        if self._ser is None:
            self._poll(force=True)
        why, _ = self._arm()
        if why:
            self.fault = why if self._ser is not None else self.fault
            return False
        # The frames that came before the answer were sent before the arming and say
        # so (tripped, outputs 0): the next step answers the newest of them and returns
        # a frame from after it.
        self._counts["frames_skipped"] += len(self._queue)
        self._queue.clear()
        if self._last_rx is not None:
            self._delivered = self._last_rx
        self._counts["rearms"] += 1
        self.fault = ""
        self.needs_rearm = False
        return True

    def _poll(self, force: bool = False) -> None:
        """Try the path of a vanished device again (every ``poll_interval``)."""
        now = time.monotonic()
        if not force and now - self._last_poll < self.poll_interval:
            return
        self._last_poll = now
        if not os.path.exists(self.port):
            return
        try:
            # Short: a board that is there answers HELLO in milliseconds, and the tick
            # loop waits meanwhile.
            self._connect(max(0.05, 5 * self.control_period))
        except DeviceMismatchError as exc:
            self._counts["refused_connects"] += 1
            self.fault = str(exc)
            return
        except DeviceError:
            return
        self._counts["reconnects"] += 1
        self.needs_rearm = True

    # ------------------------------------------------------------------ stepping

    def _raw(self, command: np.ndarray) -> tuple[int, ...]:
        caps = self.caps
        assert caps is not None
        if self.fault or self.needs_rearm:
            return (0,) * len(caps.outputs)
        out = []
        for o, u in zip(caps.outputs, np.ravel(command), strict=True):
            if not math.isfinite(u):
                self._counts["bad_outputs"] += 1
                out.append(0)
                continue
            raw = round(float(u) / o.scale)
            if not o.minimum <= raw <= o.maximum:
                self._counts["outputs_clamped"] += 1
                raw = min(max(raw, o.minimum), o.maximum)
            out.append(raw)
        return tuple(out)

    def step(self, command: np.ndarray) -> Sensors:
        """Send ``command`` for the next tick, return the device's next readings.

        Never raises on the link's account: when the device is gone or silent the last
        readings are held (times advanced a period, outputs 0, ``watchdog_tripped``).
        """
        if self._ser is None:
            self._poll()
        if self._ser is None or self.caps is None:
            return self._held()
        if len(np.ravel(command)) != self.n_inputs:
            raise ValueError(f"{len(np.ravel(command))} commands for {self.n_inputs} outputs")
        if self._delivered is not None:
            self._seq = (self._seq + 1) & _U32
            cmd = Command(self._seq, self._delivered.frame.seq, self._raw(command))
            if self._write(encode_frame(cmd)):
                self._counts["commands_sent"] += 1
        deadline = time.monotonic() + self._frame_timeout()
        while not self._queue and self._ser is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                # One last look: a thread that lost the processor (or the interpreter
                # lock) past the deadline finds the frames that came meanwhile.
                self._pump(0.0)
                break
            self._pump(left)
        if self._ser is not None and not self._queue:
            self._counts["frame_timeouts"] += 1
            if not self.fault:
                self.fault = (
                    f"device {self.port} sent no readings for {1e3 * self._frame_timeout():.0f} ms"
                )
                self.needs_rearm = True
        # Whatever else already arrived: the newest frame is the one to return.
        while self._ser is not None and self._pump(0.0):
            pass
        if not self._queue:
            return self._held()
        reading = self._queue.pop()
        self._counts["frames_skipped"] += len(self._queue)
        self._queue.clear()
        self._delivered = reading
        return self._sensors(reading)

    def _frame_timeout(self) -> float:
        """How long a step waits for a frame: the device's watchdog time and a tick; a
        lockstep emulator waits for the host's command, so a busy machine is no fault
        there, and it gets a second."""
        if self.caps is not None and self.caps.lockstep:
            return max(1.0, self.frame_timeout)
        return self.frame_timeout

    def receive(self, timeout: float) -> Sensors | None:
        """The device's next readings, in order, without sending a command (listening
        to a board, or testing its watchdog); ``None`` if none came within ``timeout``
        [s]."""
        deadline = time.monotonic() + timeout
        while not self._queue and self._ser is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._pump(left)
        if not self._queue:
            return None
        reading = self._queue.popleft()
        self._delivered = reading
        return self._sensors(reading)

    def _sensors(self, r: _Reading) -> Sensors:
        caps = self.caps
        assert caps is not None
        f = r.frame
        if self._tick_base is None or self._tick_base + r.dseq <= self._tick:
            # Ticks go on across reconnects and held readings: never twice the same.
            self._tick_base = self._tick + 1 - r.dseq
        self._tick = self._tick_base + r.dseq
        n = len(r.counts[0]) if r.counts else 1
        offsets = self._sample_offsets
        if len(offsets) != n or self._offsets_hz != caps.sample_hz:
            dt = 1.0 / caps.sample_hz  # the sub-samples' times before the tick's last
            offsets = self._sample_offsets = tuple((n - 1 - j) * dt for j in range(n))
            self._offsets_hz = caps.sample_hz
        switches = self._switch_values.get(f.switches)
        if switches is None:  # one tuple per bank state seen (8 bits: 256 at most)
            switches = tuple(float((f.switches >> i) & 1) for i in range(caps.n_switches))
            self._switch_values[f.switches] = switches
        if f.cmd_tick == NO_TICK:
            applied_seq = -1
        else:
            applied_seq = self._tick_base + r.dseq - ((f.seq - f.cmd_tick) & _U32)
        sensors = Sensors(
            rig=self.rig,
            tick=self._tick,
            sample_t=tuple(map(r.t_end.__sub__, offsets)),
            counts=r.counts,
            analog=tuple(a.value(code) for a, code in zip(caps.adcs, f.adc, strict=False)),
            switches=switches,
            applied=tuple(o.value(v) for o, v in zip(caps.outputs, f.applied, strict=True)),
            applied_seq=max(applied_seq, -1),
            watchdog_tripped=(
                f.state == WatchdogState.TRIPPED or f.estop or bool(self.fault) or self.needs_rearm
            ),
            epoch=caps.boot_id,
        )
        self._last_sensors = sensors
        return sensors

    def _held(self) -> Sensors:
        """No readings: the last ones held, times a period on, outputs 0, tripped."""
        wait = self.control_period - (time.monotonic() - self._last_step)
        if wait > 0:
            time.sleep(wait)  # pace a tick loop that waits on nothing else
        self._last_step = time.monotonic()
        self._tick += 1
        last = self._last_sensors
        if last is None:
            n = self.needs.sub_samples
            return Sensors(
                rig=self.rig,
                tick=self._tick,
                sample_t=tuple(self.control_period * (j + 1) / n for j in range(n)),
                counts=tuple((0,) * n for _ in self.needs.encoders),
                applied=(0.0,) * self.n_inputs,
                watchdog_tripped=True,
            )
        held = Sensors(
            rig=self.rig,
            tick=self._tick,
            sample_t=tuple(t + self.control_period for t in last.sample_t),
            counts=tuple((row[-1],) * len(row) for row in last.counts),
            analog=last.analog,
            switches=last.switches,
            applied=(0.0,) * self.n_inputs,
            applied_seq=-1,
            watchdog_tripped=True,
            epoch=last.epoch,
        )
        self._last_sensors = held
        return held

    def __enter__(self) -> SerialBackend:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def describe(caps: Capabilities) -> str:
    """One line on a device, for logs."""
    outs = ", ".join(f"{lo:g}..{hi:g} {o.unit}" for o in caps.outputs for lo, hi in [o.limits])
    return (
        f"{caps.device_id} (firmware {caps.firmware}, protocol {caps.protocol_version}): "
        f"{caps.rig}, {1e6 / caps.tick_us:g} Hz, {len(caps.encoders)} encoders x "
        f"{caps.sub_samples} samples, {len(caps.adcs)} ADC, outputs {outs}, "
        f"{caps.n_switches} switches{', e-stop' if caps.estop else ''}"
    )
