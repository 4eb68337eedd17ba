"""Files with every kind of error: one clear line naming the file and the field, and a
non-zero exit through the command line; nothing half-written left behind.

Covered: deployment configurations (``pendulab up``, the services), parameter files
(``pendulab params``, ``linearize``), run files (``pendulab export``) and the
supervisor's state file.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import types
from pathlib import Path

import pytest
import reliability
from pendulab.app.cli import main as cli_main
from pendulab.logs.runlog import RunRecorder
from pendulab.safety.supervisor import StateFileError, load_state_file, parse_persistent
from pendulab.wire import config
from pendulab.wire import messages as m
from pendulab.wire.config import ConfigError
from pendulab.wire.keys import RigKeys

GOOD = 'rig = "hbridge"\n'
#: Cases run per kind of file, for the reliability table.
RAN: dict[str, list[str]] = {"config": [], "params": [], "runs": [], "state": []}


def write(path: Path, content: str | bytes | None) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "<directory>":
        path.mkdir()
    elif content is not None:
        path.write_text(content)
    return path


def one_line(text: str) -> bool:
    return text.count("\n") == 1 and text.endswith("\n")


# ---------------------------------------------------------------------------- configurations


CONFIG_ERRORS = [
    ("missing", None, "no such configuration file"),
    ("directory", "<directory>", "is a directory"),
    ("binary", b"\xff\xfe\x00rig", "not a text file"),
    ("syntax", GOOD + "[timing\nrate_hz = 5\n", "not valid TOML"),
    ("unknown key", GOOD + "warp = 1\n", "unknown key(s) 'warp'"),
    ("unknown section key", GOOD + "[timing]\nwarp = 1\n", "timing: unknown key(s) 'warp'"),
    ("section not a table", GOOD + "timing = 5\n", "must be a table"),
    ("wrong type", GOOD + '[timing]\nrate_hz = "fast"\n', "timing.rate_hz must be a number"),
    ("wrong type int", GOOD + "[dashboard]\nport = 80.5\n", "dashboard.port must be an integer"),
    ("wrong type list", GOOD + '[zenoh]\nconnect = "tcp/127.0.0.1:7447"\n', "list of strings"),
    ("out of range", GOOD + "[supervisor]\nsoft_margin = 0.7\n", "supervisor.soft_margin = 0.7"),
    ("negative", GOOD + "[acquisition]\nwatchdog_ms = -1.0\n", "acquisition.watchdog_ms = -1.0"),
    ("nan", GOOD + "[timing]\nrate_hz = nan\n", "timing.rate_hz must be a finite number"),
    (
        "negative target rate",
        GOOD + "[timing]\ntarget_realtime_rate = -1.0\n",
        "timing.target_realtime_rate = -1.0 is out of range: must be in [0, 1000]",
    ),
    ("inf timeout", GOOD + "[supervisor]\nstate_timeout_ms = inf\n", "state_timeout_ms must be"),
    ("start outside", GOOD + "[acquisition]\nstart_x = 0.3\n", "acquisition.start_x = 0.3"),
    (
        "kernel workers above the rig",
        GOOD + "[acquisition]\nkernel_workers_priority = 10\n",
        "acquisition.kernel_workers_priority = 10 is out of range",
    ),
    ("no rig", 'rig_id = "r"\n', "'rig' is required"),
    ("bad rig", 'rig = "toaster"\n', "rig must be 'hbridge' or 'furuta'"),
    ("bad rig id", GOOD + 'rig_id = "a/b"\n', "rig_id"),
    ("twice", GOOD + 'services = ["logger", "logger"]\n', "logger listed more than once"),
    ("bad endpoint", GOOD + '[zenoh]\nconnect = ["tcp/127.0.0.1"]\n', "zenoh.connect"),
    ("bad protocol", GOOD + '[zenoh]\nlisten = ["http/a:1"]\n', "unknown protocol 'http'"),
]


@pytest.mark.parametrize(("content", "expected"), [c[1:] for c in CONFIG_ERRORS],
                         ids=[c[0] for c in CONFIG_ERRORS])  # fmt: skip
def test_a_bad_configuration_names_the_file_and_key(
    tmp_path: Path, content: str | bytes | None, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path / "rig.toml", content)
    with pytest.raises(ConfigError) as err:
        config.load(path)
    assert str(path) in str(err.value) and expected in str(err.value)
    assert "\n" not in str(err.value)
    code = cli_main(["up", "--config", str(path)])
    stdout, stderr = capsys.readouterr()
    assert stdout == ""
    assert code == 2
    assert one_line(stderr) and stderr.startswith("pendulab up: error: "), stderr
    assert expected in stderr or "no such configuration file" in stderr
    RAN["config"].append(expected)


def test_the_shipped_configurations_load() -> None:
    root = Path(__file__).resolve().parents[1] / "deploy"
    names = sorted(p.name for p in root.glob("*.toml"))
    assert names
    for name in names:
        assert config.load(root / name).rig in ("hbridge", "furuta"), name


def test_a_service_refuses_a_bad_configuration_with_exit_2(tmp_path: Path) -> None:
    path = write(tmp_path / "rig.toml", GOOD + "[supervisor]\nstate_timeout_ms = nan\n")
    done = subprocess.run(
        [sys.executable, "-m", "pendulab.services.supervisor", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert one_line(done.stderr), done.stderr
    assert "supervisor.state_timeout_ms must be a finite number" in done.stderr
    assert str(path) in done.stderr


# ---------------------------------------------------------------------------- parameter files


BASE = 'rig = "hbridge"\nbase = "hbridge-thesis"\n[parameters]\n'
PARAMETER_ERRORS = [
    ("missing", None, "no parameter set"),
    ("directory", "<directory>", "cannot read"),
    ("syntax", 'rig = "hbridge"\n[parameters\nm_p = 1\n', "not valid TOML"),
    ("unknown parameter", BASE + "warp = 1.0\n", "unknown parameter(s) 'warp'"),
    ("unknown key", 'rig = "hbridge"\nbase = "hbridge-thesis"\nextra = 1\n', "'extra'"),
    ("wrong type", BASE + 'm_p = "heavy"\n', "parameter 'm_p' must be a number"),
    ("bool", BASE + "m_p = true\n", "parameter 'm_p' must be a number"),
    ("nan", BASE + "m_p = nan\n", "parameter 'm_p' must be finite"),
    ("inf", BASE + "m_p = inf\n", "parameter 'm_p' must be finite"),
    ("out of range", BASE + "m_p = -1.0\n", "parameter 'm_p' must be > 0"),
    ("incomplete", 'rig = "hbridge"\n[parameters]\nm_p = 1.0\n', "missing parameter(s)"),
    ("wrong rig", 'rig = "furuta"\nbase = "hbridge-thesis"\n', "not 'furuta'"),
    ("binary", b"\xff\xfe rig", "not a text file"),
]


@pytest.mark.parametrize(("content", "expected"), [c[1:] for c in PARAMETER_ERRORS],
                         ids=[c[0] for c in PARAMETER_ERRORS])  # fmt: skip
@pytest.mark.parametrize("command", ["params", "linearize"])
def test_a_bad_parameter_file_names_the_file_and_parameter(
    tmp_path: Path,
    content: str | None,
    expected: str,
    command: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = write(tmp_path / "set.toml", content)
    argv = ["params", str(path)]
    if command == "linearize":
        argv = ["linearize", "--rig", "hbridge", "--at", "down", "--params", str(path)]
    code = cli_main(argv)
    stdout, stderr = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert one_line(stderr) and stderr.startswith("pendulab: error: "), stderr
    assert expected in stderr and str(path) in stderr
    RAN["params"].append(f"{command}: {expected}")


# ---------------------------------------------------------------------------- run files


KEYS = RigKeys("rig1")


def a_run(directory: Path, ticks: int = 20) -> Path:
    rec = RunRecorder(directory, "rig1", rotate_bytes=10**9, monotonic_to_unix_ns=0)
    run = rec.start()
    for tick in range(ticks):
        sensors = m.Sensors(rig="hbridge", tick=tick, sample_t=(0.001 * tick,),
                            counts=((tick,), (0,), (0,)), applied=(0.0, 0.0))  # fmt: skip
        payload = m.encode(sensors, seq=tick, src="acquisition", sim_t=0.001 * tick)
        rec.record(KEYS.sensors, payload, 1.0 + 0.001 * tick)
    path = run.path
    rec.stop()
    assert path is not None
    return path


def test_bad_run_files_give_one_line_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = a_run(tmp_path / "runs")
    data = good.read_bytes()
    cases = {
        "missing": (tmp_path / "nope.mcap", "no such file"),
        "directory": (write(tmp_path / "dir.mcap", "<directory>"), "cannot read"),
        "not mcap": (write(tmp_path / "text.mcap", "hello\n"), "not an MCAP file"),
        "magic only": (write(tmp_path / "magic.mcap", data[:8]), "no sensors channel"),
        "cut in the header": (write(tmp_path / "cut.mcap", data[:40]), "no sensors channel"),
    }
    out = tmp_path / "csv"
    for name, (path, expected) in cases.items():
        code = cli_main(["export", str(path), "--csv", str(out)])
        stdout, stderr = capsys.readouterr()
        assert code == 2 and stdout == "", name
        assert one_line(stderr) and stderr.startswith("pendulab export: error: "), name
        assert expected in stderr and str(path) in stderr, (name, stderr)
        assert not out.exists(), name
        RAN["runs"].append(name)
    # A good file followed by a missing one: nothing written, not half the run.
    code = cli_main(["export", str(good), str(tmp_path / "nope.mcap"), "--csv", str(out)])
    _, stderr = capsys.readouterr()
    assert code == 2 and "nope.mcap: no such file" in stderr
    assert not out.exists()


def test_a_failed_export_keeps_the_previous_csvs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = a_run(tmp_path / "runs")
    out = tmp_path / "csv"
    assert cli_main(["export", str(good), "--csv", str(out)]) == 0
    before = (out / "hbridge.csv").read_text()
    assert cli_main(["export", str(good), str(tmp_path / "gone.mcap"), "--csv", str(out)]) == 2
    capsys.readouterr()
    assert (out / "hbridge.csv").read_text() == before
    assert sorted(p.name for p in out.iterdir()) == ["hbridge.csv"]  # no temporaries


def test_export_into_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = a_run(tmp_path / "runs")
    blocker = write(tmp_path / "out", "a file\n")
    assert cli_main(["export", str(good), "--csv", str(blocker)]) == 2
    _, stderr = capsys.readouterr()
    assert one_line(stderr) and "cannot write to" in stderr and str(blocker) in stderr


# ---------------------------------------------------------------------------- state file


ZEROED = {
    "mode": "simple",
    "zeroing_speed_rpm": 100.0,
    "setpoint": [0.0, 0.0],
    "epoch": 5,
    "zeroing": {"origin": [0.1, -0.2], "axis_lengths": [0.5, 0.4], "pendulum_zero": 0.0},
}


def changed(path: str, value: object) -> str:
    doc = json.loads(json.dumps(ZEROED))
    keys = path.split(".")
    target = doc
    for key in keys[:-1]:
        target = target[key]
    if value is KeyError:
        del target[keys[-1]]
    else:
        target[keys[-1]] = value
    return json.dumps(doc)


STATE_ERRORS = [
    ("directory", "<directory>", "cannot read"),
    ("binary", b"\xff\xfe{", "not a text file"),
    ("truncated", json.dumps(ZEROED)[:40], "not JSON"),
    ("not an object", "[1, 2]", "must be a JSON object"),
    ("unknown field", changed("armed", True), "unknown field(s) ['armed']"),
    ("bad mode", changed("mode", "warp"), "mode must be one of"),
    ("nan speed", changed("zeroing_speed_rpm", float("nan")), "zeroing_speed_rpm must be"),
    ("string speed", changed("zeroing_speed_rpm", "fast"), "zeroing_speed_rpm must be a number"),
    ("short setpoint", changed("setpoint", [0.0]), "setpoint must be a list of 2 numbers"),
    ("huge setpoint", changed("setpoint", [0.0, 1e9]), "setpoint[1] must be a finite number"),
    ("bool epoch", changed("epoch", True), "epoch must be null or an integer"),
    ("no lengths", changed("zeroing.axis_lengths", KeyError), "zeroing must be null or"),
    ("one length", changed("zeroing.axis_lengths", [0.5]), "zeroing.axis_lengths must be a list"),
    ("nan length", changed("zeroing.axis_lengths", [float("nan"), 0.4]), "axis_lengths[0]"),
    ("negative length", changed("zeroing.axis_lengths", [0.5, -0.4]), "axis_lengths[1]"),
    ("inf origin", changed("zeroing.origin", [float("inf"), 0.0]), "zeroing.origin[0]"),
    ("text zero", changed("zeroing.pendulum_zero", "0"), "zeroing.pendulum_zero must be"),
]


@pytest.mark.parametrize(("content", "expected"), [c[1:] for c in STATE_ERRORS],
                         ids=[c[0] for c in STATE_ERRORS])  # fmt: skip
def test_a_bad_state_file_names_the_file_and_field(
    tmp_path: Path, content: str | bytes, expected: str
) -> None:
    path = write(tmp_path / "rig1-supervisor.json", content)
    with pytest.raises(StateFileError) as err:
        load_state_file(path, "hbridge")
    assert str(err.value).startswith(f"{path}: ") and expected in str(err.value)
    assert "\n" not in str(err.value)
    RAN["state"].append(expected)


def test_a_missing_state_file_is_a_first_start() -> None:
    assert load_state_file("/nonexistent/state.json", "hbridge") is None
    assert parse_persistent(ZEROED, "hbridge")["zeroing"].axis_lengths == (0.5, 0.4)


def fake_runtime(tmp_path: Path) -> types.SimpleNamespace:
    cfg = config.from_mapping(
        {"rig": "hbridge", "supervisor": {"state_file": str(tmp_path / "state.json")}},
        source=str(tmp_path / "rig.toml"),
    )
    return types.SimpleNamespace(cfg=cfg, log=logging.getLogger("pendulab.test"))


def test_the_supervisor_starts_latched_and_unzeroed_on_a_bad_state_file(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from pendulab.services.supervisor import make_supervisor

    rt = fake_runtime(tmp_path)
    bad = changed("zeroing.axis_lengths", [float("nan"), 0.4])
    (tmp_path / "state.json").write_text(bad)
    with caplog.at_level(logging.ERROR, logger="pendulab.test"):
        sup = make_supervisor(rt)
    assert not sup.armed and not sup.zeroed and sup._limits is None
    assert "state file unusable" in sup.fault and "axis_lengths[0]" in sup.fault
    assert "state.json" in caplog.text and "axis_lengths[0]" in caplog.text
    # Kept for inspection; the next save starts a new file.
    assert (tmp_path / "state.json.unusable").read_text() == bad
    assert not (tmp_path / "state.json").exists()
    # A good file restores zeroing, latched, as before.
    (tmp_path / "state.json").write_text(json.dumps(ZEROED))
    sup = make_supervisor(rt)
    assert sup.zeroed and not sup.armed and "supervisor restarted (was simple)" in sup.fault
    assert sup._limits is not None


def test_restore_is_all_or_nothing(tmp_path: Path) -> None:
    from pendulab.services.supervisor import make_supervisor

    sup = make_supervisor(fake_runtime(tmp_path))
    before = (sup.setpoint, sup.epoch, sup.zeroing, sup.armed)
    doc = json.loads(changed("zeroing.origin", [0.0, "x"]))
    doc["setpoint"] = [1.0, 1.0]
    with pytest.raises(StateFileError, match=r"zeroing.origin\[1\]"):
        sup.restore(doc)
    assert (sup.setpoint, sup.epoch, sup.zeroing, sup.armed) == before


ROWS = {
    "config": (
        "deployment configurations with one error each: missing, a directory, not UTF-8, "
        "bad TOML, unknown key, not a table, wrong types, out of range, NaN, inf, bad "
        "endpoint, duplicate service, bad rig id",
        "one line naming the file and the key; pendulab up and a service exit 2",
        "not applicable: nothing starts",
    ),
    "params": (
        "parameter files with one error each (pendulab params and linearize): missing, a "
        "directory, bad TOML, unknown parameter or key, wrong type, NaN, inf, out of range, "
        "incomplete, wrong rig",
        "one line naming the file and the parameter; exit 2",
        "not applicable: nothing starts",
    ),
    "runs": (
        "run files for pendulab export: missing, a directory, not MCAP, cut after the magic "
        "or in the header",
        "one line naming the file; exit 2; no CSV written (a failed export keeps the old ones)",
        "not applicable",
    ),
    "state": (
        "supervisor state files: a directory, not UTF-8, cut short, not an object, unknown "
        "field, bad mode, NaN or text numbers, short or huge set-point, one, NaN or negative "
        "axis lengths, inf origin",
        "one line naming the file and the field; the supervisor starts latched and unzeroed "
        "and keeps the file as .unusable",
        "at once: it starts latched, 0 V",
    ),
}


@pytest.fixture(scope="module", autouse=True)
def reliability_record() -> object:
    """After the module: what ran, for docs/reliability.md."""
    yield
    rows = []
    for kind, cases in RAN.items():
        if not cases:
            continue
        what, outcome, safe = ROWS[kind]
        rows.append({
            "what": what,
            "how_often": f"{len(cases)} cases",
            "outcome": f"{len(cases)} of {len(cases)}: {outcome}",
            "safe_state": safe,
            "recovery": "re-arm and zero again" if kind == "state" else "fix the file",
            "source": "tests/test_file_errors.py",
        })  # fmt: skip
    if rows:
        reliability.record("file-errors", rows)
