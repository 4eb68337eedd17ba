"""The whole hardware path without a board: the services on real processes and real
Zenoh on loopback (``tests/harness.py``), the acquisition's serial backend, and the
device emulator behind the serial protocol on a real pseudo-terminal
(``docs/hardware.md``).

The emulated board runs either as its own process, as ``pendulab up`` starts it
(``python -m pendulab.app.device_emulator``), or on a thread of the test, where the test
is also the operator's hand (it holds the pendulum until it lets go, as on the real rig,
where disturbances are by hand) and reads what the board applied, tick by tick. Lockstep
board and lockstep services make the runs deterministic in ticks whatever the machine's
load; the board's watchdog then trips on wall time after ``watchdog_ms`` stretched as the
host's watchdogs are (to the 1 s the emulated board takes at most).
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from harness import LAYOUTS, Recorder, RigProcesses, rearm_and_enter
from launching import LauncherRun
from pendulab.devices.device import DeviceEmulator, RigSettings
from pendulab.devices.kernel_workers import WorkerPriority
from pendulab.devices.protocol import PROTOCOL_VERSION, FrameDecoder, SensorFrame, WatchdogState
from pendulab.wire import config as config_mod
from pendulab.wire import messages as m
from pendulab.wire.bus import query_latest
from pendulab.wire.config import KERNEL_WORKERS_MAX_PRIORITY

ROOT = Path(__file__).resolve().parents[1]
LOOP_PROCESS = LAYOUTS["loop-process"]
FURUTA_RATE_HZ = 200.0
HBRIDGE_RATE_HZ = 1000.0
#: The tick a scripted Furuta swing-up starts at (as in test_rig_services.py: ahead of
#: the ticks a rig runs before its first operator command).
FURUTA_ENTRY_TICK = 5000
ENTRY_LEAD_TICKS = 400
#: The board's watchdog in lockstep: the configured 20 ms stretched 100x, capped at the
#: longest the emulated board takes (its CAPABILITIES).
LOCKSTEP_BOARD_WATCHDOG_MS = 1000


def serial_keys(link: Path) -> str:
    """The ``[acquisition]`` keys of the serial backend on ``link`` (to follow the
    table's header)."""
    return f'backend = "serial"\nport = "{link}"\n'


@dataclass(frozen=True)
class Sent:
    """A SENSOR frame the board sent: when, its tick, its watchdog state, the outputs it
    applied over the tick (raw steps)."""

    t: float
    tick: int
    state: WatchdogState
    applied: tuple[int, ...]


class Board:
    """The device emulator on a thread of the test, with the operator's hand on the
    pendulum and a record of every tick it sends and of each valid command's arrival.

    Parameters
    ----------
    rig, link, mode
        As :class:`DeviceEmulator`.
    start_angle_deg : float
        The pendulum at power-up (0 hanging); the H-bridge carriage starts where the
        emulated backend's does (0.07, -0.05 m from the centre).
    held : bool
        The hand holds the pendulum (and with it the arm or carriage it hangs from)
        where it is at power-up until :meth:`release`.
    """

    def __init__(
        self,
        rig: str,
        link: Path,
        *,
        mode: str = "lockstep",
        start_angle_deg: float = 0.0,
        held: bool = False,
        **kw: object,
    ) -> None:
        settings = RigSettings(start_angle_deg=start_angle_deg)
        self.dev = DeviceEmulator(rig, link=link, mode=mode, settings=settings, **kw)  # type: ignore[arg-type]
        self.rig = rig
        self.sent: list[Sent] = []
        self.commands: list[float] = []  # arrival times of valid commands
        self._hold: tuple[float, ...] | None = None
        self._lock = threading.Lock()
        core, board = self.dev.core, self.dev.board
        decoder = FrameDecoder()
        tick, receive, step = core.tick, core.receive, board.step

        def recorded_tick() -> list[bytes]:
            out = tick()
            (frame,) = decoder.feed(core.last_sensor)
            assert isinstance(frame, SensorFrame)
            self.sent.append(Sent(time.monotonic(), frame.seq, frame.state, frame.applied))
            return out

        def recorded_receive(data: bytes) -> list[bytes]:
            before = core.counters["valid_commands"]
            out = receive(data)
            if core.counters["valid_commands"] != before:
                self.commands.append(time.monotonic())
            return out

        def held_step(values: object) -> object:
            out = step(values)  # type: ignore[arg-type]
            with self._lock:
                hold = self._hold
            if hold is not None:
                self._apply_hold(hold)
            return out

        core.tick = recorded_tick  # type: ignore[method-assign]
        core.receive = recorded_receive  # type: ignore[method-assign]
        board.step = held_step  # type: ignore[method-assign]
        if held:
            self.hold_here()
        self.dev.start()

    # -- the hand ---------------------------------------------------------------------

    def _state(self) -> np.ndarray:
        board = self.dev.board
        emu = board.emulator if self.rig == "furuta" else board.rig_model.emulator  # type: ignore[union-attr]
        return emu.state

    def _apply_hold(self, hold: tuple[float, ...]) -> None:
        z = self._state()
        if self.rig == "furuta":
            # x = (alpha, beta, alpha_dot, beta_dot): the pendulum held holds the arm.
            z[0], z[1], z[2], z[3] = hold[0], hold[1], 0.0, 0.0
        else:
            # z = (x_dot, y_dot, theta_dot, x, y, theta): as HBridgeBackend's hand.
            z[3], z[4], z[5] = hold
            z[0] = z[1] = z[2] = 0.0

    def hold_here(self, angle: float | None = None) -> None:
        """Hold the pendulum (at ``angle`` [rad, 0 hanging], or where it is)."""
        z = self._state()
        if self.rig == "furuta":
            hold = (float(z[0]), float(z[1]) if angle is None else angle)
        else:
            hold = (float(z[3]), float(z[4]), float(z[5]) if angle is None else angle)
        with self._lock:
            self._hold = hold

    def release(self) -> None:
        with self._lock:
            self._hold = None

    # -- reading it ---------------------------------------------------------------------

    @property
    def port(self) -> str:
        return self.dev.port

    def unplug(self) -> None:
        self.dev.unplug()


@pytest.fixture
def link(tmp_path: Path) -> Path:
    return tmp_path / "board.tty"


@pytest.fixture
def boards() -> Iterator[list[Board]]:
    """Boards a test plugs in; every one unplugged at the end."""
    made: list[Board] = []
    yield made
    for board in made:
        board.unplug()


def ticks_between(
    states: Recorder, first: int, last: int, timeout: float, *, complete: bool = True
) -> list[m.State]:
    """The states of ticks ``first`` to ``last``, once ``last`` is here; with
    ``complete``, every tick of the range (lockstep loses none; in real time the board's
    ticks go on while the host is late, and the loop publishes the newest). The serial
    backend has no simulation time: a tick is a control period of the board's clock."""
    deadline = time.monotonic() + timeout
    newest = -1
    while time.monotonic() < deadline:
        with states.lock:
            newest = states.items[-1][1].tick if states.items else -1
        if newest >= last:
            with states.lock:
                run = [b for _, b, _ in states.items if first <= b.tick <= last]
            if complete:
                assert [s.tick for s in run] == list(range(first, last + 1)), "ticks missing"
            else:
                assert len(run) > 0.9 * (last - first + 1), f"{len(run)} of the ticks"
            return run
        time.sleep(0.1)
    raise AssertionError(f"tick {last} did not come in {timeout} s (at {newest})")


def off_upright(state: m.State, rig: str) -> float:
    """The pendulum's angle from upright [rad]."""
    angle = state.x[1] if rig == "furuta" else state.x[5]
    return abs(math.remainder(angle - math.pi, 2 * math.pi))


def balances(
    rig: RigProcesses,
    states: Recorder,
    seconds: float,
    rate: float,
    timeout: float,
    complete: bool = True,
) -> None:
    """The next ``seconds`` of board time hold the pendulum within 3 degrees of upright
    after the first second, armed, in ``inverted``."""
    start = states.last().tick
    run = ticks_between(states, start, start + round(seconds * rate), timeout, complete=complete)
    settled = [off_upright(s, rig.rig) for s in run if s.tick >= start + rate]
    assert max(settled) < math.radians(3.0), math.degrees(max(settled))
    status = rig.status()
    assert status.armed and status.mode == "inverted", status


def held_up(rig: RigProcesses, states: Recorder, beta: int) -> None:
    """Wait until the estimator's state shows the pendulum (``x[beta]``) held up: the
    supervisor judges the entry on the state it has when the request comes, and under
    load the hand's hold takes a few ticks to reach it (seen: entry refused, "pendulum
    is 180 deg from upright")."""
    rig.wait_for(
        lambda: (
            (s := states.last()) is not None
            and abs(math.remainder(s.x[beta] - math.pi, math.tau)) < 0.2
        ),
        30,
        "the pendulum held up in the estimated state",
    )


def furuta_balancing(
    rig: RigProcesses, board: Board, states: Recorder, complete: bool = True
) -> None:
    """Zero the arm, re-arm, enter inverted with the pendulum held 4 degrees off upright,
    let go, and balance 3 s (every tick of them with ``complete``)."""
    rig.operator("mode", m.OperatorMode(mode="zeroing"))
    rig.wait_for(lambda: rig.status().zeroed, 30, "Furuta zeroing")
    board.hold_here(math.pi + math.radians(4.0))
    held_up(rig, states, beta=1)
    rearm_and_enter(rig, "inverted")
    board.release()
    balances(rig, states, 3.0, FURUTA_RATE_HZ, 120, complete)


# ------------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    ("acquisition", "device", "words"),
    [
        ('backend = "usb"', "", "acquisition.backend = 'usb' is unknown"),
        ('backend = "serial"', "", "acquisition.port must name the I/O board's serial port"),
        ('port = "/dev/ttyACM0"', "", "acquisition.port = '/dev/ttyACM0' is for backend"),
        ('backend = "serial"\nport = "/dev/ttyACM0"\nbaud = 0', "", "acquisition.baud = 0"),
        ('backend = "serial"\nport = "x"\nbaud = 921600.0', "", "acquisition.baud must be an"),
        ('backend = "serial"\nport = "x"\nwatchdog_ms = 20.5', "", "acquisition.watchdog_ms"),
        ('backend = "serial"\nport = "x"\nhold_pendulum = true', "", "hold_pendulum"),
        ('backend = "serial"\nport = "x"', "emulate = 1", "device.emulate must be true"),
        ('backend = "serial"\nport = "x"', 'mode = "fast"', "device.mode = 'fast'"),
        ('backend = "serial"\nport = "x"', 'core = "asm"', "device.core = 'asm' must be one"),
        ('backend = "emulated"', "emulate = true", "device.emulate needs acquisition.backend"),
        ('backend = "serial"\nport = "x"', "link = 1", "unknown key(s) 'link'"),
    ],
)
def test_serial_keys_are_checked_by_name(
    tmp_path: Path, acquisition: str, device: str, words: str
) -> None:
    path = tmp_path / "rig.toml"
    text = f'rig = "furuta"\n[acquisition]\n{acquisition}\n'
    if device:
        text += f"[device]\n{device}\n"
    path.write_text(text)
    with pytest.raises(config_mod.ConfigError) as err:
        config_mod.load(path)
    assert str(path) in str(err.value) and words in str(err.value)


def test_the_configurations_board_cores_are_the_emulators() -> None:
    from pendulab.devices.device import CORES

    assert config_mod.DEVICE_CORES == CORES


def test_serial_defaults_and_a_port_beside_the_config(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(
        'rig = "hbridge"\n[acquisition]\nbackend = "serial"\nport = "board.tty"\n'
        '[device]\nemulate = true\n[timing]\nmode = "lockstep"\n'
    )
    cfg = config_mod.load(path)
    assert cfg.acquisition.baud == 921_600 and cfg.acquisition.watchdog_ms == 20.0
    assert config_mod.serial_port(cfg) == str(tmp_path / "board.tty")
    assert cfg.device_mode == "lockstep"  # follows the timing unless set
    for name in ("furuta-serial-emulated", "hbridge-serial-emulated"):
        shipped = config_mod.load(ROOT / "deploy" / f"{name}.toml")
        assert shipped.acquisition.backend == "serial" and shipped.device.emulate
        assert shipped.acquisition.watchdog_ms == 20.0  # the code's safety default
        assert shipped.timing.mode == "realtime" and shipped.device_mode == "realtime"


def test_a_boards_fault_is_put_in_words_and_its_counters_in_the_health(link: Path) -> None:
    """What the acquisition says of a board whose outputs went off, from a real backend
    on a real pseudo-terminal: its e-stop, its watchdog, the link lost."""
    from pendulab.devices.serial_backend import SerialBackend
    from pendulab.services.acquisition import _device_trips, device_fault, device_info

    with DeviceEmulator("hbridge", link=link).start() as dev:
        be = SerialBackend(str(link), "hbridge", control_period=1e-3, command_limit=24.4)
        for _ in range(5):
            s = be.step(np.array([1.0, -1.0]))
        assert not s.watchdog_tripped
        armed_trips = _device_trips(be)
        dev.press_estop()
        for _ in range(3):
            s = be.step(np.array([1.0, -1.0]))
        assert s.watchdog_tripped
        assert device_fault(be, armed_trips) == (
            f"device {link}: its e-stop was pressed (outputs 0 until released and re-armed)"
        )
        dev.release_estop()
        assert be.rearm()
        armed_trips = _device_trips(be)
        be.step(np.array([1.0, -1.0]))
        time.sleep(0.1)  # quiet for longer than the board's 20 ms: it trips (lockstep)
        for _ in range(3):
            s = be.step(np.array([1.0, -1.0]))
        assert s.watchdog_tripped and be.device_state == WatchdogState.TRIPPED
        assert device_fault(be, armed_trips) == (
            f"device {link}: its watchdog tripped (no valid command for 20 ms)"
        )
        info = device_info(be)
        assert info["device_board_watchdog_trips"] == 1.0 and info["device_watchdog_state"] == 2
        assert info["device_connected"] == 1.0 and info["device_watchdog_ms"] == 20.0
        assert not any(k.startswith("device_device_") for k in info)
        # With the acquisition's own (about 20), the health message's 64 entries hold it.
        assert len(info) <= 40
        dev.unplug()
        be.step(np.array([1.0, -1.0]))
        assert device_fault(be).startswith(f"device {link} disconnected (")
        assert device_info(be)["device_connected"] == 0.0
        be.close()


# ----------------------------------------------------------------------- closed loops


def test_furuta_swings_up_and_balances_through_the_serial_board(tmp_path: Path) -> None:
    """The board as ``pendulab up`` starts it, in its own process, on the reference
    firmware's C core (``[device] core = "c"``: the protocol and watchdog code a board
    runs; the H-bridge tests run the Python core); seed 001 sec. 1.2 through the serial
    path: up within 20 s, held 10 s."""
    link = tmp_path / "board.tty"
    extra = f'[acquisition]\n{serial_keys(link)}[device]\ncore = "c"\n'
    with RigProcesses(tmp_path, rig="furuta", extra_config=extra, processes=LOOP_PROCESS) as rig:
        log = open(tmp_path / "device.log", "wb")  # noqa: SIM115 - closed below
        device = subprocess.Popen(
            [sys.executable, "-m", "pendulab.app.device_emulator", "--config", str(rig.config)],
            stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        try:
            rig.wait_for(lambda: link.exists() or device.poll() is not None, 60, "the link")
            assert device.poll() is None, (tmp_path / "device.log").read_text()
            rig.start()
            states = rig.record(rig.keys.state, m.State)
            rig.operator("mode", m.OperatorMode(mode="zeroing"))
            rig.wait_for(lambda: rig.status().zeroed, 30, "Furuta zeroing")
            at = max(FURUTA_ENTRY_TICK, rig.status().tick + ENTRY_LEAD_TICKS)
            rig.operator("mode", m.OperatorMode(mode="swingup", at_tick=at))
            rig.wait_for(lambda: rig.status().mode == "swingup", 60, "swing-up mode")
            run = ticks_between(states, at, at + round(32.0 * FURUTA_RATE_HZ), 300)
            t = np.array([(s.tick - at) / FURUTA_RATE_HZ for s in run])
            up = np.array([off_upright(s, "furuta") for s in run]) < math.radians(10.0)
            caught = next(
                (t[i] for i in np.flatnonzero(up) if t[-1] >= t[i] + 10.0
                 and np.all(up[(t >= t[i]) & (t <= t[i] + 10.0)])),
                None,
            )  # fmt: skip
            assert caught is not None and caught <= 20.0, caught
            assert rig.status().armed, rig.status().fault
            health = rig.health("acquisition")
            assert health.info["emulated"] == 0.0 and health.info["device_connected"] == 1.0
            assert health.info["device_commands_sent"] > 6400
            assert health.info["device_crc_errors"] == 0 and health.info["device_seq_gaps"] == 0
            assert health.info["device_watchdog_ms"] == LOCKSTEP_BOARD_WATCHDOG_MS
            assert health.detail.startswith("pendulab-furuta (firmware emulator-c-")
        finally:
            device.terminate()
            device.wait(timeout=10)
            log.close()
    out = (tmp_path / "device.log").read_text()
    assert device.returncode == 0 and "unplugged" in out, out
    assert "c core, firmware 'emulator-c-" in out, out
    assert not link.exists()  # the board took its link with it


def test_hbridge_zeroes_and_balances_inverted_through_the_serial_board(
    tmp_path: Path, link: Path, boards: list[Board]
) -> None:
    """Cart and pendulum zeroing against the board's limit switches, then the operator
    lifts the pendulum upright, enters inverted and lets go."""
    boards.append(board := Board("hbridge", link))
    extra = f"[acquisition]\n{serial_keys(link)}"
    with RigProcesses(tmp_path, extra_config=extra, processes=LOOP_PROCESS) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        rig.operator("zeroing_speed", m.OperatorZeroingSpeed(rpm=150.0))
        rig.operator("mode", m.OperatorMode(mode="zeroing"))
        rig.wait_for(lambda: rig.status().mode == "zeroing", 30, "zeroing to start")
        rig.wait_for(lambda: rig.status().zeroed, 240, "zeroing to finish")
        status = rig.status()
        assert status.armed and status.mode == "idle", status.fault
        assert status.axis_lengths == pytest.approx((0.50, 0.40), rel=0.01)
        # The board's carriage powered up at (0.07, -0.05) from the centre:
        assert status.origin == pytest.approx((-0.07, 0.05), abs=2e-3)
        health = rig.health("acquisition")
        assert health.info["device_outputs_clamped"] == 0 and health.info["device_fault"] == 0
        # The operator lifts the pendulum 3 degrees short of upright and holds it there.
        board.hold_here(math.pi - math.radians(3.0))
        held_up(rig, states, beta=5)
        rearm_and_enter(rig, "inverted")
        board.release()
        balances(rig, states, 4.0, HBRIDGE_RATE_HZ, 120)
        applied = [s.applied for s in board.sent[-2000:]]
        assert any(any(v != 0 for v in a) for a in applied)  # balanced by the board's outputs
        assert all(s.state == WatchdogState.ARMED for s in board.sent[-2000:])


# ------------------------------------------------------------------------- the watchdog


@pytest.mark.parametrize(
    "timing", ["lockstep", pytest.param("realtime", marks=pytest.mark.realtime)]
)
def test_a_killed_acquisition_leaves_the_board_at_0_within_its_watchdog(
    tmp_path: Path, link: Path, boards: list[Board], timing: str
) -> None:
    """kill -9 of the acquisition's process while it balances: nothing on the host can
    zero the outputs any more; the board does, within ``watchdog_ms`` and a tick of the
    last valid command, latched."""
    boards.append(board := Board("furuta", link, mode=timing, start_angle_deg=180.0, held=True))
    extra = f"[acquisition]\n{serial_keys(link)}"
    with RigProcesses(
        tmp_path, rig="furuta", timing=timing, extra_config=extra, processes=LOOP_PROCESS
    ) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        furuta_balancing(rig, board, states, complete=timing == "lockstep")
        watchdog_ms = board.dev.core.watchdog_ms
        assert watchdog_ms == (LOCKSTEP_BOARD_WATCHDOG_MS if timing == "lockstep" else 20)
        rig.kill("acquisition")  # the loop process: SIGKILL
        killed = time.monotonic()
        rig.wait_for(
            lambda: any(s.t > killed and s.state == WatchdogState.TRIPPED for s in board.sent),
            10,
            "the board's watchdog to trip",
        )
        time.sleep(0.2)
    last_command = board.commands[-1]
    assert last_command < killed
    before = [s for s in board.sent if s.t <= last_command]
    after = [s for s in board.sent if s.t > last_command]
    assert any(s.applied != (0,) for s in before[-50:]), "it was not driving the arm"
    zero = next(i for i, s in enumerate(after) if s.applied == (0,))
    # The command drove the ticks up to the trip; from the trip on every tick is 0, and
    # the watchdog stays tripped (latched).
    assert all(s.state == WatchdogState.ARMED for s in after[:zero])
    assert all(s.applied == (0,) and s.state == WatchdogState.TRIPPED for s in after[zero:])
    tick_s = 1.0 / FURUTA_RATE_HZ
    waited = after[zero].t - last_command
    if timing == "lockstep":
        # Ticked once for the last command, then nothing came: 0 at the next tick, after
        # watchdog_ms of wall time (and a tick, plus this process's scheduling).
        assert zero <= 1
        assert 1e-3 * watchdog_ms <= waited <= 1e-3 * watchdog_ms + tick_s + 0.1, waited
    else:
        # On the board's clock: 20 ms = 4 ticks of 5 ms, the fifth at 0.
        ticks = after[zero].tick - before[-1].tick
        assert ticks <= round(1e-3 * watchdog_ms / tick_s) + 1, ticks
        assert waited <= 1e-3 * watchdog_ms + tick_s + 0.01, waited
        # The killed acquisition could not give the kernel's workers back (it had raised
        # them, docs/hardware.md): a successor takes them on and does.
        successor = WorkerPriority(KERNEL_WORKERS_MAX_PRIORITY)
        successor.refresh()
        assert successor.raised or successor.refused
        successor.restore()
    assert len(after) - zero >= 2  # and it went on at 0


def test_an_unplugged_board_latches_0_v_in_words_and_a_new_one_balances_again(
    tmp_path: Path, boards: list[Board]
) -> None:
    """The board vanishes during balance (its pseudo-terminal closed): 0 V, the fault
    in words in the acquisition's health and log, the supervisor latched. A board
    plugged in at the same path is found by the backend by itself; zeroed again (new
    encoder counts), re-armed, it balances again. At a long path, as a board's
    /dev/serial/by-id/... name is: the health's 200-character detail must still end
    with what to do (seen in CI: a test folder's longer path cut it off)."""
    link = tmp_path / "by-id" / "usb-STMicroelectronics_STM32_VCP_6D8E3B6A5050.tty"
    link.parent.mkdir()
    boards.append(first := Board("furuta", link, start_angle_deg=180.0, held=True))
    extra = f"[acquisition]\n{serial_keys(link)}"
    with RigProcesses(tmp_path, rig="furuta", extra_config=extra, processes=LOOP_PROCESS) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        furuta_balancing(rig, first, states)
        first.unplug()
        unplugged = time.monotonic()
        rig.wait_for(lambda: not rig.status().armed, 30, "the supervisor to latch")
        status = rig.status()
        assert status.mode == "fault", status
        # In the board's words: "acquisition watchdog tripped (device ... disconnected".
        assert f"acquisition watchdog tripped (device {link} disconnected" in status.fault
        rig.wait_for(
            lambda: "disconnected" in rig.health("acquisition").detail, 10, "the fault in words"
        )
        health = rig.health("acquisition")
        # Found on a read or on a write, whichever came first: "(read failed: ...)".
        assert re.match(
            rf"watchdog tripped: device {re.escape(str(link))} disconnected \((read|write) "
            "failed: ",
            health.detail,
        ), health.detail
        assert health.info["watchdog_tripped"] == 1.0 and health.info["device_connected"] == 0.0
        assert f"watchdog tripped: device {link} disconnected" in rig.log("acquisition")
        rig.wait_for(lambda: actuators.since(unplugged + 0.5), 10, "commands after it")
        assert all(a.u == (0.0,) and not a.armed for a in actuators.since(unplugged + 0.5))
        # Plugged in again: a new board (a new boot, new counts), the pendulum held up.
        boards.append(second := Board("furuta", link, start_angle_deg=180.0, held=True))
        # The counters come from the backend five times a second, the detail from the
        # loop's next tick: one health message may hold the first without the second.
        rig.wait_for(
            lambda: (
                (h := rig.health("acquisition")).info.get("device_reconnects") == 1.0
                and h.detail.endswith("; device back: re-arm")
            ),
            20,
            "the backend to find the new board, and the health to say so",
        )
        health = rig.health("acquisition")
        assert health.info["device_needs_rearm"] == 1.0 and health.info["device_disconnects"] == 1
        assert health.info["device_reconnects"] == 1.0, health.info
        assert f"device {link} is back (boot id" in rig.log("acquisition")
        assert all(s.applied == (0,) for s in second.sent)  # nothing moves before a re-arm
        rig.wait_for(lambda: not rig.status().zeroed, 30, "the new encoder epoch")
        rearm_and_enter(rig, "idle")
        rig.wait_for(lambda: rig.health("acquisition").info["device_needs_rearm"] == 0.0, 10, "")
        assert rig.health("acquisition").info["device_rearms"] >= 1
        furuta_balancing(rig, second, states)
        assert rig.health("acquisition").detail.startswith("pendulab-furuta")


# --------------------------------------------------------------------- refusals at start


def start_acquisition_alone(tmp_path: Path, link: Path) -> RigProcesses:
    return RigProcesses(
        tmp_path, rig="furuta", services=("acquisition",), extra_config=f"[acquisition]\n"
        f"{serial_keys(link)}",
    )  # fmt: skip


def test_a_board_of_another_protocol_version_is_refused_in_one_line(
    tmp_path: Path, link: Path, boards: list[Board]
) -> None:
    version = PROTOCOL_VERSION + 1
    boards.append(
        Board("furuta", link, protocol_version=version, device_id="furuta-v2", firmware="2.0.0")
    )
    with start_acquisition_alone(tmp_path, link) as rig:
        rig.start(wait=False)
        proc = rig.procs["acquisition"]
        assert proc.wait(timeout=60) == 1
        log = rig.log("acquisition")
    line = (
        f"device at {link} ('furuta-v2', firmware 2.0.0) speaks serial protocol version "
        f"{version}; this host speaks version {PROTOCOL_VERSION}: update the firmware or the host"
    )
    errors = [row for row in log.splitlines() if " ERROR " in row]
    assert len(errors) == 1 and line in errors[0] and "the acquisition exits" in errors[0], log
    assert "Traceback" not in log


def test_no_board_at_the_port_is_one_line_after_waiting_for_it(tmp_path: Path, link: Path) -> None:
    with start_acquisition_alone(tmp_path, link) as rig:
        started = time.monotonic()
        rig.start(wait=False)
        assert rig.procs["acquisition"].wait(timeout=60) == 1
        took = time.monotonic() - started
        log = rig.log("acquisition")
    assert f"waiting up to 10 s for {link} to appear" in log
    errors = [row for row in log.splitlines() if " ERROR " in row]
    assert len(errors) == 1 and f"no device at {link}: the path did not appear" in errors[0]
    assert "Traceback" not in log and took >= 10.0


# -------------------------------------------------------------------------- the launcher


def test_up_starts_the_emulated_board_first_and_restarts_it(tmp_path: Path) -> None:
    """``pendulab up`` with ``[device] emulate``: the board before the services, its link
    where the acquisition looks; killed, it is started again and the acquisition finds
    it by itself; at the end it is stopped after the services and its link is gone."""
    link = tmp_path / "run" / "board.tty"
    run = LauncherRun(
        tmp_path / "run",
        extra=f"[acquisition]\n{serial_keys(link)}\n[device]\nemulate = true\n",
    )
    try:
        run.wait_alive()
        out = run.output()
        started, logger = out.index("device: started (pid"), out.index("logger: started")
        assert started < out.index(f"device: link {link} up after") < logger
        assert "emulated hbridge board at" in out and "lockstep" in out[started:logger]
        assert "python core" in out[started:logger]
        pid = int(out[started:].split("pid ", 1)[1].split(",", 1)[0])
        run.wait_until(
            lambda: "device  running" in run.output() and "link up" in run.output(), 30, "status"
        )
        os.kill(pid, signal.SIGKILL)
        run.wait_until(lambda: "device: restarted (pid" in run.output(), 30, "a new board")
        assert "device: died (killed by SIGKILL); restarting in 0.5 s" in run.output()

        def reconnected() -> bool:
            for _, payload in query_latest(run.session(), "pendulab/test/health/acquisition"):
                health = m.decode(payload, m.Health)[1]
                return health.info.get("device_reconnects", 0.0) >= 1.0
            return False

        run.wait_until(reconnected, 30, "the acquisition to find the new board")
        assert "restarted (pid" not in run.output().replace("device: restarted (pid", "")
    finally:
        run.close()
    out = run.output()
    # Stopped after the services, the acquisition first (it closes the port).
    assert out.rindex("device: stopped (exited with status 0)") > out.rindex("acquisition: stopped")
    assert not link.exists() and not link.is_symlink()
