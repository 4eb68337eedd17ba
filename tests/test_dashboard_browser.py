"""The dashboard in a real browser against the real services in real time.

Headless Chromium (Debian's ``chromium`` package, driven by Playwright; ``deploy/setup.sh``
installs both) opens the page served by the dashboard service, which runs beside the
rig's loop process (acquisition, estimator, controller and supervisor, the shipped
single-machine layout) and the logger on loopback Zenoh, at the rig's own rate (1 kHz
for the H-bridge, 200 Hz for the Furuta pendulum) with the code's default watchdogs.
The operator's journey: zero the rig and read the axis lengths, lift the pendulum,
balance it inverted and watch its plot move, press the e-stop and see both supervised
voltages at 0 V with the fault in words, re-arm; the loop's process dies, shows dead
and comes back latched (the Furuta rig's journey: ``test_dashboard_browser_furuta.py``).
Screenshots go to ``artifacts/dashboard/``; how long each press took to show on the
page is printed (``bench/operator_latency.py`` measures it as a benchmark).
"""

from __future__ import annotations

import contextlib
import math
import re
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import pytest
from harness import LAYOUTS, ROOT, HostStalls, RigProcesses, chromium_page, free_port
from pendulab.wire import messages as m

#: Real time: run alone, after the parallel part of the suite (deploy/test.sh).
pytestmark = pytest.mark.realtime

SHOTS = ROOT / "artifacts" / "dashboard"
SERVICES = ("acquisition", "estimator", "supervisor", "controller", "logger", "dashboard")
#: Press -> shown on the page [s], by what was pressed (printed at the end of a test).
PRESSES: dict[str, float] = {}
_RIGS: list[RigProcesses] = []  # the running rig, for the diagnosis of a timeout


def _dashboard_diagnosis() -> str:
    """The dashboard process's state and the end of its log (for a failed wait)."""
    if not _RIGS:
        return ""
    rig = _RIGS[-1]
    proc = rig.procs.get("dashboard")
    code = None if proc is None else proc.poll()
    state = "running" if code is None else f"exited with {code}"
    # A latched rig says why in the loop's log (the watchdog's clock, the tick).
    loop = [line for line in rig.log("loop").splitlines() if "WARNING" in line or "ERROR" in line]
    return (
        f"\n--- the dashboard process is {state}; its log ends:\n{rig.log('dashboard')[-2500:]}"
        + "\n--- the loop's warnings:\n"
        + "\n".join(loop[-20:])
    )


def start_rig(tmp: Any, rig: str) -> RigProcesses:
    """The rig at its own rate, the shipped single-machine layout, default watchdogs."""
    port = free_port()
    processes = RigProcesses(
        tmp, rig=rig, timing="realtime", services=SERVICES,
        extra_config=f"[dashboard]\nport = {port}\n", processes=LAYOUTS["loop-process"],
    )  # fmt: skip
    processes.start()
    processes.dashboard_port = port  # type: ignore[attr-defined]
    return processes


@contextlib.contextmanager
def running_rig(tmp: Any, rig: str) -> Iterator[RigProcesses]:
    """:func:`start_rig`, known to a failed wait's diagnosis while it runs."""
    with start_rig(tmp, rig) as processes:
        _RIGS.append(processes)
        try:
            yield processes
        finally:
            _RIGS.remove(processes)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RigProcesses]:
    with running_rig(tmp_path_factory.mktemp("dashboard"), "hbridge") as processes:
        yield processes


@pytest.fixture(scope="module")
def page(rig: RigProcesses) -> Iterator[Any]:
    SHOTS.mkdir(parents=True, exist_ok=True)
    with chromium_page(f"http://127.0.0.1:{rig.dashboard_port}/") as tab:  # type: ignore[attr-defined]
        tab.get_by_role("button", name="EMERGENCY STOP").wait_for(timeout=60_000)
        yield tab


def panel_text(page: Any) -> str:
    return str(page.inner_text("body"))


def wait_text(page: Any, pattern: str, timeout: float, what: str) -> re.Match[str]:
    """Wait until the page's text matches ``pattern``; the match."""
    deadline = time.monotonic() + timeout
    text = ""
    while time.monotonic() < deadline:
        text = panel_text(page)
        if found := re.search(pattern, text):
            return found
        time.sleep(0.25)
    page.screenshot(path=str(SHOTS / f"timeout-{what.replace(' ', '-')}.png"))
    raise AssertionError(
        f"timed out after {timeout} s waiting for {what}; page says:\n{text}"
        + _dashboard_diagnosis()
    )


def click(page: Any, label: str) -> None:
    page.get_by_role("button", name=label, exact=True).click()


def press(page: Any, label: str, shows: str, timeout: float, what: str) -> re.Match[str]:
    """Click ``label`` and wait for the page to show ``shows``; note how long it took."""
    pressed = time.monotonic()
    click(page, label)
    found = wait_text(page, shows, timeout, what)
    PRESSES[label] = time.monotonic() - pressed
    return found


T = TypeVar("T")


def once_more_after_a_machine_stall(
    rig: RigProcesses, page: Any, stalls: HostStalls, phase: Callable[[], T]
) -> T:
    """Run ``phase``; if it failed because the machine itself stood still longer than the
    watchdogs and the rig latched (as it must), re-arm as an operator would and run it
    once more. Any other failure, or a second one, fails the test."""
    started = time.monotonic()
    try:
        return phase()
    except AssertionError:
        status = rig.status()
        if not (stalled := stalls.excuses(status, started)):
            raise
    assert status is not None
    print(f"the machine stalled {1e3 * stalled:.0f} ms: {status.fault}; re-armed")
    press(page, "Re-arm", r"Mode:\s*idle · armed", 10, "re-armed and idle")
    return phase()


def zero_the_rig(rig: RigProcesses, page: Any, stalls: HostStalls) -> None:
    """Zero: the supervisor drives to the four limit switches and centres the carriage."""

    def phase() -> re.Match[str]:
        press(page, "Zero", r"Mode:\s*zeroing", 20, "zeroing to start")
        found = wait_text(
            page, r"Axis lengths:\s*X ([\d.]+) mm, Y ([\d.]+) mm|Fault:\s*[^\n]+", 150,
            "axis lengths",
        )  # fmt: skip
        assert found.group(1) is not None, f"latched while zeroing: {found.group(0)}"
        return found

    found = once_more_after_a_machine_stall(rig, page, stalls, phase)
    assert float(found.group(1)) == pytest.approx(500.0, rel=0.01)  # the emulated travel
    assert float(found.group(2)) == pytest.approx(400.0, rel=0.01)
    wait_text(page, r"Position:\s*X [+-][\d.]+ mm", 10, "the live X/Y position")
    page.screenshot(path=str(SHOTS / "02-zeroed.png"))


def balance_inverted(rig: RigProcesses, page: Any, stalls: HostStalls) -> None:
    """Inverted: lift the pendulum, switch the mode on, let go; the plot moves."""

    def phase() -> None:
        click(page, "Lift upright and hold")
        wait_text(page, r"theta_p = 1[78]\d\.\d deg", 10, "the pendulum upright")
        press(page, "Inverted pendulum", r"Mode:\s*inverted · armed", 20, "inverted mode")
        click(page, "Release")
        time.sleep(3.0)
        click(page, "Tap the pendulum")
        # The dashboard changes the page at most once per frame, and its frames are paced
        # at 50 per second whatever the tick rate (its health's tick rate).
        health = rig.health("dashboard")
        assert health is not None and 0 < health.tick_rate <= 60, health
        plot = page.locator(".uplot", has_text="Pendulum angle")
        before = plot.screenshot()
        # Within a few seconds: this shared machine stalls for up to a second now and then
        # (seen: the rig and the page both still for 1 s, the acquisition's watchdog
        # tripping).
        deadline = time.monotonic() + 5.0
        changed = False
        while not changed and time.monotonic() < deadline:
            time.sleep(0.5)
            changed = plot.screenshot() != before
        assert changed, "the pendulum-angle plot did not change in 5 s"
        found = wait_text(page, r"theta_p = ([\d.-]+) deg", 5, "the pendulum angle")
        assert abs(float(found.group(1)) - 180.0) < 10.0, "not balanced upright"
        status = rig.status()
        assert status is not None and status.mode == "inverted" and status.armed, status

    once_more_after_a_machine_stall(rig, page, stalls, phase)
    page.screenshot(path=str(SHOTS / "03-inverted.png"), full_page=True)


def test_operator_zeroes_balances_stops_and_rearms_from_the_browser(
    rig: RigProcesses, page: Any
) -> None:
    actuators = rig.record(rig.keys.actuator, m.Actuator)
    wait_text(page, r"Mode:\s*idle · armed", 60, "the idle, armed rig")
    page.screenshot(path=str(SHOTS / "01-start.png"))

    # A mode the supervisor does not allow yet: the button is grey, and pressing it shows
    # the supervisor's reason.
    assert "Not allowed now:" in panel_text(page)
    click(page, "Inverted pendulum")
    wait_text(page, r"Refused:\s*inverted refused: [^\n]*zero", 10, "the refusal")

    # The zeroing speed slider: above 150 rpm the thesis's warning shows (sec. 6.5), and
    # the supervisor gets the new speed; back at 150 the warning goes.
    assert "lose accuracy" not in panel_text(page)
    slider = page.get_by_role("slider")
    slider.focus()
    for _ in range(10):  # 150 rpm (the test configuration) + 10 steps of 5
        page.keyboard.press("ArrowRight")
    wait_text(page, r"Warning:[^\n]*lose accuracy", 10, "the zeroing-speed warning")
    rig.wait_for(lambda: rig.status().zeroing_speed_rpm == 200.0, 10, "200 rpm at the supervisor")
    page.screenshot(path=str(SHOTS / "01b-speed-warning.png"))
    for _ in range(10):
        page.keyboard.press("ArrowLeft")
    rig.wait_for(lambda: rig.status().zeroing_speed_rpm == 150.0, 10, "150 rpm at the supervisor")
    rig.wait_for(lambda: "lose accuracy" not in panel_text(page), 10, "the warning gone")

    with HostStalls() as stalls:
        zero_the_rig(rig, page, stalls)
        balance_inverted(rig, page, stalls)

    # E-stop: both supervised voltages at 0 V, the fault in words; nothing moves.
    press(page, "EMERGENCY STOP", r"Supervised:\s*\+0\.00, \+0\.00 V", 10, "0 V supervised")
    wait_text(page, r"Fault:\s*[^\n]*e-stop", 10, "the e-stop fault")
    assert "NOT ARMED" in panel_text(page)
    shown_at = time.monotonic()
    time.sleep(0.5)
    late = actuators.since(shown_at)
    assert late and all(a.u == (0.0, 0.0) and not a.armed for a in late)
    page.screenshot(path=str(SHOTS / "04-estop.png"))

    # Re-arm: the fault clears and the rig waits in idle.
    click(page, "Re-arm")
    wait_text(page, r"Mode:\s*idle · armed", 10, "re-armed and idle")
    assert "Fault:" not in panel_text(page)
    page.screenshot(path=str(SHOTS / "05-rearmed.png"))

    # Logging: stop, then start a new run; the page names the file being written.
    first = wait_text(page, r"File:\s*(test-\S+\.mcap)", 10, "the log file").group(1)
    click(page, "Stop logging")
    wait_text(page, r"File:\s*not recording", 10, "logging stopped")
    click(page, "Start logging")
    second = wait_text(page, r"File:\s*(test-\S+\.mcap)", 10, "a new log file").group(1)
    assert second != first
    # The whole journey at 1 kHz with 20 ms watchdogs: no fault but the e-stop.
    health = rig.health("acquisition")
    assert health is not None and health.info["watchdog_tripped"] == 0.0, health.info
    print("press -> shown on the page [s]:", {k: round(v, 2) for k, v in PRESSES.items()})


def test_the_dead_loop_process_shows_dead_and_comes_back_latched(
    rig: RigProcesses, page: Any
) -> None:
    wait_text(page, r"estimator\s+running", 20, "the estimator running")
    rig.kill("loop")  # acquisition, estimator, controller and supervisor at once
    for name in ("acquisition", "estimator", "supervisor"):
        wait_text(page, rf"{name}\s+dead", 15, f"the {name} shown dead")
    wait_text(page, r"No state:", 10, "the missing state said")
    page.screenshot(path=str(SHOTS / "06-loop-dead.png"), full_page=True)
    click(page, "Idle")  # the page stays usable with nobody to hear it
    rig.start("loop")
    wait_text(page, r"estimator\s+running", 30, "the estimator back")
    found = wait_text(page, r"x = ([+-][\d.]+) mm", 10, "the state again")
    assert math.isfinite(float(found.group(1)))
    # Killed, not stopped: the supervisor comes back latched and says why.
    wait_text(page, r"Fault:\s*[^\n]*supervisor restarted", 15, "the restart fault")
    page.screenshot(path=str(SHOTS / "07-loop-back.png"), full_page=True)
