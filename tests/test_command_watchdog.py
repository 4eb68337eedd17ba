"""The acquisition's command watchdog as a plain rule (``pendulab.safety.watchdog``).

The cases that matter: a process stopped in the middle of a tick's chain delivers the
command when it runs again, freshly stamped; only the age of the readings it answers
says it is stale (seen in CI: a loop process stopped for 0.5 s came back armed). And
a loop that is itself late to a tick at rest is nobody's silence (seen in CI: the rig
latched while a browser started beside it, at 0 V with every reading answered).
"""

from __future__ import annotations

import math

import pytest
from pendulab.safety.watchdog import CommandWatchdog

TIMEOUT_S = 0.020


def test_an_on_time_command_answering_fresh_readings_is_valid() -> None:
    dog = CommandWatchdog(TIMEOUT_S)
    # Readings of tick 7 out at 1.000 s, the command back 0.4 ms later, applied at the
    # next tick (nothing unanswered: waiting since now).
    assert not dog.check(1.001, waiting_since=1.001, received_at=1.0004, answers_sent_at=1.000)
    assert not dog.tripped and dog.reason == ""


def test_readings_unanswered_for_longer_than_the_timeout_trip() -> None:
    dog = CommandWatchdog(TIMEOUT_S)
    # The readings of tick 8 went out at 1.001 s and nothing answers them 29 ms later.
    assert dog.check(1.030, waiting_since=1.001, received_at=1.0004, answers_sent_at=1.000)
    assert dog.tripped and dog.reason == "no actuator command for 29 ms"


def test_a_command_answering_readings_stale_at_its_arrival_trips() -> None:
    dog = CommandWatchdog(TIMEOUT_S)
    # The chain stopped for 0.5 s between the readings and the command.
    assert dog.check(1.501, waiting_since=1.501, received_at=1.5005, answers_sent_at=1.000)
    assert dog.tripped
    assert dog.reason == "the actuator command answers readings 500 ms old"


def test_a_stale_0_v_command_at_rest_passes_and_is_counted() -> None:
    # The chain stopped for 0.5 s at rest: its 0 V command, with 0 V on the outputs,
    # changes nothing, and the rig stays armed.
    stale = {"waiting_since": 1.501, "received_at": 1.5005, "answers_sent_at": 1.000}
    dog = CommandWatchdog(TIMEOUT_S)
    assert not dog.check(1.501, **stale, applied_at=math.inf, at_rest=True)
    assert not dog.tripped and dog.stale_at_rest_ticks == 1
    # Not at rest (the command would move a motor, or take one off a held command): the
    # same staleness trips.
    assert dog.check(1.502, **stale, applied_at=math.inf, at_rest=False)
    assert dog.reason == "the actuator command answers readings 500 ms old"
    # A fresh command at rest is no stale one: nothing counted.
    fresh = CommandWatchdog(TIMEOUT_S)
    assert not fresh.check(1.001, waiting_since=1.001, received_at=1.0004,
                           answers_sent_at=1.000, at_rest=True)  # fmt: skip
    assert fresh.stale_at_rest_ticks == 0
    # At rest, silence is still a fault: a supervisor gone is what the operator must see.
    silent = CommandWatchdog(TIMEOUT_S)
    assert silent.check(1.030, waiting_since=1.001, received_at=1.0004,
                        answers_sent_at=1.000, at_rest=True)  # fmt: skip
    assert silent.reason == "no actuator command for 29 ms"


def test_outputs_held_through_a_stall_of_the_plant_step_trip_a_host_paced_loop() -> None:
    # The process stopped for 0.5 s while the plant was being stepped (the command of
    # tick 6 on the motors since 1.000 s): the readings went out at 1.5004 s when it ran
    # again and the chain answered them at once, so both other clocks read fresh.
    fresh = {"waiting_since": 1.501, "received_at": 1.5006, "answers_sent_at": 1.5004}
    assert not CommandWatchdog(TIMEOUT_S).check(1.501, **fresh)  # device-paced: the board's
    dog = CommandWatchdog(TIMEOUT_S)
    assert dog.check(1.501, **fresh, applied_at=1.000)
    assert dog.tripped
    assert dog.reason == "the outputs held one command for 501 ms (the loop stalled)"
    # A period between two steps is no stall.
    assert not CommandWatchdog(TIMEOUT_S).check(1.501, **fresh, applied_at=1.5)


def test_a_loop_late_to_its_own_next_tick_trips_only_with_a_command_on_the_outputs() -> None:
    # The command answering the newest readings (tick 7, out at 1.000 s) came 0.4 ms
    # later; then this loop's process was not scheduled for 25 ms. It asked nothing
    # meanwhile, so it waits since now; at rest 0 V was on the outputs (applied "never").
    late = {"waiting_since": 1.026, "received_at": 1.0004, "answers_sent_at": 1.000}
    dog = CommandWatchdog(TIMEOUT_S)
    assert not dog.check(1.026, **late, applied_at=math.inf)
    assert not dog.tripped
    # The same lateness with a command held on the motors since 1.0006 s is a stall.
    assert dog.check(1.026, **late, applied_at=1.0006)
    assert dog.reason == "the outputs held one command for 25 ms (the loop stalled)"


@pytest.mark.parametrize("age_s", [0.0, 0.019, 0.0199])
def test_just_inside_the_timeout_is_valid(age_s: float) -> None:
    dog = CommandWatchdog(TIMEOUT_S)
    stamps = {"waiting_since": 2.0 - age_s, "received_at": 2.0, "answers_sent_at": 2.0 - age_s}
    assert not dog.check(2.0, **stamps, applied_at=2.0 - age_s)


def test_it_stays_tripped_until_an_explicit_rearm() -> None:
    dog = CommandWatchdog(TIMEOUT_S)
    assert dog.check(1.0, waiting_since=0.0, received_at=0.0, answers_sent_at=0.0)
    reason = dog.reason
    # Commands on time again do not clear it, and it does not trip twice.
    for k in range(5):
        now = 1.0 + 0.001 * k
        assert not dog.check(now, waiting_since=now, received_at=now, answers_sent_at=now)
        assert dog.tripped and dog.reason == reason
    dog.rearm()
    assert not dog.tripped and dog.reason == ""
    assert not dog.check(1.01, waiting_since=1.01, received_at=1.0095, answers_sent_at=1.009)
