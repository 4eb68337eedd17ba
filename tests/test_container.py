"""Components sharing a process: intra-process delivery, CPU metering, layouts, launcher.

The delivery tests use real Zenoh sessions on loopback (one for the process's
components, another as the outside world) and the services' own runtime objects.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from harness import free_port
from pendulab.app import launcher, supervision
from pendulab.services._runtime import Runtime
from pendulab.services.acquisition import LatencyStats
from pendulab.wire import bus as bus_mod
from pendulab.wire import config as config_mod
from pendulab.wire import messages as m
from pendulab.wire.bus import CpuMeter, LocalBus, ZenohSettings
from pendulab.wire.config import ConfigError

CFG = config_mod.from_mapping({"rig": "hbridge", "rig_id": "unit"}, source="test")


@pytest.fixture()
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """The process's session and an outside one, connected on loopback."""
    port = free_port()
    inside = zenoh.open(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)).to_config())
    outside = zenoh.open(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)).to_config())
    try:
        yield inside, outside
    finally:
        outside.close()
        inside.close()


def wait_until(predicate: Any, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def state(tick: int) -> m.State:
    return m.State(rig="hbridge", tick=tick, x=(0.0,) * 6, motors=(0.0,) * 6)


# -- local delivery ------------------------------------------------------------------------


def test_local_delivery_hands_the_message_itself_in_rank_order(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, _ = sessions
    bus = LocalBus()
    estimator = Runtime("estimator", CFG, inside, bus, rank=1)
    supervisor = Runtime("supervisor", CFG, inside, bus, rank=3)
    controller = Runtime("controller", CFG, inside, bus, rank=2)
    seen: list[tuple[str, m.Header, m.State]] = []
    # Subscribed in the wrong order on purpose: delivery follows the ranks.
    supervisor.on_message(supervisor.keys.state, m.State, lambda h, b: seen.append(("sup", h, b)))
    controller.on_message(controller.keys.state, m.State, lambda h, b: seen.append(("ctl", h, b)))
    pub = estimator.publisher(estimator.keys.state)
    body = state(7)
    pub.put(body, sim_t=0.25)
    payload = pub.last  # what a query of the key gets, and what went on the wire
    assert payload is not None
    # Delivered before put returned, on this thread, controller first.
    assert [who for who, _, _ in seen] == ["ctl", "sup"]
    for _, header, got in seen:
        assert got is body  # not decoded again
        assert (header.seq, header.src, header.type, header.sim_t) == (
            0,
            "estimator",
            "state",
            0.25,
        )
    # The header is the one on the wire.
    wire_header, wire_body = m.decode(payload, m.State)
    assert wire_header == seen[0][1] and wire_body == body
    assert controller.counters.received == 1 and supervisor.counters.received == 1


def test_local_puts_reach_other_processes_once_and_local_subscribers_only_locally(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, outside = sessions
    bus = LocalBus()
    estimator = Runtime("estimator", CFG, inside, bus, rank=0)
    controller = Runtime("controller", CFG, inside, bus, rank=1)
    local_ticks: list[int] = []
    controller.on_message(controller.keys.state, m.State, lambda h, b: local_ticks.append(b.tick))
    remote_ticks: list[int] = []
    sub = outside.declare_subscriber(
        estimator.keys.state,
        lambda s: remote_ticks.append(m.decode(s.payload.to_bytes(), m.State)[1].tick),
    )
    pub = estimator.publisher(estimator.keys.state)
    time.sleep(1.0)  # the outside subscriber's declaration reaches the inside session
    for tick in range(5):
        pub.put(state(tick))
    assert wait_until(lambda: len(remote_ticks) == 5)
    # A put from outside reaches the component through Zenoh (remote origin).
    outside.put(estimator.keys.state, m.encode(state(99), seq=0, src="elsewhere"))
    assert wait_until(lambda: 99 in local_ticks)
    time.sleep(0.3)
    # Each local put once (by direct call, never a second time through the session).
    assert local_ticks == [0, 1, 2, 3, 4, 99]
    assert remote_ticks == [0, 1, 2, 3, 4, 99]  # the outside's own put reaches it too
    sub.undeclare()


def test_held_puts_are_encoded_and_sent_at_the_ticks_end_in_order(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, outside = sessions
    bus = LocalBus()
    estimator = Runtime("estimator", CFG, inside, bus, rank=0)
    controller = Runtime("controller", CFG, inside, bus, rank=1)
    supervisor = Runtime("supervisor", CFG, inside, bus, rank=2)
    local_ticks: list[int] = []
    controller.on_message(controller.keys.state, m.State, lambda h, b: local_ticks.append(b.tick))
    raw: list[bytes] = []  # a plain callback wants the bytes, as an inbox or the logger
    supervisor.latest(supervisor.keys.state, lambda _k, payload: raw.append(payload))
    remote: list[tuple[int, int]] = []
    sub = outside.declare_subscriber(
        estimator.keys.state,
        lambda s: remote.append(
            (lambda h, b: (h.seq, b.tick))(*m.decode(s.payload.to_bytes(), m.State))
        ),
    )
    pub = estimator.publisher(estimator.keys.state)
    time.sleep(1.0)  # the outside subscriber's declaration reaches the inside session
    bus.defer_puts()
    for tick in range(3):
        pub.put(state(tick))
    # The components have each message at once; the plain callback has its bytes.
    assert local_ticks == [0, 1, 2]
    assert [m.decode(payload, m.State)[1].tick for payload in raw] == [0, 1, 2]
    # A query of the key's last message gets it before the tick's end.
    last = pub.last
    assert last is not None and m.decode(last, m.State)[1].tick == 2
    time.sleep(0.3)
    assert remote == []  # the observers' copies wait for the tick's end
    assert bus.flush_puts() == 3
    assert wait_until(lambda: len(remote) == 3)
    assert remote == [(0, 0), (1, 1), (2, 2)]
    # Not held any more: the next put goes out at once.
    pub.put(state(3))
    assert wait_until(lambda: len(remote) == 4) and remote[-1] == (3, 3)
    sub.undeclare()


def test_a_subscription_added_later_is_delivered_to(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, _ = sessions
    bus = LocalBus()
    estimator = Runtime("estimator", CFG, inside, bus)
    logger = Runtime("logger", CFG, inside, bus, rank=1)
    pub = estimator.publisher(estimator.keys.state)
    pub.put(state(0))
    keys: list[str] = []
    logger.latest("pendulab/unit/**", lambda key, payload: keys.append(key))
    pub.put(state(1))
    assert keys == ["pendulab/unit/state"]


def test_a_handler_that_raises_is_contained_counted_and_reported_as_a_fault(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, _ = sessions
    bus = LocalBus()
    estimator = Runtime("estimator", CFG, inside, bus, rank=0)
    controller = Runtime("controller", CFG, inside, bus, rank=1)
    supervisor = Runtime("supervisor", CFG, inside, bus, rank=2)
    faults: list[str] = []
    supervisor.on_component_fault(faults.append)
    after: list[int] = []

    def law(header: m.Header, body: m.State) -> None:
        raise ZeroDivisionError("gain matrix singular")

    controller.on_message(controller.keys.state, m.State, law)
    supervisor.on_message(supervisor.keys.state, m.State, lambda h, b: after.append(b.tick))
    pub = estimator.publisher(estimator.keys.state)
    pub.put(state(3))  # must not raise into the estimator
    assert faults == ["controller failed: ZeroDivisionError: gain matrix singular"]
    assert controller.counters.dropped == {"error": 1}
    assert after == [3]  # the other components still got it


def test_a_message_of_the_wrong_type_on_a_local_key_is_dropped_and_counted(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, _ = sessions
    bus = LocalBus()
    rogue = Runtime("estimator", CFG, inside, bus, rank=0)
    supervisor = Runtime("supervisor", CFG, inside, bus, rank=1)
    got: list[Any] = []
    supervisor.on_message(supervisor.keys.state, m.State, lambda h, b: got.append(b))
    rogue.publisher(rogue.keys.state).put(m.Request(tick=1, u=(0.0,), mode="simple"))
    assert got == [] and supervisor.counters.dropped == {"type": 1}


def test_alone_a_runtime_has_no_local_bus_and_hears_its_own_session(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    inside, outside = sessions
    alone = Runtime("controller", CFG, inside)
    ticks: list[int] = []
    alone.on_message(alone.keys.state, m.State, lambda h, b: ticks.append(b.tick))
    time.sleep(0.5)
    outside.put(alone.keys.state, m.encode(state(5), seq=0, src="estimator"))
    assert wait_until(lambda: ticks == [5])


# -- CPU metering ---------------------------------------------------------------------------


def spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_the_cpu_meter_charges_each_component_its_own_time_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(CpuMeter, "SAMPLE_EVERY", 1)
    outer, inner = CpuMeter(), CpuMeter()

    def inner_work() -> None:
        spin(0.02)

    def outer_work() -> None:
        spin(0.005)
        inner.call(inner_work)

    for _ in range(3):
        outer.call(outer_work)
    assert 0.004e9 < outer.mean_ns < 0.012e9  # 5 ms own, not 25
    assert 0.019e9 < inner.mean_ns < 0.03e9
    assert outer.calls == inner.calls == 3


def test_the_cpu_meter_takes_its_own_cost_off(monkeypatch: pytest.MonkeyPatch) -> None:
    # A thread clock that costs 700 ns a read and advances by what the "work" spends:
    # the meter's calibration must find both costs and charge each call its work only.
    clock = {"now": 0}

    def thread_time_ns() -> int:
        clock["now"] += 700
        return clock["now"]

    def work(ns: int) -> None:
        clock["now"] += ns

    monkeypatch.setattr(bus_mod.time, "thread_time_ns", thread_time_ns)
    monkeypatch.setattr(bus_mod, "_METER_OVERHEAD_NS", None)
    monkeypatch.setattr(CpuMeter, "SAMPLE_EVERY", 1)
    outer, inner = CpuMeter(), CpuMeter()
    own, nested = bus_mod.meter_overhead_ns()
    assert (own, nested) == (700, 700)  # a read inside a call, and one more per child

    def outer_work() -> None:
        work(5_000)
        inner.call(work, 20_000)
        inner.call(work, 20_000)

    outer.call(outer_work)
    assert outer.sampled_ns == 5_000 and inner.sampled_ns == 40_000


def test_the_cpu_meter_samples_whole_chains() -> None:
    outer, inner = CpuMeter(), CpuMeter()
    for _ in range(8 * CpuMeter.SAMPLE_EVERY):
        outer.call(lambda: inner.call(spin, 0.0002))
    assert outer.calls == inner.calls == 8 * CpuMeter.SAMPLE_EVERY
    # One chain in SAMPLE_EVERY measured, and then both parts of it.
    assert outer.sampled_calls == inner.sampled_calls == 8
    assert inner.mean_ns > outer.mean_ns  # the inner spin is charged to the inner meter


def test_the_cpu_meter_keeps_threads_apart() -> None:
    meter = CpuMeter()
    done = threading.Event()

    def other() -> None:
        for _ in range(100):
            meter.call(spin, 0.0)
        done.set()

    threading.Thread(target=other).start()
    for _ in range(100):
        meter.call(spin, 0.0)
    assert done.wait(10)
    assert meter.calls == 200


# -- latency statistics --------------------------------------------------------------------


def test_latency_statistics_match_numpy_to_a_bin_over_the_window() -> None:
    rng = np.random.default_rng(7)
    stats = LatencyStats(window=60)
    samples = rng.lognormal(np.log(300e-6), 0.5, 30_000)
    for i, value in enumerate(samples):
        stats.add(float(value), 1000.0 + 1e-3 * i)
    got = stats.summary()
    for q, key in ((50, "latency_p50_us"), (99, "latency_p99_us")):
        want = np.percentile(samples, q) * 1e6
        assert abs(got[key] - want) <= stats.bin_s * 1e6 + 1e-9, (key, got[key], want)
    assert got["latency_max_us"] == pytest.approx(samples.max() * 1e6)
    assert got["latency_samples"] == samples.size


def test_latency_statistics_forget_what_left_the_window() -> None:
    stats = LatencyStats(window=10)
    stats.add(5e-3, 100.0)  # a slow one, long ago
    for i in range(1000):
        stats.add(2e-4, 200.0 + 1e-3 * i)
    got = stats.summary()
    assert got["latency_samples"] == 1000
    assert got["latency_max_us"] == pytest.approx(200.0)
    assert got["latency_p99_us"] <= 210.0


def test_latency_statistics_keep_the_longest_beyond_the_last_bin() -> None:
    stats = LatencyStats()
    stats.add(0.3, 5.0)
    assert stats.summary()["latency_max_us"] == pytest.approx(3e5)
    assert stats.summary()["latency_p99_us"] == pytest.approx(3e5)


# -- layouts ---------------------------------------------------------------------------------

SERVICES = ["acquisition", "estimator", "supervisor", "controller", "logger", "dashboard"]
LOOP = ["acquisition", "estimator", "controller", "supervisor"]


def layout_config(processes: dict[str, list[str]] | None) -> config_mod.RigConfig:
    doc: dict[str, Any] = {"rig": "hbridge", "services": SERVICES}
    if processes is not None:
        doc["processes"] = processes
    return config_mod.from_mapping(doc, source="rig.toml")


def test_without_processes_every_service_is_a_process_of_its_own() -> None:
    layout = config_mod.process_layout(layout_config(None))
    assert layout == [(s, (s,)) for s in SERVICES]


def test_a_group_is_one_process_in_its_members_order_and_only_keeps_chosen_members() -> None:
    cfg = layout_config({"loop": LOOP})
    assert config_mod.process_layout(cfg) == [
        ("loop", tuple(LOOP)),
        ("logger", ("logger",)),
        ("dashboard", ("dashboard",)),
    ]
    assert config_mod.process_layout(cfg, ["logger", "estimator", "acquisition"]) == [
        ("logger", ("logger",)),
        ("loop", ("acquisition", "estimator")),
    ]


@pytest.mark.parametrize(
    ("processes", "message"),
    [
        ({"loop": ["acquisition", "camera"]}, "processes.loop: unknown ['camera']"),
        ({"loop": ["acquisition", "acquisition"]}, "acquisition listed more than once"),
        (
            {"a": ["acquisition"], "b": ["acquisition", "estimator"]},
            "acquisition is in both a and b",
        ),
        ({"ui": ["dashboard", "logger"]}, "dashboard runs in a process of its own"),
        ({"logger": ["logger", "estimator"]}, "'logger' is a service's name"),
        ({"loop one": ["logger"]}, "'loop one' must be letters"),
        ({"loop": []}, "processes.loop: names no component"),
        ({"loop": "acquisition"}, "processes.loop must be a list of strings"),
    ],
)
def test_bad_process_groups_are_refused_naming_the_problem(
    processes: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match=None) as err:
        layout_config(processes)
    assert message in str(err.value), str(err.value)


def test_a_group_member_must_be_a_listed_service() -> None:
    doc = {"rig": "hbridge", "services": ["acquisition", "logger"]}
    doc["processes"] = {"loop": ["acquisition", "estimator"]}  # type: ignore[assignment]
    with pytest.raises(ConfigError, match="estimator is not in services"):
        config_mod.from_mapping(doc, source="rig.toml")


def test_the_shipped_single_machine_deployments_run_the_loop_in_one_process() -> None:
    for rig, path in launcher.DEFAULT_CONFIGS.items():
        cfg = config_mod.load(launcher.repository_root() / path)
        layout = dict(config_mod.process_layout(cfg))
        assert layout["loop"] == tuple(LOOP), rig
        # The code's defaults, which protect a real rig (no loosened watchdogs).
        assert cfg.acquisition.watchdog_ms == 20.0
        assert cfg.supervisor.state_timeout_ms == 20.0
        assert cfg.supervisor.max_request_age_ticks == 2


# -- the launcher's view of a process of several components --------------------------------


def test_a_process_is_alive_once_all_its_components_are_and_lost_when_one_goes() -> None:
    record = supervision.ServiceRecord("loop", components=tuple(LOOP))
    record.started(pid=10, now=0.0)
    for name in LOOP[:-1]:
        assert not record.component_token(name, True, 1.0)
        assert record.phase is supervision.Phase.STARTING
    assert record.component_token(LOOP[-1], True, 1.5)
    assert record.phase is supervision.Phase.ALIVE
    assert record.component_token("controller", False, 2.0)
    assert record.phase is supervision.Phase.LOST
    action = record.due(2.0 + record.timeouts.liveliness_grace)
    assert action is not None and action.kind is supervision.ActionKind.TERMINATE
    # A new process starts with no token counted.
    record.exited(-9, 6.0)
    record.started(pid=11, now=7.0)
    assert not record.component_token("acquisition", True, 7.5)
    assert record.phase is supervision.Phase.STARTING


def test_the_status_shows_each_component_of_a_process() -> None:
    record = supervision.ServiceRecord("loop", components=("acquisition", "supervisor"))
    record.started(pid=42, now=0.0)
    record.component_token("acquisition", True, 1.0)
    health = m.Health(
        service="acquisition", uptime=1.0, tick_rate=1000.0, received=5, published=6,
        dropped={}, info={"cpu_us_per_tick": 41.7},
    )  # fmt: skip
    record.record_health(health, 1.0, "acquisition")
    lines = supervision.format_status([record], now=2.0)
    assert lines[0].split()[:4] == ["loop", "starting", "pid", "42"]
    assert "components acquisition,supervisor" in lines[0]
    assert "acquisition" in lines[1] and "1000 ticks/s" in lines[1] and "cpu 42 us/tick" in lines[1]
    assert "supervisor" in lines[2] and "no token" in lines[2] and "no health" in lines[2]


def test_a_process_of_several_components_runs_the_container() -> None:
    from pathlib import Path

    cmd = launcher.child_command("loop", Path("/abs/rig.toml"), "lockstep", LOOP)
    assert cmd[1:3] == ["-m", "pendulab.services.container"]
    assert cmd[cmd.index("--components") + 1] == ",".join(LOOP)
    assert cmd[cmd.index("--name") + 1] == "loop"
    assert cmd[-2:] == ["--timing", "lockstep"]
    alone = launcher.child_command("logger", Path("/abs/rig.toml"), None, ["logger"])
    assert alone[1:3] == ["-m", "pendulab.services.logger"]


# -- the emulated rig kept across a clean stop ----------------------------------------------


def test_a_saved_rig_file_is_checked_field_by_field() -> None:
    from pendulab.services.acquisition import RigStateError, parse_rig_state

    good = {
        "rig": "hbridge", "epoch": 7, "tick": 41, "t": 0.042, "state": [0.0] * 6,
        "angle_offsets": [0.1, 0.2, 0.3], "held_angle": None, "held_at": [0.0, 0.0],
    }  # fmt: skip
    assert parse_rig_state(good, "hbridge", "f.json") == good
    for change, field in (
        ({"rig": "furuta"}, "rig is 'furuta'"),
        ({"state": [0.0] * 5}, "state must be 6 finite numbers"),
        ({"state": [float("nan")] * 6}, "state must be 6 finite numbers"),
        ({"angle_offsets": [0.0, "x", 0.0]}, "angle_offsets must be 3 finite numbers"),
        ({"epoch": -1}, "epoch must be an integer >= 0"),
        ({"tick": 1.5}, "tick must be an integer >= -1"),
        ({"t": "soon"}, "t must be a finite number"),
        ({"held_at": [0.0]}, "held_at must be two numbers"),
    ):
        with pytest.raises(RigStateError, match="f.json: " + field.replace("(", r"\(")):
            parse_rig_state({**good, **change}, "hbridge", "f.json")
    with pytest.raises(RigStateError, match="not a JSON object"):
        parse_rig_state([1, 2], "furuta", "f.json")


def unit_config(tmp_path: Any) -> Any:
    """An H-bridge rig's configuration, its supervisor's state file in ``tmp_path``."""
    return config_mod.from_mapping(
        {
            "rig": "hbridge",
            "rig_id": "unit",
            "supervisor": {"state_file": str(tmp_path / "s.json")},
        },
        source="test",
    )


def test_a_component_that_fails_is_the_supervisors_latched_fault(
    sessions: tuple[zenoh.Session, zenoh.Session], tmp_path: Any
) -> None:
    """The loop's components on one bus, the supervisor's real shell: the controller's
    law raises in the middle of a moving mode, and the next command is 0 V, latched."""
    from pendulab.services.supervisor import SupervisorShell, make_supervisor

    inside, _ = sessions
    cfg = unit_config(tmp_path)
    bus = LocalBus()
    acquisition, estimator, controller, supervisor = (
        Runtime(name, cfg, inside, bus, rank) for rank, name in enumerate(LOOP)
    )
    shell = SupervisorShell(supervisor, make_supervisor(supervisor), tmp_path / "s.json")
    supervisor.on_message(supervisor.keys.state, m.State, shell.on_state)
    supervisor.on_message(supervisor.keys.request, m.Request, shell.on_request)
    supervisor.on_component_fault(shell.on_component_fault)
    commands: list[m.Actuator] = []
    acquisition.on_message(acquisition.keys.actuator, m.Actuator, lambda h, b: commands.append(b))
    requests = controller.publisher(controller.keys.request)
    failing_from = 20

    def law(header: m.Header, s: m.State) -> None:
        if s.tick >= failing_from:
            raise FloatingPointError("gain schedule diverged")
        requests.put(m.Request(tick=s.tick, u=(1.0, -1.0), mode="simple"))

    controller.on_message(controller.keys.state, m.State, law)
    # Zeroed (as zeroing leaves it), re-armed, simple mode.
    shell.sup.restore(
        {"mode": "idle", "zeroing_speed_rpm": 100.0, "setpoint": [0.0, 0.0], "epoch": 1,
         "zeroing": {"origin": [0.0, 0.0], "axis_lengths": [0.5, 0.4], "pendulum_zero": 0.0}}
    )  # fmt: skip
    shell.sup.rearm()
    states = estimator.publisher(estimator.keys.state)

    def tick(t: int) -> None:
        states.put(
            m.State(rig="hbridge", tick=t, x=(0.0,) * 6, motors=(0.0,) * 6,
                    switches=(0.0, 0.0), zeroed=True, epoch=1)
        )  # fmt: skip

    tick(0)
    with shell.lock:
        assert shell.sup.request_mode("simple"), shell.sup.refusal
    for t in range(1, 30):
        tick(t)
    moving = [a for a in commands if a.tick < failing_from and a.reason == "pass"]
    assert moving and all(a.armed and a.u == (1.0, -1.0) for a in moving)
    after = [a for a in commands if a.tick >= failing_from]
    assert after and all(not a.armed and a.u == (0.0, 0.0) for a in after), after[:3]
    assert shell.sup.fault == "controller failed: FloatingPointError: gain schedule diverged"
    assert controller.counters.dropped["error"] == 30 - failing_from
    shell.close(clean=False)


def test_an_operator_rearm_at_the_supervisor_reaches_the_acquisition_on_its_commands(
    sessions: tuple[zenoh.Session, zenoh.Session], tmp_path: Any
) -> None:
    """The supervisor's real shell and the acquisition's real command input on one bus:
    the operator's re-arm, sent to the supervisor alone, re-arms the acquisition with
    the first command after it, once; not the first command it ever sees, nor a
    supervisor that starts again with no re-arm of its own."""
    from pendulab.services.acquisition import ActuatorInput
    from pendulab.services.supervisor import SupervisorShell, make_supervisor

    inside, _ = sessions
    cfg = unit_config(tmp_path)
    bus = LocalBus()
    acquisition, estimator, supervisor = (
        Runtime(name, cfg, inside, bus, rank)
        for rank, name in enumerate(("acquisition", "estimator", "supervisor"))
    )
    actuator = ActuatorInput(acquisition, 2)
    rearms: list[int] = []
    actuator.on_rearm = lambda: rearms.append(actuator.tick)
    acquisition.on_message(acquisition.keys.actuator, m.Actuator, actuator.on_actuator)
    states = estimator.publisher(estimator.keys.state)

    def new_shell() -> SupervisorShell:
        shell = SupervisorShell(supervisor, make_supervisor(supervisor), tmp_path / "s.json")
        supervisor.on_message(supervisor.keys.state, m.State, shell.on_state)
        return shell

    def tick(t: int) -> None:
        states.put(m.State(rig="hbridge", tick=t, x=(0.0,) * 6, motors=(0.0,) * 6))

    def rearm(shell: SupervisorShell) -> None:
        payload = m.encode(m.OperatorRearm(), seq=0, src="test-operator")
        shell.on_operator(supervisor.keys.operator("rearm"), payload)

    shell = new_shell()
    for t in range(3):
        tick(t)
    assert actuator.tick == 2 and rearms == []  # its first commands, armed or not
    rearm(shell)
    for t in range(3, 6):
        tick(t)
    assert rearms == [3], rearms  # the first command after the re-arm, and only that one
    shell.sup.estop()
    rearm(shell)  # a second re-arm, another mark
    tick(6)
    assert rearms == [3, 6], rearms
    shell.close(clean=False)
    # A supervisor that starts again comes back latched, unmarked: nothing to forward.
    # (The first one's handler, closed, does nothing any more.)
    shell = new_shell()
    for t in range(7, 10):
        tick(t)
    assert rearms == [3, 6], rearms
    rearm(shell)
    tick(10)
    assert rearms == [3, 6, 10], rearms
    shell.close(clean=False)


def test_the_tick_rate_is_the_ticks_of_about_the_last_second() -> None:
    from pendulab.services._runtime import TickRate

    rate = TickRate()
    start = rate._readings[0][0]
    assert rate.rate(start) == 0.0
    for k in range(1, 41):  # 20 s at 500 ticks a second, the rate asked twice a second
        rate.total += 250
        got = rate.rate(start + 0.5 * k)
        assert got == pytest.approx(500.0), k
    rate.total += 100  # a slow half second: 200 ticks/s
    assert rate.rate(start + 20.5) == pytest.approx(250 + 100)  # over the second since 19.5 s
    assert len(rate._readings) <= 4  # the readings older than the window are gone
    rate.mark()
    assert rate.total == 40 * 250 + 101
