"""The reference firmware's portable C core, loaded with ctypes.

``deploy/firmware`` holds the I/O board's firmware: a portable core (the protocol,
framing, the device watchdog, commands, CAPABILITIES and SENSOR frames) and a thin
STM32F103 layer. ``make host`` builds the core for this machine as
``deploy/firmware/build/libpendulab_fw.so``; this module loads it and offers:

* :class:`CDeviceCore`, the firmware's logic with the interface of
  :class:`~pendulab.devices.device.DeviceCore`, so that the device emulator runs the C code
  of the protocol (``DeviceEmulator(..., core="c")``, ``python -m
  pendulab.devices.device --core c``) with the Python plant behind its board interface;
* :func:`encode_frame`, :func:`decode_chunk` and :class:`CFrameDecoder`: the C framing
  and layouts as Python frames, to hold the two implementations to each other;
* :class:`CSensorDecoder`: the host's receive path in C (``host/pl_link.c``), a SENSOR
  chunk to its frame in one call, which the serial backend uses when the library is
  there.

The library is found at ``$PENDULAB_FW_LIB`` when set, else in the repository's
``deploy/firmware/build/``, and built there with ``make host`` when it is missing or
older than its sources (gcc and make needed; :class:`CCoreUnavailableError` says what
is missing otherwise). A library built from other sources than this module mirrors
(struct sizes, protocol version) is refused by name.
"""

from __future__ import annotations

import ctypes
import dataclasses
import fcntl
import functools
import os
import shutil
import struct
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pendulab.devices.protocol import (
    DECODER_COUNTERS,
    MAX_ADCS,
    MAX_BODY,
    MAX_ENCODED,
    MAX_ENCODERS,
    MAX_OUTPUTS,
    MAX_SUB_SAMPLES,
    PROTOCOL_VERSION,
    UNITS,
    WATCHDOG_STATES,
    AdcInfo,
    Capabilities,
    Command,
    DeviceIdentity,
    EncoderInfo,
    Frame,
    FrameType,
    Hello,
    OutputInfo,
    ProtocolError,
    Rearm,
    SensorFrame,
    Status,
    StatusCode,
    WatchdogState,
)
from pendulab.devices.protocol import decode_frame as protocol_decode_frame

if TYPE_CHECKING:
    from pendulab.devices.device import Board

#: Environment variable naming a built library to load instead of the repository's.
ENV_LIB = "PENDULAB_FW_LIB"
#: The firmware's folder in a source checkout (the editable install's layout).
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "deploy" / "firmware"
LIB_NAME = "libpendulab_fw.so"
MAX_WIRE = MAX_ENCODED + 2
#: The C core's result codes (pl_protocol.h) as protocol.py's ProtocolError kinds.
KINDS = {1: "cobs", 2: "short", 3: "crc", 4: "unknown_type", 5: "layout"}
#: What the C device counts besides DeviceCore's counters.
DEVICE_COUNTERS = (
    "hellos", "commands", "valid_commands", "bad_commands", "rearms", "watchdog_trips",
    "no_session", "sample_slips", "tx_dropped",
)  # fmt: skip
#: Bytes handed to the core per call: its answers to them always fit its out buffer.
_RX_PIECE = 256
_U8, _U16, _U32, _I16, _I32 = (
    ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_int16, ctypes.c_int32,
)  # fmt: skip


class CCoreUnavailableError(RuntimeError):
    """The C core library cannot be found, built or used; the message says why."""


# ---------------------------------------------------------------------------- structs
# Mirrors of pl_protocol.h, pl_device.h and host/pl_host.c; pl_abi() checks the sizes.


class PlAdcInfo(ctypes.Structure):
    _fields_ = (
        ("bits", _U8), ("unit", _U8), ("flags", _U8), ("full_scale", ctypes.c_double),
        ("offset", ctypes.c_double),
    )  # fmt: skip


class PlOutputInfo(ctypes.Structure):
    _fields_ = (("unit", _U8), ("scale", ctypes.c_double), ("minimum", _I16), ("maximum", _I16))


class PlConfig(ctypes.Structure):
    _fields_ = (
        ("protocol_version", _U16), ("device_id", _U8 * 16), ("firmware", _U8 * 16),
        ("rig", _U8 * 8), ("tick_us", _U32), ("sample_hz", _U32), ("sub_samples", _U8),
        ("flags", _U8), ("n_switches", _U8), ("watchdog_ms", _U16),
        ("watchdog_min_ms", _U16), ("watchdog_max_ms", _U16), ("n_encoders", _U8),
        ("counts_per_rev", _U32 * MAX_ENCODERS), ("n_adcs", _U8),
        ("adcs", PlAdcInfo * MAX_ADCS), ("n_outputs", _U8),
        ("outputs", PlOutputInfo * MAX_OUTPUTS),
    )  # fmt: skip


class PlSensor(ctypes.Structure):
    _fields_ = (
        ("seq", _U32), ("t_us", _U32), ("cmd_tick", _U32), ("state", _U8), ("estop", _U8),
        ("switches", _U8), ("n_encoders", _U8), ("n_sub", _U8), ("n_adcs", _U8),
        ("n_outputs", _U8), ("delta_bits", _U8), ("adc", _U16 * MAX_ADCS),
        ("applied", _I16 * MAX_OUTPUTS), ("counts", ctypes.POINTER(_I32)),
        ("stride", _U16), ("max_rows", _U16),
    )  # fmt: skip


class PlStatus(ctypes.Structure):
    _fields_ = (
        ("code", _U8), ("state", _U8), ("estop", _U8), ("seq", _U32), ("ref", _U32),
        ("rx_crc_errors", _U32), ("rx_frame_errors", _U32), ("bad_commands", _U32),
        ("watchdog_trips", _U32), ("detail", _I32),
    )  # fmt: skip


class PlCommand(ctypes.Structure):
    _fields_ = (("seq", _U32), ("tick", _U32), ("n_outputs", _U8), ("outputs", _I16 * MAX_OUTPUTS))


class PlHello(ctypes.Structure):
    _fields_ = (("protocol_version", _U16), ("nonce", _U32))


class PlRearm(ctypes.Structure):
    _fields_ = (("seq", _U32), ("watchdog_ms", _U16))


class PlDecoderCounters(ctypes.Structure):
    _fields_ = tuple((name, _U32) for name in DECODER_COUNTERS)


class PlDeviceCounters(ctypes.Structure):
    _fields_ = tuple((name, _U32) for name in DEVICE_COUNTERS)


class PlHostInfo(ctypes.Structure):
    _fields_ = (
        ("state", _U32), ("session", _U32), ("watching", _U32), ("advance", _U32),
        ("watchdog_ms", _U32), ("k", _U32), ("estop_pressed", _U32),
        ("counters", PlDeviceCounters), ("decoder", PlDecoderCounters),
    )  # fmt: skip


_ABI = (
    PROTOCOL_VERSION, ctypes.sizeof(PlConfig), ctypes.sizeof(PlSensor),
    ctypes.sizeof(PlStatus), ctypes.sizeof(PlCommand), ctypes.sizeof(PlHello),
    ctypes.sizeof(PlRearm), ctypes.sizeof(PlDecoderCounters), ctypes.sizeof(PlHostInfo),
)  # fmt: skip

# ---------------------------------------------------------------------------- loading


def library_path() -> Path:
    """Where the library is looked for: ``$PENDULAB_FW_LIB``, or the build folder."""
    env = os.environ.get(ENV_LIB)
    return Path(env) if env else FIRMWARE_DIR / "build" / LIB_NAME


def _sources(fw: Path) -> list[Path]:
    return [
        *sorted((fw / "core").glob("*.[ch]")),
        *sorted((fw / "host").glob("*.c")),
        fw / "Makefile",
    ]


def build_library(firmware_dir: Path | None = None) -> Path:
    """``make host`` in ``firmware_dir`` (the repository's ``deploy/firmware``) when the
    library is missing or older than its sources (one build at a time across
    processes); the library's path.

    Raises
    ------
    CCoreUnavailableError
        No firmware sources here, no gcc or make, or the build failed (its output).
    """
    fw = firmware_dir or FIRMWARE_DIR
    lib = fw / "build" / LIB_NAME
    if not (fw / "Makefile").is_file():
        raise CCoreUnavailableError(
            f"the C core library {lib} is missing and there are no firmware sources to "
            f"build it from (an installed package): set {ENV_LIB} to a built library"
        )
    missing = [tool for tool in ("make", "gcc") if shutil.which(tool) is None]
    if missing and not lib.is_file():
        raise CCoreUnavailableError(
            f"the C core library {lib} is missing and cannot be built: no "
            f"{' or '.join(missing)} on PATH (Debian: apt-get install gcc make), or set "
            f"{ENV_LIB} to a built library"
        )
    if missing:
        return lib  # built before; cannot check it is current without the tools
    lib.parent.mkdir(parents=True, exist_ok=True)
    with open(lib.parent / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # parallel test workers: one make at a time
        newest = max(p.stat().st_mtime for p in _sources(fw) if p.exists())
        if lib.is_file() and lib.stat().st_mtime >= newest:
            return lib
        run = subprocess.run(
            ["make", "-C", str(fw), "host"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        if run.returncode != 0 or not lib.is_file():
            tail = (run.stdout + run.stderr).strip().splitlines()[-15:]
            raise CCoreUnavailableError(
                f"make -C {fw} host failed (status {run.returncode}):\n" + "\n".join(tail)
            )
    return lib


def _declare(lib: ctypes.CDLL) -> None:
    vp, sz, p = ctypes.c_void_p, ctypes.c_size_t, ctypes.POINTER
    sig: dict[str, tuple[Any, list[Any]]] = {
        "pl_firmware_version": (ctypes.c_char_p, []),
        "pl_abi": (_U32, [p(_U32), _U32]),
        "pl_crc16": (_U16, [vp, sz]),
        "pl_cobs_encode": (sz, [vp, sz, vp]),
        "pl_cobs_decode": (ctypes.c_int, [vp, sz, vp, p(sz)]),
        "pl_frame_wrap": (sz, [vp, sz, vp]),
        "pl_unwrap": (ctypes.c_int, [vp, sz, p(sz)]),
        "pl_check_body": (ctypes.c_int, [vp, sz]),
        "pl_build_hello": (sz, [vp, p(PlHello)]),
        "pl_build_command": (sz, [vp, p(PlCommand)]),
        "pl_build_rearm": (sz, [vp, p(PlRearm)]),
        "pl_build_status": (sz, [vp, p(PlStatus)]),
        "pl_build_sensor": (sz, [vp, p(PlSensor)]),
        "pl_build_caps": (sz, [vp, p(PlConfig), _U32, _U32]),
        "pl_parse_hello": (ctypes.c_int, [vp, sz, p(PlHello)]),
        "pl_parse_command": (ctypes.c_int, [vp, sz, p(PlCommand)]),
        "pl_parse_rearm": (ctypes.c_int, [vp, sz, p(PlRearm)]),
        "pl_parse_status": (ctypes.c_int, [vp, sz, p(PlStatus)]),
        "pl_parse_sensor": (ctypes.c_int, [vp, sz, p(PlSensor)]),
        "pl_parse_caps": (ctypes.c_int, [vp, sz, p(PlConfig), p(_U32), p(_U32), p(ctypes.c_int)]),
        "pl_decoder_size": (sz, []),
        "pl_decoder_init": (None, [vp]),
        "pl_decoder_reset": (None, [vp]),
        "pl_decoder_feed": (sz, [vp, vp, sz, vp, sz, p(_U32), sz]),
        "pl_host_size": (sz, []),
        "pl_host_init": (ctypes.c_int, [vp, p(PlConfig), _U32]),
        "pl_host_rx": (None, [vp, vp, sz]),
        "pl_host_tick_begin": (None, [vp, p(_I16)]),
        "pl_host_tick_end": (None, [vp, p(_I32), p(_U16), _U8]),
        "pl_host_trip": (None, [vp, _U32]),
        "pl_host_set_estop": (None, [vp, ctypes.c_int]),
        "pl_host_info_get": (None, [vp, p(PlHostInfo)]),
        "pl_host_out": (p(_U8), [vp, p(_U32), p(_U32), p(p(_U32))]),
        "pl_host_clear": (None, [vp]),
        "pl_link_fields": (_U32, []),
        "pl_link_sensor": (ctypes.c_int, [ctypes.c_char_p, sz, vp, vp, sz]),
    }
    for name, (restype, argtypes) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes


def open_library(path: Path | None = None) -> ctypes.CDLL:
    """Load and check the C core library at ``path`` (by default: ``$PENDULAB_FW_LIB``,
    else the repository's build, built first if need be).

    Raises
    ------
    CCoreUnavailableError
        Not found, not buildable, not loadable, or built from other sources.
    """
    if path is None:
        path = library_path()
        if os.environ.get(ENV_LIB):
            if not path.is_file():
                raise CCoreUnavailableError(f"{ENV_LIB}={path}: no such file")
        else:
            path = build_library()
    elif not path.is_file():
        raise CCoreUnavailableError(f"the C core library {path}: no such file")
    try:
        lib = ctypes.CDLL(str(path))
        _declare(lib)
    except (OSError, AttributeError) as exc:
        raise CCoreUnavailableError(f"cannot load the C core {path}: {exc}") from None
    sizes = (_U32 * 16)()
    n = lib.pl_abi(sizes, 16)
    if tuple(sizes[:n]) != _ABI:
        raise CCoreUnavailableError(
            f"the C core {path} does not match pendulab.devices.c_core (protocol version "
            f"and struct sizes {tuple(sizes[:n])}, expected {_ABI}): rebuild it with "
            f"make -C {FIRMWARE_DIR} host"
        )
    return lib


@functools.cache
def load() -> ctypes.CDLL:
    """The C core library of this process (:func:`open_library`, once)."""
    return open_library()


def firmware_version() -> str:
    """The C core's firmware version (``PL_FIRMWARE_VERSION``)."""
    return load().pl_firmware_version().decode("ascii")


# ---------------------------------------------------------------------------- conversions


def _put_text(field: Any, text: str, width: int, name: str) -> None:
    raw = text.encode("ascii")
    if len(raw) > width:
        raise ValueError(f"{name} {text!r} is longer than {width} ASCII bytes")
    ctypes.memmove(field, raw.ljust(width, b"\x00"), width)


def _get_text(field: Any) -> str:
    return bytes(field).rstrip(b"\x00").decode("ascii", errors="replace")


def config_from_caps(caps: Capabilities) -> PlConfig:
    """The C core's configuration announcing ``caps`` (its nonce aside)."""
    if max(len(caps.encoders), len(caps.adcs), len(caps.outputs)) > MAX_ENCODERS:
        raise ValueError("CAPABILITIES: at most 8 encoders, ADC channels and outputs each")
    c = PlConfig()
    c.protocol_version = caps.protocol_version
    _put_text(c.device_id, caps.device_id, 16, "device_id")
    _put_text(c.firmware, caps.firmware, 16, "firmware")
    _put_text(c.rig, caps.rig, 8, "rig")
    c.tick_us, c.sample_hz, c.sub_samples = caps.tick_us, caps.sample_hz, caps.sub_samples
    c.flags = (0x01 if caps.estop else 0) | (0x02 if caps.lockstep else 0)
    c.n_switches = caps.n_switches
    c.watchdog_ms, c.watchdog_min_ms = caps.watchdog_ms, caps.watchdog_min_ms
    c.watchdog_max_ms = caps.watchdog_max_ms
    c.n_encoders = len(caps.encoders)
    for i, e in enumerate(caps.encoders):
        c.counts_per_rev[i] = e.counts_per_rev
    c.n_adcs = len(caps.adcs)
    for i, a in enumerate(caps.adcs):
        c.adcs[i] = PlAdcInfo(
            a.bits, UNITS.index(a.unit), 0x01 if a.wraps else 0, a.full_scale, a.offset
        )
    c.n_outputs = len(caps.outputs)
    for i, o in enumerate(caps.outputs):
        c.outputs[i] = PlOutputInfo(UNITS.index(o.unit), o.scale, o.minimum, o.maximum)
    # ctypes wraps what does not fit without a word: read it back (repr: a NaN scale).
    back = caps_from_config(c, caps.nonce, caps.boot_id)
    for name in (f.name for f in dataclasses.fields(caps)):
        if repr(getattr(back, name)) != repr(getattr(caps, name)):
            raise ValueError(f"CAPABILITIES {name} = {getattr(caps, name)} does not fit its layout")
    return c


def caps_from_config(c: PlConfig, nonce: int, boot_id: int) -> Capabilities:
    """The frame a configuration announces."""
    return Capabilities(
        protocol_version=c.protocol_version,
        nonce=nonce,
        boot_id=boot_id,
        device_id=_get_text(c.device_id),
        firmware=_get_text(c.firmware),
        rig=_get_text(c.rig),
        tick_us=c.tick_us,
        sample_hz=c.sample_hz,
        sub_samples=c.sub_samples,
        estop=bool(c.flags & 0x01),
        lockstep=bool(c.flags & 0x02),
        n_switches=c.n_switches,
        watchdog_ms=c.watchdog_ms,
        watchdog_min_ms=c.watchdog_min_ms,
        watchdog_max_ms=c.watchdog_max_ms,
        encoders=tuple(EncoderInfo(c.counts_per_rev[i]) for i in range(c.n_encoders)),
        adcs=tuple(
            AdcInfo(a.bits, UNITS[a.unit], a.full_scale, a.offset, bool(a.flags & 0x01))
            for a in c.adcs[: c.n_adcs]
        ),
        outputs=tuple(
            OutputInfo(UNITS[o.unit], o.scale, o.minimum, o.maximum)
            for o in c.outputs[: c.n_outputs]
        ),
    )


def _wrap32(v: int) -> int:
    return ((int(v) + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000


# ---------------------------------------------------------------------------- frames


def _checked(struct: ctypes.Structure, frame: Frame) -> ctypes.Structure:
    """``struct`` if every field holds the frame's value: ctypes wraps an integer that
    does not fit its C type without a word, and a frame's field must not be changed."""
    for name, *_ in struct._fields_:
        if not hasattr(frame, name) or name in ("counts", "state", "code"):
            continue
        want, got = getattr(frame, name), getattr(struct, name)
        if isinstance(want, tuple):
            got = tuple(got[: len(want)])
        if got != want:
            raise ValueError(f"{type(frame).__name__} {name} = {want} does not fit its layout")
    return struct


def encode_body(frame: Frame) -> bytes:
    """A frame's body built by the C core (no CRC).

    Raises
    ------
    ValueError
        The C core refused a field (too many values, a delta width that cannot hold the
        deltas, a body over the limit).
    TypeError
        A frame the firmware does not build (the bare identity of another version).
    """
    lib = load()
    body = ctypes.create_string_buffer(MAX_BODY + 2)
    if isinstance(frame, Hello):
        h = _checked(PlHello(frame.protocol_version, frame.nonce), frame)
        n = lib.pl_build_hello(body, h)
    elif isinstance(frame, Command):
        if len(frame.outputs) > MAX_OUTPUTS:
            raise ValueError(f"COMMAND outputs: {len(frame.outputs)} > {MAX_OUTPUTS}")
        c = PlCommand(frame.seq, frame.tick, len(frame.outputs))
        c.outputs[: len(frame.outputs)] = frame.outputs
        n = lib.pl_build_command(body, _checked(c, frame))
    elif isinstance(frame, Rearm):
        n = lib.pl_build_rearm(body, _checked(PlRearm(frame.seq, frame.watchdog_ms), frame))
    elif isinstance(frame, Status):
        s = PlStatus(
            int(frame.code), int(frame.state), int(frame.estop), frame.seq, frame.ref,
            frame.rx_crc_errors, frame.rx_frame_errors, frame.bad_commands,
            frame.watchdog_trips, frame.detail,
        )  # fmt: skip
        n = lib.pl_build_status(body, _checked(s, frame))
    elif isinstance(frame, SensorFrame):
        n = lib.pl_build_sensor(body, _checked(_sensor_struct(frame), frame))
    elif isinstance(frame, Capabilities):
        for name in ("nonce", "boot_id"):
            if not 0 <= getattr(frame, name) <= 0xFFFF_FFFF:
                raise ValueError(f"CAPABILITIES {name} = {getattr(frame, name)} is not 32 bits")
        n = lib.pl_build_caps(body, config_from_caps(frame), frame.nonce, frame.boot_id)
    else:
        raise TypeError(f"the C core does not build {type(frame).__name__}")
    if n == 0:
        raise ValueError(f"{type(frame).__name__}: the C core refused a field of {frame}")
    return body.raw[:n]


def _sensor_struct(f: SensorFrame) -> PlSensor:
    n_enc = len(f.counts)
    n_sub = len(f.counts[0]) if n_enc else 0
    if n_enc > MAX_ENCODERS or len(f.adc) > MAX_ADCS or len(f.applied) > MAX_OUTPUTS:
        raise ValueError("SENSOR: at most 8 encoders, ADC channels and outputs each")
    if any(len(row) != n_sub for row in f.counts) or n_sub > MAX_SUB_SAMPLES:
        raise ValueError(f"SENSOR counts: {n_sub} sub-samples a row, rows alike, at most 200")
    counts = (_I32 * max(1, n_enc * n_sub))(*(_wrap32(c) for row in f.counts for c in row))
    s = PlSensor(
        f.seq, f.t_us, f.cmd_tick, int(f.state), int(f.estop), f.switches, n_enc, n_sub,
        len(f.adc), len(f.applied), f.delta_bits,
    )  # fmt: skip
    s.adc[: len(f.adc)] = f.adc
    s.applied[: len(f.applied)] = f.applied
    s.counts = ctypes.cast(counts, ctypes.POINTER(_I32))
    s.stride, s.max_rows = max(1, n_sub), max(1, n_enc)
    s._keep = counts  # type: ignore[attr-defined]  # the buffer lives with the struct
    return s


def encode_frame(frame: Frame) -> bytes:
    """A frame as the C core puts it on the line: ``0x00 COBS(body CRC16-LE) 0x00``."""
    raw = encode_body(frame)
    n = len(raw)
    body = ctypes.create_string_buffer(raw, MAX_BODY + 2)
    wire = ctypes.create_string_buffer(MAX_WIRE)
    m = load().pl_frame_wrap(body, n, wire)
    if m == 0:
        raise ValueError(f"{type(frame).__name__}: {n + 2} bytes > {MAX_BODY}")
    return wire.raw[:m]


def decode_body(body: bytes) -> Frame:
    """The frame of a body (CRC removed), as the C core parses it.

    Raises
    ------
    ProtocolError
        The C core's kind: ``"short"``, ``"unknown_type"`` or ``"layout"``.
    """
    lib = load()
    n = len(body)
    buf = ctypes.create_string_buffer(bytes(body), max(1, n))
    kind = lib.pl_check_body(buf, n)
    if kind:
        raise ProtocolError(KINDS[kind], f"refused by the C core ({n} bytes)")
    t = body[0]
    if t == FrameType.HELLO:
        h = PlHello()
        lib.pl_parse_hello(buf, n, h)
        return Hello(h.protocol_version, h.nonce)
    if t == FrameType.COMMAND:
        c = PlCommand()
        lib.pl_parse_command(buf, n, c)
        if c.n_outputs > MAX_OUTPUTS:
            raise ProtocolError("layout", f"COMMAND: {c.n_outputs} outputs, the C core keeps 8")
        return Command(c.seq, c.tick, tuple(c.outputs[: c.n_outputs]))
    if t == FrameType.REARM:
        r = PlRearm()
        lib.pl_parse_rearm(buf, n, r)
        return Rearm(r.seq, r.watchdog_ms)
    if t == FrameType.STATUS:
        s = PlStatus()
        lib.pl_parse_status(buf, n, s)
        return Status(
            StatusCode(s.code), WatchdogState(s.state), bool(s.estop), s.seq, s.ref,
            s.rx_crc_errors, s.rx_frame_errors, s.bad_commands, s.watchdog_trips, s.detail,
        )  # fmt: skip
    if t == FrameType.SENSOR:
        counts = (_I32 * (MAX_ENCODERS * MAX_SUB_SAMPLES))()
        f = PlSensor()
        f.counts = ctypes.cast(counts, ctypes.POINTER(_I32))
        f.stride, f.max_rows = MAX_SUB_SAMPLES, MAX_ENCODERS
        lib.pl_parse_sensor(buf, n, f)
        rows = tuple(
            tuple(counts[e * MAX_SUB_SAMPLES : e * MAX_SUB_SAMPLES + f.n_sub])
            for e in range(f.n_encoders)
        )
        return SensorFrame(
            seq=f.seq, t_us=f.t_us, cmd_tick=f.cmd_tick, state=WatchdogState(f.state),
            estop=bool(f.estop), switches=f.switches, counts=rows,
            adc=tuple(f.adc[: f.n_adcs]), applied=tuple(f.applied[: f.n_outputs]),
            delta_bits=f.delta_bits,
        )  # fmt: skip
    cfg, nonce, boot, only = PlConfig(), _U32(), _U32(), ctypes.c_int()
    lib.pl_parse_caps(buf, n, cfg, nonce, boot, only)
    if only.value:
        return DeviceIdentity(
            cfg.protocol_version, nonce.value, boot.value, _get_text(cfg.device_id),
            _get_text(cfg.firmware),
        )  # fmt: skip
    return caps_from_config(cfg, nonce.value, boot.value)


def decode_chunk(chunk: bytes) -> Frame:
    """The frame of one COBS-encoded chunk (between two delimiters), by the C core.

    Raises
    ------
    ProtocolError
        ``"cobs"``, ``"short"``, ``"crc"``, ``"unknown_type"`` or ``"layout"``.
    """
    n = len(chunk)
    buf = ctypes.create_string_buffer(bytes(chunk), max(1, n))
    body_len = ctypes.c_size_t()
    kind = load().pl_unwrap(buf, n, body_len)
    if kind:
        raise ProtocolError(KINDS[kind], f"refused by the C core ({n} bytes)")
    return decode_body(buf.raw[: body_len.value])


class CFrameDecoder:
    """The C core's streaming decoder (``pl_decoder``) behind
    :class:`~pendulab.devices.protocol.FrameDecoder`'s interface: ``feed`` returns the
    frames completed, ``counters`` has the same names."""

    def __init__(self) -> None:
        self._lib = load()
        self._dec = ctypes.create_string_buffer(self._lib.pl_decoder_size())
        self._lib.pl_decoder_init(self._dec)
        self._counters = ctypes.cast(self._dec, ctypes.POINTER(PlDecoderCounters)).contents

    def feed(self, data: bytes) -> list[Frame]:
        """The frames completed by ``data``, in order."""
        n = len(data)
        # Room for every frame this feed can end: each ends at a delimiter in it, and
        # their bodies are shorter than their chunks (the first one's partly buffered).
        cap = n + MAX_ENCODED
        bodies = ctypes.create_string_buffer(cap)
        ends = (_U32 * (n + 1))()
        found = self._lib.pl_decoder_feed(self._dec, data, n, bodies, cap, ends, n + 1)
        out, start = [], 0
        for i in range(found):
            out.append(decode_body(bodies.raw[start : ends[i]]))
            start = ends[i]
        return out

    def reset(self) -> None:
        """Forget a partial frame, keeping the counters."""
        self._lib.pl_decoder_reset(self._dec)

    @property
    def counters(self) -> dict[str, int]:
        """:data:`~pendulab.devices.protocol.DECODER_COUNTERS` by name."""
        return {name: getattr(self._counters, name) for name in DECODER_COUNTERS}


class CSensorDecoder:
    """The serial backend's receive path in C (``host/pl_link.c``): a chunk of a SENSOR
    frame to its :class:`~pendulab.devices.protocol.SensorFrame` in one call.

    Called as :func:`pendulab.devices.protocol.decode_frame` is (the ``decode`` of a
    :class:`~pendulab.devices.protocol.FrameDecoder`) and giving equal frames. Only a
    good SENSOR chunk is decoded in C; any other frame, and any bad chunk, goes to the
    Python decoder, whose :class:`~pendulab.devices.protocol.ProtocolError` names what is
    wrong (so the counters and the words are the same either way).
    """

    def __init__(self) -> None:
        lib = load()
        self._call = lib.pl_link_sensor
        n_fields = lib.pl_link_fields()
        if n_fields != _LINK_HEAD + MAX_ADCS + MAX_OUTPUTS:
            raise CCoreUnavailableError(
                f"the C core's receive path has {n_fields} fields, this module reads "
                f"{_LINK_HEAD + MAX_ADCS + MAX_OUTPUTS}: rebuild it with make -C "
                f"{FIRMWARE_DIR} host"
            )
        self._fields = (ctypes.c_int64 * n_fields)()
        self._head = struct.Struct(f"<{n_fields}q")
        self._capacity = MAX_ENCODERS * MAX_SUB_SAMPLES
        self._counts = (_I32 * self._capacity)()
        # Read through byte views made once (a view of a ctypes array per call costs
        # about as much as the C call), the rows cut by slices made once per layout.
        self._fields_view = memoryview(self._fields).cast("B")
        self._counts_view = memoryview(self._counts).cast("B")
        self._layouts: dict[tuple[int, int], tuple[struct.Struct, tuple[slice, ...]]] = {}

    def __call__(self, chunk: bytes) -> Frame:
        if self._call(chunk, len(chunk), self._fields, self._counts, self._capacity):
            return protocol_decode_frame(chunk)  # not a good SENSOR: the words of Python's
        f = self._head.unpack_from(self._fields_view)
        n_enc, n_sub, n_adc, n_out = f[6], f[7], f[8], f[9]
        counts: tuple[tuple[int, ...], ...] = ()
        if n_enc and n_sub:
            layout = self._layouts.get((n_enc, n_sub))
            if layout is None:
                total = n_enc * n_sub
                layout = self._layouts[n_enc, n_sub] = (
                    struct.Struct(f"<{total}i"),
                    tuple(slice(i, i + n_sub) for i in range(0, total, n_sub)),
                )
            rows, cuts = layout
            counts = tuple(map(rows.unpack_from(self._counts_view).__getitem__, cuts))
        applied = _LINK_HEAD + MAX_ADCS
        return SensorFrame(
            f[0], f[1], f[2], WATCHDOG_STATES[f[3]], bool(f[4]), f[5], counts,
            f[_LINK_HEAD : _LINK_HEAD + n_adc], f[applied : applied + n_out], f[10],
        )  # fmt: skip


#: The header fields of pl_link_sensor before the ADC codes and the outputs.
_LINK_HEAD = 11


# ---------------------------------------------------------------------------- the device


class CDeviceCore:
    """The firmware's logic in C (``pl_device``) with the interface of
    :class:`~pendulab.devices.device.DeviceCore`: frames in, frames out, one tick per
    :meth:`tick`.

    The Python board is the hardware: each tick the core applies its outputs (handed to
    ``board.step`` in their units), and the board's readings (every encoder sub-sample,
    the ADC codes, the switch bits) go back through the core's board interface to its
    SENSOR frame. Everything in between (framing, CRC, COBS, sessions, commands, the
    watchdog, the STATUS reports) is the C code that runs on the STM32.

    Parameters
    ----------
    board : Board
        The emulated rig.
    caps : Capabilities
        What the device announces (its nonce is the HELLO's).

    Raises
    ------
    ValueError
        A configuration the C core refuses (its limits), or text that is not ASCII.
    CCoreUnavailableError
        No usable library.
    """

    def __init__(self, board: Board, caps: Capabilities) -> None:
        self._lib = lib = load()
        self.board = board
        self.caps = caps
        self.tick_us = caps.tick_us
        self._cfg = config_from_caps(caps)
        self._h = ctypes.create_string_buffer(lib.pl_host_size())
        if lib.pl_host_init(self._h, self._cfg, caps.boot_id) != 0:
            raise ValueError(
                f"the C core refuses this device's configuration ({caps.rig}: "
                f"{len(caps.encoders)} encoders x {caps.sub_samples} sub-samples, tick "
                f"{caps.tick_us} us, watchdog {caps.watchdog_min_ms}-{caps.watchdog_max_ms} "
                f"ms around {caps.watchdog_ms} ms)"
            )
        self._n_sub = caps.sub_samples
        self._outputs = (_I16 * MAX_OUTPUTS)()
        self._counts = (_I32 * max(1, len(caps.encoders) * caps.sub_samples))()
        self._adc = (_U16 * MAX_ADCS)()
        self._len, self._n = _U32(), _U32()
        self._ends = ctypes.POINTER(_U32)()

    # ------------------------------------------------------------------ frames

    def _take(self) -> list[bytes]:
        ptr = self._lib.pl_host_out(self._h, self._len, self._n, self._ends)
        n = self._n.value
        if n == 0:
            return []
        data = ctypes.string_at(ptr, self._len.value)
        ends = self._ends[:n]
        self._lib.pl_host_clear(self._h)
        return [data[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]

    def receive(self, data: bytes) -> list[bytes]:
        """Bytes from the host; the frames to send back at once."""
        out: list[bytes] = []
        for i in range(0, len(data), _RX_PIECE):
            piece = bytes(data[i : i + _RX_PIECE])
            self._lib.pl_host_rx(self._h, piece, len(piece))
            out += self._take()
        return out

    def tick(self) -> list[bytes]:
        """One tick: the core's outputs to the board, the board's step, its readings
        back to the core; the frames it sent (SENSOR, and STATUS for what happened)."""
        lib = self._lib
        lib.pl_host_tick_begin(self._h, self._outputs)
        outs = self.caps.outputs
        values = [o.value(self._outputs[i]) for i, o in enumerate(outs)]
        counts, adc, switches = self.board.step(values)
        n_sub, buf = self._n_sub, self._counts
        for e, row in enumerate(counts):
            for j, c in enumerate(row):
                buf[e * n_sub + j] = _wrap32(c)
        for i, code in enumerate(adc):
            self._adc[i] = code
        lib.pl_host_tick_end(self._h, buf, self._adc, int(switches) & 0xFF)
        return self._take()

    def trip(self, since_ms: float) -> list[bytes]:
        """Latch the watchdog: outputs 0 until REARM (frames to send)."""
        self._lib.pl_host_trip(self._h, max(0, min(round(since_ms), 0xFFFF_FFFF)))
        return self._take()

    # ------------------------------------------------------------------ state

    def _get(self) -> PlHostInfo:
        info = PlHostInfo()  # one per call: the device's thread and a test's both read
        self._lib.pl_host_info_get(self._h, info)
        return info

    @property
    def state(self) -> WatchdogState:
        """The watchdog's state."""
        return WatchdogState(self._get().state)

    @property
    def session(self) -> bool:
        return bool(self._get().session)

    @property
    def watching(self) -> bool:
        """The watchdog runs: armed, and a valid command came since."""
        return bool(self._get().watching)

    @property
    def advance(self) -> bool:
        """Lockstep: a valid command answering the last SENSOR frame came."""
        return bool(self._get().advance)

    @property
    def watchdog_ms(self) -> int:
        return int(self._get().watchdog_ms)

    @property
    def k(self) -> int:
        """Ticks done (wrapping at 32 bits): the seq of the next SENSOR frame."""
        return int(self._get().k)

    @property
    def counters(self) -> dict[str, int]:
        """:data:`DEVICE_COUNTERS` by name (``DeviceCore.counters`` and the board's)."""
        c = self._get().counters
        return {name: getattr(c, name) for name in DEVICE_COUNTERS}

    @property
    def decoder_counters(self) -> dict[str, int]:
        """The device's decoder's counts (what it dropped of the host's bytes)."""
        d = self._get().decoder
        return {name: getattr(d, name) for name in DECODER_COUNTERS}

    @property
    def estop_pressed(self) -> bool:
        """The e-stop input as the board reads it (seen by the core at its next call)."""
        return bool(self._get().estop_pressed)

    @estop_pressed.setter
    def estop_pressed(self, pressed: bool) -> None:
        self._lib.pl_host_set_estop(self._h, int(bool(pressed)))
