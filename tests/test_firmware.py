"""The reference firmware (deploy/firmware): its builds, its C core against the Python
protocol and device, and the C-core device emulator on a real pseudo-terminal with the
host's SerialBackend.

* ``make host`` (warnings as errors), its self-test, the self-test under ASan/UBSan;
  ``make stm32`` and its size against the STM32F103C8's 64 KiB of flash and 20 KiB of
  RAM (the size is printed);
* every frame type encoded in one implementation and decoded in the other, both ways,
  byte for byte; the layouts' refusals by kind;
* the C stream decoder against the Python one (seeded damage: garbage between frames,
  split and joined reads, flipped bits): the same frames, the same counts, never a crash;
* the device watchdog in C: outputs 0 within watchdog_ms plus a tick, latched until
  REARM; the C device and the Python device sending the same bytes over whole sessions;
* the C-core device on a pty: hello, lockstep ticks as the Python device, the watchdog,
  a version mismatch, the command line.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import math
import os
import random
import re
import shutil
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pendulab.devices import c_core, protocol
from pendulab.devices.device import (
    DeviceCore,
    DeviceEmulator,
    RigSettings,
    build_board,
    device_capabilities,
)
from pendulab.devices.protocol import (
    AdcInfo,
    Capabilities,
    Command,
    DeviceIdentity,
    EncoderInfo,
    FrameDecoder,
    Hello,
    OutputInfo,
    ProtocolError,
    Rearm,
    SensorFrame,
    Status,
    StatusCode,
    WatchdogState,
    decode_frame,
    encode_frame,
)
from pendulab.devices.serial_backend import DeviceMismatchError, SerialBackend

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "deploy" / "firmware"
FLASH_BYTES, RAM_BYTES = 64 * 1024, 20 * 1024  # STM32F103C8
FURUTA_T, HBRIDGE_T = 5e-3, 1e-3


def make(*targets: str, build: Path, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["make", "-C", str(FW), f"BUILD={build}", *targets],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# ---------------------------------------------------------------------------- builds


def test_make_host_builds_the_core_with_warnings_as_errors(tmp_path: Path) -> None:
    run = make("host", "check", build=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    compiles = [line for line in run.stdout.splitlines() if line.startswith("gcc ")]
    assert len(compiles) == 2  # the library and the self-test
    for line in compiles:
        for flag in ("-std=c11", "-Wall", "-Wextra", "-Werror", "-Wconversion"):
            assert f" {flag} " in line, line
    assert (tmp_path / "libpendulab_fw.so").is_file()
    held = re.search(r"fw_selftest: (\d+) of (\d+) checks held", run.stdout)
    assert held and held.group(1) == held.group(2) and int(held.group(2)) > 1000
    # The library the tests load is a build of the same sources: it opens and checks.
    lib = c_core.open_library(tmp_path / "libpendulab_fw.so")
    assert lib.pl_firmware_version().decode() == c_core.firmware_version()


def test_the_self_test_holds_under_address_and_undefined_behaviour_sanitizers(
    tmp_path: Path,
) -> None:
    run = make("sanitize", build=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "-fsanitize=address,undefined" in run.stdout
    assert re.search(r"fw_selftest: (\d+) of \1 checks held", run.stdout), run.stdout


def _arm_toolchain() -> None:
    if shutil.which("arm-none-eabi-gcc") is None:
        message = (
            "arm-none-eabi-gcc is missing: apt-get install --no-install-recommends "
            "gcc-arm-none-eabi (deploy/test.sh installs it)"
        )
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)


def test_make_stm32_builds_both_rigs_within_the_stm32f103c8(tmp_path: Path) -> None:
    _arm_toolchain()
    run = make("stm32", build=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    sizes = {}
    for line in run.stdout.splitlines():
        m = re.match(r"\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\S*pendulab-(\w+)\.elf", line)
        if m:
            sizes[m.group(4)] = tuple(int(g) for g in m.group(1, 2, 3))
    assert set(sizes) == {"furuta", "hbridge"}, run.stdout
    print()
    for rig, (text, data, bss) in sizes.items():
        flash, ram = text + data, data + bss
        print(
            f"STM32F103C8 {rig}: flash {flash} B of {FLASH_BYTES} "
            f"({100 * flash / FLASH_BYTES:.1f} %), RAM {ram} B of {RAM_BYTES} "
            f"({100 * ram / RAM_BYTES:.1f} %) + 2 KiB stack"
        )
        assert flash < FLASH_BYTES and ram + 2048 <= RAM_BYTES
        image = (tmp_path / "stm32" / f"pendulab-{rig}.bin").read_bytes()
        assert len(image) == flash
        # The vector table leads: the stack at the top of the 20 KiB, the reset handler
        # a Thumb address inside the image.
        sp, reset = int.from_bytes(image[0:4], "little"), int.from_bytes(image[4:8], "little")
        assert sp == 0x2000_0000 + RAM_BYTES
        assert reset & 1 and 0x0800_0000 <= reset - 1 < 0x0800_0000 + flash
        elf = tmp_path / "stm32" / f"pendulab-{rig}.elf"
        undefined = subprocess.run(
            ["arm-none-eabi-nm", "-u", str(elf)], capture_output=True, text=True, check=True
        )
        assert undefined.stdout.strip() == ""  # freestanding: nothing left to a libc


# ---------------------------------------------------------------------------- frames


@functools.cache
def _board_caps(board_rig: str) -> Capabilities:
    board = build_board(board_rig)
    return device_capabilities(board, boot_id=123456789, lockstep=board_rig == "furuta")


def _caps(board_rig: str, **kw: object) -> Capabilities:
    """A board's CAPABILITIES with fields replaced."""
    return dataclasses.replace(_board_caps(board_rig), **{"nonce": 0xDEADBEEF, **kw})  # type: ignore[arg-type]


def _sensor(rng: random.Random) -> SensorFrame:
    """A random SENSOR frame that fits the 512 bytes of a frame."""
    while True:
        f = _any_sensor(rng)
        if len(protocol.encode_body(f)) + 2 <= protocol.MAX_BODY:
            return f


def _any_sensor(rng: random.Random) -> SensorFrame:
    n_enc = rng.choice([0, 1, 2, 3, 8])
    n_sub = rng.choice([1, 2, 5, 20, 57]) if n_enc else 0
    n_sub = min(n_sub, 12) if n_enc == 8 else n_sub  # a frame holds 512 bytes
    spread = rng.choice([0, 7, 8, 127, 128, 32767, 40000, 2**31])
    rows = []
    for _ in range(n_enc):
        c = rng.randrange(-(2**31), 2**31)
        row = [c]
        for _ in range(n_sub - 1):
            c = ((c + rng.randint(-spread, spread) + 2**31) % 2**32) - 2**31
            row.append(c)
        rows.append(tuple(row))
    return SensorFrame(
        seq=rng.randrange(2**32),
        t_us=rng.randrange(2**32),
        cmd_tick=rng.choice([protocol.NO_TICK, rng.randrange(2**32)]),
        state=rng.choice(list(WatchdogState)),
        estop=rng.random() < 0.5,
        switches=rng.randrange(256),
        counts=tuple(rows),
        adc=tuple(rng.randrange(65536) for _ in range(rng.randint(0, 8))),
        applied=tuple(rng.randint(-32768, 32767) for _ in range(rng.randint(0, 8))),
    )


def _frames(seed: int) -> list[protocol.Frame]:
    """Every frame type, the edges of their fields, and random ones."""
    rng = random.Random(seed)
    out: list[protocol.Frame] = [
        Hello(),
        Hello(0xFFFF, 0xFFFF_FFFF),
        Command(0, 0, ()),
        Command(0xFFFF_FFFF, 0xFFFF_FFFF, (-32768, 32767, 0, 1, -1, 7200, -7200, 24400)),
        Rearm(0, 0),
        Rearm(0xFFFF_FFFF, 0xFFFF),
        *(
            Status(code, state, estop, 7, 8, 9, 10, 11, 12, -(2**31))
            for code in StatusCode
            for state in WatchdogState
            for estop in (False, True)
        ),
        _caps("furuta"),
        _caps("hbridge"),
        _caps("furuta", device_id="x" * 16, firmware="y" * 16, rig="z" * 8),
        SensorFrame(seq=0, t_us=0),
        SensorFrame(seq=1, t_us=2, counts=((5,) * 20,) * 3),  # a joint at rest: 0x88
    ]
    for _ in range(150):
        out.append(Hello(rng.randrange(65536), rng.randrange(2**32)))
        n = rng.randint(0, 8)
        out.append(
            Command(rng.randrange(2**32), rng.randrange(2**32),
                    tuple(rng.randint(-32768, 32767) for _ in range(n)))
        )  # fmt: skip
        out.append(Rearm(rng.randrange(2**32), rng.randrange(65536)))
        out.append(
            Status(rng.choice(list(StatusCode)), rng.choice(list(WatchdogState)),
                   rng.random() < 0.5, *(rng.randrange(2**32) for _ in range(6)),
                   rng.randrange(-(2**31), 2**31))
        )  # fmt: skip
        out.append(_sensor(rng))
    for _ in range(40):
        out.append(
            _caps(
                rng.choice(["furuta", "hbridge"]),
                nonce=rng.randrange(2**32),
                boot_id=rng.randrange(2**32),
                tick_us=rng.randrange(1, 2**32),
                sub_samples=rng.randint(1, 200),
                estop=rng.random() < 0.5,
                lockstep=rng.random() < 0.5,
                encoders=tuple(EncoderInfo(rng.randrange(2**32)) for _ in range(rng.randint(0, 8))),
                adcs=tuple(
                    AdcInfo(
                        rng.randint(1, 16),
                        rng.choice(protocol.UNITS),
                        rng.uniform(-1e6, 1e6),
                        rng.uniform(-10, 10),
                        rng.random() < 0.5,
                    )
                    for _ in range(rng.randint(0, 8))
                ),
                outputs=tuple(
                    OutputInfo(
                        rng.choice(protocol.UNITS),
                        rng.uniform(1e-6, 10),
                        rng.randint(-32768, 0),
                        rng.randint(0, 32767),
                    )
                    for _ in range(rng.randint(0, 8))
                ),
            )
        )
    return out


FRAMES = _frames(2024)


def test_c_encodes_every_frame_type_byte_for_byte_as_python() -> None:
    kinds = {type(f).__name__ for f in FRAMES}
    assert kinds == {"Hello", "Command", "Rearm", "Status", "SensorFrame", "Capabilities"}
    widths = set()
    for f in FRAMES:
        wire = encode_frame(f)
        assert c_core.encode_frame(f) == wire, f
        if isinstance(f, SensorFrame):
            widths.add(decode_frame(wire[1:-1]).delta_bits)  # type: ignore[union-attr]
    assert widths == {4, 8, 16, 32}  # every delta width was exercised
    # A width asked for: the same bytes; one too narrow for the deltas: refused by both.
    f = SensorFrame(seq=3, t_us=4, counts=((0, 5, 9, 1),), delta_bits=16)
    assert c_core.encode_frame(f) == encode_frame(f)
    narrow = SensorFrame(seq=3, t_us=4, counts=((0, 500),), delta_bits=4)
    # More than a frame holds (8 encoders x 100 samples of 32-bit deltas): refused too.
    big = SensorFrame(seq=3, t_us=4, counts=tuple(tuple(range(0, 10**8, 10**6)) for _ in range(8)))
    # And fields that do not fit their C types: refused by name, never wrapped.
    wide = [
        Command(2**32, 0, ()),
        Hello(70000, 1),
        SensorFrame(seq=1, t_us=1, adc=(70000,)),
        Status(StatusCode.ARMED, WatchdogState.ARMED, False, 1, detail=2**31),
        _caps("furuta", tick_us=2**33),
        _caps("furuta", nonce=-1),
    ]
    for bad in (narrow, big, *wide):
        with pytest.raises((ValueError, struct.error)):
            encode_frame(bad)
        with pytest.raises(ValueError):
            c_core.encode_frame(bad)


def test_each_side_decodes_what_the_other_encodes() -> None:
    for f in FRAMES:
        from_c = c_core.encode_frame(f)
        assert decode_frame(from_c[1:-1]) == f, f
        assert c_core.decode_chunk(encode_frame(f)[1:-1]) == f, f
    # A device of another version: each side reads the other's frozen head only.
    v2 = _caps("furuta", protocol_version=2, device_id="furuta-v2", firmware="2.0.0")
    head = DeviceIdentity(2, v2.nonce, v2.boot_id, "furuta-v2", "2.0.0")
    assert decode_frame(c_core.encode_frame(v2)[1:-1]) == head
    assert c_core.decode_chunk(encode_frame(v2)[1:-1]) == head
    assert c_core.decode_chunk(encode_frame(head)[1:-1]) == head


def test_crc_and_cobs_agree_at_every_block_edge() -> None:
    lib = c_core.load()
    assert lib.pl_crc16(b"123456789", 9) == 0x29B1
    rng = random.Random(7)
    for n in [*range(0, 12), 253, 254, 255, 256, 507, 508, 509, 512, *rng.sample(range(600), 40)]:
        for zero_rate in (0.0, 0.1, 1.0):
            data = bytes(0 if rng.random() < zero_rate else rng.randint(1, 255) for _ in range(n))
            assert lib.pl_crc16(data, n) == protocol.crc16(data)
            enc = bytes(n + n // 254 + 2)
            m = lib.pl_cobs_encode(data, n, enc)
            assert enc[:m] == protocol.cobs_encode(data), n
            out, size = bytes(max(1, n)), c_core.ctypes.c_size_t()
            assert lib.pl_cobs_decode(enc, m, out, size) == 0
            assert out[: size.value] == data


def _py_kind(body: bytes) -> str | None:
    try:
        protocol.decode_body(body)
    except ProtocolError as exc:
        return exc.kind
    return None


def test_damaged_bodies_are_refused_by_the_same_kind() -> None:
    """Truncated, lengthened and mutated bodies of every type: the C layout check gives
    Python's verdict (the kind a decoder counts), and the same frame when it passes."""
    lib = c_core.load()
    rng = random.Random(11)
    seen = set()
    for f in FRAMES[:400]:
        body = protocol.encode_body(f)
        for _ in range(6):
            b = bytearray(body)
            what = rng.randrange(4)
            if what == 0:
                b = b[: rng.randrange(len(b) + 1)]
            elif what == 1:
                b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 9)))
            elif what == 2 and b:
                b[rng.randrange(len(b))] = rng.randrange(256)
            elif b:  # the fields that steer a layout: counts, widths, codes, versions
                i = rng.choice([i for i in (1, 2, 9, 13, 15, 16, 17, 18, 19, 59, 68) if i < len(b)])
                b[i] = rng.choice([0, 1, 2, 3, 4, 5, 7, 8, 9, 16, 32, 200, 201, 255])
            raw = bytes(b)
            kind = _py_kind(raw)
            c_kind = lib.pl_check_body(raw, len(raw))
            assert c_core.KINDS.get(c_kind) == kind, (f, raw.hex())
            seen.add(kind)
            if kind is None and not (raw[0] == protocol.FrameType.COMMAND and raw[9] > 8):
                # repr: a mutated float may be a NaN, equal to nothing
                assert repr(c_core.decode_body(raw)) == repr(protocol.decode_body(raw))
    assert seen == {None, "short", "layout", "unknown_type"}


# ---------------------------------------------------------------------------- the stream


def _splits(data: bytes, rng: random.Random, most: int) -> Iterator[bytes]:
    i = 0
    while i < len(data):
        n = rng.randint(1, most)
        yield data[i : i + n]
        i += n


def _damaged_stream(rng: random.Random, n_frames: int) -> tuple[bytes, list[protocol.Frame]]:
    """Frames with garbage between them (zeros in it, so that no run reaches the
    oversize limit twice), some cut short, some with a bit flipped. Returns the stream
    and the intact frames in order."""
    parts, intact = [], []
    for _ in range(n_frames):
        f = rng.choice(FRAMES)
        wire = bytearray(encode_frame(f))
        fate = rng.random()
        if fate < 0.15:
            wire[rng.randrange(1, len(wire) - 1)] ^= 1 << rng.randrange(8)
        elif fate < 0.22:
            wire = wire[: rng.randrange(1, len(wire) - 1)]
        else:
            intact.append(f)
        parts.append(bytes(wire))
        if rng.random() < 0.4:
            junk = bytearray(rng.randrange(256) for _ in range(rng.randint(1, 300)))
            if rng.random() < 0.7:
                junk[rng.randrange(len(junk))] = 0
            parts.append(bytes(junk))
    return b"".join(parts), intact


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_c_stream_decoder_matches_python_on_damaged_streams(seed: int) -> None:
    rng = random.Random(seed)
    stream, intact = _damaged_stream(rng, 400)
    py, c = FrameDecoder(), c_core.CFrameDecoder()
    got_py = [f for piece in _splits(stream, rng, 700) for f in py.feed(piece)]
    got_c = [f for piece in _splits(stream, rng, 37) for f in c.feed(piece)]
    assert got_c == got_py
    assert c.counters == py.counters
    # Every intact frame came through, in order (garbage seldom passes a CRC; when it
    # does, both sides pass it alike).
    it = iter(got_c)
    assert all(any(g == f for g in it) for f in intact)
    cnt = c.counters
    assert cnt["crc_errors"] > 10 and cnt["resyncs"] > 30 and cnt["bytes_dropped"] > 1000
    # Joined into one read, and byte by byte: the same again.
    one, bytewise = c_core.CFrameDecoder(), c_core.CFrameDecoder()
    assert one.feed(stream) == got_py
    assert [f for b in stream[:6000] for f in bytewise.feed(bytes([b]))] == FrameDecoder().feed(
        stream[:6000]
    )
    assert one.counters == py.counters


@pytest.mark.parametrize("seed", [4, 5])
def test_the_compiled_receive_path_gives_pythons_frames_and_counts(seed: int) -> None:
    """``CSensorDecoder`` (``host/pl_link.c``), the serial backend's decode: on every
    frame type, at every delta width and counter wrap, and on damaged streams, the same
    frames (the delta width too) and the same counters as the Python decoder."""
    decode = c_core.CSensorDecoder()
    sensors = 0
    for f in FRAMES:
        chunk = encode_frame(f)[1:-1]
        got, want = decode(chunk), decode_frame(chunk)
        assert got == want and type(got) is type(want), f
        if isinstance(got, SensorFrame):
            sensors += 1
            assert got.delta_bits == want.delta_bits  # type: ignore[union-attr]
            assert type(got.state) is WatchdogState and type(got.estop) is bool
    assert sensors > 50
    # A counter that wraps inside the tick, at the narrow widths too.
    near = (1 << 31) - 40
    wrapping = SensorFrame(
        seq=9, t_us=9000, cmd_tick=8,
        counts=(tuple(((near + 7 * j + (1 << 31)) % (1 << 32)) - (1 << 31) for j in range(20)),),
        applied=(5,),
    )  # fmt: skip
    chunk = encode_frame(wrapping)[1:-1]
    assert decode(chunk) == decode_frame(chunk) == wrapping
    # Damaged streams: each bad chunk is the Python decoder's, counted by the same kind.
    rng = random.Random(seed)
    stream, _ = _damaged_stream(rng, 400)
    py, fast = FrameDecoder(), FrameDecoder(decode=decode)
    got_py = [f for piece in _splits(stream, rng, 300) for f in py.feed(piece)]
    got_fast = [f for piece in _splits(stream, rng, 300) for f in fast.feed(piece)]
    assert got_fast == got_py and fast.counters == py.counters
    assert fast.counters["crc_errors"] > 10


def test_flipped_bits_are_counted_and_the_next_frame_resyncs() -> None:
    rng = random.Random(5)
    c, py = c_core.CFrameDecoder(), FrameDecoder()
    damaged = 0
    for k in range(300):
        good = encode_frame(rng.choice(FRAMES))
        bad = bytearray(encode_frame(rng.choice(FRAMES)))
        bad[rng.randrange(1, len(bad) - 1)] ^= 1 << rng.randrange(8)
        damaged += 1
        for dec in (c, py):
            assert dec.feed(bytes(bad)) == [], k
            assert dec.feed(good) == [decode_frame(good[1:-1])], k
    assert c.counters == py.counters
    cnt = c.counters
    errors = sum(cnt[k] for k in ("crc_errors", "cobs_errors", "short_frames", "layout_errors",
                                  "unknown_types"))  # fmt: skip
    assert errors >= damaged and cnt["resyncs"] == damaged and cnt["frames"] == 300


def test_an_oversize_run_is_dropped_once_and_the_stream_goes_on() -> None:
    rng = random.Random(9)
    run = bytes(rng.randint(1, 255) for _ in range(2000))
    good = encode_frame(Hello(1, 42))
    for most in (1, 100, 5000):
        c = c_core.CFrameDecoder()
        got = [f for piece in _splits(run + good, rng, most) for f in c.feed(piece)]
        assert got == [Hello(1, 42)]
        cnt = c.counters
        assert cnt["oversize"] == 1 and cnt["bytes_dropped"] == 2001 and cnt["resyncs"] == 1
    py = FrameDecoder()
    assert py.feed(run + good) == [Hello(1, 42)] and py.counters == cnt


def test_random_bytes_never_crash_the_c_decoder_or_device() -> None:
    rng = np.random.default_rng(13)
    board = build_board("furuta")
    dev = c_core.CDeviceCore(board, device_capabilities(board, boot_id=1, lockstep=False))
    dec = c_core.CFrameDecoder()
    dev.tick()
    dev.receive(encode_frame(Hello(1, 5)))
    for _ in range(100):
        chunk = rng.integers(0, 256, int(rng.integers(1, 4000)), dtype=np.uint8).tobytes()
        if rng.random() < 0.5:
            chunk = chunk.replace(b"\x00", b"\x01")  # long runs: the oversize path
        dec.feed(chunk)
        dev.receive(chunk)
        dev.tick()
    kinds = ("cobs_errors", "short_frames", "crc_errors", "unknown_types", "layout_errors")
    assert sum(dec.counters[k] for k in (*kinds, "oversize")) > 100
    assert dev.decoder_counters["bytes_dropped"] == dec.counters["bytes_dropped"]
    # Still in step: a good HELLO after all that is answered.
    assert dec.feed(b"\x00" + encode_frame(Hello(1, 6))) == [Hello(1, 6)]
    answer = dev.receive(b"\x00" + encode_frame(Hello(1, 6)))
    assert decode_frame(answer[0][1:-1]).nonce == 6  # type: ignore[union-attr]


# ---------------------------------------------------------------------------- the device


def _sensors(frames: list[bytes]) -> list[SensorFrame]:
    out = [decode_frame(f[1:-1]) for f in frames]
    return [f for f in out if isinstance(f, SensorFrame)]


def _statuses(frames: list[bytes]) -> list[Status]:
    out = [decode_frame(f[1:-1]) for f in frames]
    return [f for f in out if isinstance(f, Status)]


@pytest.mark.parametrize(
    ("rig", "watchdog_ms"),
    [
        ("furuta", 2),
        ("furuta", 20),
        ("furuta", 23),
        ("hbridge", 2),
        ("hbridge", 7),
        ("hbridge", 100),
    ],
)
def test_c_watchdog_zeroes_outputs_within_watchdog_ms_plus_a_tick_latched_until_rearm(
    rig: str, watchdog_ms: int
) -> None:
    board = build_board(rig)
    dev = c_core.CDeviceCore(board, device_capabilities(board, boot_id=3, lockstep=False))
    tick_ms = dev.tick_us / 1e3
    n_out = len(board.outputs)
    u = (1000,) * n_out
    dev.tick()
    dev.receive(encode_frame(Hello(1, 1)))
    assert _statuses(dev.receive(encode_frame(Rearm(1, watchdog_ms))))[0].code == StatusCode.ARMED
    # Armed and no command yet: outputs 0, and no trip however long the host waits.
    quiet = _sensors([f for _ in range(300) for f in dev.tick()])
    assert all(s.applied == (0,) * n_out and s.state == WatchdogState.ARMED for s in quiet)
    seq = 2
    for _ in range(10):
        dev.receive(encode_frame(Command(seq, dev.k - 1, u)))
        seq += 1
        (s,) = _sensors(dev.tick())
        assert s.applied == u and s.state == WatchdogState.ARMED
    last_at = dev.k - 1  # the tick the last command first drove
    ticks, reports = [], []
    for _ in range(int(watchdog_ms / tick_ms) + 5):
        frames = dev.tick()
        ticks += _sensors(frames)
        reports += [s for s in _statuses(frames) if s.code == StatusCode.WATCHDOG_TRIPPED]
    zero = next(s for s in ticks if s.applied == (0,) * n_out)
    since_ms = (zero.seq - last_at) * tick_ms
    assert watchdog_ms <= since_ms < watchdog_ms + tick_ms
    assert all(s.applied == u for s in ticks if s.seq < zero.seq)
    assert zero.state == WatchdogState.TRIPPED and zero.cmd_tick == protocol.NO_TICK
    assert len(reports) == 1 and reports[0].detail == round(since_ms)
    # Latched: commands are taken, not applied.
    for _ in range(20):
        dev.receive(encode_frame(Command(seq, dev.k - 1, u)))
        seq += 1
        (s,) = _sensors(dev.tick())
        assert s.applied == (0,) * n_out and s.state == WatchdogState.TRIPPED
    assert dev.counters["watchdog_trips"] == 1
    (armed,) = _statuses(dev.receive(encode_frame(Rearm(seq, watchdog_ms))))
    assert armed.code == StatusCode.ARMED and armed.watchdog_trips == 1
    dev.receive(encode_frame(Command(seq + 1, dev.k - 1, u)))
    (s,) = _sensors(dev.tick())
    assert s.applied == u and s.state == WatchdogState.ARMED


def bad_crc(frame: protocol.Frame) -> bytes:
    """A frame on the line whose CRC does not match its body."""
    body = protocol.encode_body(frame)
    crc = (protocol.crc16(body) ^ 0x0100).to_bytes(2, "little")
    return b"\x00" + protocol.cobs_encode(body + crc) + b"\x00"


class Pair:
    """The Python device and the C device on identical boards, fed the same bytes and
    ticked together; every call's frames compared byte for byte."""

    def __init__(self, rig: str, *, lockstep: bool, version: int = 1) -> None:
        settings = RigSettings(start_angle_deg=25.0)
        self.py = DeviceCore(build_board(rig, settings), boot_id=77, lockstep=lockstep,
                             protocol_version=version)  # fmt: skip
        board = build_board(rig, settings)
        caps = device_capabilities(board, boot_id=77, lockstep=lockstep, protocol_version=version)
        self.c = c_core.CDeviceCore(board, caps)
        self.frames = 0

    def same(self, a: list[bytes], b: list[bytes], what: str) -> list[bytes]:
        assert a == b, what
        self.frames += len(a)
        return a

    def rx(self, data: bytes) -> list[bytes]:
        return self.same(self.py.receive(data), self.c.receive(data), f"rx {data[:12].hex()}")

    def tick(self) -> list[bytes]:
        return self.same(self.py.tick(), self.c.tick(), f"tick {self.py.k}")

    def estop(self, pressed: bool) -> None:
        self.py.estop_pressed = pressed
        self.c.estop_pressed = pressed


@pytest.mark.parametrize("rig", ["furuta", "hbridge"])
def test_c_device_sends_the_same_bytes_as_the_python_device(rig: str) -> None:
    """A whole scripted life: noise and commands before any session, a HELLO of another
    version, refusals of every kind (rate-limited), a run of commands, CRC errors
    reported, heartbeats, a trip and its latch, a REARM, the e-stop, a second HELLO."""
    rng = random.Random(rig)
    p = Pair(rig, lockstep=True)
    n_out = len(p.py.caps.outputs)
    hi = p.py.caps.outputs[0].maximum
    p.tick()
    p.rx(b"\x00\x13\x37\x00" + encode_frame(Command(1, 0, (0,) * n_out)))
    p.rx(encode_frame(Rearm(1, 20)))  # no session: refused
    p.rx(encode_frame(Hello(2, 10)))  # another version: CAPABILITIES, VERSION_MISMATCH
    p.rx(encode_frame(Hello(1, 11)))  # lockstep: CAPABILITIES and the last SENSOR
    for wd in (1, 1001, 20):
        p.rx(encode_frame(Rearm(2, wd)))
    seq = 3
    for k in range(1300 if rig == "hbridge" else 260):
        u = tuple(round(0.3 * hi * math.sin(k / 17 + i)) for i in range(n_out))
        cmd = Command(seq, p.py.k - 1, u)
        if k % 41 == 5:
            cmd = Command(seq, p.py.k - 1, u[:-1])  # a value short
        elif k % 41 == 9:
            cmd = Command(seq, p.py.k - 1, (hi + 1,) * n_out)  # out of range
        elif k % 41 == 13:
            cmd = Command(seq, p.py.k + 3, u)  # a tick not yet sent
        elif k % 41 == 17:
            for j in range(30):  # a flood: counted, reported once a 0.1 s
                p.rx(encode_frame(Command(seq + j, p.py.k + 9, u)))
        seq += 1
        if k % 53 == 7:
            p.rx(bad_crc(cmd))  # reported as CRC_ERRORS within 0.1 s
        if k % 67 == 3:
            p.rx(bytes(rng.randrange(256) for _ in range(rng.randint(1, 300))))
        p.rx(encode_frame(cmd))
        if rig == "hbridge" and k == 400:
            p.estop(True)
        if rig == "hbridge" and k == 420:
            p.rx(encode_frame(Rearm(seq, 20)))  # refused: pressed
            p.estop(False)
        if rig == "hbridge" and k == 440:
            p.rx(encode_frame(Rearm(seq, 20)))
        p.tick()
    for _ in range(40):  # quiet: the watchdog trips, then latched
        p.tick()
    p.rx(encode_frame(Command(seq, p.py.k - 1, (0,) * n_out)))
    p.tick()
    p.rx(encode_frame(Hello(1, 12)))
    p.rx(encode_frame(Rearm(seq + 1, 50)))
    p.rx(encode_frame(Command(seq + 2, p.py.k - 1, (1,) * n_out)))
    p.tick()
    assert p.py.counters == {k: v for k, v in p.c.counters.items() if k in p.py.counters}
    assert p.c.decoder_counters == p.py.decoder.counters
    c = p.c.counters
    assert c["bad_commands"] > 100 and c["watchdog_trips"] >= 1 and c["rearms"] >= 2
    assert p.frames > 250


def test_c_device_reports_every_status_code() -> None:
    """Every STATUS code, each sent alike by the two devices (the H-bridge board: the
    one with an e-stop)."""
    p = Pair("hbridge", lockstep=False)
    seen: set[StatusCode] = set()

    def note(frames: list[bytes]) -> None:
        seen.update(s.code for s in _statuses(frames))

    note(p.tick())
    note(p.rx(encode_frame(Hello(9, 1))))
    note(p.rx(encode_frame(Hello(1, 2))))
    note(p.rx(encode_frame(Rearm(1, 1))))
    note(p.rx(encode_frame(Rearm(2, 20))))
    for _ in range(150):  # the refusal above was reported: the next one after 0.1 s
        note(p.tick())
    note(p.rx(encode_frame(Command(3, p.py.k + 5, (0, 0)))))
    note(p.rx(bad_crc(Command(4, p.py.k - 1, (5, 5)))))
    note(p.rx(encode_frame(Command(5, p.py.k - 1, (5, 5)))))
    for _ in range(1000):  # the trip after 20 ms, CRC_ERRORS, a HEARTBEAT at 1 s
        note(p.tick())
    p.estop(True)
    note(p.tick())
    assert seen == set(StatusCode)


# ---------------------------------------------------------------------------- on a pty


@pytest.fixture(autouse=True)
def frozen_heap() -> Iterator[None]:
    """As tests/test_devices_serial.py: the heap so far out of the collector's sight, so
    that a full collection does not stall a tick past a 20 ms watchdog."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


def furuta_host(port: str, **kw: object) -> SerialBackend:
    return SerialBackend(port, "furuta", control_period=FURUTA_T, command_limit=6900.0, **kw)  # type: ignore[arg-type]


def test_c_core_device_on_a_pty_runs_lockstep_furuta_as_the_python_device(tmp_path: Path) -> None:
    settings = RigSettings(start_angle_deg=30.0)
    with (
        DeviceEmulator("furuta", link=tmp_path / "py.tty", settings=settings, boot_id=9).start(),
        DeviceEmulator("furuta", link=tmp_path / "c.tty", settings=settings, boot_id=9,
                       core="c").start() as dev_c,
    ):  # fmt: skip
        a = furuta_host(str(tmp_path / "py.tty"), watchdog_ms=1000.0)
        b = furuta_host(str(tmp_path / "c.tty"), watchdog_ms=1000.0)
        assert b.caps is not None and a.caps is not None
        assert b.caps.firmware == f"emulator-c-{c_core.firmware_version()}"
        assert b.caps == dataclasses.replace(a.caps, firmware=b.caps.firmware, nonce=b.caps.nonce)
        assert dev_c.core.state == WatchdogState.ARMED
        for k in range(300):
            u = 0.0 if k < 100 else float(round(2500 * math.sin(k / 12)))
            sa, sb = a.step(np.array([u])), b.step(np.array([u]))
            assert sb == sa, k
            assert sb.applied_seq == (k - 1 if k else -1) and not sb.watchdog_tripped
        assert abs(sb.counts[0][0]) > 50  # the arm moved: not a comparison of zeros
        cb = b.counters
        assert cb["sensor_frames"] == 300 and cb["seq_gaps"] == cb["crc_errors"] == 0
        assert dev_c.core.counters["valid_commands"] == 299
        a.close()
        b.close()


def test_c_core_device_watchdog_on_a_pty_trips_and_latches(tmp_path: Path) -> None:
    link = tmp_path / "c.tty"
    with DeviceEmulator("furuta", link=link, mode="lockstep", core="c").start() as dev:
        be = furuta_host(str(link), watchdog_ms=20.0)
        for _ in range(10):
            last = be.step(np.array([-700.0]))
        assert last.applied == (-700.0,)
        t0 = time.monotonic()
        s = be.receive(1.0)
        waited = time.monotonic() - t0
        assert s is not None and s.tick == last.tick + 1
        assert s.applied == (0.0,) and s.watchdog_tripped
        assert 0.015 < waited < 0.5  # its 20 ms of wall time, then on at 0
        more = [be.receive(0.1) for _ in range(5)]  # tripped: on in real time at 0
        assert all(m is not None and m.applied == (0.0,) for m in more)
        for _ in range(5):
            s = be.step(np.array([-700.0]))
        assert s.applied == (0.0,) and dev.core.state == WatchdogState.TRIPPED  # latched
        assert be.rearm()
        for _ in range(5):
            s = be.step(np.array([-700.0]))
        assert s.applied == (-700.0,) and dev.core.state == WatchdogState.ARMED
        assert be.counters["device_watchdog_trips"] == 1
        be.close()


def test_c_core_device_of_another_version_is_refused_naming_both(tmp_path: Path) -> None:
    link = tmp_path / "c.tty"
    device = DeviceEmulator("furuta", link=link, protocol_version=2, device_id="furuta-v2",
                            firmware="2.0.0", core="c")  # fmt: skip
    with device.start(), pytest.raises(DeviceMismatchError) as err:
        furuta_host(str(link))
    text = str(err.value)
    assert "'furuta-v2'" in text and "firmware 2.0.0" in text and "version 2" in text
    assert "this host speaks version 1" in text
    assert device.core.counters["hellos"] >= 1 and not device.core.session


def test_device_command_line_runs_the_c_core(tmp_path: Path) -> None:
    link = tmp_path / "c.tty"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pendulab.devices.device", "--rig", "furuta", "--link",
         str(link), "--mode", "lockstep", "--core", "c"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30.0
        while not link.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert link.exists(), proc.stdout.read() if proc.stdout else ""
        be = furuta_host(str(link), connect_timeout=10.0, watchdog_ms=500.0)
        ticks = [be.step(np.array([100.0])).tick for _ in range(20)]
        assert ticks == list(range(20)) and not be.fault
        assert be.caps is not None and be.caps.firmware.startswith("emulator-c-")
        be.close()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "c core, firmware emulator-c-" in out and "unplugged" in out


# ---------------------------------------------------------------------------- loading


def test_a_missing_library_or_toolchain_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(c_core.ENV_LIB, str(tmp_path / "nowhere.so"))
    with pytest.raises(c_core.CCoreUnavailableError, match=f"{c_core.ENV_LIB}=.*no such file"):
        c_core.open_library()
    monkeypatch.delenv(c_core.ENV_LIB)
    # A source tree without a build, on a machine without the tools: says which.
    fw = tmp_path / "firmware"
    shutil.copytree(FW, fw, ignore=shutil.ignore_patterns("build"))
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(c_core.CCoreUnavailableError, match="no make or gcc on PATH"):
        c_core.build_library(fw)
    monkeypatch.undo()
    # With them: built there, and it loads.
    lib = c_core.build_library(fw)
    assert lib == fw / "build" / c_core.LIB_NAME and lib.is_file()
    assert c_core.open_library(lib).pl_crc16(b"123456789", 9) == 0x29B1
    with pytest.raises(c_core.CCoreUnavailableError, match="no firmware sources"):
        c_core.build_library(tmp_path / "not-a-firmware")
