"""The pendulab serial protocol between the host and a rig's I/O board.

One protocol serves both rigs: a microcontroller board (an STM32F103 as on seed 001's
rig, sec. 2.2, or the same kind of board in place of seed 000's PXI-6229, sec. 2.3)
reads the encoders, the ADC channels, the switches and the e-stop, drives the outputs
and describes itself when the host connects. ``docs/hardware.md`` has every frame's
layout table, the connect sequence and the watchdog semantics; this module is their
reference implementation, as pure functions and frozen dataclasses.

Framing. A frame's *body* is a type byte and a fixed little-endian layout (``struct``);
the body plus its CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no
reflection, no final XOR; check value 0x29B1 for ``b"123456789"``), appended
little-endian, is COBS-encoded (so it holds no zero byte) and written between two 0x00
delimiters. The leading delimiter costs one byte a frame and buys this: noise on an idle
line, between two frames, is cut off on both sides and costs no frame; a corrupted
frame costs that frame only. :class:`FrameDecoder` reads a byte stream in any pieces,
never raises on bad input, and counts what it drops.

Versions. The first fields of HELLO and CAPABILITIES (type, protocol version, nonce,
boot id, device id, firmware version) are frozen across protocol versions, so that two
sides of different versions can still tell each other who they are; a device of
another version decodes as a :class:`DeviceIdentity`, which the host refuses by name.
"""

from __future__ import annotations

import binascii
import itertools
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from itertools import accumulate

#: Version of the layouts below. Bump it on any change of a frame's layout or meaning.
PROTOCOL_VERSION = 1
#: The delimiter between frames (COBS keeps it out of every frame).
DELIMITER = b"\x00"
#: Longest body (type byte to the CRC's end) either side sends or accepts [bytes].
MAX_BODY = 512
#: Longest COBS-encoded frame (without delimiters) a decoder accepts [bytes].
MAX_ENCODED = MAX_BODY + MAX_BODY // 254 + 1
#: The "no tick" value of a tick field (no command applied).
NO_TICK = 0xFFFF_FFFF
#: ``SensorFrame.cmd_tick`` and ``Status.ref`` when there is nothing to refer to.
NO_REF = NO_TICK
#: Width of the fixed text fields of CAPABILITIES [bytes, ASCII, NUL-padded].
ID_BYTES = 16
RIG_BYTES = 8
#: Widths a SENSOR frame may give its encoder deltas [bits]; the sender picks the
#: narrowest that holds every delta of the tick.
DELTA_WIDTHS = (4, 8, 16, 32)
#: Most encoders, ADC channels, outputs and sub-samples per tick a frame may carry. The
#: sub-sample limit is the sensor message's (``pendulab.wire.messages.Sensors``).
MAX_ENCODERS = 8
MAX_ADCS = 8
MAX_OUTPUTS = 8
MAX_SUB_SAMPLES = 200
#: Units of ADC channels and outputs, by their code on the wire. "pwm" is a timer
#: compare value (STM32 ``TIMx_CCRx``, full scale ``TIMx_ARR``, seed 001 sec. 2.2).
UNITS = ("count", "V", "rad", "pwm", "A")


class FrameType(IntEnum):
    """The type byte that starts every body."""

    HELLO = 0x01  # host -> device: open a session
    CAPABILITIES = 0x02  # device -> host: what the device is and has
    COMMAND = 0x03  # host -> device: outputs for the next tick
    REARM = 0x04  # host -> device: arm the outputs (at connect, and after a latch)
    STATUS = 0x05  # device -> host: events, errors and the device's counters
    SENSOR = 0x10  # device -> host: one tick's readings


class WatchdogState(IntEnum):
    """The device watchdog's state, in bits 0-1 of a SENSOR's or STATUS's state byte."""

    DISARMED = 0  # a new session or power-up: outputs 0 until REARM
    ARMED = 1  # valid commands drive the outputs
    TRIPPED = 2  # no valid command for watchdog_ms, or the e-stop: outputs 0, latched


#: The watchdog states by value (indexing it costs a tenth of the enum's call).
WATCHDOG_STATES = tuple(WatchdogState)


class StatusCode(IntEnum):
    """What a STATUS frame reports; ``detail`` says more as noted."""

    HEARTBEAT = 0x00  # once a second: the counters
    ARMED = 0x01  # REARM accepted; detail = the watchdog time [ms]
    WATCHDOG_TRIPPED = 0x10  # detail = time since the last valid command [ms]
    ESTOP = 0x11  # detail = 1 pressed, 0 released
    CRC_ERRORS = 0x20  # the device counted new CRC errors; detail = how many new
    BAD_COMMAND = 0x21  # a COMMAND was refused; ref = its seq, detail = a Refusal
    REARM_REFUSED = 0x22  # a REARM was refused; ref = its seq, detail = a Refusal
    VERSION_MISMATCH = 0x30  # HELLO of another version; detail = the host's version


class Refusal(IntEnum):
    """Why a COMMAND or REARM was refused (``Status.detail``)."""

    OUTPUT_COUNT = 1  # not one value per output
    OUT_OF_RANGE = 2  # a value outside the output's announced range
    FUTURE_TICK = 3  # answers a tick not yet sent
    WATCHDOG_RANGE = 4  # watchdog_ms outside the announced range
    ESTOP_PRESSED = 5  # no arming while the e-stop is pressed
    NO_SESSION = 6  # no HELLO of this version yet


class ProtocolError(ValueError):
    """A frame that cannot be used; ``kind`` is what a decoder counts it as.

    Kinds: ``"cobs"`` (not valid COBS), ``"short"`` (shorter than its layout or than a
    CRC), ``"crc"`` (CRC mismatch), ``"unknown_type"`` (type byte not in
    :class:`FrameType`), ``"layout"`` (length or a field inconsistent with the layout).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


# ---------------------------------------------------------------------------- framing


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF, no reflection, no XOR).

    ``binascii.crc_hqx`` is this CRC (the XMODEM one) with the initial value given.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without zero bytes, 1 byte longer (up
    to 253 bytes; one more per further 254)."""
    parts = []
    for block in bytes(data).split(b"\x00"):  # each zero ends a block
        while len(block) >= 254:
            parts.append(_CODE[0xFF])  # 254 data bytes, no zero implied
            parts.append(block[:254])
            block = block[254:]
        parts.append(_CODE[len(block) + 1])
        parts.append(block)
    return b"".join(parts)


_CODE = tuple(bytes((i,)) for i in range(256))


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`.

    Raises
    ------
    ProtocolError
        Kind ``"cobs"``: a zero byte, or a block that runs past the end.
    """
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            raise ProtocolError("cobs", f"block code {code} at byte {i} of {n}")
        block = data[i + 1 : end]
        if 0 in block:
            raise ProtocolError("cobs", f"zero byte inside the block at byte {i}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def wire_size(body_len: int) -> int:
    """Bytes on the line for a body of ``body_len`` bytes: CRC, COBS (its largest
    overhead) and both delimiters."""
    n = body_len + 2
    return n + 1 + n // 254 + 2


# ---------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Hello:
    """Host -> device: open a session. Frozen layout (all versions)."""

    protocol_version: int = PROTOCOL_VERSION
    nonce: int = 0  # echoed in CAPABILITIES, so a reply is matched to its request


@dataclass(frozen=True)
class EncoderInfo:
    """One quadrature encoder input."""

    counts_per_rev: int  # counts per revolution of the measured joint, x4 decoding


@dataclass(frozen=True)
class AdcInfo:
    """One ADC channel: ``value = offset + code * full_scale / 2**bits``, wrapped to
    ``(-full_scale/2, full_scale/2]`` when ``wraps`` (an angle over one turn)."""

    bits: int
    unit: str
    full_scale: float
    offset: float = 0.0
    wraps: bool = False

    def value(self, code: int) -> float:
        """The reading in ``unit`` of an ADC code."""
        v = self.offset + code * (self.full_scale / (1 << self.bits))
        return math.remainder(v, self.full_scale) if self.wraps else v


@dataclass(frozen=True)
class OutputInfo:
    """One output: ``value = raw * scale`` in ``unit``, raw in ``[minimum, maximum]``."""

    unit: str
    scale: float
    minimum: int
    maximum: int

    def value(self, raw: int) -> float:
        """The output in ``unit`` of a raw value."""
        return raw * self.scale

    @property
    def limits(self) -> tuple[float, float]:
        """The range in ``unit``."""
        return self.minimum * self.scale, self.maximum * self.scale


@dataclass(frozen=True)
class DeviceIdentity:
    """The frozen head of a CAPABILITIES frame: all a host can read of a device that
    speaks another protocol version."""

    protocol_version: int
    nonce: int
    boot_id: int
    device_id: str
    firmware: str


@dataclass(frozen=True)
class Capabilities:
    """Device -> host, the answer to HELLO: what the device is and has.

    ``boot_id`` is drawn at power-up: a new one means new encoder counts (the host's
    encoder epoch). ``tick_us`` is the device's tick; each tick's SENSOR frame carries
    ``sub_samples`` encoder samples taken at ``sample_hz``. ``lockstep`` marks an
    emulator that ticks once per command instead of on its clock.
    """

    protocol_version: int
    nonce: int
    boot_id: int
    device_id: str
    firmware: str
    rig: str
    tick_us: int
    sample_hz: int
    sub_samples: int
    estop: bool
    lockstep: bool
    n_switches: int
    watchdog_ms: int  # the device's default
    watchdog_min_ms: int
    watchdog_max_ms: int
    encoders: tuple[EncoderInfo, ...] = ()
    adcs: tuple[AdcInfo, ...] = ()
    outputs: tuple[OutputInfo, ...] = ()

    @property
    def tick_s(self) -> float:
        """The tick period [s]."""
        return self.tick_us * 1e-6

    @property
    def identity(self) -> DeviceIdentity:
        """The frozen head."""
        return DeviceIdentity(
            self.protocol_version, self.nonce, self.boot_id, self.device_id, self.firmware
        )


@dataclass(frozen=True)
class Command:
    """Host -> device: raw output values to apply from the next tick on."""

    seq: int  # the host's command counter
    tick: int  # the SENSOR seq this command answers
    outputs: tuple[int, ...] = ()


@dataclass(frozen=True)
class Rearm:
    """Host -> device: arm the outputs with this watchdog time (at connect, and to
    clear a latched watchdog or e-stop)."""

    seq: int
    watchdog_ms: int


@dataclass(frozen=True)
class Status:
    """Device -> host: an event or an error, with the device's counters."""

    code: StatusCode
    state: WatchdogState
    estop: bool
    seq: int  # the device's tick when it was sent
    ref: int = NO_REF  # the frame it answers (REARM or COMMAND seq)
    rx_crc_errors: int = 0  # frames from the host the device dropped for their CRC
    rx_frame_errors: int = 0  # ... for COBS, length, type
    bad_commands: int = 0
    watchdog_trips: int = 0
    detail: int = 0


@dataclass(frozen=True)
class SensorFrame:
    """Device -> host: one tick's readings, and what the outputs did in it.

    ``counts`` holds, per encoder, the counter at each sub-sample of the tick (signed
    32-bit, wrapping: the host unwraps); the last sample is at ``t_us``, the end of the
    tick, the others ``1 / sample_hz`` apart before it. ``applied`` is the raw output
    actually applied over the tick (0 when disarmed or tripped), ``cmd_tick`` the tick
    the applied command answered (``NO_TICK`` when none was applied).
    """

    seq: int
    t_us: int
    cmd_tick: int = NO_TICK
    state: WatchdogState = WatchdogState.DISARMED
    estop: bool = False
    switches: int = 0  # bit i = switch input i (1 = triggered)
    counts: tuple[tuple[int, ...], ...] = ()
    adc: tuple[int, ...] = ()
    applied: tuple[int, ...] = ()
    #: Delta width the frame was (or will be) sent with: set by decoding, chosen by
    #: encoding; not part of the frame's value.
    delta_bits: int = field(default=0, compare=False)


Frame = Hello | DeviceIdentity | Capabilities | Command | Rearm | Status | SensorFrame

# ---------------------------------------------------------------------------- layouts

_HELLO = struct.Struct("<BHI")
_IDENTITY = struct.Struct(f"<BHII{ID_BYTES}s{ID_BYTES}s")
_CAPS = struct.Struct(f"<BHII{ID_BYTES}s{ID_BYTES}s{RIG_BYTES}sIIBBBHHH")
_ENCODER = struct.Struct("<I")
_ADC = struct.Struct("<BBBdd")
_OUTPUT = struct.Struct("<Bdhh")
_COMMAND = struct.Struct("<BIIB")
_REARM = struct.Struct("<BIH")
_STATUS = struct.Struct("<BBBIIIIIIi")
_SENSOR = struct.Struct("<BIIIBBBBBBB")
_COUNT = struct.Struct("<B")
_I32 = struct.Struct("<i")

_CAPS_ESTOP = 0x01
_CAPS_LOCKSTEP = 0x02
_ADC_WRAPS = 0x01
_STATE_ESTOP = 0x04


def _text(value: str, width: int, name: str) -> bytes:
    raw = value.encode("ascii")
    if len(raw) > width:
        raise ValueError(f"{name} {value!r} is longer than {width} ASCII bytes")
    return raw


def _untext(raw: bytes) -> str:
    return raw.rstrip(b"\x00").decode("ascii", errors="replace")


def _unit_code(unit: str, where: str) -> int:
    if unit not in UNITS:
        raise ValueError(f"{where}: unit {unit!r} is not one of {UNITS}")
    return UNITS.index(unit)


def _unit(code: int, where: str) -> str:
    if code >= len(UNITS):
        raise ProtocolError("layout", f"{where}: unit code {code} is not one of 0-{len(UNITS) - 1}")
    return UNITS[code]


def _wrap32(v: int) -> int:
    """A count as the signed 32-bit counter holds it."""
    return ((v + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000


#: A tick's first count within this of 0 cannot reach the 32-bit counter's wrap within
#: the tick by deltas of 16 bits or fewer: 200 sub-samples of at most 2**15 are 6.6e6.
NO_WRAP_IN_TICK = (1 << 31) - (MAX_SUB_SAMPLES << 15) - 1


def _state_byte(state: WatchdogState, estop: bool) -> int:
    return int(state) | (_STATE_ESTOP if estop else 0)


def _unstate(byte: int, where: str) -> tuple[WatchdogState, bool]:
    bits = byte & 0x03
    if bits > WatchdogState.TRIPPED:
        raise ProtocolError("layout", f"{where}: watchdog state {bits} is not one of 0-2")
    return WATCHDOG_STATES[bits], bool(byte & _STATE_ESTOP)  # the enum's call: 2 us


def _delta_width(lo: int, hi: int) -> int:
    """Narrowest of :data:`DELTA_WIDTHS` that holds deltas from ``lo`` to ``hi``."""
    for bits in DELTA_WIDTHS:
        if -(1 << (bits - 1)) <= lo and hi < (1 << (bits - 1)):
            return bits
    return 32  # unreachable: a wrapped delta always fits 32 bits


def _delta_bytes(n_deltas: int, bits: int) -> int:
    return (n_deltas * bits + 7) // 8


#: 4- and 8-bit deltas are offset binary (the value plus 8 or 128), so that a joint at
#: rest sends 0x88 and 0x80 bytes, not zeros: COBS then has one block to a frame, not
#: one per zero (cheaper to decode on the host, and the same size).
_DELTA_FORMAT = {16: "h", 32: "i"}


def _pack_deltas(deltas: list[int], bits: int) -> bytes:
    if bits == 4:
        if len(deltas) % 2:
            deltas = [*deltas, 0]
        if not any(deltas):
            return b"\x88" * (len(deltas) // 2)  # a joint at rest: the common case
        return bytes(
            (a + 8) | ((b + 8) << 4) for a, b in zip(deltas[::2], deltas[1::2], strict=True)
        )
    if bits == 8:
        return bytes(d + 128 for d in deltas)
    return struct.pack(f"<{len(deltas)}{_DELTA_FORMAT[bits]}", *deltas)


#: Offset-binary bytes and nibbles as the signed bytes of the same values (``b - 128``,
#: ``(b & 15) - 8``, ``(b >> 4) - 8``): with them ``bytes.translate`` and ``struct`` read
#: a tick's deltas (about sixty in a frame) without a loop in Python.
_FLIP_TOP_BIT = bytes(b ^ 0x80 for b in range(256))
_LOW_NIBBLE = bytes(((b & 0x0F) - 8) & 0xFF for b in range(256))
_HIGH_NIBBLE = bytes(((b >> 4) - 8) & 0xFF for b in range(256))
_SIGNED_BYTES: dict[int, struct.Struct] = {}


def _unpack_deltas(raw: bytes, n: int, bits: int) -> tuple[int, ...]:
    """The ``n`` deltas of ``raw``."""
    if bits == 4:
        signed = bytearray(2 * len(raw))
        signed[0::2] = raw.translate(_LOW_NIBBLE)  # the first delta of a byte is low
        signed[1::2] = raw.translate(_HIGH_NIBBLE)
        raw = signed
    elif bits == 8:
        raw = raw.translate(_FLIP_TOP_BIT)
    else:
        return struct.unpack(f"<{n}{_DELTA_FORMAT[bits]}", raw)
    layout = _SIGNED_BYTES.get(n)
    if layout is None:
        layout = _SIGNED_BYTES[n] = struct.Struct(f"<{n}b")
    return layout.unpack_from(raw)


def _check_u32(value: int, name: str) -> None:
    if not 0 <= value <= 0xFFFF_FFFF:
        raise ValueError(f"{name} = {value} is not an unsigned 32-bit value")


# ---------------------------------------------------------------------------- encoding


def encode_body(frame: Frame) -> bytes:
    """The body (type byte and layout, no CRC) of a frame.

    Raises
    ------
    ValueError
        A field that does not fit its layout, named.
    """
    if isinstance(frame, Hello):
        return _HELLO.pack(FrameType.HELLO, frame.protocol_version, frame.nonce)
    if isinstance(frame, SensorFrame):
        return _encode_sensor(frame)
    if isinstance(frame, Command):
        if len(frame.outputs) > MAX_OUTPUTS:
            raise ValueError(f"COMMAND outputs: {len(frame.outputs)} > {MAX_OUTPUTS}")
        _check_u32(frame.seq, "COMMAND seq")
        _check_u32(frame.tick, "COMMAND tick")
        n = len(frame.outputs)
        return _COMMAND.pack(FrameType.COMMAND, frame.seq, frame.tick, n) + struct.pack(
            f"<{n}h", *frame.outputs
        )
    if isinstance(frame, Rearm):
        return _REARM.pack(FrameType.REARM, frame.seq, frame.watchdog_ms)
    if isinstance(frame, Status):
        return _STATUS.pack(
            FrameType.STATUS,
            frame.code,
            _state_byte(frame.state, frame.estop),
            frame.seq,
            frame.ref,
            frame.rx_crc_errors,
            frame.rx_frame_errors,
            frame.bad_commands,
            frame.watchdog_trips,
            frame.detail,
        )
    if isinstance(frame, Capabilities):
        return _encode_caps(frame)
    if isinstance(frame, DeviceIdentity):
        # What a device of another version sends: the frozen head, then its own layout.
        return _IDENTITY.pack(
            FrameType.CAPABILITIES,
            frame.protocol_version,
            frame.nonce,
            frame.boot_id,
            _text(frame.device_id, ID_BYTES, "device_id"),
            _text(frame.firmware, ID_BYTES, "firmware"),
        )
    raise TypeError(f"not a frame: {type(frame).__name__}")


def _encode_caps(c: Capabilities) -> bytes:
    if max(len(c.encoders), len(c.adcs), len(c.outputs)) > MAX_ENCODERS:
        raise ValueError("CAPABILITIES: at most 8 encoders, ADC channels and outputs each")
    flags = (_CAPS_ESTOP if c.estop else 0) | (_CAPS_LOCKSTEP if c.lockstep else 0)
    parts = [
        _CAPS.pack(
            FrameType.CAPABILITIES,
            c.protocol_version,
            c.nonce,
            c.boot_id,
            _text(c.device_id, ID_BYTES, "device_id"),
            _text(c.firmware, ID_BYTES, "firmware"),
            _text(c.rig, RIG_BYTES, "rig"),
            c.tick_us,
            c.sample_hz,
            c.sub_samples,
            flags,
            c.n_switches,
            c.watchdog_ms,
            c.watchdog_min_ms,
            c.watchdog_max_ms,
        ),
        _COUNT.pack(len(c.encoders)),
        *(_ENCODER.pack(e.counts_per_rev) for e in c.encoders),
        _COUNT.pack(len(c.adcs)),
        *(
            _ADC.pack(
                a.bits,
                _unit_code(a.unit, f"ADC {i}"),
                _ADC_WRAPS if a.wraps else 0,
                a.full_scale,
                a.offset,
            )
            for i, a in enumerate(c.adcs)
        ),
        _COUNT.pack(len(c.outputs)),
        *(
            _OUTPUT.pack(_unit_code(o.unit, f"output {i}"), o.scale, o.minimum, o.maximum)
            for i, o in enumerate(c.outputs)
        ),
    ]
    return b"".join(parts)


def _encode_sensor(f: SensorFrame) -> bytes:
    n_enc = len(f.counts)
    n_sub = len(f.counts[0]) if n_enc else 0
    if n_enc > MAX_ENCODERS or len(f.adc) > MAX_ADCS or len(f.applied) > MAX_OUTPUTS:
        raise ValueError("SENSOR: at most 8 encoders, ADC channels and outputs each")
    if any(len(row) != n_sub for row in f.counts):
        raise ValueError("SENSOR counts: every encoder needs the same number of sub-samples")
    if n_enc and not 1 <= n_sub <= MAX_SUB_SAMPLES:
        raise ValueError(f"SENSOR counts: {n_sub} sub-samples, not 1-{MAX_SUB_SAMPLES}")
    _check_u32(f.seq, "SENSOR seq")
    _check_u32(f.t_us, "SENSOR t_us")
    _check_u32(f.cmd_tick, "SENSOR cmd_tick")
    if not 0 <= f.switches <= 0xFF:
        raise ValueError(f"SENSOR switches = {f.switches} is not 8 bits")
    rows = []
    lo = hi = 0
    for row in f.counts:
        # Inline _wrap32: this runs for every sub-sample of every tick.
        w = [((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000 for c in row]
        d = [((b - a + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000 for a, b in itertools.pairwise(w)]
        if d:
            lo, hi = min(lo, *d), max(hi, *d)
        rows.append((w[0], d))
    bits = f.delta_bits or _delta_width(lo, hi)
    if bits not in DELTA_WIDTHS:
        raise ValueError(f"SENSOR delta_bits = {bits} is not one of {DELTA_WIDTHS}")
    parts = [
        _SENSOR.pack(
            FrameType.SENSOR,
            f.seq,
            f.t_us,
            f.cmd_tick,
            _state_byte(f.state, f.estop),
            f.switches,
            n_enc,
            n_sub,
            len(f.adc),
            len(f.applied),
            bits,
        )
    ]
    for first, deltas in rows:
        parts.append(_I32.pack(first))
        parts.append(_pack_deltas(deltas, bits))
    parts.append(struct.pack(f"<{len(f.adc)}H", *f.adc))
    parts.append(struct.pack(f"<{len(f.applied)}h", *f.applied))
    return b"".join(parts)


def sensor_body_size(n_enc: int, n_sub: int, n_adc: int, n_out: int, delta_bits: int) -> int:
    """Bytes of a SENSOR body (no CRC, no COBS, no delimiters)."""
    per_encoder = 4 + _delta_bytes(max(n_sub - 1, 0), delta_bits)
    return _SENSOR.size + n_enc * per_encoder + 2 * n_adc + 2 * n_out


def command_body_size(n_out: int) -> int:
    """Bytes of a COMMAND body."""
    return _COMMAND.size + 2 * n_out


def encode_frame(frame: Frame) -> bytes:
    """A frame as it goes on the line: ``0x00 COBS(body CRC16-LE) 0x00``."""
    body = encode_body(frame)
    if len(body) + 2 > MAX_BODY:
        raise ValueError(f"{type(frame).__name__}: {len(body) + 2} bytes > {MAX_BODY}")
    return DELIMITER + cobs_encode(body + crc16(body).to_bytes(2, "little")) + DELIMITER


# ---------------------------------------------------------------------------- decoding


def _need(body: bytes, size: int, what: str, exact: bool = True) -> None:
    if len(body) < size:
        raise ProtocolError("short", f"{what}: {len(body)} bytes, its layout needs {size}")
    if exact and len(body) != size:
        raise ProtocolError("layout", f"{what}: {len(body)} bytes, its layout has {size}")


def decode_body(body: bytes) -> Frame:
    """The frame of a body (type byte and layout, CRC already checked and removed).

    Raises
    ------
    ProtocolError
        ``"short"``, ``"unknown_type"`` or ``"layout"``.
    """
    if not body:
        raise ProtocolError("short", "empty body")
    kind = body[0]
    if kind == FrameType.SENSOR:
        return _decode_sensor(body)
    if kind == FrameType.COMMAND:
        _need(body, _COMMAND.size, "COMMAND", exact=False)
        _, seq, tick, n = _COMMAND.unpack_from(body)
        _need(body, _COMMAND.size + 2 * n, "COMMAND")
        return Command(seq, tick, struct.unpack_from(f"<{n}h", body, _COMMAND.size))
    if kind == FrameType.STATUS:
        _need(body, _STATUS.size, "STATUS")
        _, code, state, *rest = _STATUS.unpack(body)
        try:
            status_code = StatusCode(code)
        except ValueError:
            raise ProtocolError("layout", f"STATUS code 0x{code:02x} is not known") from None
        wd, estop = _unstate(state, "STATUS")
        return Status(status_code, wd, estop, *rest)
    if kind == FrameType.REARM:
        _need(body, _REARM.size, "REARM")
        _, seq, watchdog_ms = _REARM.unpack(body)
        return Rearm(seq, watchdog_ms)
    if kind == FrameType.HELLO:
        # Frozen: a HELLO of any version is read, so the device can answer with its own.
        _need(body, _HELLO.size, "HELLO", exact=False)
        _, version, nonce = _HELLO.unpack_from(body)
        return Hello(version, nonce)
    if kind == FrameType.CAPABILITIES:
        return _decode_caps(body)
    raise ProtocolError("unknown_type", f"type byte 0x{kind:02x}")


def _decode_caps(body: bytes) -> DeviceIdentity | Capabilities:
    _need(body, _IDENTITY.size, "CAPABILITIES", exact=False)
    _, version, nonce, boot_id, dev, fw = _IDENTITY.unpack_from(body)
    if version != PROTOCOL_VERSION:
        return DeviceIdentity(version, nonce, boot_id, _untext(dev), _untext(fw))
    _need(body, _CAPS.size + 1, "CAPABILITIES", exact=False)
    head = _CAPS.unpack_from(body)
    (tick_us, sample_hz, sub, flags, n_sw, wd, wd_min, wd_max) = head[7:]
    off = _CAPS.size
    sections: list[list[tuple[int | float, ...]]] = []
    for layout, name in ((_ENCODER, "encoders"), (_ADC, "ADC channels"), (_OUTPUT, "outputs")):
        _need(body, off + 1, "CAPABILITIES", exact=False)
        (n,) = _COUNT.unpack_from(body, off)
        if n > MAX_ENCODERS:
            raise ProtocolError("layout", f"CAPABILITIES: {n} {name} > {MAX_ENCODERS}")
        off += 1
        _need(body, off + n * layout.size, "CAPABILITIES", exact=False)
        sections.append([layout.unpack_from(body, off + i * layout.size) for i in range(n)])
        off += n * layout.size
    _need(body, off, "CAPABILITIES")
    if tick_us == 0 or not 1 <= sub <= MAX_SUB_SAMPLES:
        raise ProtocolError("layout", f"CAPABILITIES: tick {tick_us} us, {sub} sub-samples")
    adcs = []
    for i, (bits, unit, aflags, full, offset) in enumerate(sections[1]):
        if not 1 <= int(bits) <= 16:
            raise ProtocolError("layout", f"CAPABILITIES ADC {i}: {bits} bits, not 1-16")
        adcs.append(
            AdcInfo(
                int(bits),
                _unit(int(unit), f"ADC {i}"),
                float(full),
                float(offset),
                bool(int(aflags) & _ADC_WRAPS),
            )
        )
    outputs = [
        OutputInfo(_unit(int(u), f"output {i}"), float(s), int(lo), int(hi))
        for i, (u, s, lo, hi) in enumerate(sections[2])
    ]
    return Capabilities(
        protocol_version=version,
        nonce=nonce,
        boot_id=boot_id,
        device_id=_untext(dev),
        firmware=_untext(fw),
        rig=_untext(head[6]),
        tick_us=tick_us,
        sample_hz=sample_hz,
        sub_samples=sub,
        estop=bool(flags & _CAPS_ESTOP),
        lockstep=bool(flags & _CAPS_LOCKSTEP),
        n_switches=n_sw,
        watchdog_ms=wd,
        watchdog_min_ms=wd_min,
        watchdog_max_ms=wd_max,
        encoders=tuple(EncoderInfo(int(e[0])) for e in sections[0]),
        adcs=tuple(adcs),
        outputs=tuple(outputs),
    )


#: The layout of a SENSOR frame's ADC codes and applied outputs, by their numbers.
_ADC_AND_OUTPUTS: dict[tuple[int, int], struct.Struct] = {}


def _decode_sensor(body: bytes) -> SensorFrame:
    _need(body, _SENSOR.size, "SENSOR", exact=False)
    _, seq, t_us, cmd_tick, state, switches, n_enc, n_sub, n_adc, n_out, bits = _SENSOR.unpack_from(
        body
    )
    if bits not in DELTA_WIDTHS:
        raise ProtocolError("layout", f"SENSOR delta width {bits} is not one of {DELTA_WIDTHS}")
    if n_enc > MAX_ENCODERS or n_adc > MAX_ADCS or n_out > MAX_OUTPUTS:
        raise ProtocolError("layout", f"SENSOR: {n_enc} encoders, {n_adc} ADC, {n_out} outputs")
    if n_enc and not 1 <= n_sub <= MAX_SUB_SAMPLES:
        raise ProtocolError("layout", f"SENSOR: {n_sub} sub-samples, not 1-{MAX_SUB_SAMPLES}")
    _need(body, sensor_body_size(n_enc, n_sub, n_adc, n_out, bits), "SENSOR")
    wd, estop = _unstate(state, "SENSOR")
    off = _SENSOR.size
    n_bytes = _delta_bytes(max(n_sub - 1, 0), bits)
    counts = []
    for _ in range(n_enc):
        (c,) = struct.unpack_from("<i", body, off)
        deltas = _unpack_deltas(body[off + 4 : off + 4 + n_bytes], n_sub - 1, bits)
        row = tuple(accumulate(deltas, initial=c))
        if bits == 32 or not -NO_WRAP_IN_TICK <= c <= NO_WRAP_IN_TICK:
            row = tuple(map(_wrap32, row))  # the counter may wrap within the tick: rare
        counts.append(row)
        off += 4 + n_bytes
    layout = _ADC_AND_OUTPUTS.get((n_adc, n_out))
    if layout is None:
        layout = _ADC_AND_OUTPUTS[n_adc, n_out] = struct.Struct(f"<{n_adc}H{n_out}h")
    values = layout.unpack_from(body, off)
    adc, applied = values[:n_adc], values[n_adc:]
    return SensorFrame(
        seq=seq,
        t_us=t_us,
        cmd_tick=cmd_tick,
        state=wd,
        estop=estop,
        switches=switches,
        counts=tuple(counts),
        adc=adc,
        applied=applied,
        delta_bits=bits,
    )


def decode_frame(encoded: bytes) -> Frame:
    """The frame of one COBS-encoded chunk (the bytes between two delimiters).

    Raises
    ------
    ProtocolError
        ``"cobs"``, ``"short"``, ``"crc"``, ``"unknown_type"`` or ``"layout"``.
    """
    raw = cobs_decode(encoded)
    if len(raw) < 3:
        raise ProtocolError("short", f"{len(raw)} bytes: no room for a type and a CRC")
    body, crc = raw[:-2], int.from_bytes(raw[-2:], "little")
    if crc16(body) != crc:
        raise ProtocolError("crc", f"CRC 0x{crc:04x}, the body's is 0x{crc16(body):04x}")
    return decode_body(body)


#: What a :class:`FrameDecoder` counts: good frames, each kind of bad chunk, chunks too
#: long to be a frame, bytes thrown away, and recoveries (a good frame after bad data).
DECODER_COUNTERS = (
    "frames",
    "cobs_errors",
    "short_frames",
    "crc_errors",
    "unknown_types",
    "layout_errors",
    "oversize",
    "bytes_dropped",
    "resyncs",
)
_KIND_COUNTER = {
    "cobs": "cobs_errors",
    "short": "short_frames",
    "crc": "crc_errors",
    "unknown_type": "unknown_types",
    "layout": "layout_errors",
}


class FrameDecoder:
    """Frames from a byte stream read in any pieces; never raises on bad input.

    Every chunk between two delimiters is a candidate frame: a bad one is dropped and
    counted by kind (:data:`DECODER_COUNTERS`), and the next delimiter starts afresh. A
    run without a delimiter longer than any frame is dropped as ``oversize`` up to the
    next delimiter. ``resyncs`` counts the good frames that followed bad data.

    Parameters
    ----------
    max_encoded : int
        Longest chunk taken for a frame [bytes].
    decode : callable, optional
        A chunk to its frame, raising :class:`ProtocolError` as :func:`decode_frame`
        does (which it is by default): the serial backend passes the compiled one,
        :class:`pendulab.devices.c_core.CSensorDecoder`.
    """

    def __init__(
        self, max_encoded: int = MAX_ENCODED, decode: Callable[[bytes], Frame] | None = None
    ) -> None:
        self.max_encoded = max_encoded
        self._decode = decode or decode_frame
        self.counters: dict[str, int] = dict.fromkeys(DECODER_COUNTERS, 0)
        self._buf = bytearray()
        self._skipping = False  # inside an oversize run: drop up to the next delimiter
        self._after_bad = False

    def feed(self, data: bytes) -> list[Frame]:
        """The frames completed by ``data``, in order."""
        out: list[Frame] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            end = buf.find(0, start)
            if end < 0:
                break
            chunk = bytes(buf[start:end])
            start = end + 1
            if self._skipping:
                self._skipping = False
                self.counters["bytes_dropped"] += len(chunk) + 1
                continue
            if chunk:
                frame = self._chunk(chunk)
                if frame is not None:
                    out.append(frame)
        del buf[:start]
        if len(buf) > self.max_encoded:
            self.counters["oversize"] += 1
            self.counters["bytes_dropped"] += len(buf)
            buf.clear()
            self._skipping = True
            self._after_bad = True
        return out

    def reset(self) -> None:
        """Forget a partial frame (a new connection), keeping the counters."""
        self._buf.clear()
        self._skipping = False

    def _chunk(self, chunk: bytes) -> Frame | None:
        c = self.counters
        if len(chunk) > self.max_encoded:
            c["oversize"] += 1
        else:
            try:
                frame = self._decode(chunk)
            except ProtocolError as exc:
                c[_KIND_COUNTER[exc.kind]] += 1
            else:
                c["frames"] += 1
                if self._after_bad:
                    c["resyncs"] += 1
                    self._after_bad = False
                return frame
        c["bytes_dropped"] += len(chunk) + 1
        self._after_bad = True
        return None

    @property
    def errors(self) -> int:
        """Bad chunks of every kind so far."""
        c = self.counters
        return sum(c[k] for k in (*_KIND_COUNTER.values(), "oversize"))
