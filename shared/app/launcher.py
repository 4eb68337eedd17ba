"""The launcher behind ``pendulab up``: start the rig's services, watch them, restart them.

The launcher is the rig's supervisor script. It starts the processes of a deployment
configuration (each service alone, or several components sharing a process as its
``[processes]`` groups say, :func:`pendulab.wire.config.process_layout`), opens the Zenoh
session the services connect to (the hub), follows every component's liveliness token
and health messages, prints a status line per process and per component every few
seconds, restarts a process that crashed, and stops everything on Ctrl-C or SIGTERM.

It is split like the rest of pendulab:

* the core is plain code with explicit times and no processes or Zenoh. The restart
  policy and the status lines live in :mod:`pendulab.app.supervision`:
  :class:`~pendulab.app.supervision.RestartPolicy` (exponential back-off),
  :class:`~pendulab.app.supervision.ServiceRecord` (one service's state machine, fed
  with events and asked what is due) and
  :func:`~pendulab.app.supervision.format_status`; the configuration helpers
  (:func:`plan_services` and the command lines of the processes) stay here;
* the shell, :class:`Launcher`, owns the child processes and the Zenoh session and
  runs a 20 Hz loop that feeds the records and carries out what they ask for.

Restart detection: a process has failed when it exits, when it has run for
:attr:`~pendulab.app.supervision.Timeouts.ready_timeout` without all its components
declaring their liveliness tokens, or when one of its tokens has been gone for
:attr:`~pendulab.app.supervision.Timeouts.liveliness_grace` while the process still
runs (hung, stopped, or cut off from the network). A failed process is terminated if
need be and started again after the back-off delay.

The names that moved to :mod:`pendulab.app.supervision` can still be read from here
for one release, with a :class:`DeprecationWarning`.

Besides the services it may run two processes of no Zenoh liveliness of their own: the
secure profile's router, and an emulated I/O board (``[device] emulate = true`` with
``acquisition.backend = "serial"``: :mod:`pendulab.app.device_emulator` on a
pseudo-terminal linked at ``acquisition.port``), started before the services and
waited for until its link is there, restarted with the same back-off when it dies, and
stopped after the services.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any, TextIO

import zenoh

# Also the launcher's names, as they were before they moved (users' scripts call them).
from pendulab._compat import moved_names
from pendulab.app.deployment import DEFAULT_CONFIGS as DEFAULT_CONFIGS
from pendulab.app.deployment import client_settings as client_settings
from pendulab.app.deployment import load_config as load_config
from pendulab.app.deployment import repository_root as repository_root
from pendulab.app.deployment import resolve_config_path as resolve_config_path
from pendulab.app.deployment import zenoh_error_text as zenoh_error_text
from pendulab.app.supervision import (
    Action,
    ActionKind,
    Phase,
    RestartPolicy,
    ServiceRecord,
    Timeouts,
    describe_exit,
    format_status,
)
from pendulab.wire import config as config_mod
from pendulab.wire import messages
from pendulab.wire.bus import ZenohSettings, alive_services
from pendulab.wire.config import ConfigError, RigConfig
from pendulab.wire.keys import RigKeys

#: How often the launcher's loop looks at its children and its inbox [s].
POLL_INTERVAL = 0.05


# ------------------------------------------------------------------ configuration help


def service_module(name: str) -> str:
    """The module a service runs as."""
    return f"pendulab.services.{name}"


def module_exists(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def plan_services(
    configured: Sequence[str],
    only: Sequence[str] | None = None,
    exists: Callable[[str], bool] = lambda name: module_exists(service_module(name)),
) -> tuple[list[str], list[str]]:
    """Which services to start, and which to skip because their module is missing.

    Parameters
    ----------
    configured : sequence of str
        The configuration's ``services``.
    only : sequence of str, optional
        ``--only``: a subset of ``configured``.
    exists : callable
        Whether a service's module exists.

    Raises
    ------
    ConfigError
        ``only`` names a service the configuration does not list.
    """
    chosen = list(configured)
    if only is not None:
        unknown = [s for s in only if s not in configured]
        if unknown:
            raise ConfigError(
                f"--only: {', '.join(unknown)} not in the configuration's services "
                f"({', '.join(configured) or 'none'})"
            )
        chosen = [s for s in configured if s in only]
    start = [s for s in chosen if exists(s)]
    skipped = [s for s in chosen if s not in start]
    return start, skipped


def parse_only(text: str | None) -> list[str] | None:
    """``--only s1,s2`` as a list (``None`` when not given)."""
    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ConfigError("--only needs at least one service name")
    return names


def hub_settings(cfg: RigConfig) -> ZenohSettings:
    """The launcher's own Zenoh session.

    In peer mode the launcher is the hub: it listens on the endpoints the services
    connect to, and they find each other through it. With a router (client mode) it
    joins like a service; in the secure profile as the read-only ``launcher`` identity.

    Raises
    ------
    ConfigError
        Secure profile without the launcher's credentials.
    """
    if cfg.security.enabled:
        return config_mod.with_identity(cfg, "launcher").zenoh
    if cfg.zenoh.mode == "peer" and cfg.zenoh.connect:
        return ZenohSettings(
            mode="peer", listen=cfg.zenoh.connect, multicast_scouting=cfg.zenoh.multicast_scouting
        )
    return cfg.zenoh


def child_command(
    name: str,
    config_path: Path,
    timing: str | None = None,
    components: Sequence[str] | None = None,
) -> list[str]:
    """The command line of one process: a service, or a container of ``components``."""
    if components is not None and tuple(components) != (name,):
        cmd = [
            sys.executable, "-m", "pendulab.services.container", "--config",
            str(config_path), "--components", ",".join(components), "--name", name,
        ]  # fmt: skip
    else:
        cmd = [sys.executable, "-m", service_module(name), "--config", str(config_path)]
    if timing is not None:
        cmd += ["--timing", timing]
    return cmd


def device_command(config_path: Path, timing: str | None = None) -> list[str]:
    """The command line of an emulated I/O board (:mod:`pendulab.app.device_emulator`)."""
    cmd = [sys.executable, "-m", "pendulab.app.device_emulator", "--config", str(config_path)]
    if timing is not None:
        cmd += ["--timing", timing]
    return cmd


def link_is_up(port: str) -> bool:
    """An emulated board's link is there and leads to its pseudo-terminal."""
    return os.path.islink(port) and os.path.exists(port)


#: How long the launcher waits for an emulated board's link at its start [s] (the first
#: start compiles the plant: seconds on a loaded machine).
DEVICE_READY_TIMEOUT = 60.0


def router_command(config_path: Path) -> list[str]:
    """The command line of the secure profile's router (:mod:`pendulab.wire.security`)."""
    return [sys.executable, "-m", "pendulab.wire.security", "router", "--config", str(config_path)]


def wait_for_listener(endpoint: str, process: subprocess.Popen[bytes], timeout: float) -> str:
    """Wait until a TCP endpoint accepts connections; ``""`` then, else what went wrong."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        time.sleep(1.0)  # cannot probe it: give the router a moment
        return ""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            return describe_exit(process.returncode)
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.5):
                return ""
        except OSError:
            time.sleep(POLL_INTERVAL)
    return f"not listening on {endpoint} after {timeout:g} s"


# ----------------------------------------------------------------------------- shell


@dataclass
class _Child:
    """A running service process and its log file."""

    process: subprocess.Popen[bytes]
    log: IO[bytes]


class Launcher:
    """Starts, watches, restarts and stops the services of one rig.

    Parameters
    ----------
    cfg : RigConfig
    config_path : Path
        Absolute path of the configuration, handed to every service.
    services : sequence of str
        The services to run, in processes as the configuration's ``[processes]``
        groups them (:func:`pendulab.wire.config.process_layout`).
    log_dir : Path
        Where ``<process>.log`` files go.
    timing : str, optional
        ``--timing`` passed on to every service.
    restart : bool
        Restart failed services.
    status_every : float
        Period of the status lines [s].
    policy, timeouts
        See :class:`RestartPolicy`, :class:`Timeouts`.
    out : text stream
        Where status lines and events go.
    """

    def __init__(
        self,
        cfg: RigConfig,
        config_path: Path,
        services: Sequence[str],
        *,
        log_dir: Path,
        timing: str | None = None,
        restart: bool = True,
        status_every: float = 5.0,
        policy: RestartPolicy | None = None,
        timeouts: Timeouts | None = None,
        out: TextIO | None = None,
    ) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.keys = RigKeys(cfg.rig_id)
        self.log_dir = log_dir
        self.timing = timing
        self.status_every = status_every
        self.out = out if out is not None else sys.stdout
        policy = policy or RestartPolicy()
        self.timeouts = timeouts or Timeouts()
        self.records = {
            name: ServiceRecord(
                name, policy=policy, timeouts=self.timeouts, restart=restart, components=members
            )
            for name, members in config_mod.process_layout(cfg, services)
        }
        #: The process record of each component.
        self._owner = {c: r for r in self.records.values() for c in r.components}
        self._children: dict[str, _Child] = {}
        # Zenoh delivers liveliness and health samples on its own threads; they reach
        # the loop through this queue as (kind, service, value, payload).
        self._events: queue.SimpleQueue[tuple[str, str, bool, bytes]] = queue.SimpleQueue()
        self._signals = 0
        self._signal_name = ""
        self._quiet = False
        self._strangers: set[str] = set()
        self._session: zenoh.Session | None = None
        self._router: _Child | None = None
        # Consecutive router failures, reset once it stayed up (as for the services).
        self._router_failures = 0
        self._router_started_at = 0.0
        self._router_restart_at: float | None = None
        #: The emulated I/O board, when the deployment asks for one and runs the
        #: acquisition (the board's path is the acquisition's port).
        self.emulate_device = cfg.device.emulate and "acquisition" in self._owner
        self.device_port = config_mod.serial_port(cfg) if self.emulate_device else ""
        self._device: _Child | None = None
        self._device_failures = 0
        self._device_starts = 0
        self._device_started_at = 0.0
        self._device_restart_at: float | None = None
        self._policy = policy

    # -- reporting -----------------------------------------------------------------------

    def say(self, text: str) -> None:
        """Write one time-stamped line."""
        self._write(f"{time.strftime('%H:%M:%S')} {text}")

    def _write(self, line: str) -> None:
        if self._quiet:
            return
        try:
            print(line, file=self.out, flush=True)
        except (OSError, ValueError):
            # The reader went away (closed pipe or terminal): carry on silently, above
            # all through the shutdown, which must still stop every service.
            self._quiet = True

    def log_path(self, name: str) -> Path:
        """The log file of a service."""
        return self.log_dir / f"{name}.log"

    # -- main ----------------------------------------------------------------------------

    def run(self) -> int:
        """Run until SIGINT, SIGTERM or SIGHUP; return the exit status."""
        try:
            settings = hub_settings(self.cfg)
        except ConfigError as exc:
            print(f"pendulab up: error: {exc}", file=sys.stderr)
            return 2
        if self.cfg.security.enabled:
            problem = self._start_router()
            if problem:
                print(
                    f"pendulab up: error: the router did not start ({problem}); "
                    f"log {self.log_path('router')}",
                    file=sys.stderr,
                )
                self._stop_router()
                return 1
        try:
            session = zenoh.open(settings.to_config())
        except zenoh.ZError as exc:
            self._stop_router()
            where = ", ".join(settings.listen or settings.connect) or "Zenoh"
            print(
                f"pendulab up: error: cannot open the hub on {where}: {zenoh_error_text(exc)} "
                "(is another `pendulab up` running?)",
                file=sys.stderr,
            )
            return 1
        previous = {
            sig: signal.signal(sig, self._on_signal)
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        }
        subscriptions: list[Any] = []
        try:
            with session:
                self._session = session
                # Two acquisitions on one rig would fight over the hardware: refuse to
                # start a service that something else already runs.
                already = alive_services(session, self.keys.alive_all, timeout=0.5)
                clash = sorted(already & set(self._owner))
                if clash:
                    print(
                        f"pendulab up: error: {', '.join(clash)} already alive on "
                        f"{self.keys.prefix}: another launcher or stray services run",
                        file=sys.stderr,
                    )
                    return 1
                subscriptions.append(
                    session.liveliness().declare_subscriber(
                        self.keys.alive_all, self._on_token, history=True
                    )
                )
                subscriptions.append(
                    session.declare_subscriber(self.keys.health_all, self._on_health)
                )
                self._announce(settings)
                try:
                    if self.emulate_device:
                        # Before the acquisition, which opens its port at start.
                        self._start_device(wait=True)
                    self._start_logger_first()
                    self._loop()
                finally:
                    self._stop_all()
                    self._stop_device()
                    for sub in subscriptions:
                        with contextlib.suppress(Exception):
                            sub.undeclare()
                    self._session = None
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self._stop_router()
        self.say("all services stopped")
        return 0

    # -- the secure profile's router -------------------------------------------------------

    def _start_router(self) -> str:
        """Start the router and wait for it to listen; ``""`` or what went wrong."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path("router"), "ab")  # noqa: SIM115 - closed in _stop_router
        cmd = router_command(self.config_path)
        log.write(
            f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pendulab up: {' '.join(cmd)}\n".encode()
        )
        log.flush()
        try:
            process = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
            )  # fmt: skip
        except OSError as exc:
            log.close()
            return str(exc)
        self._router = _Child(process, log)
        self._router_started_at = time.monotonic()
        problem = wait_for_listener(self.cfg.zenoh.connect[0], process, 30.0)
        if not problem:
            self.say(f"router: started (pid {process.pid}), log {self.log_path('router')}")
        return problem

    def _watch_router(self, now: float) -> None:
        """Restart the router if it died (the clients reconnect to it)."""
        router = self._router
        if router is None or router.process.poll() is None:
            return
        if self._router_restart_at is None:
            code = router.process.returncode
            policy = RestartPolicy()
            if now - self._router_started_at >= policy.stable_after:
                self._router_failures = 0
            self._router_failures += 1
            delay = policy.delay(self._router_failures)
            self.say(f"router: died ({describe_exit(code)}); restarting in {delay:.1f} s")
            self._router_restart_at = now + delay
        elif now >= self._router_restart_at:
            router.log.close()
            self._router_restart_at = None
            problem = self._start_router()
            if problem:
                self.say(f"router: restart failed ({problem})")

    def _stop_router(self) -> None:
        router, self._router = self._router, None
        if router is None:
            return
        if router.process.poll() is None:
            router.process.send_signal(signal.SIGTERM)
            try:
                router.process.wait(timeout=self.timeouts.stop_timeout)
            except subprocess.TimeoutExpired:
                router.process.kill()
                router.process.wait(timeout=5.0)
            self.say(f"router: stopped ({describe_exit(router.process.returncode)})")
        router.log.close()

    # -- the emulated I/O board ------------------------------------------------------------

    def _start_device(self, *, wait: bool) -> str:
        """Start the emulated board; with ``wait``, until its link is up. ``""`` or what
        went wrong."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        port = self.device_port
        if os.path.islink(port):
            # Left by a board that was killed: a dead pseudo-terminal, or by now another
            # one's. The new board makes its own.
            with contextlib.suppress(OSError):
                os.unlink(port)
        log = open(self.log_path("device"), "ab")  # noqa: SIM115 - closed in _stop_device
        cmd = device_command(self.config_path, self.timing)
        log.write(
            f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pendulab up: {' '.join(cmd)}\n".encode()
        )
        log.flush()
        try:
            process = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
            )  # fmt: skip
        except OSError as exc:
            log.close()
            self._device_failed(time.monotonic(), f"could not be started ({exc})")
            return str(exc)
        self._device = _Child(process, log)
        self._device_started_at = time.monotonic()
        self._device_starts += 1
        verb = "started" if self._device_starts == 1 else "restarted"
        mode = self.cfg.device.mode or self.timing or self.cfg.timing.mode
        self.say(
            f"device: {verb} (pid {process.pid}, emulated {self.cfg.rig} board at {port}, "
            f"{mode}, {self.cfg.device.core} core), log {self.log_path('device')}"
        )
        if not wait:
            return ""
        deadline = time.monotonic() + DEVICE_READY_TIMEOUT
        while not link_is_up(port):
            if process.poll() is not None:
                problem = describe_exit(process.returncode)
                self.say(f"device: {problem} before its link was up; log {self.log_path('device')}")
                return problem
            if self._signals:
                return "stopping"
            if time.monotonic() >= deadline:
                took = time.monotonic() - self._device_started_at
                problem = f"no link at {port} after {took:.0f} s"
                self.say(f"device: {problem}; starting the services anyway")
                return problem
            time.sleep(POLL_INTERVAL)
        self.say(f"device: link {port} up after {time.monotonic() - self._device_started_at:.1f} s")
        return ""

    def _device_failed(self, now: float, what: str) -> None:
        """The board died or could not be started: its restart, after the back-off."""
        policy = self._policy
        if now - self._device_started_at >= policy.stable_after:
            self._device_failures = 0
        self._device_failures += 1
        delay = policy.delay(self._device_failures)
        self.say(f"device: {what}; restarting in {delay:.1f} s")
        self._device_restart_at = now + delay

    def _watch_device(self, now: float) -> None:
        """Restart the emulated board if it died (the acquisition reconnects by itself)."""
        if not self.emulate_device:
            return
        device = self._device
        if device is not None and device.process.poll() is None:
            return
        if self._device_restart_at is None:
            if device is not None:
                self._device_failed(now, f"died ({describe_exit(device.process.returncode)})")
        elif now >= self._device_restart_at:
            if device is not None:
                device.log.close()
            self._device = None
            self._device_restart_at = None
            self._start_device(wait=False)

    def _stop_device(self) -> None:
        device, self._device = self._device, None
        if device is None:
            return
        if device.process.poll() is None:
            device.process.send_signal(signal.SIGTERM)
            try:
                device.process.wait(timeout=self.timeouts.stop_timeout)
            except subprocess.TimeoutExpired:
                device.process.kill()
                device.process.wait(timeout=5.0)
            self.say(f"device: stopped ({describe_exit(device.process.returncode)})")
        device.log.close()

    def _device_status(self, now: float) -> str:
        """The emulated board's line in the status."""
        device = self._device
        restarts = f"restarts {max(0, self._device_starts - 1)}"
        if device is None or device.process.poll() is not None:
            return f"device  down  {restarts}"
        up = "link up" if link_is_up(self.device_port) else "no link"
        return (
            f"device  running  pid {device.process.pid}  up {now - self._device_started_at:.0f} s"
            f"  {up} at {self.device_port}  {restarts}"
        )

    def _announce(self, settings: ZenohSettings) -> None:
        hub = ", ".join(settings.listen) if settings.listen else "none (joining as a service)"
        if self.cfg.security.enabled:
            hub = f"router on {', '.join(settings.connect)} (secure profile)"
        self.say(
            f"rig {self.cfg.rig_id} ({self.cfg.rig}), config {self.config_path}, "
            f"hub {hub}, timing {self.timing or self.cfg.timing.mode}"
        )
        self.say(f"service logs in {self.log_dir}/<service>.log")

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        # Runs between bytecodes of the main thread: only note it; the loop acts on it.
        self._signals += 1
        self._signal_name = signal.Signals(signum).name

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self._events.put(("token", name, sample.kind == zenoh.SampleKind.PUT, b""))

    def _on_health(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self._events.put(("health", name, True, sample.payload.to_bytes()))

    def _start_logger_first(self) -> None:
        """Start the logger and wait for it, so that the log holds the run from tick 0."""
        record = self._owner.get("logger")
        if record is None:
            return
        now = time.monotonic()
        action = record.due(now)
        if action is not None:
            self._act(record, action, now)
        deadline = now + 30.0
        while not self._signals and time.monotonic() < deadline:
            now = time.monotonic()
            self._reap(record, now)
            self._drain_events(now)
            if record.phase is Phase.ALIVE or record.phase is not Phase.STARTING:
                return
            time.sleep(POLL_INTERVAL)

    def _loop(self) -> None:
        next_status = time.monotonic() + self.status_every
        while not self._signals:
            now = time.monotonic()
            self._watch_router(now)
            self._watch_device(now)
            for record in self.records.values():
                self._reap(record, now)
            self._drain_events(now)
            for record in self.records.values():
                action = record.due(now)
                if action is not None:
                    self._act(record, action, now)
            if now >= next_status:
                self._print_status(now)
                next_status = now + self.status_every
            time.sleep(POLL_INTERVAL)

    def _print_status(self, now: float) -> None:
        alive = sum(r.phase is Phase.ALIVE for r in self.records.values())
        self.say(f"status: {alive}/{len(self.records)} alive")
        for line in format_status(self.records.values(), now):
            self._write(f"  {line}")
        if self.emulate_device:
            self._write(f"  {self._device_status(now)}")

    # -- events --------------------------------------------------------------------------

    def _drain_events(self, now: float) -> None:
        while True:
            try:
                kind, name, present, payload = self._events.get_nowait()
            except queue.Empty:
                return
            record = self._owner.get(name)
            if kind == "health":
                if record is not None:
                    try:
                        _, health = messages.decode(payload, messages.Health)
                    except messages.MessageError:
                        continue
                    record.record_health(health, now, name)
                continue
            if record is None:
                if present and name not in self._strangers:
                    self._strangers.add(name)
                    self.say(f"{name}: alive, but not started by this launcher")
                continue
            changed = record.component_token(name, present, now)
            if changed and present:
                took = now - (record.started_at or now)
                inside = ""
                if record.components != (record.name,):
                    inside = f": {', '.join(record.components)}"
                self.say(
                    f"{record.name}: alive (pid {record.pid}, ready after {took:.1f} s){inside}"
                )
                if "dashboard" in record.components:
                    dash = self.cfg.dashboard
                    self.say(f"dashboard: open http://{dash.host}:{dash.port}/")
            elif changed:
                self.say(f"{name}: liveliness lost while pid {record.pid} still runs")

    def _reap(self, record: ServiceRecord, now: float) -> None:
        child = self._children.get(record.name)
        if child is None:
            return
        code = child.process.poll()
        if code is None:
            return
        del self._children[record.name]
        child.log.close()
        was_stopping = record.phase is Phase.STOPPING
        uptime = now - (record.started_at or now)
        delay = record.exited(code, now)
        verb = "stopped" if was_stopping else "died"
        what = f"{record.name}: {verb} ({describe_exit(code)}) after {uptime:.1f} s"
        if delay is None:
            self.say(f"{what}; not restarting (--no-restart); log {self.log_path(record.name)}")
        else:
            self.say(f"{what}; restarting in {delay:.1f} s; log {self.log_path(record.name)}")

    # -- actions -------------------------------------------------------------------------

    def _act(self, record: ServiceRecord, action: Action, now: float) -> None:
        if action.kind is ActionKind.START:
            self._start(record, now)
        elif action.kind is ActionKind.TERMINATE:
            if record.phase is Phase.LOST and self._tokens_present(record):
                # The subscriber's view can lag a token that came back: ask before killing.
                record.token_appeared(now)
                self.say(f"{record.name}: liveliness back (pid {record.pid})")
                return
            self.say(f"{record.name}: {action.reason}; terminating pid {record.pid}")
            self._signal_child(record.name, signal.SIGTERM)
            record.stop_requested(now)
        else:
            self.say(f"{record.name}: {action.reason}; killing pid {record.pid}")
            self._signal_child(record.name, signal.SIGKILL)
            record.stop_requested(now)

    def _tokens_present(self, record: ServiceRecord) -> bool:
        if self._session is None:
            return False
        try:
            alive = alive_services(self._session, self.keys.alive_all, timeout=0.5)
        except zenoh.ZError:
            return False
        if set(record.components) <= alive:
            record.present |= set(record.components)
            return True
        return False

    def _start(self, record: ServiceRecord, now: float) -> None:
        name = record.name
        cmd = child_command(name, self.config_path, self.timing, record.components)
        log: IO[bytes] | None = None
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log = open(self.log_path(name), "ab")  # noqa: SIM115 - closed when reaped
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            log.write(f"--- {stamp} pendulab up: {' '.join(cmd)}\n".encode())
            log.flush()
            process = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self._child_env(name),
                # Its own session: Ctrl-C in the terminal reaches only the launcher, which
                # then stops the services in order instead of racing them.
                start_new_session=True,
            )
        except OSError as exc:
            if log is not None:
                log.close()
            delay = record.exited(None, now)
            retry = "" if delay is None else f"; retrying in {delay:.1f} s"
            self.say(f"{name}: could not be started ({exc}){retry}")
            return
        assert log is not None  # opened before Popen, which succeeded
        self._children[name] = _Child(process, log)
        first = record.starts == 0
        record.started(process.pid, now)
        if first:
            self.say(f"{name}: started (pid {process.pid}), log {self.log_path(name)}")
        else:
            self.say(f"{name}: restarted (pid {process.pid}, restart {record.restarts})")

    def _child_env(self, name: str) -> dict[str, str]:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if self.cfg.security.enabled:
            env[config_mod.IDENTITY_ENV] = name  # each service connects as itself
        return env

    def _signal_child(self, name: str, sig: signal.Signals) -> None:
        child = self._children.get(name)
        if child is None:
            return
        pid = child.process.pid
        # The process is gone already (it will be reaped on the next loop).
        with contextlib.suppress(ProcessLookupError):
            if sig is signal.SIGKILL:
                # The whole process group, so that nothing the service spawned survives.
                os.killpg(pid, signal.SIGKILL)
            else:
                child.process.send_signal(sig)
                # A stopped process (SIGSTOP, a debugger) acts on SIGTERM only once resumed.
                child.process.send_signal(signal.SIGCONT)

    def _stop_all(self) -> None:
        """SIGTERM every child, wait up to the stop timeout, SIGKILL what remains."""
        running = {n: c for n, c in self._children.items() if c.process.poll() is None}
        if running:
            cause = self._signal_name or "launcher exiting"
            self.say(f"{cause}: stopping {len(running)} service(s) with SIGTERM")
        for name in running:
            self._signal_child(name, signal.SIGTERM)
        stop_timeout = self.timeouts.stop_timeout
        deadline = time.monotonic() + stop_timeout
        signals_at_start = self._signals
        while time.monotonic() < deadline and self._signals <= signals_at_start:
            if all(c.process.poll() is not None for c in running.values()):
                break
            time.sleep(POLL_INTERVAL)
        for name, child in running.items():
            if child.process.poll() is None:
                self.say(f"{name}: still running after SIGTERM; SIGKILL")
                self._signal_child(name, signal.SIGKILL)
        for name, child in self._children.items():
            try:
                code = child.process.wait(timeout=stop_timeout + 5.0)
            except subprocess.TimeoutExpired:
                code = None
                self.say(f"{name}: pid {child.process.pid} did not exit after SIGKILL")
            child.log.close()
            if name in running and code is not None:
                self.say(f"{name}: stopped ({describe_exit(code)})")
        self._children.clear()


def up(
    *,
    config: str | None,
    rig: str | None,
    timing: str | None = None,
    restart: bool = True,
    only: str | None = None,
    log_dir: str | None = None,
    status_every: float = 5.0,
    liveliness_grace: float | None = None,
) -> int:
    """``pendulab up``: load the configuration, plan the services, run the launcher.

    Raises
    ------
    ConfigError
        Missing or invalid configuration, or a bad option.
    """
    if not status_every > 0:
        raise ConfigError(f"--status-every must be positive, got {status_every}")
    if liveliness_grace is not None and not liveliness_grace >= 0:
        raise ConfigError(f"--liveliness-grace must be >= 0, got {liveliness_grace}")
    path, cfg = load_config(config, rig)
    services, skipped = plan_services(cfg.services, parse_only(only))
    for name in skipped:
        print(
            f"pendulab up: warning: skipping {name}: module {service_module(name)} "
            "does not exist yet",
            file=sys.stdout,
            flush=True,
        )
    if not services:
        raise ConfigError(f"{path}: no service to start")
    logs = Path(log_dir) if log_dir else Path(cfg.logger.directory) / "logs"
    timeouts = Timeouts() if liveliness_grace is None else Timeouts(liveliness_grace)
    launcher = Launcher(
        cfg,
        path,
        services,
        log_dir=logs.resolve(),
        timing=timing,
        restart=restart,
        status_every=status_every,
        timeouts=timeouts,
    )
    return launcher.run()


# ------------------------------------------------------------------- moved names

#: The public names that moved to :mod:`pendulab.app.supervision`. Those the launcher
#: uses itself are imported above and read from here without a warning; the others
#: reach :func:`__getattr__`.
_MOVED_TO_SUPERVISION = frozenset(
    {
        "HEALTH_STALE_AFTER",
        "RestartPolicy",
        "Timeouts",
        "Phase",
        "ActionKind",
        "Action",
        "ServiceRecord",
        "describe_exit",
        "format_dropped",
        "format_status",
    }
)


__getattr__ = moved_names(
    __name__, dict.fromkeys(_MOVED_TO_SUPERVISION, "pendulab.app.supervision")
)
