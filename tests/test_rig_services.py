"""The rig as independent services: real processes, real Zenoh on loopback, lockstep.

Each test starts the services it needs with tests/harness.py and talks to them as a
user's client would: operator commands on the operator keys, state by subscription and
query. Lockstep timing makes the runs deterministic in simulated time whatever the
machine's load.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from harness import (
    CORE,
    SHIPPED,
    TRAVEL,
    WALL_CLOCK_PACE,
    RigProcesses,
    prezeroed,
    rearm_and_enter,
)
from pendulab.wire import messages as m

#: How far ahead of the status's tick a scripted run asks for its mode: time for the
#: command to reach the supervisor and its status the controller, which in lockstep
#: takes a few hundred ticks at most (the idle rig runs at up to about 1000 ticks/s
#: with every service alone). See :func:`entry_tick` for rigs that run faster.
ENTRY_LEAD_TICKS = 400
#: The wall time an entry tick is set ahead of the fastest rig [s]: a command's way to
#: the supervisor and its status's to the controller, with room for a loaded machine
#: (the margin :data:`ENTRY_LEAD_TICKS` gives a rig of every service alone; 0.4 s was
#: too little in CI once, with three test workers on two cores).
ENTRY_LEAD_S = 1.0
#: The Furuta rig's control rate in these tests (harness.write_config).
FURUTA_RATE_HZ = 200.0
#: The tick the scripted swing-up starts at: 200 s of simulated time. Idle in lockstep
#: the loop in one process runs 5 000 to 10 000 ticks a second (every service alone
#: about 1 000), so the rig is there a few seconds after zeroing, and well ahead of
#: where it is when the command goes out.
FURUTA_ENTRY_TICK = 40_000
#: ``[timing]`` for two lockstep rigs that run one script at once: twice real time (400
#: ticks a second at :data:`FURUTA_RATE_HZ`), below what every service alone reaches
#: idle, so that both keep one pace.
SCRIPTED_PACE = "target_realtime_rate = 2.0"


def entry_tick(rigs: list[RigProcesses]) -> int:
    """A tick ahead of every rig by :data:`ENTRY_LEAD_S` of its fastest rate.

    Idle in lockstep, the loop in one process runs several thousand ticks a second, every
    service alone about a thousand: a fixed lead that suits one is too short for the other.
    """
    first = [(time.monotonic(), rig.status().tick) for rig in rigs]
    time.sleep(0.5)
    now = [(time.monotonic(), rig.status().tick) for rig in rigs]
    rate = max((n - f) / (tn - tf) for (tf, f), (tn, n) in zip(first, now, strict=True))
    return max(n for _, n in now) + max(ENTRY_LEAD_TICKS, round(rate * ENTRY_LEAD_S))


def waiting_or_entered(status: m.Status | None, at: int) -> bool:
    """The supervisor holds a swing-up for tick ``at``, or has reached that tick in it."""
    if status is None:
        return False
    return status.pending_tick == at or (status.mode == "swingup" and status.tick >= at)


def states_between(states, first: int, last: int, timeout: float) -> list[tuple[float, m.State]]:
    """(sim_t, state) for the ticks ``first`` to ``last``, once the state of ``last`` is
    here; every tick of the range must be there (lockstep loses none)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with states.lock:
            newest = states.items[-1][1].tick if states.items else -1
        if newest >= last:
            with states.lock:
                run = [(h.sim_t, b) for h, b, _ in states.items if first <= b.tick <= last]
            assert [s.tick for _, s in run] == list(range(first, last + 1)), "ticks missing"
            return run
        time.sleep(0.1)
    raise AssertionError(f"tick {last} did not come in {timeout} s (at {newest})")


def wait_sim_time(
    states, duration: float, timeout: float, after: float = -math.inf
) -> list[tuple[float, m.State]]:
    """Collect (sim_t, state) published after ``after`` (this process's clock) until
    ``duration`` sim-seconds passed.

    By the publisher's stamp, not by when a state came here: on a loaded machine this
    process receives the loop in one process's states thousands of ticks behind.
    """
    deadline = time.monotonic() + timeout
    start = None
    while time.monotonic() < deadline:
        with states.lock:
            items = [(h.sim_t, b) for h, b, _ in states.items if h.t > after]
        if items:
            start = items[0][0] if start is None else start
            if items[-1][0] - start >= duration:
                return [(t, s) for t, s in items if t >= start]
        time.sleep(0.1)
    raise AssertionError(f"{duration} s of simulated time did not pass in {timeout} s")


def test_cart_zeroing_finds_both_axis_lengths_and_ends_centred(tmp_path: Path) -> None:
    with RigProcesses(
        tmp_path, services=("acquisition", "estimator", "supervisor"), processes=SHIPPED
    ) as rig:
        rig.start()
        rig.operator("zeroing_speed", m.OperatorZeroingSpeed(rpm=150.0))
        rig.operator("mode", m.OperatorMode(mode="zeroing"))
        rig.wait_for(lambda: rig.status().mode == "zeroing", 10, "zeroing to start")
        rig.wait_for(lambda: rig.status().zeroed, 150, "zeroing to finish")
        status = rig.status()
        assert status.armed and status.mode == "idle", status.fault
        assert status.axis_lengths[0] == pytest.approx(TRAVEL[0], rel=0.01)
        assert status.axis_lengths[1] == pytest.approx(TRAVEL[1], rel=0.01)
        # The carriage powered up at (0.07, -0.05) from the centre (config defaults):
        assert status.origin == pytest.approx((-0.07, 0.05), abs=2e-3)
        rig.wait_for(lambda: rig.get(rig.keys.state, m.State).zeroed, 5, "zeroed state")
        state = rig.get(rig.keys.state, m.State)
        assert abs(state.x[3]) < 2e-3 and abs(state.x[4]) < 2e-3  # ends centred
        assert abs(state.x[5]) < math.radians(0.5)  # pendulum zero at hanging


#: Run alone, after the parallel part (deploy/test.sh): the rogue controller answers from
#: this test's own process, and beside the parallel part's heaviest files it fell 50
#: ticks behind in CI ("controller silent"), which is the machine's load, not the rule
#: under test. The other lockstep tests here run in the parallel part.
@pytest.mark.realtime
def test_soft_limit_stops_a_controller_driving_into_a_wall(tmp_path: Path) -> None:
    """A rogue controller asks for +X forever; the supervisor's soft limit stops it."""
    extra = prezeroed(tmp_path, (0.0, 0.0), 0.0)
    services = ("acquisition", "estimator", "supervisor")
    # The "controller" is a callback in this test's process, which shares its interpreter
    # with the recorders and the queries: a late answer now and then must not read as a
    # silent controller, since this test is about the soft limit.
    tolerant = "max_request_age_ticks = 50"
    with RigProcesses(
        tmp_path, services=services, extra_config=extra, supervisor_extra=tolerant
    ) as rig:
        rig.start()
        push = {"u": (-12.0, 12.0)}  # Table 6.4.2: motor 1 back, motor 2 forward = +X
        request_pub = rig.session.declare_publisher(rig.keys.request)
        seq = [0]
        # A callback may still be running when the subscriber is undeclared: the
        # publisher is withdrawn under this lock, and no put follows (zenoh-python
        # refuses to undeclare a publisher another thread is using: "Already borrowed").
        answering = threading.Lock()
        withdrawn = [False]

        def answer(sample) -> None:  # the "controller": one request per state
            _, state = m.decode(sample.payload.to_bytes(), m.State)
            with answering:
                if withdrawn[0]:
                    return
                seq[0] += 1
                body = m.Request(tick=state.tick, u=push["u"], mode="simple")
                request_pub.put(m.encode(body, seq=seq[0], src="rogue"))

        sub = rig.session.declare_subscriber(rig.keys.state, answer)
        states = rig.record(rig.keys.state, m.State)
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        try:
            rearm_and_enter(rig, "simple")
            # Three seconds of the rig's time from the mode on, not from the first state
            # recorded: a loaded machine can take that long to re-arm and switch mode, and
            # the carriage would then have had no time to reach the limit.
            entered = time.monotonic()
            wait_sim_time(states, 3.0, 60, after=entered)
            status = rig.status()
            assert status.armed, status.fault  # stopped by the soft limit, not a fault
            reasons = Counter(a.reason for a in actuators.since(0))
            assert "+x" in status.soft_limits, (status, states.last().x[3], reasons)
            x_at_limit = states.last().x[3]
            half, soft = TRAVEL[0] / 2, TRAVEL[0] / 2 * (1 - 2 * 0.05)
            assert soft - 0.03 < x_at_limit < half  # at the soft limit, short of the switch
            assert not any(s > 0.5 for s in states.last().switches)
            limited = [a for a in actuators.since(0) if a.reason.startswith("soft limit")]
            assert limited, "no command was limited"
            push["u"] = (12.0, -12.0)  # and back in
            t0 = time.monotonic()
            rig.wait_for(
                lambda: states.last().x[3] < x_at_limit - 0.05, 60, "the carriage to drive back"
            )
            assert rig.status().armed
            assert time.monotonic() > t0
        finally:
            sub.undeclare()
            with answering:
                withdrawn[0] = True
                request_pub.undeclare()


@pytest.mark.parametrize(
    ("mode", "angle_deg", "target_deg", "band_deg"),
    [("simple", 25.0, 0.0, 1.0), ("inverted", 185.0, 180.0, 2.0)],
)
def test_hbridge_regulation_through_the_services(
    tmp_path: Path, mode: str, angle_deg: float, target_deg: float, band_deg: float
) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), angle_deg, held=mode == "inverted")
    with RigProcesses(tmp_path, extra_config=extra, processes=SHIPPED) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        rearm_and_enter(rig, mode)
        # The operator lets go of the pendulum (held upright until the mode is on).
        released = time.monotonic()
        rig.operator("disturbance", m.OperatorDisturbance(kind="release"))
        run = wait_sim_time(states, 5.0, 120, after=released)
        t0 = run[0][0]
        error = np.array(
            [
                math.degrees(math.remainder(s.x[5] - math.radians(target_deg), 2 * math.pi))
                for _, s in run
            ]
        )
        t = np.array([t for t, _ in run]) - t0
        assert rig.status().armed and rig.status().mode == mode, rig.status().fault
        assert np.max(np.abs(error[t > 2.0])) < band_deg
        peak = max(max(abs(u) for u in a.u) for a in actuators.since(0))
        assert 0.0 < peak <= 24.4


def test_furuta_swings_up_within_20_s_and_holds_10_s(tmp_path: Path) -> None:
    with RigProcesses(tmp_path, rig="furuta", processes=SHIPPED) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        rig.wait_for(lambda: rig.status() is not None, 30, "status")
        rig.operator("mode", m.OperatorMode(mode="zeroing"))  # marks the arm where it is
        rig.wait_for(lambda: rig.status().zeroed, 10, "Furuta zeroing")
        # At a given tick, so that supervisor and controller take the mode on the same
        # state and the run is the same every time (lockstep; the sensor noise is drawn
        # once a tick from the start, so another entry tick is another run: caught
        # after 7.3 s at tick 40 000; 2.2 to 6.1 s at ticks 10 149 to 14 459).
        # Ahead of the rig in any run that started in time; a later one still enters
        # at a tick of its own, ahead of it.
        at = max(FURUTA_ENTRY_TICK, entry_tick([rig]))
        rig.operator("mode", m.OperatorMode(mode="swingup", at_tick=at))
        rig.wait_for(lambda: rig.status().mode == "swingup", 30, "swing-up mode")
        run = states_between(states, at, at + round(32.0 * FURUTA_RATE_HZ), 240)
        t = np.array([ts for ts, _ in run]) - run[0][0]
        off = np.array([abs(math.remainder(s.x[1] - math.pi, 2 * math.pi)) for _, s in run])
        up = off < math.radians(10.0)
        # Caught: the first moment from which the pendulum stays within 10 degrees of
        # upright for 10 s (a swing merely passing through the zone does not count).
        caught = None
        for i in np.flatnonzero(up):
            window = (t >= t[i]) & (t <= t[i] + 10.0)
            if t[-1] >= t[i] + 10.0 and np.all(up[window]):
                caught = t[i]
                break
        assert caught is not None, f"never held 10 s; closest {np.degrees(off.min()):.1f} deg"
        assert caught <= 20.0  # seed 001 sec. 1.2: up within 20 s, held at least 10 s
        assert rig.status().armed, rig.status().fault


def test_killed_controller_zeroes_the_motors_latched_until_rearm(tmp_path: Path) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 185.0, held=True)
    with RigProcesses(tmp_path, extra_config=extra, timing_extra=WALL_CLOCK_PACE) as rig:
        rig.start()
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        requests = rig.record(rig.keys.request, m.Request)
        rearm_and_enter(rig, "inverted")
        rig.operator("disturbance", m.OperatorDisturbance(kind="release"))
        time.sleep(2.0)
        assert rig.status().mode == "inverted"
        rig.kill("controller")
        rig.wait_for(lambda: not rig.status().armed, 30, "the fault to latch")
        last_request = requests.last().tick
        after = sorted(
            (a for a in actuators.since(0) if a.tick > last_request), key=lambda a: a.tick
        )
        # The last request holds for at most two ticks (max_request_age); from the third
        # tick on the output is 0 V and the fault is latched.
        assert after and after[0].tick <= last_request + 3
        zeroed = [a for a in after if a.tick >= last_request + 3]
        assert zeroed and all(all(u == 0.0 for u in a.u) and not a.armed for a in zeroed)
        assert "controller silent" in rig.status().fault
        rig.start("controller")  # as the launcher would
        time.sleep(1.0)
        recent = actuators.since(time.monotonic() - 0.5)
        assert recent and all(all(u == 0.0 for u in a.u) for a in recent)  # nothing moves
        assert rig.status().mode == "fault"
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 10, "re-arm")
        assert rig.status().mode == "idle"  # re-arm returns to idle, not to balancing


def test_bad_messages_on_every_key_are_dropped_and_counted(tmp_path: Path) -> None:
    with RigProcesses(tmp_path, timing_extra=WALL_CLOCK_PACE) as rig:
        rig.start()
        k = rig.keys
        bad = [
            b"\x00\xff garbage",
            msgpack.packb({"v": 99, "type": "state"}),
            msgpack.packb([1, 2, 3]),
            b"x" * (m.MAX_PAYLOAD_BYTES + 10),
            m.encode(m.OperatorRearm(), seq=1, src="x"),  # wrong type for most keys
            msgpack.packb({"v": 1, "type": "request", "seq": 1, "t": 0.0, "sim_t": None,
                           "src": "x", "tick": 1, "u": [float("inf"), 0.0], "mode": "idle"}),
        ]  # fmt: skip
        keys = [
            k.sensors, k.state, k.request, k.actuator, k.status,
            *(k.operator(c) for c in ("mode", "zeroing_speed", "setpoint", "estop", "rearm",
                                      "disturbance")),
        ]  # fmt: skip
        before = {s: rig.health(s) for s in CORE}
        for _ in range(20):
            for key in keys:
                for payload in bad:
                    rig.put_raw(key, payload)
        time.sleep(2.0)
        for name, proc in rig.procs.items():
            assert proc.poll() is None, f"{name} died:\n{rig.log(name)}"
        after = {s: rig.health(s) for s in CORE}
        for name in CORE:
            dropped_before = sum(before[name].dropped.values())
            dropped_after = sum(after[name].dropped.values())
            assert dropped_after > dropped_before, (name, after[name].dropped)
        # The rig still runs: the state keeps coming and the supervisor is armed.
        tick = rig.get(k.state, m.State).tick
        rig.wait_for(lambda: rig.get(k.state, m.State).tick > tick + 100, 20, "ticks to go on")
        assert rig.status().armed
        for kind in ("decode", "schema", "size", "type"):
            assert any(kind in after[s].dropped for s in CORE), kind


def test_servo_moves_the_cart_to_the_operators_setpoint(tmp_path: Path) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 0.0)
    with RigProcesses(tmp_path, extra_config=extra, processes=SHIPPED) as rig:
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        rig.operator("setpoint", m.OperatorSetpoint(x=0.10, y=-0.05))
        rearm_and_enter(rig, "servo")
        assert rig.status().setpoint == pytest.approx((0.10, -0.05))
        wait_sim_time(states, 4.0, 120)
        x, y = states.last().x[3:5]
        assert x == pytest.approx(0.10, abs=0.005) and y == pytest.approx(-0.05, abs=0.005)
        rig.operator("setpoint", m.OperatorSetpoint(x=0.30, y=0.0))  # beyond the envelope
        rig.wait_for(lambda: "outside the soft envelope" in rig.status().refusal, 10, "refusal")
        assert rig.status().setpoint == pytest.approx((0.10, -0.05))


def test_the_emulated_rig_runs_an_augmented_parameter_file(tmp_path: Path) -> None:
    """A file from ``pendulab diagnose`` drives the acquisition's emulator too.

    With a dead band as wide as the amplifier's range (shared/sensing/augmented.py), the swing-up
    law's commands reach the supervisor and the acquisition but move nothing.
    """
    params = tmp_path / "dead.toml"
    params.write_text(
        'rig = "furuta"\nbase = "furuta-thesis"\n\n[[augment]]\neffect = "input_deadband"\n'
        'location = "amplifier"\nd = 6900.0\n'
    )
    with RigProcesses(tmp_path, rig="furuta", processes=SHIPPED) as rig:
        text = rig.config.read_text().replace(
            'rig = "furuta"', f'rig = "furuta"\nparams = "{params}"'
        )
        rig.config.write_text(text)
        rig.start()
        states = rig.record(rig.keys.state, m.State)
        actuators = rig.record(rig.keys.actuator, m.Actuator)
        rig.wait_for(lambda: rig.status() is not None, 30, "status")
        rig.operator("mode", m.OperatorMode(mode="zeroing"))
        rig.wait_for(lambda: rig.status().zeroed, 10, "Furuta zeroing")
        rig.operator("mode", m.OperatorMode(mode="swingup"))
        rig.wait_for(lambda: rig.status().mode == "swingup", 10, "swing-up mode")
        run = wait_sim_time(states, 3.0, 120)
        assert (
            "input_deadband" in rig.log("acquisition").lower()
            or "deadband" in rig.log("acquisition").lower()
        )
    commanded = max(abs(a.u[0]) for a in actuators.since(0))
    assert commanded > 1000.0  # the law pushes, the supervisor passes it on
    arm = max(abs(s.x[0]) for _, s in run)
    pendulum = max(abs(math.remainder(s.x[1], 2 * math.pi)) for _, s in run)
    assert arm < math.radians(1.0) and pendulum < math.radians(2.0)


@pytest.mark.realtime
def test_a_clean_stop_comes_back_armed_and_a_kill_comes_back_latched(tmp_path: Path) -> None:
    """SIGTERM the supervisor alone and start it again: idle, armed, zeroing kept. Then
    SIGKILL it and start it again: latched, zeroing kept.

    In real time with a 10 s acquisition watchdog: in lockstep the acquisition waits for
    the stopped supervisor's command until its watchdog trips (the restarted one never
    sees the state it waits on), and a tripped acquisition watchdog latches the
    supervisor on its own account, whatever the state file says.
    """
    extra = prezeroed(tmp_path, (0.0, 0.0), 0.0) + "watchdog_ms = 10000.0\n"
    saved = tmp_path / "supervisor-state.json"
    with RigProcesses(tmp_path, timing="realtime", extra_config=extra) as rig:
        rig.start()
        # The prepared file has no clean_stop: as after a crash, or a file from before.
        rig.wait_for(lambda: "supervisor restarted" in rig.status().fault, 10, "latched")
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 10, "re-armed")
        before = rig.status()
        assert before.zeroed and json.loads(saved.read_text())["clean_stop"] is False

        rig.kill("supervisor", signal.SIGTERM)
        stopped = json.loads(saved.read_text())
        assert stopped["clean_stop"] is True and stopped["zeroing"] is not None
        rig.start("supervisor")
        status = rig.status()
        assert status.armed and status.mode == "idle" and status.fault == "", status
        assert status.zeroed and status.origin == before.origin
        assert status.axis_lengths == before.axis_lengths
        # The restarted supervisor runs: its file says "not clean" again.
        rig.wait_for(
            lambda: json.loads(saved.read_text())["clean_stop"] is False, 10, "the mark cleared"
        )
        time.sleep(1.0)
        assert rig.status().armed, rig.status().fault  # and nothing else latched it

        rig.kill("supervisor", signal.SIGKILL)
        assert json.loads(saved.read_text())["clean_stop"] is False
        rig.start("supervisor")
        status = rig.status()
        assert not status.armed and "supervisor restarted (was idle)" in status.fault
        assert status.zeroed and status.origin == before.origin


def test_two_scripted_lockstep_swing_ups_are_the_same_tick_for_tick(tmp_path: Path) -> None:
    """Two fresh rigs, the same script: zero, swing up from a given tick for 3 s.

    Lockstep makes each tick's command the supervisor's for that tick, the emulator's
    sensor noise is seeded and drawn once a tick, and the mode is entered on the state
    of the tick asked for, by supervisor and controller alike: every state is then the
    same in both runs, bit for bit. One rig runs every service alone, the other the
    shipped layout (the loop in one process, its messages delivered locally), so the
    runs being the same also says the layouts are the same rig. Both run at once, so
    that one entry tick lies ahead of both, and at one pace (:data:`SCRIPTED_PACE`):
    unpaced, the loop in one process ran 20 times as fast as every service alone, the
    entry tick set a second ahead of it was half a minute ahead of the other, and the
    fast rig's states of the entry had left the recorder's window by the time the slow
    one got there.
    """
    seconds = 3.0
    with contextlib.ExitStack() as stack:
        rigs = []
        for name, layout in (("per-service", {}), ("loop-process", SHIPPED)):
            (tmp_path / name).mkdir()
            rigs.append(
                stack.enter_context(
                    RigProcesses(
                        tmp_path / name, rig="furuta", processes=layout, timing_extra=SCRIPTED_PACE
                    )
                )
            )
        for rig in rigs:
            rig.start(wait=False)
        for rig in rigs:
            rig.wait_alive(CORE)
            rig.wait_for(lambda r=rig: (st := r.status()) is not None and st.tick >= 0, 30, "state")
        states = [rig.record(rig.keys.state, m.State) for rig in rigs]
        requests = [rig.record(rig.keys.request, m.Request) for rig in rigs]
        for rig in rigs:
            rig.operator("mode", m.OperatorMode(mode="zeroing"))
        for rig in rigs:
            rig.wait_for(lambda r=rig: r.status().zeroed, 10, "Furuta zeroing")
        at = entry_tick(rigs)
        for rig in rigs:
            rig.operator("mode", m.OperatorMode(mode="swingup", at_tick=at))
        for rig in rigs:
            # Waiting for its tick, or past it already: on a loaded machine the lead can
            # pass between two of these queries. Entered at the tick asked for, either
            # way, is asserted below (the first swing-up request).
            rig.wait_for(lambda r=rig: waiting_or_entered(r.status(), at), 10, "the entry to wait")
        last = at + round(seconds * FURUTA_RATE_HZ)
        runs = [states_between(s, at - 100, last, 120) for s in states]
        for rig in rigs:
            assert rig.status().mode == "swingup" and rig.status().armed, rig.status()
    # Entered at the tick asked for: the first swing-up request is that tick's.
    for recorded in requests:
        first = min(r.tick for r in recorded.since(0) if r.mode == "swingup")
        assert first == at
    x = [np.array([s.x for _, s in run]) for run in runs]
    ticks = np.array([s.tick for _, s in runs[0]])
    differ = np.flatnonzero(np.any(x[0] != x[1], axis=1))
    assert differ.size == 0, f"the runs part at tick {ticks[differ[0]]} (entry at {at})"
    swing = x[0][ticks >= at]
    assert np.ptp(swing[:, 1]) > math.radians(30.0)  # and it did swing
    u = [{r.tick: r.u for r in rec.since(0) if r.mode == "swingup" and r.tick <= last}
         for rec in requests]  # fmt: skip
    assert u[0] == u[1] and len(u[0]) == last - at + 1


def test_a_lockstep_rig_at_a_target_realtime_rate_runs_no_faster_than_it(tmp_path: Path) -> None:
    """``[timing] target_realtime_rate = 0.5``: lockstep, every tick kept, and over any
    stretch at most half a second of the rig's time per second of the wall clock (by
    the acquisition's own stamps, each taken after its tick's step, whose cost varies:
    hence a tick and a half of slack)."""
    rate, target = 1000.0, 0.5
    with RigProcesses(
        tmp_path, rate=rate, processes=SHIPPED, timing_extra=f"target_realtime_rate = {target}"
    ) as rig:
        rig.start()
        sensors = rig.record(rig.keys.sensors, m.Sensors)
        t0 = time.monotonic()
        time.sleep(2.0)
        t1 = time.monotonic()
        time.sleep(0.5)  # what was stamped before t1 has arrived
        window = sorted(sensors.published(t0, t1), key=lambda hb: hb[1].tick)
    ticks = [b.tick for _, b in window]
    assert len(ticks) > 100 and ticks == list(range(ticks[0], ticks[-1] + 1))  # lockstep
    wall_period = 1.0 / (rate * target)
    stamps = [h.t for h, _ in window]
    # Every stretch of the window, from each tick to the last: its ticks against the
    # wall time between their stamps (a stamp is taken after the step, which costs
    # well under a tenth of the 2 ms wall period here).
    worst = max(
        (len(ticks) - 1 - i) - (stamps[-1] - stamps[i]) / wall_period for i in range(len(ticks))
    )
    assert worst <= 1.5, f"{worst:.2f} ticks ahead of the target rate"
