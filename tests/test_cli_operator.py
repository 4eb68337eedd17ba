"""``pendulab op``: operator commands from the command line, against real services."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from harness import SHIPPED, RigProcesses
from pendulab.app.cli import operator_message
from pendulab.plant.params import ParameterError
from pendulab.wire import messages as m


def test_words_become_operator_messages() -> None:
    assert operator_message(["mode", "zeroing"]) == ("mode", m.OperatorMode(mode="zeroing"))
    assert operator_message(["setpoint", "0.1", "-0.05"])[1] == m.OperatorSetpoint(x=0.1, y=-0.05)
    assert operator_message(["estop", "cable", "loose"])[1].reason == "cable loose"
    assert operator_message(["push-low"])[1].kind == "push_low"
    for words, needle in (
        ([], "name an operator command"),
        (["launch"], "not an operator command"),
        (["setpoint", "0.1"], "not an operator command"),
        (["zeroing-speed", "fast"], "RPM must be a number"),
    ):
        with pytest.raises(ParameterError, match=needle):
            operator_message(words)


def pendulab(*args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("pendulab")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60)


def test_op_changes_the_mode_and_refuses_bad_values(tmp_path: Path) -> None:
    services = ("acquisition", "estimator", "supervisor")
    with RigProcesses(tmp_path, services=services, processes=SHIPPED) as rig:
        # Every sample on the rig's keys, the CLI's commands among them, with its encoding.
        seen: dict[str, set[str]] = {}
        qos: dict[str, set[tuple[str, str]]] = {}

        def record(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            seen.setdefault(key, set()).add(str(sample.encoding))
            qos.setdefault(key, set()).add((str(sample.priority), str(sample.congestion_control)))

        sub = rig.session.declare_subscriber(rig.keys.all, record)
        rig.start()
        hub = ["--connect", f"tcp/127.0.0.1:{rig.port}", "--rig-id", "test"]
        result = pendulab("op", *hub, "mode", "zeroing")
        assert result.returncode == 0, result.stderr
        status = json.loads(result.stdout.strip().splitlines()[-1])
        assert status["type"] == "status"
        rig.wait_for(lambda: rig.status().mode == "zeroing", 10, "zeroing")
        assert pendulab("op", *hub, "estop").returncode == 0
        rig.wait_for(lambda: not rig.status().armed, 10, "e-stop")
        assert "e-stop" in rig.status().fault
        bad = pendulab("op", *hub, "zeroing-speed", "99999")
        assert bad.returncode == 2 and "rpm" in bad.stderr
        assert pendulab("op", *hub, "rearm").returncode == 0
        rig.wait_for(lambda: rig.status().armed, 10, "re-arm")
        # What the bytes are: application/msgpack on every put (services and CLI alike)
        # and on every queryable reply.
        sub.undeclare()
        for key in (rig.keys.sensors, rig.keys.state, rig.keys.status, rig.keys.actuator):
            assert key in seen, sorted(seen)
        assert rig.keys.operator("mode") in seen and rig.keys.operator("rearm") in seen
        assert {e for encodings in seen.values() for e in encodings} == {m.MEDIA_TYPE}, seen
        # An operator's press blocks rather than drops on a congested link, ahead of data.
        pressed = {q for key, got in qos.items() if "/operator/" in key for q in got}
        wanted = (str(zenoh.Priority.INTERACTIVE_HIGH), str(zenoh.CongestionControl.BLOCK))
        assert pressed == {wanted}, pressed
        for key in (rig.keys.state, rig.keys.status, rig.keys.params):
            replies = [r.ok for r in rig.session.get(key, timeout=5.0) if r.ok is not None]
            assert replies, key
            assert {str(r.encoding) for r in replies} == {m.MEDIA_TYPE}, key


def test_op_without_a_rig_says_so() -> None:
    result = pendulab("op", "--connect", "tcp/127.0.0.1:1", "--rig-id", "test", "rearm")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1
