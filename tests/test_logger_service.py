"""The logger as a process among the rig's services, on a real Zenoh session (lockstep).

The logger is started before the other services so that it hears the acquisition's
very first tick. The files are read with the mcap library: its seeking reader for
finished files, its sequential reader (through :func:`pendulab.logs.runlog.read_logged`)
for the file a killed logger left behind.
"""

from __future__ import annotations

import csv
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from harness import CORE, SHIPPED, RigProcesses
from mcap.reader import make_reader
from pendulab.app.cli import main as cli_main
from pendulab.logs.runlog import LoggedMessage, latest_run, read_logged, sequence_gaps
from pendulab.wire import messages as m

TWO_PI = 2.0 * math.pi


def acquisition_tick(rig: RigProcesses) -> float:
    health = rig.health("acquisition")
    return health.info.get("tick", -1.0) if health is not None else -1.0


def logger_info(rig: RigProcesses) -> dict[str, float]:
    health = rig.health("logger")
    return dict(health.info) if health is not None else {}


def start_rig_with_logger(rig: RigProcesses) -> None:
    rig.start("logger")
    rig.start(*CORE)


def stop_logging(rig: RigProcesses) -> m.Health:
    """Stop the run by operator command; the logger's health once it has stopped."""
    rig.operator("log", m.OperatorLog(action="stop"))
    rig.wait_for(lambda: logger_info(rig).get("logging") == 0.0, 20, "the logger to stop")
    health = rig.health("logger")
    assert health is not None
    return health


def decoded(messages: list[LoggedMessage], key: str, kind: type[m.Message]) -> list:
    return [m.decode(x.payload, kind) for x in messages if x.key == key]


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in row] for row in rows[1:]]


def test_the_log_holds_every_tick_of_a_10_s_run(tmp_path: Path) -> None:
    # 10 s of the rig's time: 10 000 ticks, 20 of the logger's chunk flushes and 10 of its
    # fsyncs, so every way a message could be lost in the file has come round many times.
    with RigProcesses(tmp_path, services=[*CORE, "logger"], processes=SHIPPED) as rig:
        start_rig_with_logger(rig)
        rig.wait_for(lambda: acquisition_tick(rig) >= 10_000, 300, "10 s of simulated time")
        health = stop_logging(rig)
        keys = rig.keys
    files = latest_run(tmp_path / "runs", "test")
    assert len(files) == 1  # 256 MB rotation: one file

    messages = []
    with files[0].open("rb") as f:  # a finished file: the library's seeking reader
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "msgpack"
            messages.append(
                LoggedMessage(
                    channel.topic,
                    message.data,
                    message.log_time,
                    message.publish_time,
                    message.sequence,
                )
            )
        assert reader.get_summary().statistics.message_count == len(messages)

    sensors = decoded(messages, keys.sensors, m.Sensors)
    ticks = [body.tick for _, body in sensors]
    assert ticks == list(range(len(ticks)))  # 0..N, each exactly once, in order
    assert sensors[-1][0].sim_t >= 10.0 and len(ticks) >= 10_001
    assert [h.seq for h, _ in sensors] == list(range(len(sensors)))
    # State and actuator: every message each service published, from its first. (Not
    # one per tick: until the supervisor's first command the acquisition ticks in real
    # time, and the estimator skips ticks it cannot keep up with.)
    for key, kind in ((keys.state, m.State), (keys.actuator, m.Actuator)):
        got = decoded(messages, key, kind)
        assert [h.seq for h, _ in got] == list(range(len(got))), key
        got_ticks = [body.tick for _, body in got]
        assert got_ticks == sorted(got_ticks) and len(got) >= 0.8 * len(ticks), key
    # Every stream of the rig (health, status, ...) is complete, and so says the logger.
    gaps = sequence_gaps(messages)
    assert (gaps.gaps, gaps.missed, gaps.restarts) == (0, 0, 0)
    assert health.info["gaps"] == 0 and health.info["undecodable"] == 0
    assert health.info["recorded"] == len(messages)
    assert "overflow" not in health.dropped


def test_a_killed_logger_loses_at_most_its_last_second(tmp_path: Path) -> None:
    with RigProcesses(tmp_path, services=[*CORE, "logger"], processes=SHIPPED) as rig:
        rig.start("logger")
        published = rig.record(rig.keys.sensors, m.Sensors)
        rig.start(*CORE)
        rig.wait_for(lambda: acquisition_tick(rig) >= 2500, 120, "2.5 s of ticks")
        # And more than a second of the wall clock (in one process the lockstep rig can
        # run 2.5 s of its time in less), so that "its last second" is a part of the run.
        first_arrival = published.items[0][2]
        rig.wait_for(lambda: time.monotonic() > first_arrival + 1.5, 10, "1.5 s of running")
        killed_at = time.monotonic()
        rig.kill("logger")  # SIGKILL
        dead_at = time.monotonic()
        # By the publisher's stamps, not by when they came here: this process receives
        # the fast loop's readings up to thousands of ticks behind on a loaded machine.
        # Readings come in order, so once one stamped after the death is here, so is
        # every one before it.
        rig.wait_for(
            lambda: bool(published.published(dead_at, math.inf)), 30, "a reading after the kill"
        )
        a_second_before = [b.tick for _, b in published.published(-math.inf, killed_at - 1.0)]
        before_death = [b.tick for _, b in published.published(-math.inf, dead_at)]
        keys = rig.keys
    files = latest_run(tmp_path / "runs", "test")
    messages, reports = read_logged(files)
    assert len(files) == 1
    assert not reports[0].finished and reports[0].problem.startswith("unfinished")

    ticks = [body.tick for _, body in decoded(messages, keys.sensors, m.Sensors)]
    assert ticks == list(range(len(ticks)))  # complete from tick 0, nothing torn
    assert a_second_before, "the rig ran for more than a second"
    assert ticks[-1] >= max(a_second_before)
    assert ticks[-1] <= max(before_death)
    assert sequence_gaps(messages).gaps == 0


def test_export_of_a_short_rotated_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Started by command, junk on the command key, stopped by SIGTERM, then exported."""
    junk = b"\xc1 not msgpack"
    config = "rotate_mb = 0.1\nautostart = false"
    with RigProcesses(
        tmp_path, services=[*CORE, "logger"], extra_config=config, processes=SHIPPED
    ) as rig:
        start_rig_with_logger(rig)
        rig.wait_for(lambda: logger_info(rig).get("logging") == 0, 10, "the logger's health")
        assert latest_run(tmp_path / "runs", "test") == []
        rig.operator("log", m.OperatorLog(action="start"))
        rig.wait_for(lambda: logger_info(rig).get("logging") == 1, 20, "the logger to start")
        first_tick = acquisition_tick(rig)
        rig.wait_for(lambda: acquisition_tick(rig) >= first_tick + 1500, 120, "1.5 s of ticks")
        rig.put_raw(rig.keys.operator("log"), junk)  # neither a command nor a message
        rig.wait_for(lambda: logger_info(rig).get("undecodable", 0) >= 1, 10, "the junk")
        health = rig.health("logger")
        rig.kill("logger", signal.SIGTERM)  # finishes the file on its way out
        keys = rig.keys
    assert health.info["undecodable"] == 1 and health.dropped.get("decode", 0) >= 1
    files = latest_run(tmp_path / "runs", "test")
    assert len(files) >= 2
    messages, reports = read_logged(files)
    assert all(r.finished for r in reports)
    start = m.decode(messages[0].payload, m.OperatorLog)[1]
    assert messages[0].key == keys.operator("log") and start.action == "start"
    [stored_junk] = [x for x in messages if x.payload == junk]
    assert stored_junk.key == keys.operator("log")
    assert stored_junk.publish_time == stored_junk.log_time

    out = tmp_path / "csv"
    code = cli_main(["export", *map(str, files), "--csv", str(out)])
    assert code == 0, capsys.readouterr().err
    sensors = decoded(messages, keys.sensors, m.Sensors)
    states = decoded(messages, keys.state, m.State)
    statuses = [s for _, s in decoded(messages, keys.status, m.Status)]
    assert not any(s.zeroed for s in statuses)  # theta_p is as counted

    columns, rows = read_csv(out / "hbridge.csv")
    assert columns == ["t", "v1", "v2", "theta_m1", "theta_m2", "theta_p"]
    scale = TWO_PI / 2000
    expected = [
        [h.sim_t, *s.applied, *(s.counts[k][-1] * scale for k in range(3))] for h, s in sensors
    ]
    assert len(rows) == len(sensors) >= 1500
    np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-12)

    columns, rows = read_csv(out / "state.csv")
    assert columns == ["t", "x_dot", "y_dot", "theta_p_dot", "x", "y", "theta_p"]
    assert len(rows) == len(states)
    np.testing.assert_allclose(rows, [[h.sim_t, *s.x] for h, s in states], rtol=0, atol=1e-12)


def test_logger_health_reports_write_errors_and_sequence_gaps(tmp_path: Path) -> None:
    (tmp_path / "runs").write_text("a file where the run directory belongs")
    with RigProcesses(tmp_path, services=["logger"]) as rig:
        rig.start("logger")  # autostart fails: no directory
        rig.wait_for(lambda: logger_info(rig).get("write_errors") == 1, 10, "the error")
        assert logger_info(rig)["logging"] == 0
        (tmp_path / "runs").unlink()
        rig.operator("log", m.OperatorLog(action="start"))  # tries again, and succeeds
        rig.wait_for(lambda: logger_info(rig).get("logging") == 1, 20, "the logger to start")
        # One publisher's numbers on one key: 0, 1, 5 (three missing), then a restart.
        key = rig.keys.operator("rearm")
        for seq, t in ((0, 1.0), (1, 2.0), (5, 3.0), (0, 4.0), (1, 5.0)):
            rig.put_raw(key, m.encode(m.OperatorRearm(), seq=seq, src="pendant", t=t))
        rig.wait_for(lambda: logger_info(rig).get("restarts") == 1, 10, "the restart")
        info = logger_info(rig)
        assert (info["gaps"], info["missed"], info["reordered"]) == (1, 3, 0)
        assert rig.procs["logger"].poll() is None
    assert len(latest_run(tmp_path / "runs", "test")) == 1
    assert f"sequence gap on {key} from pendant: 3 missing" in rig.log("logger")
