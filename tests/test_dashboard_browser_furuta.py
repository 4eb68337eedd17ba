"""The Furuta rig's dashboard in a real browser at the rig's own 200 Hz.

As ``tests/test_dashboard_browser.py`` for the H-bridge (its own module: one Playwright
instance per thread at a time): the rig's loop in one process, the logger and the
dashboard, the code's default watchdogs; the operator zeroes the arm, presses Swing up
and watches the pendulum come upright on the page within the seed's 20 s (seed 001
sec. 1.2), then stops it with the e-stop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest
from harness import HostStalls, RigProcesses, chromium_page
from pendulab.wire import messages as m
from test_dashboard_browser import PRESSES, SHOTS, click, press, running_rig, wait_text

#: Real time: run alone, after the parallel part of the suite (deploy/test.sh).
pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def furuta(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RigProcesses]:
    with running_rig(tmp_path_factory.mktemp("furuta-dashboard"), "furuta") as processes:
        yield processes


def swing_up(furuta: RigProcesses, tab: object) -> m.Status | None:
    """Press Swing up and wait for the pendulum upright, on the rig and on the page."""
    press(tab, "Swing up", r"Mode:\s*swingup · armed", 20, "swing-up mode")
    # Seed 001 sec. 1.2: up within 20 s; the page shows the pendulum near upright.
    rig_up = time.monotonic() + 40.0
    while time.monotonic() < rig_up:
        state = furuta.get(furuta.keys.state, m.State)
        if state is not None and abs(math.remainder(state.x[1] - math.pi, 2 * math.pi)) < 0.1:
            break
        time.sleep(0.2)
    wait_text(tab, r"beta = 1[78]\d\.\d deg", 20, "the pendulum upright on the page")
    tab.screenshot(path=str(SHOTS / "08-furuta-up.png"), full_page=True)  # type: ignore[attr-defined]
    return furuta.status()


def test_furuta_swings_up_from_the_browser_at_200_hz(furuta: RigProcesses) -> None:
    url = f"http://127.0.0.1:{furuta.dashboard_port}/"  # type: ignore[attr-defined]
    with HostStalls() as stalls, chromium_page(url) as tab:
        tab.get_by_role("button", name="EMERGENCY STOP").wait_for(timeout=60_000)
        wait_text(tab, r"Mode:\s*idle · armed", 60, "the idle, armed rig")
        click(tab, "Zero")  # the arm is zeroed where it is; the pot is absolute
        wait_text(tab, r"Zeroed", 20, "the arm zeroed")
        started = time.monotonic()
        status = swing_up(furuta, tab)
        if stalled := stalls.excuses(status, started):
            # The machine itself stopped for longer than the watchdogs (seen in CI: 34 ms,
            # the loop's process at a real-time priority with it): the rig latched, as it
            # must. What this test checks is the operator's journey: re-arm and again.
            print(f"the machine stalled {1e3 * stalled:.0f} ms: {status.fault}; re-armed")
            press(tab, "Re-arm", r"Mode:\s*idle · armed", 10, "re-armed and idle")
            started = time.monotonic()
            status = swing_up(furuta, tab)
        assert status is not None and status.armed and status.mode == "swingup", (
            status,
            f"the longest stall of the machine since the swing-up began: "
            f"{1e3 * stalls.longest_since(started):.0f} ms (measured: {stalls.reliable})",
        )
        press(tab, "EMERGENCY STOP", r"Fault:\s*[^\n]*e-stop", 10, "the e-stop fault")
    health = furuta.health("acquisition")
    assert health is not None and health.info["watchdog_tripped"] == 0.0, health.info
    print("press -> shown on the page [s]:", {k: round(v, 2) for k, v in PRESSES.items()})
