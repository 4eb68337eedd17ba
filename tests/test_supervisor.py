"""The supervisor's rules in-process: zeroing, soft limits, modes, faults, persistence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pendulab.plant import params
from pendulab.safety.supervisor import (
    REARM_GRACE_S,
    REQUEST_LEAD_TICKS,
    Envelope,
    SafetySettings,
    SoftLimits,
    Supervisor,
    ZeroingResult,
    cart_velocity_gain,
    table_6_4_1_direction,
)
from pendulab.sensing.emulator import HBridgeEmulator, HBridgeGeometry, HBridgeRig
from pendulab.sensing.estimation import HBridgeStateEstimator
from pendulab.wire.messages import Request, State

P = params.load("hbridge-thesis")
DT = 1e-3


class Bench:
    """Rig + estimator + supervisor in one process, as the services chain them."""

    def __init__(self, start=(0.07, -0.05), angle_deg: float = 0.0, speed_rpm: float = 150.0):
        z0 = np.array([0, 0, 0, start[0], start[1], math.radians(angle_deg)])
        self.rig = HBridgeRig(HBridgeEmulator(P, state=z0), HBridgeGeometry())
        self.est = HBridgeStateEstimator(r_w1=P.r_w1)
        self.sup = Supervisor(SafetySettings("hbridge", P.E), P, zeroing_speed_rpm=speed_rpm)
        self.u = np.zeros(2)
        self.tick = 0
        self.now = 0.0
        self.step()

    def step(self, request: np.ndarray | None = None) -> np.ndarray:
        frame, switches = self.rig.step(self.u)
        raw = self.est.raw(frame)
        z = self.est.state_from_raw(raw)
        self.now += DT
        self.sup.on_state(
            State(rig="hbridge", tick=self.tick, x=tuple(z), motors=tuple(raw), switches=switches),
            self.now,
        )
        if request is not None:
            self.sup.on_request(Request(tick=self.tick, u=tuple(request), mode=self.sup.mode))
        self.u, _ = self.sup.command(self.now)
        self.tick += 1
        return self.u

    def zero(self) -> None:
        assert self.sup.request_mode("zeroing")
        for _ in range(60_000):
            self.step()
            if self.sup.mode != "zeroing":
                break
        assert self.sup.zeroed, self.sup.fault


@pytest.fixture(scope="module")
def zeroed_bench() -> Bench:
    b = Bench()
    b.zero()
    return b


def test_zeroing_finds_the_axis_lengths_and_ends_centred(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    g = b.rig.geometry
    lx, ly = b.sup.zeroing.axis_lengths
    assert lx == pytest.approx(g.travel_x, rel=0.01)
    assert ly == pytest.approx(g.travel_y, rel=0.01)
    x, y = b.rig.emulator.state[3:5]
    assert abs(x) < 2e-3 and abs(y) < 2e-3  # the rig frame's origin is the travel centre
    assert b.rig.hard_limit_hits == 0
    # The carriage started off-centre: the zeroed frame is centred on the rig, not on it.
    st = b.sup.status()
    assert st.zeroed and st.zeroing_phase == "done" and st.mode == "idle"
    assert abs(st.pendulum_zero) < math.radians(0.5)  # the pendulum hung at power-up


def test_pendulum_zero_found_when_it_powered_up_elsewhere() -> None:
    b = Bench(angle_deg=20.0)  # encoder reads 0 at 20 deg; the pendulum then swings down
    b.zero()
    assert b.sup.zeroing.pendulum_zero == pytest.approx(math.radians(-20.0), abs=math.radians(0.5))


def test_zeroing_speed_above_150_rpm_warns() -> None:
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    assert sup.status().warning == ""
    sup.set_zeroing_speed(200.0)
    assert "150 rpm" in sup.status().warning


def test_soft_limit_stops_a_drive_into_the_wall_and_lets_it_back_out(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    G = cart_velocity_gain(P)
    push_x = np.linalg.solve(G, [0.4, 0.0])  # 0.4 m/s towards +X at steady state
    push_x *= min(1.0, 20.0 / np.max(np.abs(push_x)))
    # a "controller" in simple mode that always asks for +X
    assert b.sup.request_mode("simple"), b.sup.refusal
    hits = b.rig.hard_limit_hits
    for _ in range(3000):
        b.step(push_x)
    x = b.rig.emulator.state[3]
    env = b.sup._limits.envelope
    assert b.sup.armed, b.sup.fault
    assert x < env.half_x  # never reached the switch
    assert b.rig.hard_limit_hits == hits
    assert x > env.soft_x - 0.03  # it did get to the limit
    assert "+x" in b.sup.soft_active
    for _ in range(500):
        b.step(-push_x)
    assert b.rig.emulator.state[3] < x - 0.05  # and drives back in
    b.sup.request_mode("idle")


def test_directional_saturation_removes_only_the_outward_part() -> None:
    G = cart_velocity_gain(P)
    lim = SoftLimits(G, Envelope.from_axis_lengths((0.5, 0.4), 0.05))
    rng = np.random.default_rng(0)
    x_limit = lim.envelope.soft_x + 1e-3
    for v in rng.uniform(-24, 24, (500, 2)):
        out, active = lim.apply(v, x_limit, 0.0, 0.0, 0.0)
        assert active == ("+x",)
        assert G[0] @ out <= 1e-9  # never pushes further out
        if G[0] @ v <= 0:
            np.testing.assert_allclose(out, v)  # inward commands pass unchanged
        assert G[1] @ out == pytest.approx(G[1] @ v, abs=1e-9) or G[0] @ v > 0


def test_velocity_gain_has_the_sign_pattern_of_table_6_4_1() -> None:
    G = cart_velocity_gain(P)
    # pure +x, -x, +y, -y combinations of Table 6.4.2 with unit voltages
    for v in ([-1, 1], [1, -1], [-1, -1], [1, 1]):
        dx, dy = table_6_4_1_direction(*v)
        vel = G @ np.array(v, dtype=float)
        if dx:
            assert np.sign(vel[0]) == dx
        if dy:
            assert np.sign(vel[1]) == dy
    assert table_6_4_1_direction(1, 1) == (0, -1)  # both clockwise: -Y
    assert table_6_4_1_direction(1, 0) == (-1, -1)


def test_modes_need_zeroing_and_refusals_say_why() -> None:
    b = Bench()
    assert not b.sup.request_mode("inverted")
    assert "needs zeroing first" in b.sup.refusal
    assert "inverted" not in b.sup.status().allowed_modes
    assert not b.sup.request_mode("swingup")  # a Furuta mode
    assert "not a mode of the hbridge rig" in b.sup.refusal


def test_inverted_refused_unless_the_pendulum_is_near_upright(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    assert not b.sup.request_mode("inverted")
    assert "from upright" in b.sup.refusal


def test_estop_latches_until_rearm(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    assert b.sup.request_mode("simple")
    b.sup.estop("test")
    u = b.step(np.array([5.0, 5.0]))
    assert np.all(u == 0) and b.sup.mode == "fault" and not b.sup.armed
    assert not b.sup.request_mode("simple") and "re-arm first" in b.sup.refusal
    b.sup.rearm()
    assert b.sup.mode == "idle" and b.sup.armed
    assert np.all(b.step(np.array([5.0, 5.0])) == 0)  # idle until a mode is chosen


def test_silent_controller_trips_and_stale_state_trips(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    assert b.sup.request_mode("simple")
    u = b.step(None)  # the controller has not taken the mode yet: zero, no fault
    assert np.all(u == 0) and b.sup.armed
    b.step(np.array([1.0, -1.0]))  # a request for this tick
    held = b.step(None)  # late by a tick: the last request holds (computation delay)
    np.testing.assert_allclose(held, [1.0, -1.0])
    assert b.sup.late_requests >= 1 and b.sup.armed
    b.step(None)
    u = b.step(None)  # three ticks without a request: zero and latched
    assert np.all(u == 0) and "controller silent" in b.sup.fault
    b.sup.rearm()
    assert b.sup.request_mode("simple")
    b.sup.check_timeouts(b.now + 0.05)
    assert "state stale" in b.sup.fault
    b.sup.rearm()


def test_a_request_for_another_mode_or_tick_is_not_used(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    assert b.sup.request_mode("simple")
    b.sup.on_request(Request(tick=b.sup.tick - 5, u=(3.0, 3.0), mode="simple"))
    assert not b.sup.has_request() and not b.sup.usable_request()
    b.sup.on_request(Request(tick=b.sup.tick, u=(3.0, 3.0), mode="inverted"))
    assert not b.sup.has_request() and not b.sup.usable_request()
    b.sup.on_request(Request(tick=b.sup.tick + 1, u=(3.0, 3.0), mode="simple"))
    assert not b.sup.usable_request()  # from the future: not for this tick
    b.sup.request_mode("idle")


def test_answers_ahead_of_a_burst_of_states_are_used_when_their_states_come() -> None:
    """A controller that read a burst of states before the supervisor answered up to
    hundreds of ticks ahead; each answer is the one its tick needs (seen at a rig's
    start: the estimator's first readings came 130-200 ticks ahead, and the answers,
    dropped as "too far ahead", left the entered mode without a request)."""
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    sup.zeroing = ZeroingResult((0.0, 0.0), (0.5, 0.4), 0.0)  # as if zeroed

    def state(tick: int, epoch: int = 7) -> State:
        return State(rig="hbridge", tick=tick, x=(0.0,) * 6, motors=(0.0,) * 6, epoch=epoch)

    sup.on_state(state(0), 0.0)
    assert sup.request_mode("simple")
    lead = 300
    for tick in range(1, lead + 1):  # the controller's answers, before their states
        sup.on_request(Request(tick=tick, u=(1e-3 * tick, 0.0), mode="simple"))
    for tick in range(1, lead + 1):
        sup.on_state(state(tick), 1e-3 * tick)
        assert sup.has_request(), tick
        u, reason = sup.command(1e-3 * tick)
        assert reason == "pass" and u[0] == pytest.approx(1e-3 * tick)
    assert sup.armed
    # Far ahead is a controller's error: kept only up to the lead, the nearest first.
    for tick in range(lead + 1, lead + 1 + REQUEST_LEAD_TICKS + 500):
        sup.on_request(Request(tick=tick, u=(0.0, 0.0), mode="simple"))
    assert len(sup._requests) <= REQUEST_LEAD_TICKS
    assert lead + 1 in sup._requests
    # A restart of the counters (a new epoch) leaves no answer of the earlier run.
    sup.on_state(state(0, epoch=8), 1.0)
    assert not sup._requests


def test_the_acquisitions_trip_is_latched_in_its_words() -> None:
    """A board's fault (or the acquisition's own watchdog) reaches the operator's status
    as the acquisition put it, cut to the status's 200 characters."""
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    words = "device /dev/ttyACM0: its e-stop was pressed (outputs 0 until released and re-armed)"
    for tick, reason in ((0, ""), (300, words)):
        sup.on_state(
            State(
                rig="hbridge", tick=tick, x=(0.0,) * 6, motors=(0.0,) * 6,
                watchdog_tripped=bool(reason), trip_reason=reason,
            ),
            1e-3 * tick,
        )  # fmt: skip
    assert sup.fault == f"acquisition watchdog tripped ({words}): re-arm"
    sup.rearm()
    for tick in (301, 900):  # still tripped, past the re-arm's grace
        sup.on_state(
            State(
                rig="hbridge", tick=tick, x=(0.0,) * 6, motors=(0.0,) * 6,
                watchdog_tripped=True, trip_reason="x" * 200,
            ),
            1e-3 * tick,
        )  # fmt: skip
    assert sup.fault.startswith("acquisition watchdog tripped (xxx") and len(sup.fault) <= 200


def _reading(tick: int, tripped: bool) -> State:
    return State(
        rig="hbridge", tick=tick, x=(0.0,) * 6, motors=(0.0,) * 6, watchdog_tripped=tripped,
        trip_reason="no actuator command for 25 ms" if tripped else "",
    )  # fmt: skip


def test_after_a_rearm_the_old_flag_counts_only_once_a_reading_showed_it_clear() -> None:
    """Readings sent before the acquisition had the re-arm still carry its watchdog's
    flag: they are not a new trip. Once one reading shows it clear, the next flag is."""
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    sup.on_state(_reading(0, False), 0.0)
    sup.on_state(_reading(1, True), 1e-3)
    assert not sup.armed
    sup.rearm()
    # The acquisition takes the re-arm from the supervisor's next command; until its
    # readings show it, up to 150 ticks later here, the flag is the old one.
    for tick in range(2, 150):
        sup.on_state(_reading(tick, True), 1e-3 * tick)
        assert sup.armed, (tick, sup.fault)
    sup.on_state(_reading(150, False), 0.150)
    # A backlog's late reading of an earlier tick still carries the old flag.
    sup.on_state(_reading(149, True), 0.151)
    assert sup.armed, sup.fault
    # Cleared: a flag for a later tick is a new trip, latched at once (no 200-tick wait).
    sup.on_state(_reading(151, True), 0.152)
    assert not sup.armed and sup.fault.startswith("acquisition watchdog tripped (no actuator")


def test_a_restarted_acquisitions_trip_counts_whatever_the_ticks_of_the_last_rearm() -> None:
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    sup.on_state(_reading(5000, True), 5.0)
    sup.rearm()
    sup.on_state(_reading(5001, False), 5.001)
    # The acquisition starts again (a new epoch, its ticks from 0) and trips at once.
    restarted = dataclasses.replace(_reading(3, True), epoch=2)
    sup.on_state(restarted, 5.1)
    assert not sup.armed and sup.fault.startswith("acquisition watchdog tripped")


def test_an_acquisition_that_never_shows_the_rearm_latches_again_after_the_grace() -> None:
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    sup.on_state(_reading(0, True), 0.0)
    # Re-armed long after the last state (the estimator was gone): the grace runs from
    # the first state after the re-arm, not from the one before the gap.
    sup.rearm()
    first = 7.0
    ticks = int(REARM_GRACE_S / DT)
    for tick in range(1, ticks + 1):
        sup.on_state(_reading(tick, True), first + DT * (tick - 1))
    assert sup.armed
    sup.on_state(_reading(ticks + 1, True), first + REARM_GRACE_S + DT)
    assert not sup.armed


def test_limit_switch_outside_zeroing_trips() -> None:
    b = Bench(start=(0.252, 0.0))  # past the X_max switch (travel 0.50 m)
    b.sup.zeroing = ZeroingResult((0.0, 0.0), (0.5, 0.4), 0.0)  # as if zeroed
    assert b.sup.request_mode("simple")
    for _ in range(3):  # the switch's detection delay is one tick
        b.step(np.zeros(2))
    assert "limit switch hit (X_max/Y_max bank)" in b.sup.fault
    assert not b.sup.armed


def test_restart_keeps_zeroing_but_comes_back_latched(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    assert b.sup.request_mode("simple")
    saved = b.sup.persistent()
    fresh = Supervisor(SafetySettings("hbridge", P.E), P)
    fresh.restore(saved)
    assert fresh.zeroed and fresh.zeroing == b.sup.zeroing
    assert not fresh.armed and "supervisor restarted (was simple)" in fresh.fault
    assert fresh.status().last_mode == "simple"
    b.sup.request_mode("idle")


def test_encoder_restart_invalidates_zeroing(zeroed_bench: Bench) -> None:
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    sup.restore(zeroed_bench.sup.persistent())
    sup.rearm()
    st = State(rig="hbridge", tick=0, x=(0,) * 6, motors=(0,) * 6, epoch=99)
    sup.epoch = 1
    sup.on_state(st, 0.0)
    assert not sup.zeroed and "encoder counts lost" in sup.fault


def test_pendulum_zeroing_against_the_stops() -> None:
    """Sec. 6.3 as written: the operator turns the pendulum onto each stop in turn."""
    b = Bench(angle_deg=10.0)  # powered up at 10 deg: the encoder's zero is there
    b.sup = Supervisor(
        SafetySettings("hbridge", P.E, pendulum_zeroing="stops"), P, zeroing_speed_rpm=150.0
    )
    b.step()
    assert b.sup.request_mode("zeroing")
    hand = 0.0  # torque of the operator's hand [N m]
    mgl = P.m_p * P.g * P.l_p
    for _ in range(80_000):
        if hand:
            b.rig.apply_impulse(np.array([0.0, 0.0, hand * DT]))
        b.step()
        proc = b.sup._procedure
        phase = proc.phase if proc is not None else ""
        if phase == "pendulum_low":
            assert "lower stop" in proc.instruction
            hand = -2.0 * mgl
        elif phase == "pendulum_high":
            hand = 2.0 * mgl
        if b.sup.mode != "zeroing":
            break
    assert b.sup.zeroed, b.sup.fault
    # The hanging position is -10 deg in the encoder's frame.
    assert b.sup.zeroing.pendulum_zero == pytest.approx(math.radians(-10.0), abs=math.radians(0.5))


def test_pendulum_stops_the_wrong_distance_apart_fail_zeroing() -> None:
    from pendulab.safety.supervisor import CartMeasurement, CartZeroing

    z = CartZeroing(P, 150.0, pendulum_method="stops")
    z.phase = "pendulum_low"
    z._hold = (0.0, 0.0)
    z._found = {"x_min": -0.25, "x_max": 0.25, "y_min": -0.2, "y_max": 0.2}
    t = 0.0
    for angle in (0.0,) + (math.radians(-45.0),) * 2500 + (math.radians(200.0),) * 2500:
        t += DT
        z.step(CartMeasurement(t, 0.0, 0.0, 0.0, 0.0, False, False, angle, 0.0))
        if z.done:
            break
    assert "245.0 deg apart" in z.failed


def test_a_request_from_an_earlier_stay_in_the_mode_is_not_the_controller_taking_it(
    zeroed_bench: Bench,
) -> None:
    # Idle and back within the request age: the controller's last request of the first
    # stay (same mode, two ticks old) must neither be used nor end the entry grace.
    b = zeroed_bench
    b.sup.rearm()
    assert b.sup.request_mode("simple")
    for _ in range(5):
        b.step(np.array([2.0, -2.0]))
    last = b.sup.request
    assert last is not None and last.mode == "simple"
    assert b.sup.request_mode("idle")
    b.step(None)
    assert b.sup.request_mode("simple")
    for _ in range(4):  # the controller has not heard of the new stay yet
        u = b.step(None)
        assert np.all(u == 0) and b.sup.armed, b.sup.fault
    assert b.sup.request is last  # still the old one: waited for, not used
    u = b.step(np.array([1.0, 1.0]))
    np.testing.assert_allclose(u, [1.0, 1.0])
    b.sup.rearm()


# -- clean stop and restart ----------------------------------------------------------------


def test_a_clean_stop_comes_back_idle_and_armed_with_zeroing_kept(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    b.sup.rearm()
    assert b.sup.request_mode("simple")
    saved = b.sup.persistent(clean_stop=True)
    fresh = Supervisor(SafetySettings("hbridge", P.E), P)
    fresh.restore(saved)
    assert fresh.armed and fresh.mode == "idle" and fresh.fault == ""
    assert fresh.zeroed and fresh.zeroing == b.sup.zeroing
    assert fresh._limits is not None  # the soft limits are rebuilt with the zeroing
    assert fresh._limits.envelope == b.sup._limits.envelope
    status = fresh.status()
    assert status.armed and status.zeroed and status.last_mode == "simple"
    # While it runs, the file it writes says "not clean": a crash now reads as one.
    assert fresh.persistent()["clean_stop"] is False
    b.sup.request_mode("idle")


@pytest.mark.parametrize("marked", [False, None], ids=["clean_stop false", "no clean_stop"])
def test_a_crash_or_an_old_file_comes_back_latched(
    zeroed_bench: Bench, marked: bool | None
) -> None:
    saved = zeroed_bench.sup.persistent()
    assert saved["clean_stop"] is False
    if marked is None:
        del saved["clean_stop"]  # a file from before the field
    fresh = Supervisor(SafetySettings("hbridge", P.E), P)
    fresh.restore(saved)
    assert not fresh.armed and fresh.mode == "fault"
    assert "supervisor restarted" in fresh.fault and fresh.zeroed


@pytest.mark.parametrize("value", ["yes", 1, None, [True]])
def test_a_state_file_clean_stop_that_is_not_a_boolean_is_refused(value: object) -> None:
    from pendulab.safety.supervisor import StateFileError, parse_persistent

    saved = Supervisor(SafetySettings("hbridge", P.E), P).persistent()
    saved["clean_stop"] = value
    with pytest.raises(StateFileError, match="clean_stop must be true or false"):
        parse_persistent(saved, "hbridge", where="state.json")
    sup = Supervisor(SafetySettings("hbridge", P.E), P)
    with pytest.raises(StateFileError):
        sup.restore(saved)
    assert sup.armed and sup.mode == "idle"  # nothing changed


# -- mode entry at a given tick ------------------------------------------------------------


def test_a_mode_at_a_later_tick_waits_and_is_entered_before_that_ticks_command(
    zeroed_bench: Bench,
) -> None:
    b = zeroed_bench
    b.sup.rearm()
    at = b.tick + 5
    assert b.sup.request_mode("simple", at_tick=at)
    status = b.sup.status()
    assert status.mode == "idle" and (status.pending_mode, status.pending_tick) == ("simple", at)
    for _ in range(5):
        assert np.all(b.step(np.array([3.0, -3.0])) == 0)  # still idle: the request is unused
        assert b.sup.mode == "idle"
    # The state of tick ``at`` enters the mode before its command is made: the request
    # the controller made for that tick in that mode is what goes out for it.
    assert b.tick == at
    u = b.step(np.array([3.0, -3.0]))
    np.testing.assert_allclose(u, [3.0, -3.0])
    assert b.sup.mode == "simple" and b.sup._mode_tick == at
    assert (b.sup.status().pending_mode, b.sup.status().pending_tick) == ("", -1)
    b.sup.request_mode("idle")


def test_a_mode_at_a_tick_already_past_is_entered_at_once(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    b.sup.rearm()
    assert b.sup.request_mode("simple", at_tick=b.sup.tick)
    assert b.sup.mode == "simple" and b.sup.pending_mode == ""
    b.sup.request_mode("idle")


def test_a_pending_mode_is_checked_again_at_its_tick(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    b.sup.rearm()
    # Not refused now: the pendulum might be upright by then. It is not (it hangs).
    assert b.sup.request_mode("inverted", at_tick=b.tick + 2)
    assert b.sup.refusal == ""
    for _ in range(3):
        b.step(None)
    assert b.sup.mode == "idle" and b.sup.pending_mode == ""
    assert b.sup.refusal.startswith("inverted refused: pendulum is")


def test_what_no_tick_can_change_refuses_a_pending_mode_at_once(zeroed_bench: Bench) -> None:
    b = zeroed_bench
    b.sup.rearm()
    assert not b.sup.request_mode("swingup", at_tick=b.tick + 10)  # a Furuta mode
    assert "not a mode of the hbridge rig" in b.sup.refusal and b.sup.pending_mode == ""
    b.sup.estop("test")
    assert not b.sup.request_mode("simple", at_tick=b.tick + 10)
    assert "re-arm first" in b.sup.refusal and b.sup.pending_mode == ""
    b.sup.rearm()


@pytest.mark.parametrize("cancel", ["mode", "estop", "trip", "rearm", "encoder restart"])
def test_a_later_request_an_estop_or_a_trip_cancels_a_pending_mode(
    zeroed_bench: Bench, cancel: str
) -> None:
    b = zeroed_bench
    b.sup.rearm()
    at = b.tick + 3
    assert b.sup.request_mode("simple", at_tick=at)
    changes = b.sup.changes
    if cancel == "mode":
        assert b.sup.request_mode("servo")
    elif cancel == "estop":
        b.sup.estop("test")
    elif cancel == "trip":
        b.sup.trip("test fault")
    elif cancel == "rearm":
        b.sup.rearm()
    else:
        st = b.sup.state
        assert st is not None
        b.sup.on_state(State(rig="hbridge", tick=0, x=st.x, motors=st.motors, epoch=99), b.now)
    assert b.sup.pending_mode == "" and b.sup.pending_tick == -1 and b.sup.changes > changes
    assert b.sup.status().pending_mode == ""
    if cancel != "encoder restart":
        for _ in range(5):
            b.step(np.zeros(2))
        assert b.sup.mode != "simple"
    b.sup.rearm()
    if cancel == "encoder restart":  # zeroing is void: find it again for the next tests
        b.sup.epoch = None
        b.step()
        b.zero()


def test_a_controller_that_restarts_in_its_mode_trips_and_one_in_idle_does_not(
    zeroed_bench: Bench,
) -> None:
    """A request whose sequence number starts again (a restarted controller, passed on
    by the order check as newer) trips the rig in a mode the controller commands."""
    b = zeroed_bench
    sup = b.sup
    assert sup.mode == "idle" and sup.armed
    # In idle a restart is only noted: the controller commands nothing there.
    sup.on_request(Request(tick=sup.tick, u=(0.0, 0.0), mode="idle"), 500, "controller")
    sup.on_request(Request(tick=sup.tick, u=(0.0, 0.0), mode="idle"), 1, "controller")
    assert sup.armed and not sup.fault
    assert sup.request_mode("simple")
    for seq in range(2, 12):  # the controller takes the mode, numbering on
        b.step(None)
        sup.on_request(Request(tick=sup.tick, u=(0.5, 0.5), mode="simple"), seq, "controller")
        sup.command(b.now)
    assert sup.armed and sup.mode == "simple"
    # Another publisher numbers on its own: no restart of this one.
    sup.on_request(Request(tick=sup.tick, u=(0.5, 0.5), mode="simple"), 1, "controller-2")
    assert sup.armed
    # The controller again from 1: latched, 0 V, and nothing until a re-arm.
    sup.on_request(Request(tick=sup.tick, u=(0.5, 0.5), mode="simple"), 1, "controller")
    assert not sup.armed and sup.fault == "controller restarted (was simple): re-arm to continue"
    u, _ = sup.command(b.now)
    assert np.all(u == 0)
    sup.on_request(Request(tick=sup.tick, u=(0.5, 0.5), mode="simple"), 2, "controller")
    assert sup.mode == "fault" and np.all(sup.command(b.now)[0] == 0)
    sup.rearm()
    assert sup.armed and sup.mode == "idle"
