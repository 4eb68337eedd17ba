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

Every section and key is optional except ``rig``; unknown keys and wrong types are a
:class:`ConfigError` naming the key, never ignored. Command-line options of a service
override the file (the launcher uses that to hand each child the same settings).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pendulab.bus import ZenohSettings
from pendulab.keys import SERVICES, check_rig_id

#: In lockstep the watchdogs wait on the other services' pace, not on a motor's: their
#: limits are stretched by this factor so that a loaded machine's stalls (tens of ms
#: here, occasionally over 100 ms) do not trip them, while a dead service still does.
LOCKSTEP_TIMEOUT_SCALE = 100.0


class ConfigError(ValueError):
    """A configuration file or option is wrong; the message names the key."""


@dataclass(frozen=True)
class TimingConfig:
    """How the loop is paced.

    ``realtime``: the acquisition ticks on the wall clock at ``rate_hz``.
    ``lockstep``: it advances one period when that period's actuator command arrives —
    deterministic, and as fast as the machine allows (tests, batch experiments).
    """

    mode: str = "realtime"
    rate_hz: float = 1000.0
    #: Per-tick messages older than this (by their monotonic timestamp) are dropped as
    #: stale [ms]; 0 disables the check. Monotonic clocks are comparable between the
    #: processes of one machine only: set 0 when services run on several machines.
    max_message_age_ms: float = 1000.0


@dataclass(frozen=True)
class AcquisitionConfig:
    """Hardware boundary settings."""

    backend: str = "emulated"
    #: No actuator command for this long -> 0 V, latched until re-armed [ms].
    watchdog_ms: float = 20.0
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
    #: Where zeroing results and the mode survive a restart ("" = beside the config).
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


@dataclass(frozen=True)
class RigConfig:
    """One rig's deployment."""

    rig: str
    rig_id: str = "rig1"
    params: str = ""
    services: tuple[str, ...] = ("acquisition", "estimator", "supervisor", "controller", "logger")
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    timing: TimingConfig = field(default_factory=TimingConfig)
    acquisition: AcquisitionConfig = field(default_factory=AcquisitionConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    dashboard: DashboardConfig = field(default_factory=DashboardConfig)
    source: str = ""

    @property
    def params_name(self) -> str:
        """The parameter set to load (the rig's default set when none is named)."""
        from pendulab.params import default_set

        return self.params or default_set(self.rig)

    @property
    def timeout_scale(self) -> float:
        """Factor applied to every watchdog limit (1 in real time)."""
        return LOCKSTEP_TIMEOUT_SCALE if self.timing.mode == "lockstep" else 1.0

    @property
    def max_message_age(self) -> float:
        """Stale-message limit [s] (``inf`` when disabled)."""
        ms = self.timing.max_message_age_ms
        return math.inf if ms <= 0 else self.timeout_scale * ms / 1e3

    @property
    def control_period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.timing.rate_hz


_SECTIONS: dict[str, type] = {
    "zenoh": ZenohSettings,
    "timing": TimingConfig,
    "acquisition": AcquisitionConfig,
    "supervisor": SupervisorConfig,
    "logger": LoggerConfig,
    "dashboard": DashboardConfig,
}


def _coerce(where: str, value: Any, default: Any) -> Any:
    kind = type(default)
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where} must be a list of strings")
        return tuple(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{where} must be a string")
    return value


def _section(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [{where.rsplit(':', 1)[-1]}] must be a table")
    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}")
    values = {k: _coerce(f"{where}.{k}", v, getattr(defaults, k)) for k, v in table.items()}
    return dataclasses.replace(defaults, **values)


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
    if cfg.zenoh.mode not in ("peer", "client", "router"):
        raise ConfigError(f"{where}: zenoh.mode must be peer, client or router")
    if cfg.timing.mode not in ("realtime", "lockstep"):
        raise ConfigError(f"{where}: timing.mode must be 'realtime' or 'lockstep'")
    if not 1.0 <= cfg.timing.rate_hz <= 20_000.0:
        raise ConfigError(f"{where}: timing.rate_hz must be in [1, 20000]")
    if cfg.supervisor.pendulum_zeroing not in ("rest", "stops"):
        raise ConfigError(f"{where}: supervisor.pendulum_zeroing must be 'rest' or 'stops'")
    if cfg.acquisition.backend not in ("emulated", "daq"):
        raise ConfigError(f"{where}: acquisition.backend must be 'emulated' or 'daq'")
    checks = [
        ("acquisition.watchdog_ms", cfg.acquisition.watchdog_ms > 0),
        ("acquisition.travel_x", cfg.acquisition.travel_x > 0),
        ("acquisition.travel_y", cfg.acquisition.travel_y > 0),
        ("acquisition.switch_delay_ms", cfg.acquisition.switch_delay_ms >= 0),
        ("supervisor.zeroing_speed_rpm", 0 < cfg.supervisor.zeroing_speed_rpm <= 3000),
        ("supervisor.soft_margin", 0 < cfg.supervisor.soft_margin < 0.5),
        ("supervisor.state_timeout_ms", cfg.supervisor.state_timeout_ms > 0),
        ("supervisor.request_timeout_ms", cfg.supervisor.request_timeout_ms > 0),
        ("supervisor.max_request_age_ticks", 0 <= cfg.supervisor.max_request_age_ticks <= 1000),
        ("logger.rotate_mb", cfg.logger.rotate_mb > 0),
        ("dashboard.port", 0 <= cfg.dashboard.port <= 65535),
    ]
    for name, ok in checks:
        if not ok:
            raise ConfigError(f"{where}: {name} is out of range")
    return cfg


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
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return from_mapping(doc, source=str(p))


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
