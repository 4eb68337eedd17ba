"""kill -9 of each process in turn while the pendulum balances inverted, under ``pendulab up``.

The launcher runs the whole emulated H-bridge rig (the four loop services, the logger
and the dashboard) as a lab runs it, in each process layout it ships: every service in
a process of its own (the layout for several machines), and the loop's four
components in one process (the single-machine deployments' ``[processes]`` group),
where a kill of that process takes the emulated rig with it, as the acquisition's
does alone. The rig is zeroed (a supervisor state
file as zeroing leaves it), the pendulum is lifted upright, balanced, and then one
service is killed with SIGKILL. For each service the test checks what the reliability
issue asks of it:

* the motors are at 0 V within 3 ticks of the loss being detectable: the acquisition's
  watchdog for a lost supervisor, the supervisor's state timeout for a lost estimator
  or acquisition, its request age (or the restart) for a lost controller; the logger
  and the dashboard are no part of the loop, and the pendulum goes on balancing
  without them;
* nothing moves until an explicit re-arm: every command applied after the trip is 0 V,
  also after the service is back;
* the launcher restarts the service after its first back-off delay (0.5 s);
* zeroing survives, except when the acquisition itself restarts: its encoder counters
  start again from zero, so the supervisor forgets the zeroing and says so;
* the logger's files show each fault and each recovery, with no sequence gap in any
  stream of the processes that stayed up.

The router of the secure profile is killed the same way in a run of its own
(:func:`test_kill_9_of_the_router_in_the_secure_profile`): with it every link goes,
the acquisition's watchdog is what puts the motors at 0 V, and the clients find the
restarted router by themselves.

Lockstep timing, so that "ticks" are the rig's own time whatever the machine's load: the
emulated rig advances one 1 ms period per actuator command, and the watchdogs, stretched
by ``config.LOCKSTEP_TIMEOUT_SCALE`` in wall time, still trip on a dead service before
the next tick is simulated. (In real time this two-core machine stalls for hundreds of
milliseconds, and the pendulum falls on its own; the real-time figures for a lost link
come from ``tests/test_network_faults.py``.) The measured times are written to the
reliability record.
"""

from __future__ import annotations

import math
import os
import re
import signal
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from harness import LAYOUTS, Recorder, free_port, matched_publisher, prezeroed
from launching import LauncherRun
from pendulab.logs.runlog import SequenceTracker, find_runs, peek_header, read_logged, sequence_gaps
from pendulab.wire import messages as m
from pendulab.wire.bus import query_latest
from pendulab.wire.keys import RigKeys
from reliability import record

#: Run alone, after the parallel part (deploy/test.sh): in lockstep, but what these tests
#: check is timed (the launcher's restarts, the 30 s waits for a restarted process, the
#: logger's record across its own restart), and the parallel part's heaviest files
#: (diagnosis, truth simulation, the serial rig, the firmware's sanitised build) beside
#: them starved the lockstep rig to 110-220 ticks/s in CI.
pytestmark = pytest.mark.realtime

RATE_HZ = 1000.0  # the H-bridge's rate (harness.write_config)
#: A dead controller: the supervisor applies its last request for at most this many
#: ticks (``max_request_age``, its default), then 0 V.
REQUEST_AGE_TICKS = 2
SERVICES = ("acquisition", "estimator", "supervisor", "controller", "logger", "dashboard")
#: The order of the kills in each layout: the process with the acquisition last, since
#: it takes the zeroing with it.
KILL_ORDER = {
    "per-service": ("dashboard", "logger", "estimator", "controller", "supervisor", "acquisition"),
    "loop-process": ("dashboard", "logger", "loop"),
}
KEYS = RigKeys("test")
#: Ticks allowed between the loss becoming detectable and 0 V at the motors.
SLACK_TICKS = 3
#: The rig no faster than real time: a second of the test's waits is a second of the
#: rig's (as for a lab's rig), and the loop in one process does not run five times that
#: and fill the log for nothing. Lockstep all the same: a loaded machine slows it, and no
#: tick is lost or late.
LOCKSTEP_AT_REAL_TIME = "target_realtime_rate = 1.0"


class Operator:
    """The test's operator client: commands numbered per key, as every publisher does."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._pubs: dict[str, Any] = {}
        self._seq: dict[str, int] = {}

    def send(self, command: str, body: m.Message) -> None:
        key = KEYS.operator(command)
        if key not in self._pubs:
            self._pubs[key] = matched_publisher(self.session, key)
        # As `pendulab op` does, before each press: after a router restart the match is
        # made again, and a put before it is lost.
        deadline = time.monotonic() + 10.0
        while not self._pubs[key].matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        self._pubs[key].put(m.encode(body, seq=seq, src="test-operator"))


def latest(session: zenoh.Session, key: str, kind: type[m.Message]) -> Any | None:
    for _, payload in query_latest(session, key, timeout=2.0):
        try:
            return m.decode(payload, kind)[1]
        except m.MessageError:
            continue
    return None


def wait(predicate: Any, timeout: float, what: str, run: LauncherRun) -> float:
    """Wait for ``predicate``; the monotonic time it became true."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return time.monotonic()
        if run.process.poll() is not None:
            raise AssertionError(f"the launcher exited while waiting for {what}:\n{run.output()}")
        time.sleep(0.02)
    status = latest(run.session(), KEYS.status, m.Status)
    raise AssertionError(
        f"timed out after {timeout} s waiting for {what} (status {status}):\n{run.output()[-3000:]}"
    )


def items_since(recorder: Recorder, t0: float) -> list[tuple[m.Header, Any, float]]:
    with recorder.lock:
        return [item for item in recorder.items if item[2] >= t0]


@pytest.fixture(params=sorted(LAYOUTS))
def rig(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LauncherRun]:
    directory = tmp_path_factory.mktemp("kill")
    acquisition = prezeroed(directory, (0.0, 0.0), 0.0)
    extra = f"{acquisition}[dashboard]\nport = {free_port()}\n"
    run = LauncherRun(
        directory, services=SERVICES, timing="lockstep", extra=extra,
        processes=LAYOUTS[request.param], timing_extra=LOCKSTEP_AT_REAL_TIME,
    )  # fmt: skip
    run.layout = request.param  # type: ignore[attr-defined]
    try:
        run.wait_alive(timeout=120.0)
        yield run
    finally:
        run.close()


class Balance:
    """Puts the rig into inverted balance and watches it."""

    def __init__(self, run: LauncherRun) -> None:
        self.run = run
        self.session = run.session()
        self.operator = Operator(self.session)
        self.subs = []
        self.sensors = self._record(KEYS.sensors, m.Sensors)
        self.states = self._record(KEYS.state, m.State)
        self.requests = self._record(KEYS.request, m.Request)
        self.actuators = self._record(KEYS.actuator, m.Actuator)
        self.statuses = self._record(KEYS.status, m.Status)

    def _record(self, key: str, kind: type[m.Message]) -> Recorder:
        recorder = Recorder(kind)
        self.subs.append(self.session.declare_subscriber(key, recorder))
        return recorder

    def status(self) -> m.Status | None:
        return latest(self.session, KEYS.status, m.Status)

    def start(self) -> None:
        """Re-arm, lift the pendulum, balance it inverted and let go."""
        run, op = self.run, self.operator
        op.send("rearm", m.OperatorRearm())
        wait(lambda: (s := self.status()) is not None and s.armed, 30, "armed", run)
        op.send("disturbance", m.OperatorDisturbance(kind="lift"))
        wait(lambda: self.upright(0.1), 30, "the pendulum lifted upright", run)
        op.send("mode", m.OperatorMode(mode="inverted"))
        wait(lambda: (s := self.status()) is not None and s.mode == "inverted", 30, "inverted", run)
        # Let go only once the controller balances: its requests are for the inverted
        # mode and the supervisor passes them on.
        entered = time.monotonic()
        try:
            wait(
                lambda: any(
                    a.armed and (a.reason == "pass" or a.reason.startswith("soft limit"))
                    for _, a, _ in items_since(self.actuators, entered)
                ),
                30,
                "the controller balancing",
                run,
            )
        except AssertionError:
            reasons = {a.reason for _, a, _ in items_since(self.actuators, entered)}
            raise AssertionError(
                f"the controller did not balance: commands {reasons}, status {self.status()}, "
                f"last request {self.requests.last()}"
            ) from None
        op.send("disturbance", m.OperatorDisturbance(kind="release"))
        # A second of balance, let go (the rig's second: real-time pace). Unheld and
        # unbalanced, the pendulum falls from 0.1 rad past 0.35 rad in a tenth of that
        # (cosh(w t) = 3.5 from rest, w = sqrt(m_p g l_p / J_p) = 31 rad/s with the
        # shipped hbridge-thesis set; 9.8 rad/s, 0.2 s, with hbridge-physical's J_p).
        time.sleep(1.0)
        assert self.upright(0.35), f"not balancing: {self.states.last()}; {self.status()}"
        status = self.status()
        assert status is not None and status.mode == "inverted" and status.armed, status

    def upright(self, tolerance: float) -> bool:
        state = self.states.last()
        return state is not None and abs(state.x[5] - math.pi) < tolerance


def last_tick(recorder: Recorder, before: float, default: int | None = None) -> int:
    """The newest tick among the messages that arrived before ``before``."""
    ticks = [b.tick for _, b, t in items_since(recorder, 0.0) if t < before]
    if not ticks and default is not None:
        return default
    return max(ticks)


def kill(run: LauncherRun, name: str) -> tuple[int, float]:
    pid = run.children()[name]
    os.kill(pid, signal.SIGKILL)
    return pid, time.monotonic()


def restarted(run: LauncherRun, name: str, old: int, killed_at: float) -> tuple[float, float]:
    """Wait for the launcher's new process and its liveliness: (s to the new process,
    s to its token)."""
    new_at = wait(lambda: run.children().get(name, old) != old, 30, f"a new {name} process", run)
    new = run.children()[name]
    alive_at = wait(lambda: f"{name}: alive (pid {new}" in run.output(), 90, f"{name} alive", run)
    out = run.output()
    said = rf"{name}: died \(killed by SIGKILL\)[^;\n]*; restarting in 0\.5 s"
    assert re.search(said, out), out[-2000:]
    return new_at - killed_at, alive_at - killed_at


def gap_report(messages: list[Any], kills: dict[str, float], output: str) -> str:
    """Where each sequence gap of a run file lies: the stream, the numbers and times on
    either side (relative to each kill), and what the logger said of it."""
    tracker = SequenceTracker()
    lines = []
    for message in messages:
        header = peek_header(message.payload)
        if header is None:
            continue
        stream = tracker.streams.get((message.key, header.src))
        before = (stream.last_seq, stream.last_t) if stream is not None else None
        if tracker.observe(message.key, header) == "gap" and before is not None:
            since = ", ".join(f"{header.t - t:+.3f} s from the {n} kill" for n, t in kills.items())
            lines.append(
                f"{message.key} from {header.src}: seq {before[0]} (t {before[1]:.3f}) then "
                f"{header.seq} (t {header.t:.3f}, {header.t - before[1]:.3f} s later); {since}"
            )
    said = [line for line in output.splitlines() if "gap" in line or "overflow" in line]
    return "\n".join(["sequence gaps in the log:", *lines, "the launcher's output:", *said[-20:]])


def process_words(name: str) -> str:
    """A process in words, for the reliability record."""
    if name == "loop":
        return "loop process (acquisition, estimator, controller, supervisor)"
    return name


def sensors_since(recorder: Recorder, t0: float) -> list[m.Sensors]:
    """The readings that arrived at or after ``t0``, in tick order."""
    return sorted((b for _, b, _ in items_since(recorder, t0)), key=lambda s: s.tick)


def first_zero_applied(sensors: list[m.Sensors], after_tick: int) -> m.Sensors | None:
    """The first reading after ``after_tick`` whose applied voltages are 0 V."""
    for s in sensors:
        if s.tick > after_tick and s.applied and all(u == 0.0 for u in s.applied):
            return s
    return None


def test_kill_9_of_each_service_during_inverted_balance(rig: LauncherRun) -> None:
    run = rig
    balance = Balance(run)
    rows: list[dict[str, str]] = []
    figures: dict[str, dict[str, float]] = {}
    faults: dict[str, str] = {}
    kills: dict[str, float] = {}  # monotonic time of each kill
    layout = run.layout  # type: ignore[attr-defined]
    for name in KILL_ORDER[layout]:
        balance.start()
        before = balance.status()
        assert before is not None and before.zeroed
        last_state = balance.states.last().tick
        old_epoch = balance.sensors.last().epoch
        pid, killed_at = kill(run, name)
        kills[name] = killed_at
        to_process, to_alive = restarted(run, name, pid, killed_at)
        figure = {"restart_s": to_process, "alive_s": to_alive}
        if name in ("logger", "dashboard"):
            # No part of the loop: the pendulum goes on balancing, armed, meanwhile.
            time.sleep(1.0)
            during = [b for _, b, _ in items_since(balance.statuses, killed_at)]
            assert during and all(s.armed and s.mode == "inverted" for s in during), during[-1]
            assert balance.upright(0.35), balance.states.last()
            outcome = "the loop went on: inverted, armed, balancing; no fault"
            safe = "not applicable: no part of the loop"
        else:
            tripped_at = wait(
                lambda: (s := balance.status()) is not None and not s.armed,
                30,
                f"the fault after the {name} died",
                run,
            )
            fault = faults[name] = balance.status().fault
            # Everything the motors were given from the trip on, and a second after the
            # service is back: 0 V, and the supervisor's commands unarmed.
            time.sleep(1.0)
            readings = sensors_since(balance.sensors, killed_at)
            if name in ("acquisition", "loop"):
                # The emulated rig dies with it. The new one starts at 0 V, and the
                # supervisor keeps it there (latched) and forgets the zeroing.
                # (The new process counts its ticks from 0 again: tell its readings
                # by their encoder epoch, not by their ticks.)
                fresh = [s for s in readings if s.epoch != old_epoch]
                assert fresh and all(all(u == 0.0 for u in s.applied) for s in fresh)
                status = balance.status()
                assert status is not None and not status.zeroed, status
                assert not status.armed
                detect = (
                    "the supervisor's state timeout"
                    if name == "acquisition"
                    # The whole loop went: the plant stopped with it, and the supervisor
                    # of the new process, restarted after a crash, comes back latched.
                    else "the restarted supervisor, latched after a crash"
                )
                zero = None
                figure["trip_s"] = tripped_at - killed_at
            else:
                if name == "supervisor":
                    last = last_tick(balance.actuators, killed_at, default=last_state)
                    limit, detect = 1, "the acquisition's watchdog"
                elif name == "controller":
                    last = last_tick(balance.requests, killed_at + 0.05)
                    # Or its restart, if the new one answers within the stretched waits
                    # of those ticks (the supervisor's "controller restarted").
                    limit = REQUEST_AGE_TICKS + 1
                    detect = "the supervisor's request age limit or the controller's restart"
                else:
                    last = last_tick(balance.states, killed_at + 0.05)
                    limit, detect = 1, "the supervisor's state timeout"
                # In lockstep the acquisition waits for the dead service's answer for its
                # watchdog time stretched (20 ms x 100 = 2 s) before it trips, and the
                # restarted supervisor can say "latched" sooner than that: wait for the
                # readings of the tick after, not a fixed second.
                try:
                    wait(
                        lambda t0=killed_at, after=last: (
                            first_zero_applied(sensors_since(balance.sensors, t0), after)
                            is not None
                        ),
                        30,
                        f"0 V at the motors after the {name} died",
                        run,
                    )
                except AssertionError:
                    readings = sensors_since(balance.sensors, killed_at)
                    raise AssertionError(
                        f"no 0 V reading after the {name} died: last tick {last}; "
                        f"{len(readings)} readings since, the first "
                        + str([(r.tick, r.applied, r.watchdog_tripped) for r in readings[:8]])
                    ) from None
                time.sleep(0.5)  # and what the motors were given after it
                readings = sensors_since(balance.sensors, killed_at)
                zero = first_zero_applied(readings, last)
                assert zero is not None
                # The loss is detectable `limit` ticks after the last message (the next
                # tick needs it; a controller's last request may serve two more); 0 V at
                # the motors at most SLACK_TICKS later.
                assert zero.tick <= last + limit + SLACK_TICKS, (zero.tick, last, limit)
                after = [s for s in readings if s.tick >= zero.tick]
                assert all(all(u == 0.0 for u in s.applied) for s in after), "moved before re-arm"
                figure["ticks_to_zero"] = zero.tick - last
                figure["ticks_detectable"] = limit
                figure["trip_s"] = tripped_at - killed_at
                status = balance.status()
                assert status is not None and status.zeroed, f"zeroing lost: {status}"
                assert tuple(status.axis_lengths) == tuple(before.axis_lengths)
            # The supervisor's commands once the loop runs again: 0 V and unarmed.
            wait(
                lambda t0=tripped_at: len(items_since(balance.actuators, t0 + 0.1)) >= 10,
                30,
                "the supervisor's commands after the trip",
                run,
            )
            unarmed = [b for _, b, _ in items_since(balance.actuators, tripped_at + 0.1)]
            assert all(not a.armed and all(u == 0.0 for u in a.u) for a in unarmed)
            assert not balance.status().armed, "re-armed by itself"
            outcome = f"0 V latched ({fault})"
            if name in ("acquisition", "loop"):
                outcome += "; zeroing forgotten on purpose (the counters restarted)"
            else:
                outcome += "; zeroing kept"
            safe = f"{figure['trip_s']:.2f} s to the latched fault (detected by {detect})"
            if zero is not None:
                safe += (
                    f"; 0 V at the motors {figure['ticks_to_zero']:.0f} ticks after the last "
                    f"message, detectable after {limit}"
                )
        figures[name] = figure
        rows.append(
            {
                "what": f"kill -9 of the {process_words(name)} during inverted balance "
                f"(pendulab up, {layout} layout, lockstep at {RATE_HZ:.0f} Hz)",
                "how_often": "1",
                "outcome": outcome,
                "safe_state": safe,
                "recovery": f"the launcher restarted it after {to_process:.2f} s, alive after "
                f"{to_alive:.2f} s" + ("; re-arm" if name not in ("logger", "dashboard") else ""),
                "source": "tests/test_kill_each_service.py",
            }
        )
        # Re-arm: back to idle, never straight to balancing (after the acquisition the
        # rig is armed but unzeroed: zeroing is the next thing an operator does).
        # (After a logger or dashboard kill the rig is armed already: wait for idle too.)
        balance.operator.send("rearm", m.OperatorRearm())
        wait(
            lambda: (s := balance.status()) is not None and s.armed and s.mode == "idle",
            30,
            "re-armed and idle",
            run,
        )

    # The logger's files: each fault, each re-arm after it, and no gap in any stream.
    runs = find_runs(run.directory / "runs", "test")
    assert len(runs) >= 2, runs  # the killed logger's run and the new one
    changes: list[tuple[bool, str]] = []  # (armed, fault) as the log shows them change
    for paths in runs.values():
        messages, reports = read_logged(paths)
        tracker = sequence_gaps(messages)
        assert tracker.gaps == 0, f"{gap_report(messages, kills, run.output())}\n{reports}"
        for message in messages:
            if message.key == KEYS.status:
                status = m.decode(message.payload, m.Status)[1]
                if not changes or changes[-1] != (status.armed, status.fault):
                    changes.append((status.armed, status.fault))
    for number, (name, fault) in enumerate(faults.items(), start=1):
        where = [i for i, (armed, text) in enumerate(changes) if not armed and text == fault]
        assert where, f"the {name} fault {fault!r} is not in the log: {changes}"
        if number < len(faults):
            # The last re-arm may still be on its way to the logger when the run stops
            # (it was checked live above); every earlier one must be in the file.
            assert any(armed for armed, _ in changes[where[-1] :]), f"no re-arm after {fault!r}"
    record(f"faults-{layout}", rows, figures=figures)
    print(figures)


# -- the secure profile's router ---------------------------------------------------------

#: The acquisition's log line when its watchdog trips (services/acquisition.py).
TRIP_LINE = re.compile(
    r"watchdog tripped: no actuator command for (\d+) ms \(the last for tick (-?\d+)\); "
    r"0 V from tick (\d+) until re-armed"
)


ROUTER_TEST_WATCHDOG_MS = 5.0


@pytest.fixture()
def secure_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LauncherRun]:
    from pendulab.wire import security

    directory = tmp_path_factory.mktemp("kill-router")
    security.generate(directory / "credentials")
    acquisition = prezeroed(directory, (0.0, 0.0), 0.0)
    # 0.5 s in lockstep: shorter than the router's own restart back-off, so the outage
    # always trips it (with the default 2 s the clients may be back first, and lockstep
    # would merely have paused the rig).
    acquisition += f"watchdog_ms = {ROUTER_TEST_WATCHDOG_MS}\n"
    extra = f"{acquisition}[dashboard]\nport = {free_port()}\n"
    run = LauncherRun(
        directory, services=SERVICES, timing="lockstep", extra=extra, secure=True,
        identity="cli",
    )  # fmt: skip
    try:
        run.wait_alive(timeout=120.0)
        yield run
    finally:
        run.close()


def gaps_outside(messages: list[Any], start: float, end: float) -> list[str]:
    """The sequence gaps of the logged streams that the interval ``start``..``end``
    (monotonic time) does not explain: those whose last message before and first after
    both lie before ``start`` or both after ``end``."""
    from pendulab.logs.runlog import peek_header

    last: dict[tuple[str, str], m.Header] = {}
    unexplained = []
    for message in messages:
        header = peek_header(message.payload)
        if header is None:
            continue
        stream = (message.key, header.src)
        before = last.get(stream)
        last[stream] = header
        if before is None or header.seq <= before.seq + 1:
            continue
        if before.t > end or header.t < start:
            unexplained.append(
                f"{stream}: seq {before.seq} (t {before.t:.3f}) -> {header.seq} "
                f"(t {header.t:.3f}), outage {start:.3f}..{end:.3f}"
            )
    return unexplained


def test_kill_9_of_the_router_in_the_secure_profile(secure_rig: LauncherRun) -> None:
    run = secure_rig
    log_path = run.directory / "runs" / "logs" / "acquisition.log"
    balance = Balance(run)
    balance.start()
    before = balance.status()
    assert before is not None and before.zeroed
    router = run.router()
    assert router is not None, run.output()[-2000:]
    trips_before = len(TRIP_LINE.findall(log_path.read_text()))
    last_seen = balance.actuators.last().tick

    os.kill(router, signal.SIGKILL)
    killed_at = time.monotonic()
    new_at = wait(lambda: run.router() not in (None, router), 30, "a new router process", run)
    new = run.router()
    listening_at = wait(
        lambda: f"router: started (pid {new})" in run.output(), 60, "the router listening", run
    )
    out = run.output()
    said = r"router: died \(killed by SIGKILL\)[^;\n]*; restarting in 0\.5 s"
    assert re.search(said, out), out[-2000:]

    # The acquisition lost its commands with the router: its watchdog put 0 V on the
    # motors at the next tick, as its log says (nobody else could see it then).
    wait(
        lambda: len(TRIP_LINE.findall(log_path.read_text())) > trips_before,
        30,
        "the acquisition's watchdog",
        run,
    )
    trips = TRIP_LINE.findall(log_path.read_text())
    assert len(trips) == trips_before + 1, trips
    _, last_command, zero_tick = (int(v) for v in trips[-1])
    assert last_command >= last_seen, (last_command, last_seen)
    detectable = 1  # the next tick needs the command that did not come
    assert zero_tick - last_command <= detectable + SLACK_TICKS, (zero_tick, last_command)

    # Every client finds the new router by itself: all six services alive again.
    alive_at = wait(lambda: set(SERVICES) <= run.alive(), 90, "every service back", run)
    tripped_at = wait(
        lambda: (s := balance.status()) is not None and not s.armed, 30, "the latched fault", run
    )
    status = balance.status()
    fault = status.fault
    assert status.zeroed and tuple(status.axis_lengths) == tuple(before.axis_lengths), status
    # Nothing moves until re-arm: every reading since the trip is 0 V, watchdog tripped,
    # and the supervisor's commands once it hears the rig again are 0 V and unarmed.
    wait(
        lambda: len(items_since(balance.actuators, alive_at)) >= 10,
        30,
        "the supervisor's commands after the router came back",
        run,
    )
    time.sleep(1.0)
    readings = [b for _, b, _ in items_since(balance.sensors, killed_at) if b.tick >= zero_tick]
    assert readings, "no reading from the acquisition after the router came back"
    assert all(s.watchdog_tripped and all(u == 0.0 for u in s.applied) for s in readings)
    unarmed = [b for _, b, _ in items_since(balance.actuators, alive_at)]
    assert all(not a.armed and all(u == 0.0 for u in a.u) for a in unarmed), unarmed[-1]
    assert not balance.status().armed, "re-armed by itself"

    # The press needs both its listeners (the supervisor and the acquisition) matched
    # again through the new router, and the publisher's match says only "some". Seen
    # in CI once on a starved machine: the first press after the restart did not
    # re-arm. An operator whose press shows nothing presses again; so does this test,
    # at most twice more, and says so if it had to.
    presses = 0
    rearmed_at = None
    while rearmed_at is None:
        balance.operator.send("rearm", m.OperatorRearm())
        presses += 1
        try:
            rearmed_at = wait(
                lambda: (s := balance.status()) is not None and s.armed, 10, "re-armed", run
            )
        except AssertionError as exc:
            if presses == 3:
                said = [
                    line for line in log_path.read_text().splitlines()[-40:] if "re-arm" in line
                ]
                raise AssertionError(f"no press took; acquisition {said}: {exc}") from None
    assert balance.status().mode == "idle"
    # And the rig is operable again: it balances once more.
    balance.start()

    # The logger stayed up: its file shows the fault and the re-arm, and a stream has a
    # gap only where the router was gone (what was published then had nowhere to go).
    time.sleep(1.0)
    runs = find_runs(run.directory / "runs", "test")
    messages = [msg for paths in runs.values() for msg in read_logged(paths)[0]]
    assert not gaps_outside(messages, killed_at, alive_at), gaps_outside(
        messages, killed_at, alive_at
    )
    changes: list[tuple[bool, str]] = []
    for message in messages:
        if message.key == KEYS.status:
            logged = m.decode(message.payload, m.Status)[1]
            if not changes or changes[-1] != (logged.armed, logged.fault):
                changes.append((logged.armed, logged.fault))
    where = [i for i, (armed, text) in enumerate(changes) if not armed and text == fault]
    assert where, f"the fault {fault!r} is not in the log: {changes}"
    assert any(armed for armed, _ in changes[where[-1] :]), f"no re-arm after {fault!r}"

    figures = {
        "restart_s": new_at - killed_at,
        "listening_s": listening_at - killed_at,
        "all_alive_s": alive_at - killed_at,
        "trip_s": tripped_at - killed_at,
        "ticks_to_zero": zero_tick - last_command,
        "rearmed_after_alive_s": rearmed_at - alive_at,
        "rearm_presses": presses,
    }
    row = {
        "what": f"kill -9 of the router (secure profile) during inverted balance "
        f"(pendulab up, lockstep at {RATE_HZ:.0f} Hz)",
        "how_often": "1",
        "outcome": f"0 V latched ({fault}); zeroing kept; the log has gaps only while "
        "the router was gone",
        "safe_state": f"0 V at the motors {zero_tick - last_command} ticks after the last "
        f"command, detectable after {detectable} (the acquisition's watchdog)",
        "recovery": f"the launcher restarted it after {figures['restart_s']:.2f} s, listening "
        f"after {figures['listening_s']:.2f} s; every service reconnected after "
        f"{figures['all_alive_s']:.2f} s; re-arm",
        "source": "tests/test_kill_each_service.py",
    }
    record("faults-router", [row], figures=figures)
    print(figures)
