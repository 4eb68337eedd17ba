"""The launcher (``pendulab up``).

The restart policy and the per-service state machine are plain code, tested with
made-up times. The launcher itself is then run as a user runs it, a real process
starting the real services on loopback Zenoh, and watched from a client session on its
hub: services come up, a killed one comes back with a new pid, a hung one is replaced,
``--no-restart`` leaves a killed one down, SIGTERM stops everything and leaves nothing
behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from harness import WALL_CLOCK_PACE
from launching import ROOT, LauncherRun, pendulab_command, process_running
from pendulab.app import launcher
from pendulab.app.cli import main
from pendulab.app.launcher import plan_services
from pendulab.app.supervision import (
    ActionKind,
    Phase,
    RestartPolicy,
    ServiceRecord,
    Timeouts,
    describe_exit,
    format_status,
)
from pendulab.wire.config import ConfigError, from_mapping
from pendulab.wire.messages import Health

# ----------------------------------------------------------------------- back-off policy


def test_backoff_doubles_from_half_a_second_up_to_ten() -> None:
    policy = RestartPolicy()
    delays = [policy.delay(n) for n in range(1, 9)]
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0]


def test_backoff_stays_finite_however_often_a_service_fails() -> None:
    assert RestartPolicy().delay(100_000) == 10.0


def test_backoff_refuses_nonsense() -> None:
    with pytest.raises(ValueError):
        RestartPolicy().delay(0)
    with pytest.raises(ValueError):
        RestartPolicy(factor=0.5)


# ------------------------------------------------------------------ service state machine


def alive_record(now: float = 0.0, **kwargs: object) -> ServiceRecord:
    """A record whose process started at ``now`` and declared its token at once."""
    record = ServiceRecord("controller", **kwargs)  # type: ignore[arg-type]
    action = record.due(now)
    assert action is not None and action.kind is ActionKind.START
    record.started(pid=100, now=now)
    assert record.token_appeared(now)
    return record


def test_a_new_record_is_due_to_start_at_once() -> None:
    record = ServiceRecord("estimator")
    action = record.due(0.0)
    assert action is not None and action.kind is ActionKind.START and action.reason == "start"
    record.started(pid=1, now=0.0)
    assert record.phase is Phase.STARTING and record.due(1.0) is None


def test_a_crash_is_restarted_after_half_a_second_the_first_time() -> None:
    record = alive_record()
    delay = record.exited(-9, now=5.0)
    assert delay == 0.5 and record.phase is Phase.WAITING and record.pid is None
    assert record.due(5.49) is None
    action = record.due(5.5)
    assert action is not None and action.kind is ActionKind.START and action.reason == "restart"
    record.started(pid=101, now=5.5)
    assert record.restarts == 1


def test_repeated_quick_crashes_back_off_exponentially() -> None:
    record = alive_record()
    now, delays = 0.0, []
    for pid in range(101, 108):
        now += 1.0  # alive for a second only: never stable
        delays.append(record.exited(1, now))
        now = record.restart_at
        record.started(pid=pid, now=now)
        record.token_appeared(now)
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0]


def test_thirty_stable_seconds_reset_the_back_off() -> None:
    record = alive_record()
    now = 0.0
    for pid in range(101, 105):  # four quick failures
        now += 1.0
        record.exited(1, now)
        now = record.restart_at
        record.started(pid=pid, now=now)
        record.token_appeared(now)
    assert record.exited(1, now + 29.9) == 8.0  # alive 29.9 s: not stable, the count grows
    now = record.restart_at
    record.started(pid=105, now=now)
    record.token_appeared(now)
    assert record.exited(1, now + 30.0) == 0.5  # alive 30 s: stable, counted afresh
    assert record.failures == 1


def test_a_service_that_never_became_alive_did_not_run_stably() -> None:
    record = ServiceRecord("controller")
    record.started(pid=1, now=0.0)
    record.exited(1, now=100.0)
    record.started(pid=2, now=record.restart_at)
    assert record.exited(1, now=200.0) == 1.0


def test_time_without_liveliness_does_not_count_as_stable() -> None:
    record = alive_record()
    record.exited(1, now=1.0)
    record.started(pid=2, now=2.0)
    record.token_appeared(2.0)
    record.token_vanished(10.0)  # alive for 8 s, then hung for a long time
    assert record.exited(-15, now=100.0) == 1.0


def test_liveliness_lost_while_running_terminates_after_the_grace_then_kills() -> None:
    timeouts = Timeouts(liveliness_grace=3.0, stop_timeout=5.0)
    record = alive_record(timeouts=timeouts)
    assert record.token_vanished(10.0) and record.phase is Phase.LOST
    assert record.due(12.9) is None
    action = record.due(13.0)
    assert action is not None and action.kind is ActionKind.TERMINATE
    assert "liveliness lost" in action.reason
    record.stop_requested(13.0)
    assert record.due(17.9) is None
    action = record.due(18.0)
    assert action is not None and action.kind is ActionKind.KILL
    record.stop_requested(18.0)
    assert record.exited(-9, now=18.1) == 0.5
    assert record.phase is Phase.WAITING


def test_a_token_back_within_the_grace_needs_nothing() -> None:
    record = alive_record()
    record.token_vanished(10.0)
    assert record.token_appeared(11.0) and record.phase is Phase.ALIVE
    assert record.due(100.0) is None


def test_a_stale_token_withdrawal_does_not_touch_a_starting_service() -> None:
    # The previous process's token may vanish after the new process was started.
    record = alive_record()
    record.exited(-9, now=1.0)
    record.started(pid=2, now=1.5)
    assert not record.token_vanished(1.6)
    assert record.phase is Phase.STARTING


def test_a_service_that_never_gets_ready_is_terminated() -> None:
    record = ServiceRecord("estimator", timeouts=Timeouts(ready_timeout=60.0))
    record.started(pid=1, now=0.0)
    assert record.due(59.0) is None
    action = record.due(60.0)
    assert action is not None and action.kind is ActionKind.TERMINATE
    assert "not ready" in action.reason


def test_without_restart_a_failed_service_stays_dead() -> None:
    record = alive_record(restart=False)
    assert record.exited(-9, now=1.0) is None
    assert record.phase is Phase.DEAD
    assert record.due(1e6) is None


# ------------------------------------------------------------------------- presentation


def test_status_lines_show_rate_counts_and_restarts() -> None:
    record = alive_record()
    record.record_health(
        Health(service="controller", uptime=5.0, tick_rate=998.0, received=5000,
               published=4990, dropped={"stale": 2, "order": 1}),
        now=5.0,
    )  # fmt: skip
    waiting = ServiceRecord("estimator")
    waiting.started(pid=7, now=0.0)
    waiting.exited(-9, now=4.0)
    (line_alive, line_waiting) = format_status([record, waiting], now=5.0)
    assert "controller" in line_alive and "alive" in line_alive and "pid 100" in line_alive
    assert "998 ticks/s" in line_alive and "dropped 3 (order 1, stale 2)" in line_alive
    assert "waiting" in line_waiting and "restart in" in line_waiting
    assert "killed by SIGKILL" in line_waiting and "restarts 0" in line_waiting


def test_stale_health_is_not_shown_as_current() -> None:
    record = alive_record()
    record.record_health(
        Health(service="controller", uptime=1.0, tick_rate=998.0, received=1, published=1),
        now=1.0,
    )
    (line,) = format_status([record], now=60.0)
    assert "ticks/s" not in line and "no health" in line


def test_exit_descriptions() -> None:
    assert describe_exit(-signal.SIGKILL) == "killed by SIGKILL"
    assert describe_exit(2) == "exited with status 2"
    assert describe_exit(None) == "could not be started"


# ------------------------------------------------------------------ planning and config


def test_missing_service_modules_are_skipped_and_only_selects_in_config_order() -> None:
    configured = ["acquisition", "estimator", "supervisor", "controller", "dashboard"]
    start, skipped = plan_services(configured, exists=lambda name: name != "dashboard")
    assert start == configured[:4] and skipped == ["dashboard"]
    start, skipped = plan_services(
        configured, only=["controller", "acquisition"], exists=lambda name: True
    )
    assert start == ["acquisition", "controller"] and skipped == []
    with pytest.raises(ConfigError, match="logger"):
        plan_services(configured, only=["logger"], exists=lambda name: True)


def test_module_lookup_finds_real_services_only() -> None:
    assert launcher.module_exists(launcher.service_module("acquisition"))
    assert not launcher.module_exists(launcher.service_module("no_such_service"))


def test_default_configurations_resolve_inside_the_repository() -> None:
    assert launcher.resolve_config_path(None, None) == ROOT / "deploy" / "hbridge-emulated.toml"
    assert launcher.resolve_config_path(None, "furuta") == ROOT / "deploy" / "furuta-emulated.toml"
    with pytest.raises(ConfigError, match="no such configuration file"):
        launcher.resolve_config_path("/nonexistent/rig.toml", None)


def test_the_hub_listens_where_the_services_connect() -> None:
    peer = from_mapping({"rig": "hbridge", "zenoh": {"connect": ["tcp/127.0.0.1:7447"]}})
    hub = launcher.hub_settings(peer)
    assert hub.mode == "peer" and hub.listen == ("tcp/127.0.0.1:7447",) and hub.connect == ()
    routed = from_mapping(
        {"rig": "hbridge", "zenoh": {"mode": "client", "connect": ["tcp/10.0.0.1:7447"]}}
    )
    assert launcher.hub_settings(routed) == routed.zenoh
    client = launcher.client_settings(peer)
    assert client.mode == "client" and client.connect == ("tcp/127.0.0.1:7447",)


def test_child_command_runs_the_service_module_with_the_absolute_config() -> None:
    cmd = launcher.child_command("estimator", Path("/abs/rig.toml"), "lockstep")
    assert cmd == [sys.executable, "-m", "pendulab.services.estimator",
                   "--config", "/abs/rig.toml", "--timing", "lockstep"]  # fmt: skip


@pytest.mark.parametrize(
    "args",
    [
        ["up", "--config", "/nonexistent/rig.toml"],
        ["up", "--only", "no_such_service"],
        ["up", "--status-every", "0"],
        ["up", "--rig", "furuta", "--config", str(ROOT / "deploy" / "hbridge-emulated.toml")],
    ],
)
def test_up_with_a_bad_argument_is_one_line_and_status_2(
    capsys: pytest.CaptureFixture[str], args: list[str]
) -> None:
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "error" in err


# -------------------------------------------------------------------- the real launcher


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., LauncherRun]]:
    """Start ``pendulab up`` runs; every one is stopped and cleaned up afterwards."""
    runs: list[LauncherRun] = []

    def start(*args: str) -> LauncherRun:
        run = LauncherRun(tmp_path / f"run{len(runs)}", *args, timing_extra=WALL_CLOCK_PACE)
        runs.append(run)
        return run

    yield start
    for run in runs:
        run.close()


def test_up_starts_every_service_and_restarts_a_killed_one(
    launch: Callable[..., LauncherRun],
) -> None:
    run = launch()
    run.wait_alive()
    children = run.children()
    assert set(children) == set(run.services)
    out = run.output()
    for name in run.services:
        log = run.directory / "runs" / "logs" / f"{name}.log"
        assert f"{name}: started (pid {children[name]}), log {log}" in out
        assert log.exists()

    old = children["controller"]
    os.kill(old, signal.SIGKILL)
    run.wait_until(
        lambda: run.children().get("controller", old) != old,
        30.0,
        "a new controller process",
    )
    new = run.children()["controller"]
    run.wait_until(
        lambda: f"controller: alive (pid {new}" in run.output(), 90.0, "the new controller alive"
    )
    assert "controller" in run.alive()
    out = run.output()
    assert "controller: died (killed by SIGKILL)" in out
    assert f"controller: restarted (pid {new}, restart 1)" in out
    # The others were left alone.
    after = run.children()
    assert {n: p for n, p in after.items() if n != "controller"} == {
        n: p for n, p in children.items() if n != "controller"
    }


def test_sigterm_stops_every_service_and_exits_0(launch: Callable[..., LauncherRun]) -> None:
    run = launch()
    run.wait_alive()
    children = run.children()
    assert set(children) == set(run.services)
    run.process.send_signal(signal.SIGTERM)
    assert run.process.wait(timeout=30) == 0
    assert not [pid for pid in children.values() if process_running(pid)]
    assert run.services_of_this_run() == []
    out = run.output()
    for name in run.services:
        assert f"{name}: stopped (exited with status 0)" in out
    assert "all services stopped" in out


def test_no_restart_leaves_a_killed_service_dead(launch: Callable[..., LauncherRun]) -> None:
    run = launch("--no-restart")
    run.wait_alive()
    old = run.children()["controller"]
    os.kill(old, signal.SIGKILL)
    run.wait_until(
        lambda: (
            "controller: died (killed by SIGKILL)" in run.output()
            and "controller" not in run.alive()
        ),
        30.0,
        "the controller reported dead",
    )
    assert "not restarting (--no-restart)" in run.output()
    # Four times the first back-off delay: a restart would have happened by now.
    time.sleep(2.0)
    assert "controller" not in run.children()
    assert "controller" not in run.alive()
    assert set(run.alive()) == set(run.services) - {"controller"}
    run.wait_until(
        lambda: any(
            line.split()[:2] == ["controller", "dead"] for line in run.output().splitlines()
        ),
        10.0,
        "a status line showing the controller dead",
    )
    assert run.process.poll() is None


def test_a_hung_service_is_replaced_after_its_liveliness_lapses(
    launch: Callable[..., LauncherRun],
) -> None:
    run = launch("--liveliness-grace", "1")
    run.wait_alive()
    old = run.children()["controller"]
    # Stopped, the process still exists but stops renewing its Zenoh lease: its token
    # lapses, and the launcher must replace it although the process never exited.
    os.kill(old, signal.SIGSTOP)
    run.wait_until(
        lambda: "controller: liveliness lost" in run.output(), 60.0, "the token to lapse"
    )
    run.wait_until(
        lambda: run.children().get("controller", old) != old, 30.0, "a new controller process"
    )
    new = run.children()["controller"]
    run.wait_until(
        lambda: f"controller: alive (pid {new}" in run.output(), 90.0, "the new controller alive"
    )
    assert not process_running(old)
    assert f"terminating pid {old}" in run.output()


def test_only_starts_the_named_services_and_a_second_launcher_is_refused(
    launch: Callable[..., LauncherRun],
) -> None:
    run = launch("--only", "acquisition,estimator")
    run.wait_alive(["acquisition", "estimator"])
    assert set(run.children()) == {"acquisition", "estimator"}
    assert run.alive() == {"acquisition", "estimator"}
    # A second launcher on the same configuration cannot take the hub, and says why.
    second = subprocess.run(
        [*pendulab_command(), "up", "--config", str(run.config), "--only", "acquisition"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=run.directory,
    )
    assert second.returncode == 1
    assert "another `pendulab up` running" in second.stderr
    assert run.alive() == {"acquisition", "estimator"}
