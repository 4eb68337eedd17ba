"""``pendulab get`` and ``pendulab sub`` against a live rig run by ``pendulab up``.

One launcher serves the whole module; the commands run as a user runs them, as
processes connecting to the launcher's hub. A plain zenoh-python client, written the
way a user writes one (``zenoh.open``, ``session.get``, ``msgpack.unpackb``), must see
what ``pendulab get`` prints.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Iterator

import msgpack
import pytest
import zenoh
from harness import SHIPPED, WALL_CLOCK_PACE, free_port
from pendulab.app.cli import main
from pendulab.wire import messages
from pendulab.wire.bus import query_latest
from pendulab.wire.keys import RigKeys
from test_launcher import LauncherRun, pendulab_command

KEYS = RigKeys("test")
HEADER_FIELDS = set(messages.Header._fields)
STATE_FIELDS = {f.name for f in dataclasses.fields(messages.State)}


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LauncherRun]:
    """A rig under ``pendulab up`` in the shipped single-machine layout, running and
    publishing state."""
    run = LauncherRun(
        tmp_path_factory.mktemp("live"), processes=SHIPPED, timing_extra=WALL_CLOCK_PACE
    )
    try:
        run.wait_alive()
        run.wait_until(
            lambda: bool(query_latest(run.session(), KEYS.state, timeout=1.0)),
            60.0,
            "a first state",
        )
        yield run
    finally:
        run.close()


def pendulab(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run the ``pendulab`` command and capture its output."""
    return subprocess.run(
        [*pendulab_command(), *args], capture_output=True, text=True, timeout=timeout
    )


def json_lines(text: str) -> list[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines()]


def test_get_state_prints_the_state_message_as_one_json_line(rig: LauncherRun) -> None:
    result = pendulab("get", KEYS.state, "--config", str(rig.config))
    assert result.returncode == 0, result.stderr
    (doc,) = json_lines(result.stdout)
    assert set(doc) == {"key"} | HEADER_FIELDS | STATE_FIELDS
    assert doc["key"] == KEYS.state
    assert doc["type"] == "state" and doc["src"] == "estimator" and doc["rig"] == "hbridge"
    body = {k: v for k, v in doc.items() if k in STATE_FIELDS}
    state = messages.State.from_fields(body)  # the printed fields are a valid State
    assert len(state.x) == 6 and state.tick >= 0


def test_get_through_connect_gives_health_of_every_service(rig: LauncherRun) -> None:
    result = pendulab("get", KEYS.health_all, "--connect", rig.hub)
    assert result.returncode == 0, result.stderr
    docs = json_lines(result.stdout)
    assert {d["key"] for d in docs} == {KEYS.health(name) for name in rig.services}
    assert all(d["type"] == "health" and d["service"] == d["src"] for d in docs)


def test_sub_prints_the_requested_number_of_json_lines(rig: LauncherRun) -> None:
    result = pendulab("sub", KEYS.all, "--count", "20", "--config", str(rig.config))
    assert result.returncode == 0, result.stderr
    docs = json_lines(result.stdout)
    assert len(docs) == 20
    for doc in docs:
        assert str(doc["key"]).startswith(KEYS.prefix + "/")
        assert "error" not in doc and doc["type"] in messages.MESSAGE_TYPES


def test_sub_for_a_duration_streams_health(rig: LauncherRun) -> None:
    key = KEYS.health("acquisition")
    result = pendulab("sub", key, "--duration", "2", "--connect", rig.hub)
    assert result.returncode == 0, result.stderr
    docs = json_lines(result.stdout)
    assert len(docs) >= 1  # published twice a second
    assert all(d["key"] == key and d["service"] == "acquisition" for d in docs)


def test_a_plain_zenoh_client_gets_the_same_fields(rig: LauncherRun) -> None:
    conf = zenoh.Config.from_json5(
        json.dumps({"mode": "client", "connect": {"endpoints": [rig.hub]}})
    )
    with zenoh.open(conf) as session:
        replies = [reply.ok for reply in session.get(KEYS.state) if reply.ok is not None]
    assert replies
    state = msgpack.unpackb(replies[0].payload.to_bytes())
    result = pendulab("get", KEYS.state, "--config", str(rig.config))
    assert result.returncode == 0, result.stderr
    (printed,) = json_lines(result.stdout)
    assert set(state) == set(printed) - {"key"}
    assert state["type"] == "state" and state["rig"] == printed["rig"]
    assert len(state["x"]) == len(printed["x"])  # type: ignore[arg-type]


def test_get_without_a_reply_exits_1(rig: LauncherRun) -> None:
    result = pendulab("get", f"{KEYS.prefix}/no-such-key", "--config", str(rig.config))
    assert result.returncode == 1
    assert result.stdout == "" and "no reply" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_payload_that_is_not_a_message_is_reported_not_fatal() -> None:
    from pendulab.app.cli import sample_json

    payload = b"\xc1 not msgpack"
    doc = json.loads(sample_json(KEYS.state, payload))
    assert set(doc) == {"key", "error", "bytes"}
    assert doc["key"] == KEYS.state and doc["bytes"] == len(payload)
    assert str(doc["error"]).startswith("decode: ")


def test_get_with_nothing_listening_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["get", KEYS.state, "--connect", f"tcp/127.0.0.1:{free_port()}"])
    _, err = capsys.readouterr()
    assert code == 1 and "cannot reach the rig" in err


@pytest.mark.parametrize(
    "args",
    [
        ["get", "a//b", "--connect", "tcp/127.0.0.1:7447"],
        ["get", KEYS.state, "--config", "/nonexistent/rig.toml"],
        ["get", KEYS.state, "--connect", "bogus"],
        ["get", KEYS.state, "--connect", "tcp/127.0.0.1:7447", "--timeout", "0"],
        ["sub", KEYS.state, "--connect", "tcp/127.0.0.1:7447", "--count", "0"],
        ["sub", KEYS.state, "--connect", "tcp/127.0.0.1:7447", "--rig", "furuta"],
    ],
)
def test_bad_arguments_are_one_line_and_status_2(
    capsys: pytest.CaptureFixture[str], args: list[str]
) -> None:
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "error" in err


def latest_status(rig: LauncherRun) -> messages.Status | None:
    for _, payload in query_latest(rig.session(), KEYS.status, timeout=2.0):
        return messages.decode(payload, messages.Status)[1]
    return None


def test_op_mode_at_a_tick_waits_for_it_and_a_later_mode_cancels_it(rig: LauncherRun) -> None:
    hub = ["--config", str(rig.config)]
    assert pendulab("op", *hub, "rearm").returncode == 0
    rig.wait_until(lambda: (st := latest_status(rig)) is not None and st.armed, 30, "armed")
    at = latest_status(rig).tick + 10**7  # far beyond this module's run
    result = pendulab("op", *hub, "mode", "zeroing", "--at-tick", str(at))
    assert result.returncode == 0, result.stderr

    def waiting() -> bool:
        st = latest_status(rig)
        return st is not None and (st.pending_mode, st.pending_tick) == ("zeroing", at)

    rig.wait_until(waiting, 30, "the entry waiting")
    assert latest_status(rig).mode == "idle"
    assert pendulab("op", *hub, "mode", "idle").returncode == 0
    rig.wait_until(lambda: latest_status(rig).pending_mode == "", 30, "the entry cancelled")
    assert latest_status(rig).pending_tick == -1 and latest_status(rig).mode == "idle"


def test_op_at_tick_is_for_mode_only_and_checked_before_sending(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from pendulab.app.cli import operator_message
    from pendulab.plant.params import ParameterError

    assert operator_message(["mode", "swingup"], 1500) == (
        "mode",
        messages.OperatorMode(mode="swingup", at_tick=1500),
    )
    assert operator_message(["mode", "swingup"])[1].at_tick == -1
    with pytest.raises(ParameterError, match="--at-tick applies to mode only"):
        operator_message(["rearm"], 5)
    nobody = ["--connect", f"tcp/127.0.0.1:{free_port()}", "--rig-id", "test"]
    for args, needle in (
        (["rearm", "--at-tick", "5"], "--at-tick applies to mode only"),
        (["mode", "idle", "--at-tick", "-5"], "at_tick=-5"),
    ):
        assert main(["op", *nobody, *args]) == 2  # refused before reaching for the rig
        _, err = capsys.readouterr()
        assert needle in err and len(err.strip().splitlines()) == 1, (args, err)


def test_the_live_commands_start_without_numpy() -> None:
    # `pendulab get` beside a running rig must answer within a second on two cores:
    # importing NumPy was a third of its start-up; the launcher (its process management),
    # asyncio and importlib.abc were a half of what was left.
    code = (
        "import sys; from pendulab.app import cli, launcher; import pendulab.wire.bus, "
        "pendulab.wire.config; cli.build_parser(); print('numpy' in sys.modules)"
    )
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert got.stdout.strip() == "False", got
    # A whole `pendulab get` with the default configuration (its hub may be up or not:
    # either way the command has been through every import it makes).
    heavy = ("numpy", "asyncio", "pendulab.app.launcher", "importlib.abc", "statistics")
    code = (
        "import sys; from pendulab.app import cli; "
        "rc = cli.main(['get', 'pendulab/nothing/**', '--timeout', '0.2']); "
        f"print(rc, [m for m in {heavy!r} if m in sys.modules])"
    )
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert got.stdout.split(maxsplit=1)[1].strip() == "[]", got
