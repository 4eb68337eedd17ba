"""The loop's four components in one process: the same rig from outside, safe when it hangs.

Real processes on loopback Zenoh (``tests/harness.py``), the single-machine layout the
deployments ship (``[processes] loop = [acquisition, estimator, controller,
supervisor]``). What a user's client, the logger and the dashboard see must not depend
on the layout: every component's liveliness and health, every per-tick key once per
tick. And the layout must stay safe: a process stopped in the middle of inverted
balance (SIGSTOP, as a hung process is) takes the emulated plant with it, and when it
runs again the motors are at 0 V within three ticks, latched until a re-arm.
"""

from __future__ import annotations

import math
import random
import signal
import time
from collections import Counter
from itertools import pairwise
from pathlib import Path

import pytest
from harness import LAYOUTS, LOOP, WALL_CLOCK_PACE, RigProcesses, prezeroed, rearm_and_enter
from pendulab.wire import messages as m
from pendulab.wire.bus import alive_services

#: Ticks allowed between the stall ending and 0 V at the motors.
SLACK_TICKS = 3


def balance(rig: RigProcesses) -> None:
    """Re-arm, enter inverted (the pendulum held upright), let go, and check it balances."""
    rearm_and_enter(rig, "inverted")
    rig.operator("disturbance", m.OperatorDisturbance(kind="release"))
    time.sleep(1.5)
    state = rig.get(rig.keys.state, m.State)
    assert state is not None and abs(state.x[5] - math.pi) < 0.3, state
    status = rig.status()
    assert status is not None and status.mode == "inverted" and status.armed, status


def test_the_loop_in_one_process_is_the_same_rig_from_outside(tmp_path: Path) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 185.0, held=True)
    with RigProcesses(tmp_path, extra_config=extra, processes=LAYOUTS["loop-process"]) as rig:
        rig.start()
        assert list(rig.procs) == ["loop"]  # one process
        assert set(LOOP) <= alive_services(rig.session, rig.keys.alive_all)
        recorders = {
            "sensors": rig.record(rig.keys.sensors, m.Sensors),
            "state": rig.record(rig.keys.state, m.State),
            "request": rig.record(rig.keys.request, m.Request),
            "actuator": rig.record(rig.keys.actuator, m.Actuator),
        }
        balance(rig)
        t0 = time.monotonic()
        time.sleep(2.0)
        t1 = time.monotonic()
        time.sleep(0.5)  # what was published before t1 has arrived by now
        window = {name: rec.published(t0, t1) for name, rec in recorders.items()}
        ticks = {name: Counter(b.tick for _, b in got) for name, got in window.items()}
        # Every key, once per tick, for the same ticks (lockstep: nothing is dropped).
        common = set(ticks["sensors"]) & set(ticks["state"]) & set(ticks["actuator"])
        assert len(common) > 500, {k: len(v) for k, v in ticks.items()}
        middle = sorted(common)[10:-10]
        for name, counts in ticks.items():
            wrong = [(t, counts[t]) for t in middle if counts[t] != 1]
            # Whether a missing message was never published, or published and lost on
            # the way here: its publisher's numbers have a gap only in the second case.
            seqs = sorted(h.seq for h, _ in window[name])
            gaps = [(a, b) for a, b in pairwise(seqs) if b != a + 1]
            assert not wrong, (name, wrong[:10], "sequence gaps", gaps[:10])
        # The supervisor passed the controller's request for the same tick.
        requests = {r.tick: r for _, r in window["request"]}
        passed = [a for _, a in window["actuator"] if a.reason == "pass"]
        assert passed
        assert all(a.u == requests[a.tick].u for a in passed if a.tick in requests)
        # Each component still has its own health, with its CPU per tick.
        for name in LOOP:
            health = rig.health(name)
            assert health is not None and health.service == name
            assert health.tick_rate > 0 and health.info["cpu_us_per_tick"] > 0, health
        acquisition = rig.health("acquisition")
        assert acquisition is not None and acquisition.info["plant_us_per_tick"] > 0
        # The whole loop is here: the observers' copies go out together at each tick's end.
        assert acquisition.info["observers_us_per_tick"] > 0
        # A user's client queries the latest of each key, as from any layout.
        for key, kind in ((rig.keys.state, m.State), (rig.keys.actuator, m.Actuator)):
            assert rig.get(key, kind) is not None
    # The loop ticked only once every component was set up (the others' set-up and the
    # process's one full collection would have stalled its first ticks).
    lines = (tmp_path / "loop.log").read_text().splitlines()
    ticking = next(i for i, line in enumerate(lines) if "ticking: every component" in line)
    for name in LOOP:
        ready = [i for i, line in enumerate(lines) if f"loop/{name} INFO ready" in line]
        assert ready and ready[0] < ticking, (name, lines[: ticking + 1])


@pytest.mark.realtime
def test_a_stopped_loop_process_resumes_at_0_v_latched(tmp_path: Path) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 185.0, held=True)
    with RigProcesses(
        tmp_path, extra_config=extra, timing="realtime", processes=LAYOUTS["loop-process"]
    ) as rig:
        rig.start()
        sensors = rig.record(rig.keys.sensors, m.Sensors)
        balance(rig)
        loop = rig.procs["loop"]
        loop.send_signal(signal.SIGSTOP)
        stopped_at = time.monotonic()
        time.sleep(0.5)  # 25 watchdog periods: the plant stands still meanwhile
        state = Path(f"/proc/{loop.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        loop.send_signal(signal.SIGCONT)
        assert state == "T", f"the loop process was not stopped ({state})"
        try:
            rig.wait_for(lambda: not rig.status().armed, 10, "the fault after the stall")
        except AssertionError as exc:
            health = rig.health("acquisition")
            raise AssertionError(
                f"{exc}: {rig.status()}; acquisition {health and health.info}\n{rig.log('loop')}"
            ) from None
        time.sleep(1.0)
        readings = sorted(sensors.since(0), key=lambda s: s.tick)
        # Published before the stop, by the publisher's own (monotonic) stamp: this
        # process may receive some of them only after it (seen: 25 ticks behind).
        with sensors.lock:
            before = [b.tick for header, b, _ in sensors.items if header.t < stopped_at]
        last = max(before)
        after = [s for s in readings if s.tick > last + SLACK_TICKS]
        assert after, "no readings after the stall"
        assert all(s.applied == (0.0, 0.0) for s in after), [
            s.tick for s in after if s.applied != (0.0, 0.0)
        ][:5]
        status = rig.status()
        assert status is not None and not status.armed and status.zeroed, status
        # Whichever thread ran first after the stall saw it: the supervisor's timer (the
        # state went stale) or the acquisition's tick (no command for 500 ms).
        assert "state stale" in status.fault or "watchdog" in status.fault, status.fault
        # Nothing moves until an explicit re-arm, which leaves the rig idle.
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 10, "re-armed")
        assert rig.status().mode == "idle"
        time.sleep(0.3)
        assert all(s.applied == (0.0, 0.0) for s in sensors.since(time.monotonic() - 0.2))


def test_stalls_of_the_loop_process_at_rest_latch_nothing(tmp_path: Path) -> None:
    """At rest (idle: 0 V commanded, 0 V on the outputs) a stall of the loop's process
    pushes nothing, wherever it lands: in the plant's step, between two ticks, or in the
    middle of the chain, whose 0 V command then answers readings older than the watchdog
    time. The rig stays armed through a dozen of them; such a command is counted
    (``stale_at_rest_ticks``), not latched. (A stop that lands mid-chain, about one in
    five, latched the rig before.)"""
    extra = prezeroed(tmp_path, (0.0, 0.0), 185.0, held=True)
    with RigProcesses(
        tmp_path, extra_config=extra, timing="realtime", processes=LAYOUTS["loop-process"]
    ) as rig:
        rig.start()
        rig.wait_for(lambda: rig.status() is not None, 30, "supervisor status")
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 10, "re-armed")
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        loop = rig.procs["loop"]
        rng = random.Random(11)
        for _ in range(12):
            loop.send_signal(signal.SIGSTOP)
            time.sleep(rng.uniform(0.03, 0.15))  # 1.5 to 7.5 watchdog periods
            loop.send_signal(signal.SIGCONT)
            time.sleep(rng.uniform(0.05, 0.2))
        time.sleep(0.5)
        status = rig.status()
        assert status is not None and status.armed and status.mode == "idle", status
        assert not status.fault, status
        health = rig.health("acquisition")
        assert health is not None and health.info["watchdog_tripped"] == 0.0, health.info
        print("stale 0 V commands passed at rest:", health.info["stale_at_rest_ticks"])
        assert all(a.u == (0.0, 0.0) for a in actuators.since(0))


def test_a_clean_restart_resumes_the_rig_zeroed_and_armed_a_kill_does_not(
    tmp_path: Path,
) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 185.0, held=True)
    with RigProcesses(
        tmp_path, extra_config=extra, processes=LAYOUTS["loop-process"],
        timing_extra=WALL_CLOCK_PACE,
    ) as rig:  # fmt: skip
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        balance(rig)
        rig.operator("mode", m.OperatorMode(mode="idle"))
        rig.wait_for(lambda: rig.status().mode == "idle", 10, "idle")
        rig.kill("loop", signal.SIGTERM)  # Ctrl-C of `pendulab up`, a clean stop
        stopped_at = time.monotonic()
        assert (tmp_path / ".test-emulated-rig.json").exists()
        time.sleep(0.3)  # the last states in flight are in
        before = max(states.since(0), key=lambda s: s.tick)
        rig.start("loop")
        status = rig.status()
        # Not latched, still zeroed: the rig stood still where the stop left it.
        assert status is not None and status.armed and status.zeroed, status
        assert status.mode == "idle" and not status.fault, status
        with states.lock:
            resumed = [b for _, b, t in states.items if t > stopped_at]
        after = min(resumed, key=lambda s: s.tick)
        # The same encoder counts and the ticks going on: the carriage where it was (at
        # most a tick of its motion away), not where a fresh rig powers up.
        assert after.epoch == before.epoch and after.tick == before.tick + 1, (before, after)
        assert abs(after.x[3] - before.x[3]) < 2e-3 and abs(after.x[4] - before.x[4]) < 2e-3
        assert not (tmp_path / ".test-emulated-rig.json").exists()  # taken, not reused
        # A kill is a crash: latched, and the emulated rig powers up afresh.
        rig.kill("loop")
        rig.start("loop")
        rig.wait_for(lambda: not rig.status().armed, 10, "latched after the kill")
        status = rig.status()
        assert not status.zeroed and "restarted" in status.fault, status
