"""Run logs without Zenoh: MCAP files written from encoded messages and read back."""

from __future__ import annotations

import csv
import math
import struct
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pendulab.app.cli import main as cli_main
from pendulab.logs.csv_export import FURUTA_ARM_COUNTS_PER_REV, HBRIDGE_COUNTS_PER_REV, export_csv
from pendulab.logs.runlog import (
    MESSAGE_ENCODING,
    METADATA_NAME,
    RunLogError,
    RunRecorder,
    RunWriter,
    SequenceTracker,
    find_runs,
    latest_run,
    parse_part_name,
    peek_header,
    read_logged,
    sequence_gaps,
)
from pendulab.wire import messages as m
from pendulab.wire.keys import RigKeys

RIG = "rig1"
KEYS = RigKeys(RIG)
OFFSET_NS = 1_700_000_000 * 10**9  # a fixed monotonic -> Unix offset, for exact checks
STARTED = datetime(2026, 12, 13, 8, 30, 0, tzinfo=UTC)
TWO_PI = 2.0 * math.pi


def recorder(directory: Path, rotate_bytes: int = 10**9) -> RunRecorder:
    return RunRecorder(directory, RIG, rotate_bytes=rotate_bytes, monotonic_to_unix_ns=OFFSET_NS)


def hbridge_sensors(tick: int, counts: tuple[int, int, int], applied=(1.0, -2.0)) -> m.Sensors:
    return m.Sensors(
        rig="hbridge",
        tick=tick,
        sample_t=(0.0005 * tick, 0.001 * tick),
        counts=tuple((c - 3, c) for c in counts),
        switches=(0.0, 0.0, 0.0, 0.0),
        applied=applied,
        epoch=7,
    )


def hbridge_state(tick: int) -> m.State:
    return m.State(rig="hbridge", tick=tick, x=tuple(0.01 * tick + k for k in range(6)))


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in row] for row in rows[1:]]


# ---------------------------------------------------------------------------- headers


def test_peek_header_reads_the_header_and_refuses_what_is_not_a_message() -> None:
    payload = m.encode(m.OperatorLog(action="start"), seq=4, src="cli", sim_t=1.5, t=10.0)
    header = peek_header(payload)
    assert header == m.Header(seq=4, t=10.0, sim_t=1.5, src="cli", type="operator.log")
    not_messages = [
        b"",
        b"\xc1",  # never valid msgpack
        m.msgpack.packb([1, 2, 3]),
        m.msgpack.packb({"v": 2, "type": "state", "seq": 0, "t": 1.0, "src": "x"}),
        m.msgpack.packb({"v": 1, "type": "state", "seq": -1, "t": 1.0, "src": "x"}),
        m.msgpack.packb({"v": 1, "type": "state", "seq": 0, "t": math.nan, "src": "x"}),
        m.msgpack.packb({"v": 1, "type": "state", "seq": True, "t": 1.0, "src": "x"}),
        b"\x00" * (m.MAX_PAYLOAD_BYTES + 1),
    ]
    assert [peek_header(p) for p in not_messages] == [None] * len(not_messages)


# ---------------------------------------------------------------------------- sequences


def header(seq: int, t: float, src: str = "acquisition") -> m.Header:
    return m.Header(seq=seq, t=t, sim_t=None, src=src, type="sensors")


def test_sequence_gaps_per_key_and_publisher() -> None:
    tracker = SequenceTracker()
    outcomes = [tracker.observe("a", header(s, 0.1 * s)) for s in (0, 1, 2, 5, 6, 9)]
    assert outcomes == ["first", "next", "next", "gap", "next", "gap"]
    assert (tracker.gaps, tracker.missed) == (2, 4)  # 3, 4 and 7, 8 missing
    # Another publisher on the same key and the same publisher on another key are
    # separate streams: their numbers interleave without gaps.
    for s in range(3):
        assert tracker.observe("a", header(s, 1.0 + s, src="other")) in ("first", "next")
        assert tracker.observe("b", header(s, 1.0 + s)) in ("first", "next")
    assert (tracker.gaps, tracker.missed) == (2, 4)
    assert tracker.streams[("a", "acquisition")].missed == 4
    assert tracker.streams[("a", "other")].gaps == 0


def test_a_publisher_restart_is_not_a_gap_but_a_reorder_is_noticed() -> None:
    tracker = SequenceTracker()
    for s in range(5):
        tracker.observe("k", header(s, 10.0 + s))
    # Restarted: counts from zero again, with later timestamps.
    assert tracker.observe("k", header(0, 20.0)) == "restart"
    assert tracker.observe("k", header(1, 20.1)) == "next"
    # A stale duplicate (older timestamp) is neither a gap nor a restart ...
    assert tracker.observe("k", header(0, 19.0)) == "reordered"
    # ... and does not move the stream back: the next number is still in sequence.
    assert tracker.observe("k", header(2, 20.2)) == "next"
    assert (tracker.gaps, tracker.restarts, tracker.reordered) == (0, 1, 1)
    tracker.forget_streams()  # a pause in logging: numbers skipped meanwhile are no gap
    assert tracker.observe("k", header(50, 30.0)) == "first"
    assert tracker.gaps == 0 and tracker.restarts == 1


# ---------------------------------------------------------------------------- writing


def test_recorded_file_reads_back_with_the_mcap_library(tmp_path: Path) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    sent = []
    for tick in range(50):
        for key, body, src in (
            (KEYS.sensors, hbridge_sensors(tick, (tick, 2 * tick, 3)), "acquisition"),
            (KEYS.state, hbridge_state(tick), "estimator"),
        ):
            t = 100.0 + 0.001 * tick
            payload = m.encode(body, seq=tick, src=src, sim_t=0.001 * tick, t=t)
            received = t + 0.0002
            rec.record(key, payload, received)
            sent.append((key, payload, received, t, tick))
    garbage = b"\x93not a message"
    rec.record(KEYS.prefix + "/somewhere/else", garbage, 200.0)
    path = run.path
    rec.stop()
    assert path == tmp_path / "rig1-20261213T083000Z-000.mcap"
    assert rec.info()["undecodable"] == 1 and rec.info()["recorded"] == 101

    with path.open("rb") as f:  # a finished file: the library's seeking reader
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 101
        topics = sorted(c.topic for c in summary.channels.values())
        assert topics == sorted([KEYS.sensors, KEYS.state, KEYS.prefix + "/somewhere/else"])
        assert {c.message_encoding for c in summary.channels.values()} == {MESSAGE_ENCODING}
        [metadata] = list(reader.iter_metadata())
        got = list(reader.iter_messages(log_time_order=False))
    assert metadata.name == METADATA_NAME
    assert metadata.metadata["rig_id"] == RIG and metadata.metadata["part"] == "0"
    assert metadata.metadata["monotonic_to_unix_ns"] == str(OFFSET_NS)
    assert len(got) == 101
    for (_, channel, message), (key, payload, received, t, tick) in zip(got, sent, strict=False):
        assert channel.topic == key
        assert message.data == payload  # byte for byte as received
        assert message.log_time == round(received * 1e9) + OFFSET_NS
        assert message.publish_time == round(t * 1e9) + OFFSET_NS
        assert message.sequence == tick
    _, channel, last = got[-1]
    assert last.data == garbage and last.publish_time == last.log_time == 200 * 10**9 + OFFSET_NS
    # Reading back through runlog gives the same messages.
    logged, reports = read_logged([path])
    assert [x.payload for x in logged] == [msg.data for _, _, msg in got]
    assert reports[0].finished and not reports[0].problem


def test_sequence_numbers_beyond_mcap_width_and_odd_times_never_fail(tmp_path: Path) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    huge_seq = m.encode(m.OperatorRearm(), seq=2**40 + 3, src="x", t=1.0)
    before_epoch = m.encode(m.OperatorRearm(), seq=1, src="y", t=-1e12)
    rec.record(KEYS.operator("rearm"), huge_seq, 2.0)
    rec.record(KEYS.operator("rearm"), before_epoch, 2.0)
    path = run.path
    rec.stop()
    logged, _ = read_logged([path])
    assert logged[0].sequence == 3  # modulo 2**32
    assert logged[1].publish_time == logged[1].log_time  # unmappable time: receive time


def test_rotation_by_size_keeps_every_message_in_order(tmp_path: Path) -> None:
    limit = 20_000
    rec = recorder(tmp_path, rotate_bytes=limit)
    run = rec.start(STARTED)
    payloads = []
    for tick in range(600):
        payload = m.encode(hbridge_sensors(tick, (tick, -tick, 5)), seq=tick, src="acquisition")
        payloads.append(payload)
        rec.record(KEYS.sensors, payload, 1.0 + tick * 1e-3)
    rec.stop()
    files = run.files
    assert len(files) >= 3
    assert [parse_part_name(p.name).part for p in files] == list(range(len(files)))
    for path in files[:-1]:
        # Rotated once past the limit, by at most one chunk (chunk size limit / 8).
        assert limit < path.stat().st_size < limit + limit // 2
    logged, reports = read_logged(files)
    assert [x.payload for x in logged] == payloads
    assert all(r.finished for r in reports)
    assert [r.metadata["previous"] for r in reports] == ["", *[p.name for p in files[:-1]]]
    assert latest_run(tmp_path, RIG) == files
    assert sequence_gaps(logged).gaps == 0


def test_runs_never_overwrite_each_other_and_are_found_in_order(tmp_path: Path) -> None:
    first = RunWriter(tmp_path, RIG, rotate_bytes=10**6, started=STARTED)
    first.close()
    second = RunWriter(tmp_path, RIG, rotate_bytes=10**6, started=STARTED)  # same second
    second.close()
    other = RunWriter(tmp_path, "rig2", rotate_bytes=10**6, started=STARTED)
    other.close()
    assert first.stamp == "20261213T083000Z" and second.stamp == "20261213T083001Z"
    runs = find_runs(tmp_path, RIG)
    assert list(runs) == ["rig1-20261213T083000Z", "rig1-20261213T083001Z"]
    assert latest_run(tmp_path, RIG) == second.files
    assert latest_run(tmp_path, "rig2") == other.files


def test_a_file_cut_anywhere_yields_exactly_its_complete_chunks(tmp_path: Path) -> None:
    """What a killed logger leaves: a prefix of the bytes it handed to the system."""
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    path = run.path
    flushed_sizes = [path.stat().st_size]  # after the header and metadata
    for batch in range(4):
        for tick in range(batch * 20, batch * 20 + 20):
            payload = m.encode(hbridge_state(tick), seq=tick, src="estimator")
            rec.record(KEYS.state, payload, 1.0 + tick * 1e-3)
        rec.flush()
        flushed_sizes.append(path.stat().st_size)
    for tick in range(80, 90):  # still in the chunk being built: not in the file yet
        rec.record(KEYS.state, m.encode(hbridge_state(tick), seq=tick, src="estimator"), 2.0)
    unfinished = path.read_bytes()
    assert len(unfinished) == flushed_sizes[-1]
    rec.stop()
    finished = path.read_bytes()
    assert finished.startswith(unfinished)

    # Each flush wrote one chunk and its message indexes; a cut keeps every chunk that
    # is entirely before it. Locate where each chunk record ends.
    chunk_ends = _chunk_record_ends(finished)[:4]
    assert all(
        a < e <= b
        for a, e, b in zip(flushed_sizes[:-1], chunk_ends, flushed_sizes[1:], strict=True)
    )
    cut_file = tmp_path / "cut.mcap"
    # Cuts at and around every record boundary (where a cut is most likely to fool a
    # reader), and every 17th byte in between.
    cuts = set(range(flushed_sizes[0], len(unfinished) + 1, 17))
    for end in _record_ends(unfinished):
        cuts.update(range(end - 12, end + 13))
    for cut in sorted(c for c in cuts if flushed_sizes[0] <= c <= len(unfinished)):
        cut_file.write_bytes(unfinished[:cut])
        logged, [report] = read_logged([cut_file])
        complete = sum(1 for end in chunk_ends if end <= cut)
        ticks = [m.decode(x.payload, m.State)[1].tick for x in logged]
        assert ticks == list(range(20 * complete)), cut
        assert not report.finished and report.problem.startswith("unfinished"), cut
    # The whole unfinished file: everything up to the last flush.
    cut_file.write_bytes(unfinished)
    logged, [report] = read_logged([cut_file])
    assert len(logged) == 80 and "80 messages read" in report.problem
    # A file cut before its header even ended still counts as an (empty) run file.
    cut_file.write_bytes(unfinished[:5])
    logged, [report] = read_logged([cut_file])
    assert logged == [] and report.problem == "unfinished: empty"


def _record_ends(data: bytes, opcode: int | None = None) -> list[int]:
    """End offsets of the records (of one opcode, 0x06 for chunks) of an MCAP file."""
    ends, pos = [], 8
    while pos + 9 <= len(data):
        code, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        if pos <= len(data) and (opcode is None or code == opcode):
            ends.append(pos)
        if code == 0x02:  # footer
            break
    return ends


def _chunk_record_ends(data: bytes) -> list[int]:
    return _record_ends(data, 0x06)


def test_a_damaged_chunk_stops_reading_there(tmp_path: Path) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    path = run.path
    for tick in range(40):
        rec.record(KEYS.state, m.encode(hbridge_state(tick), seq=tick, src="estimator"), 1.0)
        if tick == 19:
            rec.flush()
    rec.stop()
    data = bytearray(path.read_bytes())
    second_chunk_end = _chunk_record_ends(bytes(data))[1]
    data[second_chunk_end - 5] ^= 0xFF  # inside the second chunk's compressed data
    path.write_bytes(bytes(data))
    logged, [report] = read_logged([path])
    assert len(logged) == 20
    assert report.problem and not report.finished


# ---------------------------------------------------------------------------- export


def write_hbridge_run(directory: Path, *, with_sim_time: bool = True) -> tuple[Path, dict]:
    """A short H-bridge run; the supervisor reports zeroed from tick 5 on."""
    rec = recorder(directory)
    run = rec.start(STARTED)
    zero = 0.25
    expected = {"ticks": [], "state": []}
    for tick in range(10):
        t = 50.0 + 0.001 * tick
        sim_t = 0.001 * tick if with_sim_time else None
        if tick == 5:
            status = m.Status(mode="idle", armed=False, zeroed=True, pendulum_zero=zero)
            rec.record(KEYS.status, m.encode(status, seq=0, src="supervisor", t=t), t)
        counts = (100 * tick, -50 * tick, 1000 + tick)
        applied = (0.5 * tick, -0.25 * tick)
        sensors = hbridge_sensors(tick, counts, applied)
        rec.record(
            KEYS.sensors, m.encode(sensors, seq=tick, src="acquisition", sim_t=sim_t, t=t), t
        )
        state = hbridge_state(tick)
        rec.record(KEYS.state, m.encode(state, seq=tick, src="estimator", sim_t=sim_t, t=t), t)
        scale = TWO_PI / 2000
        theta_p = (1000 + tick) * scale - (zero if tick >= 5 else 0.0)
        row_t = sim_t if with_sim_time else 0.001 * tick
        expected["ticks"].append([row_t, *applied, counts[0] * scale, counts[1] * scale, theta_p])
        expected["state"].append([row_t, *state.x])
        # Everything else under the rig's prefix is ignored by the export.
        rec.record(
            KEYS.actuator,
            m.encode(m.Actuator(tick=tick, u=(0.0, 0.0), armed=False), seq=tick, src="supervisor"),
            t,
        )
    rec.record(KEYS.sensors, b"\xc1garbage", 60.0)  # skipped, not fatal
    path = run.path
    rec.stop()
    return path, expected


@pytest.mark.parametrize("with_sim_time", [True, False])
def test_hbridge_export_columns_and_values(tmp_path: Path, with_sim_time: bool) -> None:
    path, expected = write_hbridge_run(tmp_path / "runs", with_sim_time=with_sim_time)
    out = tmp_path / "csv"
    result = export_csv([path], out)
    assert set(result.written) == {"hbridge.csv", "state.csv"}
    columns, rows = read_csv(out / "hbridge.csv")
    assert columns == ["t", "v1", "v2", "theta_m1", "theta_m2", "theta_p"]
    np.testing.assert_allclose(rows, expected["ticks"], rtol=0, atol=1e-12)
    columns, rows = read_csv(out / "state.csv")
    assert columns == ["t", "x_dot", "y_dot", "theta_p_dot", "x", "y", "theta_p"]
    np.testing.assert_allclose(rows, expected["state"], rtol=0, atol=1e-12)
    assert result.skipped == {"undecodable (decode)": 1}
    assert sorted(p.name for p in out.iterdir()) == ["hbridge.csv", "state.csv"]  # no temps


def test_export_of_a_rotated_run_equals_the_export_of_one_file(tmp_path: Path) -> None:
    payloads = [
        m.encode(
            hbridge_sensors(tick, (tick, tick, tick)),
            seq=tick,
            src="acquisition",
            sim_t=tick * 1e-3,
        )
        for tick in range(400)
    ]
    outputs = []
    for name, rotate in (("one", 10**9), ("rotated", 8_000)):
        rec = recorder(tmp_path / name, rotate_bytes=rotate)
        run = rec.start(STARTED)
        for tick, payload in enumerate(payloads):
            rec.record(KEYS.sensors, payload, 1.0 + tick * 1e-3)
        rec.stop()
        export_csv(run.files, tmp_path / f"{name}-csv")
        outputs.append(((tmp_path / f"{name}-csv" / "hbridge.csv").read_text(), len(run.files)))
    (single, n_single), (rotated, n_rotated) = outputs
    assert n_single == 1 and n_rotated > 2
    assert rotated == single and single.count("\n") == 401


def test_furuta_export_unwraps_the_pendulum_angle(tmp_path: Path) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    true_beta = [0.5 * k for k in range(20)]  # swings over the top twice and more
    for tick, beta in enumerate(true_beta):
        reading = math.remainder(beta, TWO_PI)  # the potentiometer's (-pi, pi]
        sensors = m.Sensors(
            rig="furuta", tick=tick, sample_t=(0.005 * tick,), counts=((26 * tick,),),
            analog=(reading,), applied=(100.0 * tick,), epoch=1,
        )  # fmt: skip
        rec.record(
            KEYS.sensors, m.encode(sensors, seq=tick, src="acquisition", sim_t=0.005 * tick), 1.0
        )
        state = m.State(rig="furuta", tick=tick, x=(0.1, beta, 0.0, 0.0))
        rec.record(KEYS.state, m.encode(state, seq=tick, src="estimator", sim_t=0.005 * tick), 1.0)
    path = run.path
    rec.stop()
    result = export_csv([path], tmp_path / "csv")
    assert set(result.written) == {"furuta.csv", "state.csv"}
    columns, rows = read_csv(tmp_path / "csv" / "furuta.csv")
    assert columns == ["t", "u", "alpha", "beta"]
    assert [r[0] for r in rows] == pytest.approx([0.005 * k for k in range(20)])
    assert [r[1] for r in rows] == [100.0 * k for k in range(20)]
    assert [r[2] for r in rows] == pytest.approx([26 * k * TWO_PI / 5200 for k in range(20)])
    assert [r[3] for r in rows] == pytest.approx(true_beta, abs=1e-12)
    columns, _ = read_csv(tmp_path / "csv" / "state.csv")
    assert columns == ["t", "alpha", "beta", "alpha_dot", "beta_dot"]


def test_counts_per_revolution_match_the_estimators() -> None:
    from pendulab.sensing.estimation import FurutaStateEstimator, HBridgeStateEstimator

    assert HBridgeStateEstimator(r_w1=0.01).counts_per_rev == (HBRIDGE_COUNTS_PER_REV,) * 3
    assert FurutaStateEstimator(dt=0.005).arm_counts_per_rev == FURUTA_ARM_COUNTS_PER_REV


def test_export_command_writes_the_csvs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, expected = write_hbridge_run(tmp_path / "runs")
    code = cli_main(["export", str(path), "--csv", str(tmp_path / "csv")])
    out, _ = capsys.readouterr()
    assert code == 0
    assert "hbridge.csv: 10 rows" in out and "state.csv: 10 rows" in out
    np.testing.assert_allclose(read_csv(tmp_path / "csv" / "hbridge.csv")[1], expected["ticks"])


def test_export_refuses_bad_input_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello\n")
    rec = recorder(tmp_path / "runs")
    run = rec.start(STARTED)
    rec.record(KEYS.state, m.encode(hbridge_state(0), seq=0, src="estimator"), 1.0)
    rec.stop()
    out = tmp_path / "csv"
    cases = [
        ([str(not_mcap)], "not an MCAP file"),
        ([str(run.files[0])], "no sensors channel"),
        ([str(tmp_path / "missing.mcap")], "no such file"),
    ]
    for files, message in cases:
        code = cli_main(["export", *files, "--csv", str(out)])
        stdout, stderr = capsys.readouterr()
        assert code == 2 and stdout == ""
        assert (
            message in stderr
            and stderr.count("\n") == 1
            and stderr.startswith("pendulab export: error:")
        )
    assert not out.exists()  # nothing written
    with pytest.raises(RunLogError, match="no run files"):
        export_csv([], out)


def test_export_reads_what_an_unfinished_file_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    for tick in range(30):
        payload = m.encode(
            hbridge_sensors(tick, (tick, 0, 0)), seq=tick, src="acquisition", sim_t=tick * 1e-3
        )
        rec.record(KEYS.sensors, payload, 1.0)
        if tick == 19:
            rec.flush()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(run.path.read_bytes())  # as a kill -9 would leave it
    rec.stop()
    code = cli_main(["export", str(cut), "--csv", str(tmp_path / "csv")])
    out, err = capsys.readouterr()
    assert code == 0 and "hbridge.csv: 20 rows" in out
    assert "unfinished" in err
    _, rows = read_csv(tmp_path / "csv" / "hbridge.csv")
    assert [r[0] for r in rows] == pytest.approx([k * 1e-3 for k in range(20)])


def test_the_header_is_read_even_when_the_body_is_not_a_known_message() -> None:
    doc = {"v": 1, "type": "future.thing", "seq": 3, "t": 2.0, "sim_t": None, "src": "x"}
    payload = m.msgpack.packb({**doc, "whatever": [1, {"nested": b"\x00"}]})
    with pytest.raises(m.MessageError):
        m.decode_any(payload)
    assert peek_header(payload) == m.Header(seq=3, t=2.0, sim_t=None, src="x", type="future.thing")


def test_a_flood_of_distinct_keys_moves_on_to_a_new_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pendulab.logs import runlog

    monkeypatch.setattr(runlog, "_MAX_CHANNELS", 3)  # MCAP's limit is 65535
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    keys = [f"{KEYS.prefix}/flood/{k}" for k in range(7)]
    for key in keys:
        rec.record(key, b"\x01", 1.0)
    rec.stop()
    assert len(run.files) == 3
    logged, reports = read_logged(run.files)
    assert [x.key for x in logged] == keys and all(r.finished for r in reports)


def test_several_rigs_in_one_log_get_one_file_each(tmp_path: Path) -> None:
    rec = recorder(tmp_path)
    run = rec.start(STARTED)
    for rig_id in ("rigA", "rigB"):
        keys = RigKeys(rig_id)
        for tick in range(3):
            sensors = m.encode(hbridge_sensors(tick, (1, 2, 3)), seq=tick, src="acquisition")
            rec.record(keys.sensors, sensors, 1.0 + tick)
            state = m.encode(hbridge_state(tick), seq=tick, src="estimator")
            rec.record(keys.state, state, 1.0 + tick)
    rec.stop()
    out = tmp_path / "csv"
    out.mkdir()
    result = export_csv(run.files, out)
    expected = {f"{r}-hbridge{s}.csv" for r in ("rigA", "rigB") for s in ("", "-state")}
    assert set(result.written) == expected == {p.name for p in out.iterdir()}
    assert set(result.rows.values()) == {3}
