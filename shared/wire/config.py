"""Deployment configuration: one TOML file that every service and the launcher read.

A file in ``deploy/`` describes one rig on one Zenoh network::

    rig_id = "rig1"
    rig = "hbridge"                   # or "furuta"
    params = "hbridge-thesis"         # shipped set or parameter file
    services = ["acquisition", "estimator", "supervisor", "controller", "logger"]

    [zenoh]
    mode = "peer"                     # "client" with a router
    listen = ["tcp/127.0.0.1:7447"]   # the launcher's session; services connect to it
    connect = []

    [timing]
    mode = "realtime"                 # or "lockstep"
    rate_hz = 1000.0

    [processes]                       # which services share a process (optional)
    loop = ["acquisition", "estimator", "supervisor", "controller"]

    [acquisition]
    backend = "serial"                # a rig's I/O board (docs/hardware.md); or "emulated"
    port = "/dev/ttyACM0"             # ([device] emulate = true: an emulated board's link)

Every section and key is optional except ``rig``; unknown keys and wrong types are a
:class:`ConfigError` naming the key, never ignored. Command-line options of a service
override the file (the launcher uses that to hand each child the same settings).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pendulab.wire.bus import ZenohSettings
from pendulab.wire.keys import SERVICES, check_rig_id

#: In lockstep the watchdogs wait on the other services' pace, not on a motor's: their
#: limits are stretched by this factor so that a loaded machine's stalls (tens of ms
#: here, occasionally over 100 ms) do not trip them, while a dead service still does.
LOCKSTEP_TIMEOUT_SCALE = 100.0
#: In lockstep the supervisor waits at least this long [s] for a tick's request before it
#: goes on without it: its real-time wait (0.5 ms) stretched 100x is 50 ms, which a busy
#: machine (two test rigs on two cores) exceeds now and then, and three late ticks in a
#: row read as a silent controller. A dead controller still trips it, 3 ticks later.
LOCKSTEP_MIN_REQUEST_WAIT = 0.5


#: The acquisition's backends: the emulated rig in the process, a rig's I/O board on a
#: serial port (``pendulab.devices.serial_backend``, ``docs/hardware.md``), and the slot
#: of a DAQ card (not implemented).
BACKENDS = ("emulated", "serial", "daq")
#: The emulated board's firmware logics (``[device] core``), as
#: :data:`pendulab.devices.device.CORES` names them (this layer does not import that one).
DEVICE_CORES = ("python", "c")
#: The serial line's default rate (a USB CDC board ignores it): the budget of
#: ``docs/hardware.md`` says which rates carry which rig.
DEFAULT_BAUD = 921_600
#: The line rates accepted: from the slowest standard UART rate to USB full speed's 12 Mbit/s.
BAUD_RANGE = (300, 12_000_000)
#: The watchdog time a REARM frame carries is whole milliseconds in 16 bits.
DEVICE_WATCHDOG_MAX_MS = 65_535
#: Highest priority the kernel's workers may get for a serial port: below the rig's own
#: SCHED_FIFO 10 (``pendulab.services._runtime.REALTIME_PRIORITY``).
KERNEL_WORKERS_MAX_PRIORITY = 9


class ConfigError(ValueError):
    """A configuration file or option is wrong; the message names the key."""


@dataclass(frozen=True)
class TimingConfig:
    """How the loop is paced.

    ``realtime``: the acquisition ticks on the wall clock at ``rate_hz``.
    ``lockstep``: it advances one period when that period's actuator command arrives —
    deterministic, and as fast as the machine allows (tests, batch experiments), or no
    faster than ``target_realtime_rate`` times the wall clock.
    """

    mode: str = "realtime"
    rate_hz: float = 1000.0
    #: In lockstep, the fastest the emulated rig may run, as a multiple of real time
    #: (Drake's ``Simulator::set_target_realtime_rate``): 1 shows a lockstep run at its
    #: own speed in the dashboard, 0.2 lets a test that waits on the wall clock (a
    #: restart, a lapsing liveliness token) leave the machine's cores to others. Slower
    #: services slow it further, as ever, and a tick late on the target is not made up
    #: later. 0: as fast as the services answer. Real time ignores it (the wall clock
    #: paces the rig at ``rate_hz``), as does a board that paces itself.
    target_realtime_rate: float = 0.0
    #: Per-tick messages older than this (by their monotonic timestamp) are dropped as
    #: stale [ms]; 0 disables the check. Monotonic clocks are comparable between the
    #: processes of one machine only: set 0 when services run on several machines.
    max_message_age_ms: float = 1000.0
    #: What a subscriber that cannot keep up (a starved logger, a stopped process) costs.
    #: ``"drop"``: its own messages; the publishers never wait, and the loss shows as
    #: sequence gaps. ``"block"``: the rig's time; publishers wait for it (up to Zenoh's
    #: 5 s before it closes the link), nothing is lost, and the loop misses its ticks
    #: meanwhile. ``"auto"``: drop in real time, where a waiting publisher would hold
    #: the rig's outputs (the acquisition's watchdog runs in the thread that publishes),
    #: block in lockstep, where waiting only slows the simulated rig.
    congestion: str = "auto"

    @property
    def drops_late_subscribers(self) -> bool:
        """Whether publishers give up on a congested link instead of waiting."""
        if self.congestion == "auto":
            return self.mode == "realtime"
        return self.congestion == "drop"


@dataclass(frozen=True)
class AcquisitionConfig:
    """Hardware boundary settings.

    ``backend``: ``"emulated"`` (the rig emulated in the acquisition's process, set up by
    the keys below), ``"serial"`` (a rig's I/O board on ``port``, ``docs/hardware.md``;
    the emulation keys then do not apply, except to an emulated board the launcher
    starts, ``[device]``) or ``"daq"`` (a slot, not implemented).
    """

    backend: str = "emulated"
    #: No actuator command for this long -> 0 V, latched until re-armed [ms]. With the
    #: serial backend the board's own watchdog gets the same time (whole milliseconds).
    watchdog_ms: float = 20.0
    #: The I/O board's serial port (``backend = "serial"``): a device path such as
    #: ``/dev/ttyACM0``, or an emulated board's link; a relative path is relative to the
    #: configuration file.
    port: str = ""
    #: The serial line's rate [baud] (``backend = "serial"``; a USB CDC board ignores it).
    baud: int = DEFAULT_BAUD
    #: With ``backend = "serial"`` in real time: the SCHED_FIFO priority the acquisition
    #: gives the kernel's unbound workqueue workers while it runs, which hand the port's
    #: bytes to it (:mod:`pendulab.devices.kernel_workers`); below the rig's own 10, and
    #: 0 leaves them as they are. Needs the privilege the rig's real-time priority needs.
    kernel_workers_priority: int = 9
    #: Emulated rig's carriage travel between the limit switches [m] (H-bridge).
    travel_x: float = 0.50
    travel_y: float = 0.40
    #: Where the carriage is at power-up, from the travel centre [m].
    start_x: float = 0.07
    start_y: float = -0.05
    #: Initial pendulum angle [deg] (0 hanging).
    start_angle_deg: float = 0.0
    #: Start with the operator's hand holding the pendulum at its start angle (until a
    #: "release" disturbance): how an inverted run begins on the real rig.
    hold_pendulum: bool = False
    #: Limit-switch detection delay (seed 000 sec. 6.5) [ms].
    switch_delay_ms: float = 1.0
    seed: int = 0
    #: Where the emulated rig is kept across a clean stop ("" = beside the config): a
    #: clean restart resumes it where it stood, with the same encoder counts, as a rig
    #: whose I/O board stays powered while the software restarts.
    state_file: str = ""


@dataclass(frozen=True)
class DeviceConfig:
    """An emulated I/O board (``[device]``) for a ``backend = "serial"`` deployment.

    With ``emulate = true`` the launcher starts the device emulator
    (``python -m pendulab.app.device_emulator``: the emulated rig of ``[acquisition]``
    behind the serial protocol, on a pseudo-terminal linked at ``acquisition.port``)
    before the services, and restarts it when it dies, so that the whole hardware path
    runs without a board.
    """

    emulate: bool = False
    #: ``"realtime"`` (it ticks on its own clock, as a board does) or ``"lockstep"``
    #: (one tick per command: deterministic); ``""``: the deployment's timing mode.
    mode: str = ""
    #: The board's firmware logic: ``"python"`` (the emulator's own, the faster) or
    #: ``"c"``, the reference firmware's portable core (``deploy/firmware``, built for
    #: this machine with ``make host`` on first use; gcc and make needed), so that the
    #: rig runs on the C code of the protocol and the watchdog that a board runs.
    core: str = "python"


@dataclass(frozen=True)
class SupervisorConfig:
    """Safety settings."""

    #: Zeroing speed at start [rpm]; the operator can change it (warn above 150 rpm).
    zeroing_speed_rpm: float = 100.0
    #: Soft-limit margin as a fraction of each axis length (seed 000 sec. 6.4).
    soft_margin: float = 0.05
    #: Longest gap in state messages while moving [ms].
    state_timeout_ms: float = 20.0
    #: Longest wait for the controller's request after a state [ms].
    request_timeout_ms: float = 0.5
    #: Oldest controller request still applied, in ticks (then 0 V and a fault).
    max_request_age_ticks: int = 2
    #: Pendulum zeroing: "rest" (mark the still hanging position) or "stops" (sec. 6.3:
    #: the operator turns the pendulum onto its -45 and +225 degree stops).
    pendulum_zeroing: str = "rest"
    #: Where zeroing results and the mode survive a restart ("" = beside the config;
    #: a relative path is relative to the configuration file).
    state_file: str = ""


@dataclass(frozen=True)
class LoggerConfig:
    """MCAP logging."""

    directory: str = "runs"
    rotate_mb: float = 256.0
    autostart: bool = True


@dataclass(frozen=True)
class DashboardConfig:
    """Browser dashboard."""

    host: str = "127.0.0.1"
    port: int = 8080
    #: A file holding the token browsers log in with (relative to the configuration
    #: file). Without it, a dashboard served beyond loopback makes up a token and logs
    #: it (``docs/security.md``).
    token_file: str = ""


@dataclass(frozen=True)
class SecurityConfig:
    """The secure profile (``docs/security.md``, :mod:`pendulab.wire.security`)."""

    #: Zenoh user/password authentication and the rig's access-control policy: the
    #: launcher starts a router that enforces both, and every process connects to it
    #: as a client with its own identity.
    enabled: bool = False
    #: Where ``pendulab credentials init`` writes the identities; a relative path is
    #: relative to the configuration file's directory.
    directory: str = "credentials"


#: The environment variable that names a process's identity in the secure profile
#: (``pendulab up`` sets it for each service; ``pendulab op`` defaults to ``cli``).
IDENTITY_ENV = "PENDULAB_IDENTITY"


@dataclass(frozen=True)
class RigConfig:
    """One rig's deployment.

    ``processes`` are the ``[processes]`` groups: a name and the services that share
    that process (:mod:`pendulab.services.container`); a service in no group runs in a
    process of its own (:func:`process_layout`).
    """

    rig: str
    rig_id: str = "rig1"
    params: str = ""
    services: tuple[str, ...] = ("acquisition", "estimator", "supervisor", "controller", "logger")
    processes: tuple[tuple[str, tuple[str, ...]], ...] = ()
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    timing: TimingConfig = field(default_factory=TimingConfig)
    acquisition: AcquisitionConfig = field(default_factory=AcquisitionConfig)
    device: DeviceConfig = field(default_factory=DeviceConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    dashboard: DashboardConfig = field(default_factory=DashboardConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    source: str = ""

    @property
    def params_name(self) -> str:
        """The parameter set to load (the rig's default set when none is named)."""
        from pendulab.plant.params import default_set

        return self.params or default_set(self.rig)

    @property
    def timeout_scale(self) -> float:
        """Factor applied to every watchdog limit (1 in real time)."""
        return LOCKSTEP_TIMEOUT_SCALE if self.timing.mode == "lockstep" else 1.0

    @property
    def request_wait(self) -> float:
        """How long the supervisor waits for a tick's request [s]: ``request_timeout_ms``,
        in lockstep stretched and at least :data:`LOCKSTEP_MIN_REQUEST_WAIT`."""
        wait = self.supervisor.request_timeout_ms / 1e3
        if self.timing.mode == "lockstep":
            return max(LOCKSTEP_TIMEOUT_SCALE * wait, LOCKSTEP_MIN_REQUEST_WAIT)
        return wait

    @property
    def max_message_age(self) -> float:
        """Stale-message limit [s] (``inf`` when disabled)."""
        ms = self.timing.max_message_age_ms
        return math.inf if ms <= 0 else self.timeout_scale * ms / 1e3

    @property
    def control_period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.timing.rate_hz

    @property
    def device_mode(self) -> str:
        """How an emulated board ticks: ``[device] mode``, else the timing mode."""
        return self.device.mode or self.timing.mode


_SECTIONS: dict[str, type] = {
    "zenoh": ZenohSettings,
    "timing": TimingConfig,
    "acquisition": AcquisitionConfig,
    "device": DeviceConfig,
    "supervisor": SupervisorConfig,
    "logger": LoggerConfig,
    "dashboard": DashboardConfig,
    "security": SecurityConfig,
}


def _coerce(where: str, value: Any, default: Any) -> Any:
    kind = type(default)
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where} must be a list of strings, got {value!r}")
        return tuple(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        if not math.isfinite(value):
            # TOML has nan and inf; an infinite timeout would switch a watchdog off.
            raise ConfigError(f"{where} must be a finite number, got {value}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    return value


def _section(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [{where.rsplit(':', 1)[-1]}] must be a table")
    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls)}
    if cls is ZenohSettings:
        names -= {"user", "password"}  # identities come from [security] directory only
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}")
    values = {k: _coerce(f"{where}.{k}", v, getattr(defaults, k)) for k, v in table.items()}
    return dataclasses.replace(defaults, **values)


#: Components that must have a process of their own: the dashboard serves browsers at
#: normal priority and takes its own options (``pendulab dashboard``).
ALONE = ("dashboard",)


def check_components(names: Sequence[str], where: str = "components") -> None:
    """Raise :class:`ConfigError` unless ``names`` may share one process."""
    if not names:
        raise ConfigError(f"{where}: names no component")
    bad = [n for n in names if n not in SERVICES]
    if bad:
        raise ConfigError(f"{where}: unknown {bad}; known: {', '.join(SERVICES)}")
    twice = sorted({n for n in names if list(names).count(n) > 1})
    if twice:
        raise ConfigError(f"{where}: {', '.join(twice)} listed more than once")
    alone = [n for n in names if n in ALONE]
    if alone and len(names) > 1:
        raise ConfigError(f"{where}: {', '.join(alone)} runs in a process of its own")


def process_layout(
    cfg: RigConfig, services: Sequence[str] | None = None
) -> list[tuple[str, tuple[str, ...]]]:
    """The processes of a deployment: ``(process name, its components)``, in start order.

    A ``[processes]`` group keeps its name and the order of its members; a service in no
    group is a process of its own named after it. ``services`` (default: the
    configuration's) restricts the layout to those, e.g. for ``pendulab up --only``;
    a group keeps the members that remain.
    """
    chosen = list(cfg.services if services is None else services)
    grouped = {member: name for name, members in cfg.processes for member in members}
    layout: list[tuple[str, tuple[str, ...]]] = []
    seen: set[str] = set()
    for service in chosen:
        group = grouped.get(service)
        if group is None:
            layout.append((service, (service,)))
        elif group not in seen:
            seen.add(group)
            members = dict(cfg.processes)[group]
            layout.append((group, tuple(m for m in members if m in chosen)))
    return layout


def _validate(cfg: RigConfig) -> RigConfig:
    where = cfg.source or "config"
    if cfg.rig not in ("hbridge", "furuta"):
        raise ConfigError(f"{where}: rig must be 'hbridge' or 'furuta', got {cfg.rig!r}")
    try:
        check_rig_id(cfg.rig_id)
    except ValueError as exc:
        raise ConfigError(f"{where}: rig_id: {exc}") from None
    bad = [s for s in cfg.services if s not in SERVICES]
    if bad:
        raise ConfigError(f"{where}: services: unknown {bad}; known: {', '.join(SERVICES)}")
    twice = sorted({s for s in cfg.services if cfg.services.count(s) > 1})
    if twice:
        raise ConfigError(f"{where}: services: {', '.join(twice)} listed more than once")
    placed: dict[str, str] = {}
    for name, members in cfg.processes:
        try:
            check_rig_id(name)  # a process name is a key chunk's shape
        except ValueError:
            raise ConfigError(
                f"{where}: processes: {name!r} must be letters, digits, '_' or '-'"
            ) from None
        check_components(members, f"{where}: processes.{name}")
        for member in members:
            if member not in cfg.services:
                raise ConfigError(
                    f"{where}: processes.{name}: {member} is not in services "
                    f"({', '.join(cfg.services)})"
                )
            if member in placed:
                raise ConfigError(
                    f"{where}: processes: {member} is in both {placed[member]} and {name}"
                )
            placed[member] = name
        if name in cfg.services and members != (name,):
            raise ConfigError(
                f"{where}: processes: {name!r} is a service's name; name the group otherwise"
            )
    if cfg.zenoh.mode not in ("peer", "client", "router"):
        raise ConfigError(f"{where}: zenoh.mode must be peer, client or router")
    for key in ("listen", "connect"):
        for endpoint in getattr(cfg.zenoh, key):
            problem = endpoint_problem(endpoint)
            if problem:
                raise ConfigError(f"{where}: zenoh.{key}: {endpoint!r}: {problem}")
    if cfg.security.enabled:
        # All traffic must pass the router that enforces the policy: a peer, or a
        # client that listens, could be reached around it.
        if cfg.zenoh.mode != "client":
            raise ConfigError(f"{where}: [security] enabled needs zenoh.mode = 'client'")
        if cfg.zenoh.listen:
            raise ConfigError(f"{where}: [security] enabled needs zenoh.listen = [] (clients)")
        if not cfg.zenoh.connect:
            raise ConfigError(f"{where}: [security] enabled needs the router in zenoh.connect")
        if not cfg.security.directory:
            raise ConfigError(f"{where}: security.directory must name a directory")
    if cfg.timing.mode not in ("realtime", "lockstep"):
        raise ConfigError(f"{where}: timing.mode must be 'realtime' or 'lockstep'")
    if cfg.timing.congestion not in ("auto", "drop", "block"):
        raise ConfigError(
            f"{where}: timing.congestion must be 'auto', 'drop' or 'block', "
            f"got {cfg.timing.congestion!r}"
        )
    if not 1.0 <= cfg.timing.rate_hz <= 20_000.0:
        raise ConfigError(f"{where}: timing.rate_hz must be in [1, 20000]")
    if cfg.supervisor.pendulum_zeroing not in ("rest", "stops"):
        raise ConfigError(f"{where}: supervisor.pendulum_zeroing must be 'rest' or 'stops'")
    _validate_backend(cfg, where)
    acq, sup = cfg.acquisition, cfg.supervisor
    checks: list[tuple[str, object, bool, str]] = [
        ("timing.max_message_age_ms", cfg.timing.max_message_age_ms,
         cfg.timing.max_message_age_ms >= 0, ">= 0 (0 disables the check)"),
        ("timing.target_realtime_rate", cfg.timing.target_realtime_rate,
         0 <= cfg.timing.target_realtime_rate <= 1000,
         "in [0, 1000] (0: as fast as the services answer)"),
        ("acquisition.watchdog_ms", acq.watchdog_ms, 0 < acq.watchdog_ms <= 10_000,
         "in (0, 10000]"),
        ("acquisition.travel_x", acq.travel_x, 0 < acq.travel_x <= 10, "in (0, 10] m"),
        ("acquisition.travel_y", acq.travel_y, 0 < acq.travel_y <= 10, "in (0, 10] m"),
        ("acquisition.start_x", acq.start_x, abs(acq.start_x) < 0.5 * acq.travel_x,
         "inside the travel, |start_x| < travel_x / 2"),
        ("acquisition.start_y", acq.start_y, abs(acq.start_y) < 0.5 * acq.travel_y,
         "inside the travel, |start_y| < travel_y / 2"),
        ("acquisition.start_angle_deg", acq.start_angle_deg,
         -45.0 <= acq.start_angle_deg <= 225.0 if cfg.rig == "hbridge"
         else abs(acq.start_angle_deg) <= 360.0,
         "between the pendulum's stops, [-45, 225]" if cfg.rig == "hbridge"
         else "in [-360, 360]"),
        ("acquisition.switch_delay_ms", acq.switch_delay_ms, 0 <= acq.switch_delay_ms <= 1000,
         "in [0, 1000]"),
        ("acquisition.seed", acq.seed, acq.seed >= 0, ">= 0"),
        ("supervisor.zeroing_speed_rpm", sup.zeroing_speed_rpm,
         0 < sup.zeroing_speed_rpm <= 3000, "in (0, 3000]"),
        ("supervisor.soft_margin", sup.soft_margin, 0 < sup.soft_margin < 0.5, "in (0, 0.5)"),
        ("supervisor.state_timeout_ms", sup.state_timeout_ms, 0 < sup.state_timeout_ms <= 10_000,
         "in (0, 10000]"),
        ("supervisor.request_timeout_ms", sup.request_timeout_ms,
         0 < sup.request_timeout_ms <= 10_000, "in (0, 10000]"),
        ("supervisor.max_request_age_ticks", sup.max_request_age_ticks,
         0 <= sup.max_request_age_ticks <= 1000, "in [0, 1000]"),
        ("logger.rotate_mb", cfg.logger.rotate_mb, cfg.logger.rotate_mb > 0, "> 0"),
        ("dashboard.port", cfg.dashboard.port, 0 <= cfg.dashboard.port <= 65535, "in [0, 65535]"),
    ]  # fmt: skip
    for name, value, ok, rule in checks:
        if not ok:
            raise ConfigError(f"{where}: {name} = {value!r} is out of range: must be {rule}")
    return cfg


def _validate_backend(cfg: RigConfig, where: str) -> None:
    """The acquisition's backend and the keys that go with it (``port``, ``baud``,
    ``watchdog_ms`` as a board takes it, ``[device]``)."""
    acq, dev = cfg.acquisition, cfg.device
    if acq.backend not in BACKENDS:
        raise ConfigError(
            f"{where}: acquisition.backend = {acq.backend!r} is unknown: must be one of "
            f"{', '.join(map(repr, BACKENDS))}"
        )
    serial = acq.backend == "serial"
    if serial and not acq.port.strip():
        raise ConfigError(
            f"{where}: acquisition.port must name the I/O board's serial port for backend = "
            "'serial' (e.g. \"/dev/ttyACM0\", or the link of an emulated board)"
        )
    if acq.port and not serial:
        raise ConfigError(
            f"{where}: acquisition.port = {acq.port!r} is for backend = 'serial'; the "
            f"backend is {acq.backend!r}"
        )
    if not 0 <= acq.kernel_workers_priority <= KERNEL_WORKERS_MAX_PRIORITY:
        raise ConfigError(
            f"{where}: acquisition.kernel_workers_priority = {acq.kernel_workers_priority!r} "
            f"is out of range: must be in [0, {KERNEL_WORKERS_MAX_PRIORITY}] (below the "
            "rig's own real-time priority, 10; 0 leaves the kernel's workers as they are)"
        )
    lo, hi = BAUD_RANGE
    if not lo <= acq.baud <= hi:
        raise ConfigError(
            f"{where}: acquisition.baud = {acq.baud!r} is out of range: must be in "
            f"[{lo}, {hi}] baud"
        )
    if serial and not (
        acq.watchdog_ms == int(acq.watchdog_ms) and 1 <= acq.watchdog_ms <= DEVICE_WATCHDOG_MAX_MS
    ):
        # The board takes its watchdog time in whole milliseconds (REARM): a fraction
        # would be rounded away where the host's own watchdog kept it.
        raise ConfigError(
            f"{where}: acquisition.watchdog_ms = {acq.watchdog_ms!r} must be whole "
            f"milliseconds in [1, {DEVICE_WATCHDOG_MAX_MS}] with backend = 'serial' (the "
            "I/O board's watchdog gets the same time)"
        )
    if serial and acq.hold_pendulum:
        raise ConfigError(
            f"{where}: acquisition.hold_pendulum is for the emulated backend; on a board "
            "(real or emulated) the pendulum is held by hand"
        )
    if dev.mode not in ("", "realtime", "lockstep"):
        raise ConfigError(
            f"{where}: device.mode = {dev.mode!r} must be 'realtime', 'lockstep' or '' "
            "(the timing mode)"
        )
    if dev.core not in DEVICE_CORES:
        raise ConfigError(
            f"{where}: device.core = {dev.core!r} must be one of "
            f"{', '.join(map(repr, DEVICE_CORES))} (the emulated board's firmware logic)"
        )
    if dev.emulate and not serial:
        raise ConfigError(
            f"{where}: device.emulate needs acquisition.backend = 'serial' (the emulated "
            f"board is reached on acquisition.port); the backend is {acq.backend!r}"
        )


#: Zenoh link protocols an endpoint may name.
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "serial")


def endpoint_problem(endpoint: str) -> str:
    """What is wrong with a Zenoh endpoint such as ``tcp/127.0.0.1:7447``, or ``""``.

    Only the shape is checked (protocol, address, port number): Zenoh's own error for a
    bad endpoint comes later, from the session, and as a Rust trace.
    """
    proto, sep, address = endpoint.partition("/")
    if not sep or not address:
        return "must be <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
    if proto not in ENDPOINT_PROTOCOLS:
        return f"unknown protocol {proto!r}; known: {', '.join(ENDPOINT_PROTOCOLS)}"
    if proto in ("tcp", "udp", "tls", "quic"):
        host, colon, port = address.split("#", 1)[0].rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            return "needs host:port with a port in [0, 65535]"
    return ""


def from_mapping(doc: dict[str, Any], *, source: str = "config") -> RigConfig:
    """Build and validate a configuration from a parsed TOML document."""
    top = {f.name for f in dataclasses.fields(RigConfig)} - {"source"}
    unknown = sorted(set(doc) - top)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))}")
    if "rig" not in doc:
        raise ConfigError(f"{source}: 'rig' is required (hbridge or furuta)")
    values: dict[str, Any] = {"source": source}
    for key in ("rig", "rig_id", "params"):
        if key in doc:
            values[key] = _coerce(f"{source}: {key}", doc[key], "")
    if "services" in doc:
        values["services"] = _coerce(f"{source}: services", doc["services"], ())
    if "processes" in doc:
        table = doc["processes"]
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: [processes] must be a table of name = [services]")
        values["processes"] = tuple(
            (str(name), _coerce(f"{source}: processes.{name}", members, ()))
            for name, members in table.items()
        )
    for name, cls in _SECTIONS.items():
        if name in doc:
            values[name] = _section(cls, doc[name], f"{source}:{name}")
    return _validate(RigConfig(**values))


def load(path: str | Path) -> RigConfig:
    """Load a configuration file.

    Raises
    ------
    ConfigError
        The file is missing, not TOML, or any key is unknown, mistyped or out of range.
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a configuration file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (not UTF-8)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    cfg = from_mapping(doc, source=str(p))
    identity = os.environ.get(IDENTITY_ENV, "")
    if cfg.security.enabled and identity:
        cfg = with_identity(cfg, identity)
    return cfg


def _beside_config(cfg: RigConfig, path: str) -> Path:
    """``path`` as a configuration names it: relative to the configuration file."""
    resolved = Path(path).expanduser()
    if resolved.is_absolute():
        return resolved
    base = Path(cfg.source).parent if cfg.source.endswith(".toml") else Path.cwd()
    return base / resolved


def state_path(cfg: RigConfig, configured: str, name: str) -> Path:
    """A service's state file: ``configured`` (relative to the configuration file), else
    ``.<rig_id>-<name>.json`` beside it."""
    return _beside_config(cfg, configured or f".{cfg.rig_id}-{name}.json")


def serial_port(cfg: RigConfig) -> str:
    """The serial backend's port: ``acquisition.port``, a relative path taken relative
    to the configuration file (as the launcher's emulated board and the acquisition
    must find the same link)."""
    return str(_beside_config(cfg, cfg.acquisition.port))


def security_directory(cfg: RigConfig) -> Path:
    """The secure profile's credentials directory (relative to the configuration file)."""
    return _beside_config(cfg, cfg.security.directory)


def dashboard_token_file(cfg: RigConfig) -> Path | None:
    """The dashboard's token file (relative to the configuration file), if one is set."""
    return _beside_config(cfg, cfg.dashboard.token_file) if cfg.dashboard.token_file else None


def with_identity(cfg: RigConfig, identity: str) -> RigConfig:
    """A copy whose Zenoh settings carry ``identity``'s credentials (secure profile).

    Raises
    ------
    ConfigError
        The profile is off, or the identity has no readable credentials file.
    """
    from pendulab.wire import security

    if not cfg.security.enabled:
        raise ConfigError(f"{cfg.source}: [security] is not enabled; no identity to use")
    try:
        user, password = security.load_identity(security_directory(cfg), identity)
    except security.CredentialsError as exc:
        raise ConfigError(f"{cfg.source}: {exc}") from None
    zenoh = dataclasses.replace(cfg.zenoh, user=user, password=password)
    return dataclasses.replace(cfg, zenoh=zenoh)


def with_overrides(cfg: RigConfig, **changes: Any) -> RigConfig:
    """A copy with top-level fields or ``section__key`` entries replaced, re-validated."""
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if value is None:
            continue
        if "__" in key:
            sec, name = key.split("__", 1)
            sections.setdefault(sec, {})[name] = value
        else:
            top[key] = value
    for sec, vals in sections.items():
        top[sec] = dataclasses.replace(getattr(cfg, sec), **vals)
    return _validate(dataclasses.replace(cfg, **top))
