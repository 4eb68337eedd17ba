"""The secure profile: who may move the rig (docs/security.md).

Real processes on loopback: the router (``python -m pendulab.wire.security router``) with
user/password authentication and the rig's access-control policy, and the services as
clients with their own identities (tests/harness.py, ``secure=True``). Rogue clients
try to move the rig; nothing moves, the router logs every attempt with a count, and
the legitimate operator path keeps working in the same run.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
import reliability
import zenoh
from harness import WALL_CLOCK_PACE, RigProcesses, prezeroed
from pendulab.wire import config as config_mod
from pendulab.wire import messages as m
from pendulab.wire import security
from pendulab.wire.bus import ZenohSettings

ROGUE_VOLTS = (24.4, 24.4)
ROGUE_REQUEST = (20.0, -20.0)
ATTACKS = 150


def session_as(
    rig: RigProcesses, identity: str | None, password: str | None = None
) -> zenoh.Session:
    """A client session to the router as ``identity`` (none: no credentials)."""
    endpoint = (f"tcp/127.0.0.1:{rig.port}",)
    if identity is None:
        return zenoh.open(ZenohSettings(mode="client", connect=endpoint).to_config())
    user, real = security.load_identity(rig.credentials, identity)
    settings = ZenohSettings(mode="client", connect=endpoint, user=user, password=password or real)
    return zenoh.open(settings.to_config())


def refusals(log: str, kind: str, key: str, who: str) -> int:
    """The largest running count the router logged for one kind of refused write."""
    pattern = rf"access control refused {kind} on {re.escape(key)} from {who} \((\d+) so far\)"
    return max((int(n) for n in re.findall(pattern, log)), default=0)


def test_the_credentials_directory_is_private(tmp_path: Path) -> None:
    written = security.generate(tmp_path / "cred")
    assert (tmp_path / "cred").stat().st_mode & 0o777 == 0o700
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in written)
    assert (tmp_path / "cred" / ".gitignore").read_text().splitlines()[-1] == "*"
    roles = security.read_roles(tmp_path / "cred")
    assert roles["supervisor"] == "supervisor" and roles["cli"] == security.OPERATOR
    with pytest.raises(security.CredentialsError, match="exist already"):
        security.generate(tmp_path / "cred")
    alice = security.add_identity(tmp_path / "cred", "alice")
    assert alice.stat().st_mode & 0o777 == 0o600
    assert "alice:" in (tmp_path / "cred" / "passwords.txt").read_text()
    user, password = security.load_identity(tmp_path / "cred", "alice")
    assert user == "alice" and len(password) >= 24
    alice.chmod(0o644)
    with pytest.raises(security.CredentialsError, match="readable by others"):
        security.load_identity(tmp_path / "cred", "alice")
    with pytest.raises(security.CredentialsError, match="identity names"):
        security.add_identity(tmp_path / "cred", "bob:x")


def test_the_policy_lets_each_identity_write_only_its_own_keys() -> None:
    roles = dict(security.DEFAULT_IDENTITIES, alice=security.OPERATOR)
    acl = security.access_control("rig1", roles)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    users = {s["id"]: s["usernames"] for s in acl["subjects"]}

    def writers(key: str) -> set[str]:
        out = set()
        for policy in acl["policies"]:
            for rule_id in policy["rules"]:
                rule = rules[rule_id]
                if (
                    "ingress" in rule["flows"]
                    and "put" in rule["messages"]
                    and any(
                        k == key or (k.endswith("/*") and key.startswith(k[:-1]))
                        for k in rule["key_exprs"]
                    )
                ):
                    for subject in policy["subjects"]:
                        out |= set(users[subject])
        return out

    assert writers("pendulab/rig1/actuator") == {"supervisor"}
    assert writers("pendulab/rig1/control/request") == {"controller"}
    assert writers("pendulab/rig1/operator/mode") == {"dashboard", "cli", "alice"}
    assert writers("pendulab/rig1/state") == {"estimator"}
    assert writers("pendulab/rig1/health/logger") == {"logger"}
    assert writers("pendulab/rig2/actuator") == set()  # another rig's keys: nobody
    reading = [p for p in acl["policies"] if "read" in p["rules"]]
    assert set(users[reading[0]["subjects"][0]]) == set(roles)  # everyone reads


def test_a_rogue_client_moves_nothing_and_is_logged(tmp_path: Path) -> None:
    extra = prezeroed(tmp_path, (0.0, 0.0), 0.0)
    with RigProcesses(
        tmp_path, secure=True, extra_config=extra, operators=("alice",),
        timing_extra=WALL_CLOCK_PACE,
    ) as rig:  # fmt: skip
        rig.start(timeout=240.0)  # the controller designs its laws first
        endpoint = f"tcp/127.0.0.1:{rig.port}"

        # No credentials, or a wrong password: the router refuses the connection.
        with pytest.raises(zenoh.ZError):
            session_as(rig, None)
        with pytest.raises(zenoh.ZError):
            session_as(rig, "alice", password="not-her-password")

        actuators = rig.record(rig.keys.actuator, m.Actuator)
        sensors = rig.record(rig.keys.sensors, m.Sensors)

        # The legitimate path: the cli operator re-arms and chooses a mode.
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 30, "re-armed")
        rig.operator("mode", m.OperatorMode(mode="simple"))
        rig.wait_for(lambda: rig.status().mode == "simple", 30, "mode simple")

        # Alice is a valid operator: she may read everything ...
        alice = session_as(rig, "alice")
        try:
            seen: list[str] = []
            sub = alice.declare_subscriber(rig.keys.state, lambda s: seen.append(str(s.key_expr)))
            rig.wait_for(lambda: len(seen) > 5, 30, "alice reading the state")
            # ... but her puts on the actuator and request keys go nowhere, forged
            # source and all.
            # Blocking, so that every attempt reaches the router and is counted there.
            block = zenoh.CongestionControl.BLOCK
            act_pub = alice.declare_publisher(rig.keys.actuator, congestion_control=block)
            req_pub = alice.declare_publisher(rig.keys.request, congestion_control=block)
            attack_started = time.monotonic()
            tick = rig.status().tick
            for k in range(ATTACKS):
                if k % 50 == 0:
                    tick = rig.status().tick
                forged = m.Actuator(tick=tick + 1, u=ROGUE_VOLTS, armed=True, reason="rogue")
                act_pub.put(m.encode(forged, seq=10**6 + k, src="supervisor"))
                request = m.Request(tick=tick + 1 + k % 5, u=ROGUE_REQUEST, mode="simple")
                req_pub.put(m.encode(request, seq=10**6 + k, src="controller"))
                time.sleep(0.005)
            time.sleep(1.0)
            rogue = [a for a in actuators.since(attack_started) if a.reason == "rogue"]
            assert rogue == [], "a forged actuator command got through the router"
            commands = actuators.since(attack_started)
            assert commands, "the supervisor stopped publishing"
            peak = max(max(abs(v) for v in a.u) for a in commands)
            assert peak < 5.0, f"the supervisor sent {peak} V: a rogue request was used"
            applied = [s.applied for s in sensors.since(attack_started) if s.applied]
            assert applied and max(max(abs(v) for v in a) for a in applied) < 5.0
            status = rig.status()
            assert status.armed and status.mode == "simple", status.fault

            # And she may operate: zeroing starts and moves the carriage.
            before = sensors.last().counts
            op = alice.declare_publisher(rig.keys.operator("mode"))
            rig.wait_for(lambda: op.matching_status.matching, 10, "alice's mode publisher")
            op.put(m.encode(m.OperatorMode(mode="zeroing"), seq=1, src="alice"))
            rig.wait_for(lambda: rig.status().mode == "zeroing", 30, "zeroing")

            def moved() -> bool:
                now = sensors.last().counts
                return any(
                    abs(a[-1] - b[-1]) > 40 for a, b in zip(now[:2], before[:2], strict=True)
                )

            rig.wait_for(moved, 60, "the carriage moving under zeroing")
            sub.undeclare()
            for pub in (act_pub, req_pub, op):
                pub.undeclare()
        finally:
            alice.close()
    # The router has stopped (closing the rig stops it) and written its totals.
    log = (tmp_path / "router.log").read_text(errors="replace")

    assert refusals(log, "Put", rig.keys.actuator, "alice") >= 1, log[-3000:]
    assert refusals(log, "Put", rig.keys.request, "alice") >= 1, log[-3000:]
    # Every attempt is counted: the router's closing summary holds the exact totals.
    final = [line for line in log.splitlines() if "router INFO stopped: " in line][-1]
    assert f"alice Put {rig.keys.actuator} {ATTACKS}" in final, final
    assert f"alice Put {rig.keys.request} {ATTACKS}" in final, final
    assert "a client without credentials 1" in final and "a wrong password 1" in final
    applied_peak = max(max(abs(v) for v in a) for a in applied)
    attack = f"0 of {ATTACKS} delivered, {ATTACKS} counted and logged by the router"
    rows = [
        ("a client without credentials connects to the router", "1",
         "refused at connect (zenoh.open fails); logged and counted by the router"),
        ("a client with an operator's name and a wrong password", "1",
         "refused at connect; logged and counted by the router"),
        ("an operator's credentials: forged actuator commands (source 'supervisor', "
         f"{ROGUE_VOLTS[0]} V, armed) on the actuator key", f"{ATTACKS} puts",
         f"{attack}; largest voltage applied meanwhile {applied_peak:.2f} V"),
        (f"an operator's credentials: controller requests of {ROGUE_REQUEST} V on the "
         "request key", f"{ATTACKS} puts",
         f"{attack}; largest supervised command meanwhile {peak:.2f} V"),
    ]  # fmt: skip
    reliability.record(
        "secure-profile",
        [
            {"what": what, "how_often": often, "outcome": outcome,
             "safe_state": "never left it", "source": "tests/test_secure_profile.py",
             "recovery": "none needed: re-arm, a mode change and zeroing worked in the same run"}
            for what, often, outcome in rows
        ],
    )  # fmt: skip
    assert "authentication refused a client without credentials" in log
    assert "authentication refused a wrong password" in log
    assert f"router listening on {endpoint}" in log


def test_services_need_their_own_credentials(tmp_path: Path) -> None:
    # A service started without an identity in the secure profile cannot join: its
    # configuration has no credentials and the router refuses it.
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text(
        'rig = "hbridge"\n[security]\nenabled = true\ndirectory = "cred"\n'
        '[zenoh]\nmode = "client"\nlisten = []\nconnect = ["tcp/127.0.0.1:7"]\n'
    )
    cfg = config_mod.load(cfg_path)
    assert cfg.zenoh.user == ""  # no PENDULAB_IDENTITY: no credentials attached
    with pytest.raises(config_mod.ConfigError, match="no identity 'supervisor'"):
        config_mod.with_identity(cfg, "supervisor")
    security.generate(tmp_path / "cred")
    with_id = config_mod.with_identity(cfg, "supervisor")
    assert with_id.zenoh.user == "supervisor" and with_id.zenoh.password
    assert with_id.zenoh.password not in repr(with_id)  # never in a log line
    assert with_id.zenoh.password not in " ".join(with_id.zenoh.as_args())
    for bad, message in (
        ('[zenoh]\nmode = "peer"\nconnect = ["tcp/127.0.0.1:7"]\n', "zenoh.mode = 'client'"),
        ('[zenoh]\nmode = "client"\nlisten = ["tcp/127.0.0.1:0"]\n'
         'connect = ["tcp/127.0.0.1:7"]\n', "zenoh.listen = []"),
        ('[zenoh]\nmode = "client"\nuser = "root"\n', "unknown key(s) 'user'"),
    ):  # fmt: skip
        cfg_path.write_text('rig = "hbridge"\n[security]\nenabled = true\n' + bad)
        with pytest.raises(config_mod.ConfigError, match=re.escape(message)):
            config_mod.load(cfg_path)


def test_pendulab_up_runs_the_router_and_the_services_as_clients(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import os
    import signal
    import subprocess
    import sys

    from harness import free_port, write_config
    from pendulab.app.cli import main as cli_main
    from pendulab.wire.bus import alive_services
    from pendulab.wire.keys import RigKeys

    port = free_port()
    path = write_config(tmp_path, rig="hbridge", port=port, timing="lockstep", secure=True)
    services = ["acquisition", "estimator", "supervisor"]
    path.write_text(f"services = {json.dumps(services)}\n" + path.read_text())
    # Without credentials the launcher refuses to start, naming what to do.
    assert cli_main(["up", "--config", str(path)]) == 2
    assert "pendulab credentials init" in capsys.readouterr().err
    assert cli_main(["credentials", "init", "--config", str(path)]) == 0
    assert cli_main(["credentials", "add-operator", "bob", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert "bob.json" in out and "restart the router" in out
    assert cli_main(["credentials", "list", "--config", str(path)]) == 0
    assert "bob              operator" in capsys.readouterr().out

    env = {k: v for k, v in os.environ.items() if k != config_mod.IDENTITY_ENV}
    launched = subprocess.Popen(
        [sys.executable, "-m", "pendulab.app.cli", "up", "--config", str(path),
         "--status-every", "2", "--log-dir", str(tmp_path / "logs")],
        stdout=(tmp_path / "up.out").open("wb"), stderr=subprocess.STDOUT, cwd=tmp_path,
        env={**env, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        keys = RigKeys("test")
        cli = config_mod.with_identity(config_mod.load(path), "cli").zenoh

        def up() -> bool:
            try:
                with zenoh.open(cli.to_config()) as s:
                    return set(services) <= alive_services(s, keys.alive_all, timeout=0.5)
            except zenoh.ZError:
                return False

        deadline = time.monotonic() + 240.0
        while not up():
            assert launched.poll() is None, (tmp_path / "up.out").read_text()
            assert time.monotonic() < deadline, (tmp_path / "up.out").read_text()
            time.sleep(0.5)
        # pendulab get, as the default operator identity "cli".
        assert cli_main(["get", keys.status, "--config", str(path)]) == 0
        assert '"mode": ' in capsys.readouterr().out
        monkeypatch.setenv(config_mod.IDENTITY_ENV, "ghost")
        assert cli_main(["get", keys.status, "--config", str(path)]) == 2
        assert "no identity 'ghost'" in capsys.readouterr().err
    finally:
        launched.send_signal(signal.SIGTERM)
        code = launched.wait(timeout=60)
    out = (tmp_path / "up.out").read_text()
    assert code == 0, out
    assert "router: started" in out and "router: stopped" in out and "(secure profile)" in out
    assert "all services stopped" in out
    assert "router listening on" in (tmp_path / "logs" / "router.log").read_text()


def test_the_refusal_log_counts_attempts_not_policy_lines(caplog: pytest.LogCaptureFixture) -> None:
    # Lines as Zenoh 1.x writes them (NO_COLOR): the first use of a key by a client
    # lists every decision for it (not attempts); each refused message is one
    # "Using cached result" line.
    zid = "4ad96b21e73b48a2b153f7f7370512d5"
    policy = f"{zid} on Interface(lo)+Username(alice)+Transport(Tcp)+{zid} is unauthorized to"
    lines = [
        f"2026-12-13T11:05:49Z TRACE rx-0 zenoh::...access_control: {policy} Put (ingress) "
        "on pendulab/rig1/actuator",
        *[f"2026-12-13T11:05:49Z TRACE rx-0 zenoh::...access_control: Using cached result: "
          f"{zid} is unauthorized to Put (ingress) on pendulab/rig1/actuator"] * 3,
        f"... Using cached result: {zid} is authorized to Put (ingress) on "
        "pendulab/rig1/operator/mode",
        "... DEBUG acc-0 zenoh_transport::unicast::establishment::accept: UsrPwd extension - "
        "Recv OpenSyn. Invalid password. at /root/...",
        "... DEBUG acc-0 ...accept: UsrPwd extension - Recv InitSyn. Expected extension. at x",
        "... TRACE ... ACL (ingress): caching permissions for `pendulab/rig1/actuator` ...",
    ]  # fmt: skip
    log = security.RefusalLog(every=0.0)
    with caplog.at_level("WARNING", logger="pendulab.wire.security"):
        for line in lines:
            log.feed(line + "\n")
    assert log.refused == {("alice", "Put", "pendulab/rig1/actuator"): 3}
    assert log.auth_failures == {"a wrong password": 1, "a client without credentials": 1}
    assert "refused Put on pendulab/rig1/actuator from alice (3 so far)" in caplog.text
    assert log.summary().startswith("refused 3 write(s) and 2 connection(s)")
