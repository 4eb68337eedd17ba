"""A subscriber that stops answering does not stop the rig (real time, the default).

The logger subscribes to every message of the rig. Stopped with SIGSTOP (a hung process,
a disk stall, a debugger) it reads nothing more, and its links fill up. With publishers
that wait for it (``[timing] congestion = "block"``), the loop's puts would wait with it,
for up to Zenoh's 5 s before it closes the link: the acquisition's tick thread, which
also applies the voltages and runs the watchdog, would hold the last command meanwhile.
The default in real time drops the stopped subscriber's messages on its own link, so
here the loop goes on: the rig stays armed in its mode, the acquisition keeps ticking at
its rate and never trips its watchdog. Once the logger runs again it records again, and
what it missed is counted as sequence gaps.

The shipped single-machine layout (the loop in one process). With every service in a
process of its own the chain itself falls behind while the logger is stopped: each hop's
put waits on the stopped link, the commands come to answer readings over a second old,
and the acquisition's watchdog rightly trips on their age (seen in CI); that layout's
behaviour here is an open problem, not a tested promise.

Real time at 1 kHz with the soak's 1 s watchdogs (``tests/soak.py``), the logger stopped
for 15 s: the sockets' buffers take about 10 s of the rig's messages before a link is
full. Measured with ``congestion = "block"`` instead, the same run tripped the
acquisition's watchdog about 10 s into a 20 s stop, and with the 15 s stop the
supervisor latched "state stale for 5001.6 ms": what this test catches. The figures go
to the reliability record.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from harness import CORE, LAYOUTS, RigProcesses, prezeroed, rearm_and_enter
from pendulab.wire import messages as m
from reliability import record

#: Real time: run alone, after the parallel part of the suite (deploy/test.sh).
pytestmark = pytest.mark.realtime

RATE_HZ = 1000.0
WATCHDOG_MS = 1000.0
#: Long enough to fill the links' buffers at 1 kHz (about 10 s here) and to wait out
#: Zenoh's wait_before_close (5 s) for a blocked link.
STOP_S = 15.0


def test_a_stopped_logger_does_not_stop_the_loop(tmp_path: Path) -> None:
    acquisition = prezeroed(tmp_path, (0.0, 0.0), 0.0) + f"watchdog_ms = {WATCHDOG_MS}\n"
    supervisor = (
        f"state_timeout_ms = {WATCHDOG_MS}\nrequest_timeout_ms = 0.5\n"
        f"max_request_age_ticks = {round(RATE_HZ / 2)}"
    )
    with RigProcesses(
        tmp_path, timing="realtime", rate=RATE_HZ, services=(*CORE, "logger"),
        extra_config=acquisition, supervisor_extra=supervisor,
        processes=LAYOUTS["loop-process"],
    ) as rig:  # fmt: skip
        rig.start("logger", timeout=120)
        rig.start(*CORE, timeout=120)
        rearm_and_enter(rig, "simple")
        sensors = rig.record(rig.keys.sensors, m.Sensors)
        statuses = rig.record(rig.keys.status, m.Status)
        rig.wait_for(lambda: rig.health("logger") is not None, 30, "the logger's health")
        before = rig.health("logger").info
        time.sleep(1.0)

        logger = rig.procs["logger"]
        os.kill(logger.pid, signal.SIGSTOP)
        stopped_at = time.monotonic()
        try:
            time.sleep(STOP_S)
        finally:
            os.kill(logger.pid, signal.SIGCONT)
        resumed_at = time.monotonic()

        during = [s for s in sensors.since(stopped_at) if s.tick >= 0]
        readings = [b for _, b, t in list(sensors.items) if stopped_at <= t <= resumed_at]
        ticks = readings[-1].tick - readings[0].tick if len(readings) > 1 else 0
        expected = RATE_HZ * (resumed_at - stopped_at)
        tripped = [s.tick for s in during if s.watchdog_tripped]
        faults = {s.fault for s in statuses.since(stopped_at) if not s.armed}
        status = rig.status()

        # The logger records again and counts what it missed.
        rig.wait_for(
            lambda: (
                (h := rig.health("logger")) is not None
                and h.info.get("recorded", 0) > before.get("recorded", 0) + RATE_HZ
            ),
            30,
            "the logger recording again",
        )
        after = rig.health("logger").info
        assert logger.poll() is None, "the logger died"

    assert not tripped, f"the acquisition's watchdog tripped at ticks {tripped[:5]}"
    assert not faults, faults
    assert status is not None and status.armed and status.mode == "simple", status
    # The tick thread never waited on the stopped logger: it kept (nearly) its rate.
    assert ticks >= 0.8 * expected, (ticks, expected)
    missed = after.get("missed", 0) - before.get("missed", 0)
    record(
        "stalled-subscriber",
        [
            {
                "what": f"the logger stopped (SIGSTOP) for {STOP_S:.0f} s while the rig "
                f"regulates (real time at {RATE_HZ:.0f} Hz, congestion 'auto' = drop)",
                "how_often": "1",
                "outcome": f"the loop went on: armed in simple throughout, no watchdog trip, "
                f"{ticks} ticks of {expected:.0f} due; the logger recorded again after "
                f"SIGCONT and counted {missed:.0f} messages missed in "
                f"{after.get('gaps', 0) - before.get('gaps', 0):.0f} gaps",
                "safe_state": "not applicable: nothing unsafe happened",
                "recovery": "none needed; the logger resumed by itself",
                "source": "tests/test_stalled_subscriber.py",
            }
        ],
        figures={"ticks": ticks, "expected": expected, "missed": missed},
    )
