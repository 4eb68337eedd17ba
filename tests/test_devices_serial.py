"""The serial backend and the device emulator on real pseudo-terminals (no mock of the
serial layer): the connect sequence and its refusals, lockstep runs against the
emulated backends, the device watchdog, the e-stop, line noise, and a device unplugged
during a run and plugged back in."""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pendulab.devices.device import DeviceEmulator, RigSettings
from pendulab.devices.protocol import PROTOCOL_VERSION, WatchdogState
from pendulab.devices.serial_backend import (
    DeviceMismatchError,
    DeviceUnavailableError,
    SerialBackend,
    describe,
)
from pendulab.plant import params as params_mod
from pendulab.sensing.emulator import FurutaEmulator, HBridgeEmulator, HBridgeGeometry, HBridgeRig
from pendulab.services.acquisition import FurutaBackend, HBridgeBackend
from pendulab.services.estimator import FurutaStateStep, HBridgeStateStep

ROOT = Path(__file__).resolve().parents[1]
FURUTA_T, HBRIDGE_T = 5e-3, 1e-3


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "board.tty"


@pytest.fixture(autouse=True)
def frozen_heap() -> Iterator[None]:
    """As the services and the device's command line do: the heap set up so far out of
    the collector's sight, so that a full collection (70 ms here) does not stall a tick
    past a 20 ms watchdog."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


def furuta_host(port: str, **kw: object) -> SerialBackend:
    return SerialBackend(port, "furuta", control_period=FURUTA_T, command_limit=6900.0, **kw)  # type: ignore[arg-type]


def hbridge_host(port: str, **kw: object) -> SerialBackend:
    return SerialBackend(port, "hbridge", control_period=HBRIDGE_T, command_limit=24.4, **kw)  # type: ignore[arg-type]


def test_hello_gives_the_devices_capabilities(link: Path) -> None:
    with DeviceEmulator("hbridge", link=link, boot_id=4242).start() as dev:
        assert os.readlink(link) == dev.pty
        be = hbridge_host(str(link))
        caps = be.caps
        assert caps is not None and caps.boot_id == 4242 and caps.rig == "hbridge"
        assert [e.counts_per_rev for e in caps.encoders] == [2000, 2000, 2000]
        assert (caps.sub_samples, caps.sample_hz, caps.tick_us) == (20, 20000, 1000)
        assert [o.limits for o in caps.outputs] == [pytest.approx((-24.4, 24.4))] * 2
        assert caps.estop and caps.n_switches == 2 and caps.lockstep
        assert not be.fault and not be.needs_rearm and dev.core.state == WatchdogState.ARMED
        assert describe(caps).startswith("pendulab-hbridge (firmware emulator-0.1.0, protocol 1)")
        be.close()
    assert not link.exists()  # unplugged: the link goes with the device


def test_a_device_of_another_protocol_version_is_refused_naming_both(link: Path) -> None:
    device = DeviceEmulator(
        "furuta", link=link, protocol_version=PROTOCOL_VERSION + 1, device_id="furuta-v2",
        firmware="2.0.0",
    )  # fmt: skip
    with device.start(), pytest.raises(DeviceMismatchError) as err:
        furuta_host(str(link))
    text = str(err.value)
    assert str(link) in text and "'furuta-v2'" in text and "firmware 2.0.0" in text
    assert f"version {PROTOCOL_VERSION + 1}" in text
    assert f"this host speaks version {PROTOCOL_VERSION}" in text


def test_a_device_that_does_not_fit_the_rig_is_refused_naming_both(link: Path) -> None:
    with DeviceEmulator("furuta", link=link).start():
        with pytest.raises(DeviceMismatchError) as err:
            hbridge_host(str(link))
        with pytest.raises(DeviceMismatchError, match="ticks every 5 ms, the host's control "
                           "period is 10 ms"):  # fmt: skip
            SerialBackend(str(link), "furuta", control_period=0.01, command_limit=6900.0)
        with pytest.raises(DeviceMismatchError, match="spans -7200 to 7200 pwm, the host "
                           "commands up to \\+/-9000"):  # fmt: skip
            SerialBackend(str(link), "furuta", control_period=FURUTA_T, command_limit=9000.0)
    text = str(err.value)
    assert "a 'furuta' board, this host runs the 'hbridge' rig" in text
    assert "encoders have [5200] counts/rev, the host needs [2000, 2000, 2000]" in text


def test_nothing_at_the_port_is_a_clear_error(link: Path) -> None:
    with pytest.raises(DeviceUnavailableError, match=f"cannot open {link}"):
        furuta_host(str(link))


def test_lockstep_furuta_reads_as_the_emulated_backend(link: Path) -> None:
    """Few hundred ticks with the same PWM on both: the same Sensors, field by field, and
    the same estimated state downstream."""
    settings = RigSettings(start_angle_deg=30.0)
    p = params_mod.load("furuta-thesis", rig="furuta")
    emulated = FurutaBackend(
        FurutaEmulator(p, state=np.array([0.0, math.radians(30.0), 0.0, 0.0]),
                       control_period=FURUTA_T),
        epoch=1,
    )  # fmt: skip
    est_a, est_b = FurutaStateStep(FURUTA_T), FurutaStateStep(FURUTA_T)
    with DeviceEmulator("furuta", link=link, settings=settings).start():
        be = furuta_host(str(link), watchdog_ms=1000.0)  # not the watchdog's test
        for k in range(300):
            u = 0.0 if k < 150 else float(round(1500 * math.sin(k / 15)))
            a, b = emulated.step(np.array([u])), be.step(np.array([u]))
            assert (b.rig, b.tick, b.counts, b.switches, b.applied) == (
                a.rig, a.tick, a.counts, a.switches, a.applied,
            ), k  # fmt: skip
            assert b.sample_t == pytest.approx(a.sample_t, abs=1e-9)
            assert b.analog == pytest.approx(a.analog, abs=1e-12)
            assert not b.watchdog_tripped and b.epoch == be.caps.boot_id  # type: ignore[union-attr]
            assert b.applied_seq == (k - 1 if k else -1)
            xa, xb = est_a(a, False).x, est_b(b, False).x
            assert xb == pytest.approx(xa, abs=1e-9)
        c = be.counters
        assert c["sensor_frames"] == 300 and c["commands_sent"] == 299
        assert c["seq_gaps"] == c["crc_errors"] == c["frame_timeouts"] == 0
        assert abs(b.counts[0][0]) > 50  # the arm moved: the comparison was not of zeros
        be.close()


@pytest.mark.parametrize("decoder", ["c", "python"])
def test_lockstep_hbridge_reads_as_the_emulated_backend(link: Path, decoder: str) -> None:
    """Three encoders at 20 kHz, switches, volts in 1 mV steps; the estimator's state,
    speeds from the sub-samples included, agrees too; through the compiled receive path
    and through the Python one.

    The sample times agree to 1e-15 s, not to the bit (the emulator adds up its periods,
    the device multiplies its tick count); the hybrid speed estimator's window table
    turns such a difference into another window at a tie, so the estimator is given the
    same times on both sides and the times are compared on their own.
    """
    settings = RigSettings(start_angle_deg=20.0)
    p = params_mod.load("hbridge-thesis", rig="hbridge")
    emu = HBridgeEmulator(
        p, state=np.array([0.0, 0.0, 0.0, settings.start_x, settings.start_y,
                           math.radians(20.0)]), control_period=HBRIDGE_T,
    )  # fmt: skip
    emulated = HBridgeBackend(HBridgeRig(emu, HBridgeGeometry()), epoch=1)
    est_a, est_b = HBridgeStateStep(p.r_w1), HBridgeStateStep(p.r_w1)
    with DeviceEmulator("hbridge", link=link, settings=settings).start():
        be = hbridge_host(str(link), watchdog_ms=1000.0, decoder=decoder)  # not the watchdog's test
        assert be.decoder == decoder and be.counters["compiled_decoder"] == (decoder == "c")
        switches = set()
        for k in range(600):
            u = np.array([6.0 * math.sin(k / 40), 0.0 if k < 150 else -20.0])
            applied = np.round(u / 1e-3) * 1e-3  # what a board with 1 mV steps applies
            a, b = emulated.step(applied), be.step(u)
            assert (b.tick, b.counts, b.switches) == (a.tick, a.counts, a.switches), k
            assert b.applied == pytest.approx(a.applied, abs=1e-12)
            assert b.sample_t == pytest.approx(a.sample_t, abs=1e-12)
            xa = est_a(dataclasses.replace(a, sample_t=b.sample_t), False).x
            assert est_b(b, False).x == pytest.approx(xa, rel=1e-12, abs=1e-12), k
            switches.add(b.switches)
        # Driven into the travel's ends: both banks were seen, apart and together.
        assert {(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)} <= switches
        assert len({row[-1] for row in b.counts}) == 3  # all three encoders moved apart
        be.close()


def test_the_compiled_receive_path_is_the_default_where_it_builds(link: Path) -> None:
    with DeviceEmulator("furuta", link=link, mode="lockstep").start():
        be = furuta_host(str(link))
        assert be.decoder == "c"  # gcc and make are here: the library builds
        be.close()
        with pytest.raises(ValueError, match="decoder 'fast' is not one of"):
            furuta_host(str(link), decoder="fast")


@pytest.mark.realtime
def test_device_watchdog_in_real_time_latches_until_rearm(link: Path) -> None:
    # Run alone, after the parallel part (deploy/test.sh): the trip is counted to the
    # tick from the first frame that applied the host's last command, and beside the
    # parallel part's heaviest files the host once read that frame a tick late in CI
    # (19 ticks counted, not 20), which is the machine's load, not the watchdog.
    with DeviceEmulator("furuta", link=link, mode="realtime").start():
        # 100 ms: a host on a busy machine must not trip it before it goes quiet.
        be = furuta_host(str(link), watchdog_ms=100.0)
        got = [be.step(np.array([1000.0])) for _ in range(20)]
        prev, last = got[-2], got[-1]
        assert last.applied == (1000.0,) and not last.watchdog_tripped
        # The host goes quiet: listen only. Its last command answered ``prev``.
        heard = [last, *(s for s in (be.receive(0.1) for _ in range(50)) if s is not None)]
        zero = next(i for i, s in enumerate(heard) if s.applied == (0.0,))
        first_of_last = next(s.tick for s in heard if s.applied_seq == prev.tick)
        # 100 ms = 20 ticks of 5 ms after the command came, the outputs are 0: within
        # watchdog_ms + 1 tick of it, and not before watchdog_ms.
        assert heard[zero].tick - first_of_last == 20
        assert [s.tick for s in heard] == list(range(last.tick, last.tick + len(heard)))
        assert all(s.applied == (0.0,) and s.watchdog_tripped for s in heard[zero:])
        assert be.device_state == WatchdogState.TRIPPED
        # Commands again, no re-arm: still 0 (latched).
        for _ in range(10):
            s = be.step(np.array([1000.0]))
        assert s.applied == (0.0,) and s.watchdog_tripped
        assert be.counters["device_watchdog_trips"] == 1
        assert be.rearm() and not be.fault
        for _ in range(5):
            s = be.step(np.array([1000.0]))
        assert s.applied == (1000.0,) and not s.watchdog_tripped
        # Lateness is the machine's, not the watchdog's: on a loaded 2-core machine (the
        # suite in parallel) a run saw 10 of ~90 frames late. Counted, and a minority.
        c = be.counters
        assert 0 <= c["late_frames"] < c["sensor_frames"] / 2, c
        be.close()


#: Real time, run alone (deploy/test.sh): once tripped, the board runs on its own clock
#: with a 20 ms watchdog, and on a fully loaded machine it was seen to trip again
#: between the host's steps after the re-arm.
@pytest.mark.realtime
def test_device_watchdog_in_lockstep_trips_at_the_next_tick(link: Path) -> None:
    with DeviceEmulator("furuta", link=link, mode="lockstep").start() as dev:
        be = furuta_host(str(link), watchdog_ms=20.0)
        for _ in range(10):
            last = be.step(np.array([-700.0]))
        t0 = time.monotonic()
        s = be.receive(1.0)
        waited = time.monotonic() - t0
        assert s is not None and s.tick == last.tick + 1
        assert s.applied == (0.0,) and s.watchdog_tripped
        assert 0.015 < waited < 0.5  # the device waited its 20 ms, then went on at 0
        # Tripped, it runs in real time until re-armed.
        more = [be.receive(0.1) for _ in range(5)]
        assert all(m is not None and m.applied == (0.0,) for m in more)
        assert be.rearm()
        for _ in range(5):
            s = be.step(np.array([-700.0]))
        assert s.applied == (-700.0,) and dev.core.state == WatchdogState.ARMED
        be.close()


def test_estop_latches_the_outputs_off(link: Path) -> None:
    with DeviceEmulator("hbridge", link=link).start() as dev:
        be = hbridge_host(str(link))
        for _ in range(5):
            s = be.step(np.array([2.0, -2.0]))
        assert s.applied == (2.0, -2.0)
        dev.press_estop()
        for _ in range(3):
            s = be.step(np.array([2.0, -2.0]))
        assert s.applied == (0.0, 0.0) and s.watchdog_tripped
        assert not be.rearm() and "refused the re-arm: estop pressed" in be.fault
        dev.release_estop()
        for _ in range(3):
            s = be.step(np.array([2.0, -2.0]))
        assert s.applied == (0.0, 0.0)  # released, still latched
        assert be.rearm() and not be.fault
        for _ in range(3):
            s = be.step(np.array([2.0, -2.0]))
        assert s.applied == (2.0, -2.0) and not s.watchdog_tripped
        be.close()


def test_line_noise_is_counted_and_costs_no_tick(link: Path) -> None:
    rng = np.random.default_rng(3)
    with DeviceEmulator("furuta", link=link).start() as dev:
        be = furuta_host(str(link), watchdog_ms=1000.0)
        ticks = []
        for k in range(200):
            if k % 10 == 5:
                # Between frames: the device waits for this tick's command.
                dev.inject(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8)
                           .tobytes())  # fmt: skip
            ticks.append(be.step(np.array([0.0])).tick)
        assert ticks == list(range(200))
        c = be.counters
        errors = sum(c[k] for k in ("crc_errors", "cobs_errors", "short_frames",
                                    "unknown_types", "layout_errors"))  # fmt: skip
        assert errors >= 10 and c["resyncs"] >= 10 and c["seq_gaps"] == 0
        be.close()


def test_unplugged_device_is_a_fault_and_a_new_one_reconnects(link: Path) -> None:
    dev = DeviceEmulator("furuta", link=link, boot_id=1).start()
    be = furuta_host(str(link), poll_interval=0.02)
    for _ in range(30):
        before = be.step(np.array([500.0]))
    dev.unplug()
    s = be.step(np.array([500.0]))
    assert be.fault.startswith(f"device {link} disconnected") and not be.connected
    assert s.watchdog_tripped and s.applied == (0.0,) and s.tick == before.tick + 1
    assert s.counts == before.counts and s.epoch == 1  # held readings of the same run
    for _ in range(5):
        s = be.step(np.array([500.0]))
    assert s.sample_t[0] == pytest.approx(before.sample_t[0] + 6 * FURUTA_T)
    with DeviceEmulator("furuta", link=link, boot_id=2).start() as dev2:
        deadline = time.monotonic() + 5.0
        while not be.connected and time.monotonic() < deadline:
            s = be.step(np.array([500.0]))
        assert be.connected and be.counters["reconnects"] == 1
        assert be.counters["disconnects"] == 1
        # Back, but not armed: the fault stays in words until the operator re-arms.
        assert be.needs_rearm and be.fault.startswith(f"device {link} disconnected")
        for _ in range(3):
            s = be.step(np.array([500.0]))
        assert s.epoch == 2 and s.watchdog_tripped and s.applied == (0.0,)
        assert s.tick > before.tick + 6  # the ticks go on; the new device counts anew
        assert dev2.core.state == WatchdogState.DISARMED
        assert be.rearm() and not be.fault and not be.needs_rearm
        for _ in range(3):
            s = be.step(np.array([500.0]))
        assert s.applied == (500.0,) and not s.watchdog_tripped
        be.close()


#: Real time, run alone (deploy/test.sh): the board emulator's process ticks on its own
#: clock with a 200 ms watchdog, which a fully loaded machine was seen to exceed.
@pytest.mark.realtime
def test_device_command_line_makes_the_link_and_removes_it(tmp_path: Path) -> None:
    link = tmp_path / "pendulab-furuta.tty"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pendulab.devices.device", "--rig", "furuta", "--link",
         str(link), "--mode", "realtime"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30.0
        while not link.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert link.exists(), proc.stdout.read() if proc.stdout else ""
        # A long watchdog: this is the command line's test, not the timing's.
        be = furuta_host(str(link), connect_timeout=10.0, watchdog_ms=200.0)
        ticks = [be.step(np.array([0.0])).tick for _ in range(10)]
        assert ticks == sorted(ticks) and not be.fault
        be.close()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "pendulab device emulator: furuta at" in out and "unplugged" in out
    assert not link.exists()
