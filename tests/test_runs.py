"""Run files: the run CSVs and logger MCAP files, with one clear error per bad file."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from pendulab.logs.csv_export import FURUTA_ARM_COUNTS_PER_REV, HBRIDGE_COUNTS_PER_REV
from pendulab.logs.runlog import RunRecorder
from pendulab.logs.runs import (
    INPUT_CHANNELS,
    MEASURED_CHANNELS,
    RUN_COLUMNS,
    RunFileError,
    from_arrays,
    load_run,
    parse_csv,
    write_csv,
)
from pendulab.plant.params import ParameterError
from pendulab.wire import messages as m
from pendulab.wire.keys import RigKeys

KEYS = RigKeys("rig1")
STARTED = datetime(2026, 12, 13, 8, 30, 0, tzinfo=UTC)


def random_run(rig: str, n: int = 50, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.006, n))
    channels = {c: rng.normal(size=n) for c in RUN_COLUMNS[rig][1:]}
    return from_arrays(rig, t, **channels)


@pytest.mark.parametrize("rig", sorted(RUN_COLUMNS))
def test_csv_round_trips_every_rig(rig: str, tmp_path: Path) -> None:
    run = random_run(rig)
    back = load_run(write_csv(run, tmp_path / "run.csv"), rig)
    assert back.rig == rig and back.source.endswith("run.csv")
    np.testing.assert_array_equal(back.t, run.t)
    for name in RUN_COLUMNS[rig][1:]:
        np.testing.assert_array_equal(back[name], run[name])
    assert back.inputs.shape == (len(run), len(INPUT_CHANNELS[rig]))
    assert back.measured.shape == (len(run), len(MEASURED_CHANNELS[rig]))
    assert back.duration == pytest.approx(run.t[-1] - run.t[0])


def test_columns_may_come_in_any_order_with_extras_and_comments() -> None:
    text = (
        "# exported by hand\nbeta, t ,note,alpha,u\n0.1,0.0,7,1.0,5\n\n"
        "0.2,0.005,8,2.0,6\n0.3,0.01,9,3,7\n"
    )
    run = parse_csv(text, "furuta")
    np.testing.assert_array_equal(run.t, [0.0, 0.005, 0.01])
    np.testing.assert_array_equal(run["alpha"], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(run["u"], [5.0, 6.0, 7.0])
    assert set(run.channels) == {"u", "alpha", "beta"}


def test_run_arrays_are_read_only() -> None:
    run = random_run("pendulum")
    with pytest.raises(ValueError):
        run.t[0] = 1.0
    with pytest.raises(ValueError):
        run["theta"][0] = 1.0


GOOD = "t,u,alpha,beta\n0.0,1,0.1,0.2\n0.005,1,0.1,0.2\n0.010,1,0.1,0.2\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,u,alpha\n0,1,2\n0.1,1,2\n0.2,1,2\n", "missing column(s) 'beta'"),
        ("0,1,2,3\n0.1,1,2,3\n", "is there a header row?"),
        ("t,u,alpha,beta,u\n0,1,2,3,4\n", "column(s) 'u' appear more than once"),
        (GOOD + "0.015,1,x,0.2\n", "line 5, column 'alpha': not a number: 'x'"),
        (GOOD + "0.015,1,nan,0.2\n", "line 5, column 'alpha': nan is not a finite number"),
        (GOOD + "0.015,inf,0.1,0.2\n", "line 5, column 'u': inf is not a finite number"),
        (GOOD + "0.010,1,0.1,0.2\n", "line 5: time t = 0.01 repeated after t = 0.01 on line 4"),
        (GOOD + "0.001,1,0.1,0.2\n", "line 5: time t = 0.001 goes back (unsorted)"),
        (GOOD + "0.015,1,0.1\n", "line 5: 3 fields, the header has 4"),
        ("t,u,alpha,beta\n0,1,2,3\n", "1 data rows; a run needs at least 3"),
        ("", "empty file"),
    ],
)
def test_bad_csv_names_the_line_and_column(text: str, message: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RunFileError) as err:
        load_run(path, "furuta")
    assert message in str(err.value)
    assert str(path) in str(err.value)
    assert isinstance(err.value, ParameterError)  # the command line exits 2 on it


def test_missing_file_unknown_rig_and_fake_mcap(tmp_path: Path) -> None:
    with pytest.raises(RunFileError, match="no such run file"):
        load_run(tmp_path / "nope.csv", "furuta")
    path = tmp_path / "x.csv"
    path.write_text(GOOD)
    with pytest.raises(RunFileError, match="unknown rig 'cartpole'"):
        load_run(path, "cartpole")
    fake = tmp_path / "fake.mcap"
    fake.write_text(GOOD)
    with pytest.raises(RunFileError, match="not an MCAP file"):
        load_run(fake, "furuta")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(RunFileError, match="not a text CSV"):
        load_run(binary, "furuta")


def test_from_arrays_checks_like_the_csv_reader() -> None:
    t = np.arange(5) * 0.01
    with pytest.raises(RunFileError, match="missing column"):
        from_arrays("pendulum", t)
    with pytest.raises(RunFileError, match="unknown column"):
        from_arrays("pendulum", t, theta=t, phi=t)
    with pytest.raises(RunFileError, match="row 2: column 'theta' is nan"):
        from_arrays("pendulum", t, theta=np.array([0, 1, np.nan, 3, 4]))
    with pytest.raises(RunFileError, match="repeated"):
        from_arrays("pendulum", np.array([0, 1, 1, 2, 3.0]), theta=t)
    with pytest.raises(RunFileError, match="shape"):
        from_arrays("pendulum", t, theta=t[:3])


# ---------------------------------------------------------------------------- MCAP


def record(directory: Path, messages: list[tuple[str, bytes]]) -> list[Path]:
    rec = RunRecorder(directory, "rig1", rotate_bytes=10**9, monotonic_to_unix_ns=0)
    run = rec.start(STARTED)
    for key, payload in messages:
        rec.record(key, payload, 1.0)
    rec.stop()
    return run.files


def furuta_messages(n: int) -> tuple[list[tuple[str, bytes]], dict[str, np.ndarray]]:
    rng = np.random.default_rng(4)
    counts = np.cumsum(rng.integers(-3, 4, n))
    beta = np.cumsum(rng.normal(0.0, 0.3, n))  # swings over the top: unwrapped on export
    u = rng.uniform(-2000, 2000, n).round()
    out = []
    for k in range(n):
        body = m.Sensors(
            rig="furuta", tick=k, sample_t=(0.005 * k,), counts=((int(counts[k]),),),
            analog=(math.remainder(beta[k], 2 * math.pi),), applied=(float(u[k]),), epoch=1,
        )  # fmt: skip
        out.append((KEYS.sensors, m.encode(body, seq=k, src="acquisition", sim_t=0.005 * k)))
    alpha = counts * 2 * math.pi / FURUTA_ARM_COUNTS_PER_REV
    return out, {"t": 0.005 * np.arange(n), "u": u, "alpha": alpha, "beta": beta}


def hbridge_messages(n: int, motor_counts: int) -> list[tuple[str, bytes]]:
    out = []
    for k in range(n):
        body = m.Sensors(
            rig="hbridge", tick=k, sample_t=(0.001 * k,),
            counts=((motor_counts * k,), (-motor_counts * k,), (5 * k,)),
            switches=(0.0, 0.0, 0.0, 0.0), applied=(0.0, 0.0), epoch=1,
        )  # fmt: skip
        out.append((KEYS.sensors, m.encode(body, seq=k, src="acquisition", sim_t=0.001 * k)))
    return out


def test_furuta_mcap_reads_as_its_export(tmp_path: Path) -> None:
    messages, expected = furuta_messages(40)
    files = record(tmp_path / "runs", messages)
    run = load_run(files[0], "furuta")
    assert run.rig == "furuta" and len(run) == 40
    for name, values in expected.items():
        np.testing.assert_allclose(run[name], values, atol=1e-12)


def test_rotated_mcap_run_is_read_whole_from_any_part(tmp_path: Path) -> None:
    messages, expected = furuta_messages(400)
    rec = RunRecorder(tmp_path, "rig1", rotate_bytes=6_000, monotonic_to_unix_ns=0)
    parts = rec.start(STARTED)
    for key, payload in messages:
        rec.record(key, payload, 1.0)
    rec.stop()
    assert len(parts.files) > 2
    run = load_run(parts.files[1], "furuta")
    np.testing.assert_allclose(run["beta"], expected["beta"], atol=1e-12)


def test_pendulum_run_from_an_hbridge_log_needs_a_fixed_carriage(tmp_path: Path) -> None:
    still = record(tmp_path / "still", hbridge_messages(30, 0))
    run = load_run(still[0], "pendulum")
    assert run.rig == "pendulum"
    np.testing.assert_allclose(
        run["theta"], 5 * np.arange(30) * 2 * math.pi / HBRIDGE_COUNTS_PER_REV
    )
    moving = record(tmp_path / "moving", hbridge_messages(30, 10))
    with pytest.raises(RunFileError, match="the carriage moved"):
        load_run(moving[0], "pendulum")
    with pytest.raises(RunFileError, match="no furuta sensors in the run"):
        load_run(still[0], "furuta")
