"""Multi-process test rig: real services as separate processes on a real Zenoh session.

A :class:`RigProcesses` writes a configuration for a free loopback port, opens the hub
session in the test process (the role ``pendulab up`` plays), starts the chosen
services with ``python -m pendulab.services.<name>`` and waits for their liveliness
tokens. The test then talks to the rig exactly as a user's client would: operator
commands with ``put``, state with subscribers and ``get``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from pendulab.wire import messages as m
from pendulab.wire.bus import ZenohSettings, alive_services, query_latest
from pendulab.wire.keys import RigKeys

ROOT = Path(__file__).resolve().parents[1]
CORE = ("acquisition", "estimator", "supervisor", "controller")

#: The loop's components in the order one tick passes them (the order of local delivery
#: when they share a process).
LOOP = ("acquisition", "estimator", "controller", "supervisor")
#: The process layouts the tests run in: every service alone (the layout for several
#: machines), and the shipped single-machine one, the loop's four components in one
#: process (``deploy/*-emulated.toml``, ``[processes]``).
LAYOUTS: dict[str, dict[str, tuple[str, ...]]] = {
    "per-service": {},
    "loop-process": {"loop": LOOP},
}
#: The layout the rig's behaviour is tested in, the shipped single-machine one: one
#: process starts instead of four, and a lockstep tick costs a quarter of the CPU it
#: costs across four processes. The tests whose subject is a process of its own (a
#: killed or hung service, bad messages on each service's keys) run every service alone.
SHIPPED = LAYOUTS["loop-process"]
#: ``[timing]`` for the lockstep tests that wait on the wall clock (a restart, a lapsing
#: liveliness token, counts going up) rather than on the rig's own time: the rig no
#: faster than a fifth of real time (200 ticks a second at 1 kHz). Idle, a lockstep rig
#: otherwise runs as fast as its services answer, and takes the cores that the parallel
#: part's other tests need for nothing.
WALL_CLOCK_PACE = "target_realtime_rate = 0.2"

#: Debian's Chromium, driven by Playwright for the browser tests and benchmarks (its own
#: browser download cannot run here), and the flags it needs headless on this machine:
#: software WebGL (no --disable-software-rasterizer) and no background connections.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def matched_publisher(session: zenoh.Session, key: str, timeout: float = 10.0) -> Any:
    """A publisher on ``key`` once some subscriber matches it (or ``timeout`` passed).

    A put from a publisher that Zenoh has not yet routed to the subscriber is lost;
    waiting for the match makes the first operator command count. The publisher blocks
    rather than drops on a congested link: what a test sends is its input, and Zenoh's
    default for a put (drop when the link's queue is full) lost most of a burst of bad
    messages on a loaded machine before any service could count them.
    """
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    return pub


def wait_listening(url: str, timeout: float = 60.0) -> None:
    """Wait until the server of ``url`` accepts a TCP connection (a page opened before
    the dashboard listens gets "connection refused", not a retry)."""
    parts = urllib.parse.urlsplit(url)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((parts.hostname, parts.port), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens at {url} after {timeout:g} s") from None
            time.sleep(0.1)


@contextlib.contextmanager
def chromium_page(url: str) -> Iterator[Any]:
    """A Playwright page in Debian's headless Chromium, opened at ``url``.

    Never ``playwright install``: the browser is the system's (``deploy/test.sh``
    installs the ``chromium`` package), started with :data:`CHROMIUM_FLAGS`.
    """
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: deploy/test.sh installs Debian's chromium"
    wait_listening(url)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            tab = browser.new_page(viewport={"width": 1400, "height": 1000})
            tab.set_default_timeout(30_000)
            tab.goto(url)
            yield tab
        finally:
            browser.close()


#: Ports handed out by :func:`free_port`: a block of its own for each pytest-xdist worker
#: (``PYTEST_XDIST_WORKER`` = ``gw0``, ``gw1``, ...; the first block when run alone), all
#: below Linux's ephemeral range (32768-60999), from which the services' own listeners
#: (port 0) and every outgoing connection take theirs. A port given to one test is then
#: never the one a test on another worker, or a Zenoh listener, picks a moment later.
PORT_BLOCK = 2000
PORT_BASE = 12000
_next_port: dict[str, int] = {}


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now, from this worker's block."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker[2:]) + 1 if worker.startswith("gw") and worker[2:].isdigit() else 0
    low = PORT_BASE + PORT_BLOCK * index
    if low + PORT_BLOCK > 32768:
        raise RuntimeError(f"no port block for worker {worker!r}: fewer workers, please")
    # Start where this process left off (a fresh process starts at an offset of its pid),
    # so that consecutive tests do not reuse a port a dying process may still hold.
    start = _next_port.get(worker, os.getpid() % PORT_BLOCK)
    for step in range(PORT_BLOCK):
        offset = (start + step) % PORT_BLOCK
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", low + offset))
            except OSError:
                continue
        _next_port[worker] = offset + 1
        return low + offset
    raise RuntimeError(f"no free port in {low}-{low + PORT_BLOCK - 1}")


def write_config(
    directory: Path,
    *,
    rig: str,
    port: int,
    timing: str = "lockstep",
    extra: str = "",
    supervisor_extra: str = "",
    rate: float | None = None,
    secure: bool = False,
    timing_extra: str = "",
    processes: dict[str, tuple[str, ...]] | None = None,
) -> Path:
    """A deployment configuration for a test run on ``port`` (``rate``: the rig's default).

    ``secure``: the secure profile (clients of a router on ``port``, identities in
    ``directory / "credentials"``). ``processes``: the ``[processes]`` groups.
    """
    if rate is None:
        rate = 1000.0 if rig == "hbridge" else 200.0
    timeouts = "state_timeout_ms = 20.0\nrequest_timeout_ms = 3.0"
    if rig == "furuta":
        timeouts = "state_timeout_ms = 15.0\nrequest_timeout_ms = 4.0"
    if "state_timeout_ms" in supervisor_extra:
        timeouts = ""
    zenoh = 'mode = "peer"\nlisten = ["tcp/127.0.0.1:0"]'
    security = ""
    if secure:
        zenoh = 'mode = "client"\nlisten = []'
        security = f'[security]\nenabled = true\ndirectory = "{directory / "credentials"}"\n'
    groups = "".join(
        f"{name} = {json.dumps(list(members))}\n" for name, members in (processes or {}).items()
    )
    layout = f"[processes]\n{groups}" if groups else ""
    text = f"""
rig_id = "test"
rig = "{rig}"
{security}
{layout}
[zenoh]
{zenoh}
connect = ["tcp/127.0.0.1:{port}"]
[timing]
mode = "{timing}"
rate_hz = {rate}
{timing_extra}
[supervisor]
zeroing_speed_rpm = 150.0
{timeouts}
state_file = "{directory / "supervisor-state.json"}"
{supervisor_extra}
[logger]
directory = "{directory / "runs"}"
{extra}
"""
    path = directory / "rig.toml"
    path.write_text(text)
    return path


#: The stall watch's real-time priority: above the rig's processes (``REALTIME_PRIORITY``
#: of ``pendulab.services._runtime``, 10), so that only the machine can keep it waiting.
STALL_WATCH_PRIORITY = 20
#: The faults a stall of the loop's process gives (the supervisor's and the acquisition's
#: words): what a stall of the whole machine latches too.
STALL_FAULTS = ("state stale", "outputs held", "no actuator command", "answers readings")


class HostStalls:
    """A thread that notes when this machine kept it from running (a context manager).

    It asks to wake every millisecond at a real-time priority above the rig's; a wake-up
    later than ``threshold_s`` is a stall of the machine itself (a virtual machine's
    processor taken away, the kernel busy), which no priority of the rig's processes
    gets round. Where a real-time priority is refused, ``reliable`` is False: the rig's
    own processes could then be what delays it, and nothing it saw excuses a fault.
    """

    def __init__(self, threshold_s: float = 0.015) -> None:
        self.threshold_s = threshold_s
        self.reliable = False
        self.stalls: list[tuple[float, float]] = []  # (monotonic time it woke, late by [s])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="host-stalls", daemon=True)

    def _watch(self) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(STALL_WATCH_PRIORITY))
            self.reliable = True
        except (PermissionError, OSError):
            pass
        while not self._stop.is_set():
            asked = time.monotonic() + 0.001
            time.sleep(0.001)
            now = time.monotonic()
            if now - asked > self.threshold_s:
                self.stalls.append((now, now - asked))

    def __enter__(self) -> HostStalls:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def longest_since(self, t0: float) -> float:
        """The longest stall that ended after ``t0`` [s] (0 when none)."""
        return max((late for t, late in self.stalls if t >= t0), default=0.0)

    def excuses(self, status: m.Status | None, t0: float) -> float:
        """The stall since ``t0`` [s] that explains ``status``'s latch, else 0.

        Only a latch with a stall's words (:data:`STALL_FAULTS`), after this watch itself
        saw the machine stand still longer than its threshold at its real-time priority:
        the rig latched as it must, and a test of the operator's journey may re-arm once.
        """
        stalled = self.longest_since(t0)
        if (
            status is None or status.armed or not self.reliable or stalled <= self.threshold_s
            or not any(words in status.fault for words in STALL_FAULTS)
        ):  # fmt: skip
            return 0.0
        return stalled


@dataclass
class Recorder:
    """Keeps decoded messages of one key as they arrive (on Zenoh's thread)."""

    expected: type[m.Message]
    maxlen: int = 200_000
    items: deque[tuple[m.Header, Any, float]] = field(default_factory=deque)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            header, body = m.decode(sample.payload.to_bytes(), self.expected)
        except m.MessageError:
            return
        with self.lock:
            self.items.append((header, body, time.monotonic()))
            if len(self.items) > self.maxlen:
                self.items.popleft()

    def last(self) -> Any | None:
        with self.lock:
            return self.items[-1][1] if self.items else None

    def since(self, t0: float) -> list[Any]:
        """The messages that arrived here at or after ``t0`` (this process's clock)."""
        with self.lock:
            return [b for _, b, t in self.items if t >= t0]

    def published(self, t0: float, t1: float) -> list[tuple[m.Header, Any]]:
        """The messages whose publisher stamped them in ``[t0, t1)`` (its monotonic
        clock, the same as this process's on one machine), with their headers.

        Unlike :meth:`since` this does not depend on when they arrived here: on a
        loaded machine this process receives tens of ticks behind, and not every key
        equally far behind at the moment a window opens.
        """
        with self.lock:
            return [(h, b) for h, b, _ in self.items if t0 <= h.t < t1]


class RigProcesses:
    """The rig's services as child processes, and a client session to talk to them."""

    def __init__(
        self, tmp: Path, *, rig: str = "hbridge", timing: str = "lockstep",
        services: Iterable[str] = CORE, extra_config: str = "", supervisor_extra: str = "",
        rate: float | None = None, secure: bool = False, operators: Iterable[str] = (),
        timing_extra: str = "", processes: dict[str, tuple[str, ...]] | None = None,
    ) -> None:  # fmt: skip
        """``secure``: the secure profile. Credentials are generated (with the extra
        ``operators``), a router process (``python -m pendulab.wire.security router``)
        enforces them, every service connects as itself, and the test's session is the
        ``cli`` operator. ``processes``: which services share a process (as
        ``[processes]``, e.g. :data:`LAYOUTS`); ``procs`` is keyed by process then, and
        :meth:`start` and :meth:`kill` take a service's name or its process's."""
        self.tmp = tmp
        self.rig = rig
        self.port = free_port()
        self.secure = secure
        self.services = list(services)
        self.groups = {
            name: tuple(m for m in members if m in self.services)
            for name, members in (processes or {}).items()
        }
        self.groups = {name: members for name, members in self.groups.items() if members}
        self.config = write_config(
            tmp, rig=rig, port=self.port, timing=timing, extra=extra_config,
            supervisor_extra=supervisor_extra, rate=rate, secure=secure,
            timing_extra=timing_extra, processes=self.groups,
        )  # fmt: skip
        self.keys = RigKeys("test")
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.router: subprocess.Popen[bytes] | None = None
        if secure:
            from pendulab.app.launcher import router_command, wait_for_listener
            from pendulab.wire import config as config_mod
            from pendulab.wire import security

            self.credentials = tmp / "credentials"
            security.generate(self.credentials)
            for name in operators:
                security.add_identity(self.credentials, name)
            log = open(tmp / "router.log", "ab")  # noqa: SIM115 - owned by the child
            self.router = subprocess.Popen(
                router_command(self.config), stdout=log, stderr=subprocess.STDOUT, cwd=tmp,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )  # fmt: skip
            problem = wait_for_listener(f"tcp/127.0.0.1:{self.port}", self.router, 60.0)
            if problem:
                raise RuntimeError(f"router: {problem}:\n{self.log('router')}")
            cfg = config_mod.with_identity(config_mod.load(self.config), "cli")
            settings = cfg.zenoh
        else:
            settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{self.port}",))
        self.session = zenoh.open(settings.to_config())
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        # One sequence per key, as every publisher numbers its messages: the logger
        # counts gaps per key and source.
        self._seq: dict[str, int] = {}

    # -- processes -----------------------------------------------------------------------

    def process_of(self, name: str) -> str:
        """The process a service runs in (its own name when it runs alone)."""
        for group, members in self.groups.items():
            if name in members:
                return group
        return name

    def components(self, process: str) -> tuple[str, ...]:
        """The services a process runs."""
        return self.groups.get(process, (process,))

    def start(self, *names: str, wait: bool = True, timeout: float = 60.0) -> None:
        processes = list(dict.fromkeys(self.process_of(n) for n in names or self.services))
        components = [c for p in processes for c in self.components(p)]
        for name in processes:
            log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - owned by the child
            if name in self.groups:
                cmd = [
                    sys.executable, "-m", "pendulab.services.container", "--config",
                    str(self.config), "--components", ",".join(self.groups[name]),
                    "--name", name,
                ]  # fmt: skip
            else:
                cmd = [
                    sys.executable,
                    "-m",
                    f"pendulab.services.{name}",
                    "--config",
                    str(self.config),
                ]
            self.procs[name] = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=self.tmp,
                env={
                    **os.environ,
                    "PYTHONUNBUFFERED": "1",
                    **({"PENDULAB_IDENTITY": name} if self.secure else {}),
                },
            )
        if wait:
            self.wait_alive(components, timeout)
            if "supervisor" in components and self.process_of("estimator") in self.procs:
                # Ready for operator commands once the supervisor has seen a state.
                self.wait_for(
                    lambda: (st := self.status()) is not None and st.tick >= 0,
                    30,
                    "the supervisor's first state",
                )

    def wait_alive(self, names: Iterable[str], timeout: float = 60.0) -> None:
        names = set(names)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            alive = alive_services(self.session, self.keys.alive_all, timeout=0.5)
            if names <= alive:
                return
            for name in names:
                process = self.process_of(name)
                proc = self.procs.get(process)
                if proc is not None and proc.poll() is not None:
                    raise RuntimeError(
                        f"{process} exited with {proc.returncode}:\n{self.log(process)}"
                    )
            time.sleep(0.1)
        raise TimeoutError(f"services not alive after {timeout} s: {names - alive}")

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Signal the process of service (or process) ``name`` and wait for its exit."""
        proc = self.procs[self.process_of(name)]
        proc.send_signal(sig)
        proc.wait(timeout=10)

    def log(self, name: str) -> str:
        path = self.tmp / f"{self.process_of(name)}.log"
        return path.read_text(errors="replace")[-4000:] if path.exists() else ""

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        self.session.close()
        if self.router is not None and self.router.poll() is None:
            self.router.send_signal(signal.SIGTERM)
            try:
                self.router.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.router.kill()
                self.router.wait(timeout=5)

    def __enter__(self) -> RigProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- talking to the rig ----------------------------------------------------------------

    def record(self, key: str, expected: type[m.Message]) -> Recorder:
        rec = Recorder(expected)
        self._subs.append(self.session.declare_subscriber(key, rec))
        return rec

    def _publisher(self, key: str) -> Any:
        """A publisher on ``key`` that some subscriber already matches (one per key)."""
        if key not in self._pubs:
            self._pubs[key] = matched_publisher(self.session, key)
        return self._pubs[key]

    def put(self, key: str, body: m.Message) -> None:
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        self._publisher(key).put(m.encode(body, seq=seq, src="test-operator"))

    def put_raw(self, key: str, payload: bytes) -> None:
        self._publisher(key).put(payload)

    def operator(self, command: str, body: m.Message) -> None:
        self.put(self.keys.operator(command), body)

    def get(self, key: str, expected: type[m.Message], timeout: float = 2.0) -> Any | None:
        for _, payload in query_latest(self.session, key, timeout=timeout):
            try:
                return m.decode(payload, expected)[1]
            except m.MessageError:
                continue
        return None

    def status(self) -> m.Status | None:
        return self.get(self.keys.status, m.Status)

    def wait_for(
        self, predicate: Callable[[], bool], timeout: float, what: str, interval: float = 0.05
    ) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(interval)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def health(self, service: str) -> m.Health | None:
        return self.get(self.keys.health(service), m.Health)


# -- rig states the tests start from ---------------------------------------------------

TRAVEL = (0.50, 0.40)  # the emulated rig's default carriage travel [m]


def prezeroed(
    tmp: Path, start: tuple[float, float], angle_deg: float, *, held: bool = False
) -> str:
    """A supervisor state file as zeroing leaves it, for a rig that powered up here.

    The encoders read zero at power-up, so the rig's centre is at minus the start
    position and the hanging pendulum at minus the start angle. The file does not say
    it was left by a clean stop, so the supervisor restores it latched, as after a crash.
    """
    saved = {
        "mode": "idle",
        "zeroing_speed_rpm": 150.0,
        "setpoint": [0.0, 0.0],
        "epoch": None,
        "zeroing": {
            "origin": [-start[0], -start[1]],
            "axis_lengths": list(TRAVEL),
            "pendulum_zero": -math.radians(angle_deg),
        },
    }
    (tmp / "supervisor-state.json").write_text(json.dumps(saved))
    return (
        f"[acquisition]\nstart_x = {start[0]}\nstart_y = {start[1]}\n"
        f"start_angle_deg = {angle_deg}\nhold_pendulum = {str(held).lower()}\n"
    )


def rearm_and_enter(rig: RigProcesses, mode: str) -> None:
    """Re-arm the rig and enter ``mode`` (waiting for the supervisor to say so)."""
    rig.wait_for(lambda: rig.status() is not None, 30, "supervisor status")
    rig.operator("rearm", m.OperatorRearm())
    rig.wait_for(lambda: rig.status().armed, 10, "re-armed")
    rig.operator("mode", m.OperatorMode(mode=mode))
    try:
        rig.wait_for(lambda: rig.status().mode == mode, 30, f"mode {mode}")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; status {rig.status()}") from None
