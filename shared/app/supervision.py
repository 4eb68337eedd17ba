"""The launcher's supervision core: its restart policy and its status lines.

Everything :mod:`pendulab.app.launcher` (``pendulab up``) decides about its processes,
as pure functions and small classes: no processes, no Zenoh, and no clock (every time is
an argument), so each path is tested with made-up times.

* :class:`RestartPolicy`: the back-off between restarts of a failing process, 0.5 s
  doubling at each consecutive failure up to 10 s; a process that stayed alive for 30 s
  before it failed starts the count again.
* :class:`Timeouts`: how long the launcher waits before it acts: the liveliness grace
  (a running process whose token has been gone this long is terminated), the ready
  timeout after a start, the wait between SIGTERM and SIGKILL.
* :class:`ServiceRecord`: one process's state machine through the :class:`Phase` values
  (starting, alive, lost, stopping, waiting, dead), fed with events and their times and
  asked for the :class:`Action` due (an :class:`ActionKind`: start, terminate, kill).
* The presentation: :func:`format_status`, the status lines ``pendulab up`` prints every
  few seconds (one per process, and one per component of a shared process),
  :func:`describe_exit` and :func:`format_dropped`.

The shell that carries the actions out (the child processes, the Zenoh session, the
20 Hz loop) is :class:`pendulab.app.launcher.Launcher`.
"""

from __future__ import annotations

import math
import signal
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import StrEnum

from pendulab.wire import messages

#: Health older than this is shown as missing in the status lines [s].
HEALTH_STALE_AFTER = 3.0


# ----------------------------------------------------------------------------- policy


@dataclass(frozen=True)
class RestartPolicy:
    """Exponential back-off between restarts of a failing service.

    The n-th consecutive failure waits ``first_delay * factor**(n - 1)``, at most
    ``max_delay``. A service that stayed alive for ``stable_after`` seconds before it
    failed starts the count again, so one crash a day is always restarted quickly
    while a service that crashes at start-up does not spin.

    Parameters
    ----------
    first_delay : float
        Delay before the first restart [s]; short, so that a single crash costs about a
        second of rig time.
    factor : float
        Growth per further consecutive failure.
    max_delay : float
        Longest delay [s].
    stable_after : float
        Alive time after which the failure count is reset [s].
    """

    first_delay: float = 0.5
    factor: float = 2.0
    max_delay: float = 10.0
    stable_after: float = 30.0

    def __post_init__(self) -> None:
        if not (self.first_delay >= 0 and self.factor >= 1 and self.max_delay >= 0):
            raise ValueError(f"invalid restart policy {self}")

    def delay(self, failures: int) -> float:
        """The wait before restarting after ``failures`` consecutive failures (>= 1) [s]."""
        if failures < 1:
            raise ValueError(f"failures must be >= 1, got {failures}")
        # Capping the exponent keeps factor**n finite however long a service keeps failing.
        exponent = min(failures - 1, 64)
        return min(self.max_delay, self.first_delay * self.factor**exponent)


@dataclass(frozen=True)
class Timeouts:
    """How long the launcher waits before it acts on a misbehaving service [s].

    Parameters
    ----------
    liveliness_grace : float
        A running process whose liveliness token has been gone this long is terminated.
        Zenoh withdraws the token of a process that hangs or is stopped only when its
        session lease expires (10 s by default), so detection takes lease + grace.
    ready_timeout : float
        A process that has not declared its token this long after its start is
        terminated (its set-up hangs). Set-up designs the laws and compiles the
        emulator, which takes seconds on a loaded machine: keep this generous.
    stop_timeout : float
        After SIGTERM, the wait before SIGKILL.
    """

    liveliness_grace: float = 3.0
    ready_timeout: float = 120.0
    stop_timeout: float = 5.0


class Phase(StrEnum):
    """Where a service is in its life, as the launcher sees it."""

    #: Process started, liveliness token not yet seen.
    STARTING = "starting"
    #: Process running and token present.
    ALIVE = "alive"
    #: Process running but token gone: waiting out the grace period.
    LOST = "lost"
    #: SIGTERM (or SIGKILL) sent, waiting for the process to exit.
    STOPPING = "stopping"
    #: Process gone, restart scheduled.
    WAITING = "waiting"
    #: Process gone, no restart (``--no-restart``).
    DEAD = "dead"


class ActionKind(StrEnum):
    """What the shell must do for a service."""

    START = "start"
    TERMINATE = "terminate"
    KILL = "kill"


@dataclass(frozen=True)
class Action:
    """An action due for a service, with the reason to report."""

    kind: ActionKind
    reason: str


@dataclass
class ServiceRecord:
    """One service's state machine: events in (with their times), due actions out.

    Nothing here touches a process or the clock, so every path can be tested with made-up
    times. The shell calls :meth:`started`, :meth:`token_appeared`,
    :meth:`token_vanished`, :meth:`stop_requested` and :meth:`exited` as things happen,
    and :meth:`due` on every loop to learn what to do next.

    Parameters
    ----------
    name : str
        The process: a service's name, or a ``[processes]`` group's.
    policy : RestartPolicy
    timeouts : Timeouts
    restart : bool
        Whether a failed service is started again.
    components : tuple of str
        The components the process runs (default: the one named ``name``). It is alive
        while every one of them has its liveliness token out.
    """

    name: str
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    timeouts: Timeouts = field(default_factory=Timeouts)
    restart: bool = True
    #: A new record is due to start at once.
    phase: Phase = Phase.WAITING
    restart_at: float = -math.inf
    pid: int | None = None
    started_at: float | None = None
    alive_since: float | None = None
    lost_since: float | None = None
    stop_sent_at: float | None = None
    #: Consecutive failures (reset after a stable run); drives the back-off.
    failures: int = 0
    starts: int = 0
    last_exit: int | None = None
    health: messages.Health | None = None
    health_at: float | None = None
    components: tuple[str, ...] = ()
    #: The components whose tokens are out.
    present: set[str] = field(default_factory=set)
    #: The latest health of each component, and when it came.
    healths: dict[str, tuple[messages.Health, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.components:
            self.components = (self.name,)

    @property
    def restarts(self) -> int:
        """How many times the service was started again after its first start."""
        return max(0, self.starts - 1)

    @property
    def running(self) -> bool:
        """Whether a process of this service is believed to run."""
        return self.phase in (Phase.STARTING, Phase.ALIVE, Phase.LOST, Phase.STOPPING)

    def started(self, pid: int, now: float) -> None:
        """A process of the service was started."""
        self.present = set()
        self.phase = Phase.STARTING
        self.pid = pid
        self.started_at = now
        self.alive_since = None
        self.lost_since = None
        self.stop_sent_at = None
        self.starts += 1

    def token_appeared(self, now: float) -> bool:
        """The liveliness token is present; return whether that changed the phase."""
        if self.phase in (Phase.STARTING, Phase.LOST):
            self.phase = Phase.ALIVE
            self.alive_since = now
            self.lost_since = None
            return True
        return False

    def token_vanished(self, now: float) -> bool:
        """The liveliness token is gone; return whether that changed the phase.

        Only a token lost while alive counts: in the other phases the withdrawal is
        expected (stopping) or belongs to an earlier process of the service.
        """
        if self.phase is Phase.ALIVE:
            self.phase = Phase.LOST
            self.lost_since = now
            return True
        return False

    def component_token(self, component: str, present: bool, now: float) -> bool:
        """A component's token came or went; return whether the process's phase changed.

        The process is alive once all its components' tokens are out, lost when one
        goes.
        """
        if present:
            self.present.add(component)
            if self.present >= set(self.components):
                return self.token_appeared(now)
            return False
        self.present.discard(component)
        return self.token_vanished(now)

    def stop_requested(self, now: float) -> None:
        """The shell signalled the process to stop (SIGTERM, or SIGKILL after it)."""
        self.phase = Phase.STOPPING
        self.stop_sent_at = now

    def ran_stably(self, now: float) -> bool:
        """Whether the current process stayed alive for the policy's ``stable_after``."""
        if self.alive_since is None:
            return False
        alive_until = self.lost_since if self.lost_since is not None else now
        return alive_until - self.alive_since >= self.policy.stable_after

    def exited(self, code: int | None, now: float, *, may_restart: bool = True) -> float | None:
        """The process is gone (``code`` ``None``: it could not be started).

        Returns
        -------
        float or None
            The delay before the restart [s], or ``None`` if the service stays down.
        """
        if self.ran_stably(now):
            self.failures = 0
        self.failures += 1
        self.last_exit = code
        self.pid = None
        if self.restart and may_restart:
            delay = self.policy.delay(self.failures)
            self.phase = Phase.WAITING
            self.restart_at = now + delay
            return delay
        self.phase = Phase.DEAD
        return None

    def due(self, now: float) -> Action | None:
        """The action due at ``now``, if any."""
        t = self.timeouts
        if self.phase is Phase.WAITING and now >= self.restart_at:
            return Action(ActionKind.START, "restart" if self.starts else "start")
        if (
            self.phase is Phase.LOST
            and self.lost_since is not None
            and now - self.lost_since >= t.liveliness_grace
        ):
            gone = now - self.lost_since
            return Action(
                ActionKind.TERMINATE, f"liveliness lost for {gone:.1f} s while the process runs"
            )
        if (
            self.phase is Phase.STARTING
            and self.started_at is not None
            and now - self.started_at >= t.ready_timeout
        ):
            return Action(ActionKind.TERMINATE, f"not ready {t.ready_timeout:g} s after start")
        if (
            self.phase is Phase.STOPPING
            and self.stop_sent_at is not None
            and now - self.stop_sent_at >= t.stop_timeout
        ):
            return Action(ActionKind.KILL, f"still running {t.stop_timeout:g} s after SIGTERM")
        return None

    def record_health(
        self, health: messages.Health, now: float, component: str | None = None
    ) -> None:
        """Keep the latest health message of the service (or of one of its components)."""
        component = component or self.name
        self.healths[component] = (health, now)
        if component == self.components[0] or component == self.name:
            self.health = health
            self.health_at = now


# ------------------------------------------------------------------------ presentation


def describe_exit(code: int | None) -> str:
    """A process exit status in words (negative: killed by that signal)."""
    if code is None:
        return "could not be started"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


def format_dropped(dropped: dict[str, int]) -> str:
    """Dropped-message counts as ``"3 (stale 2, order 1)"``, or ``"0"``."""
    total = sum(dropped.values())
    if total == 0:
        return "0"
    kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(dropped.items()) if n)
    return f"{total} ({kinds})"


def _health_parts(health: messages.Health) -> list[str]:
    parts = [f"{health.tick_rate:.0f} ticks/s", f"rx {health.received} tx {health.published}"]
    parts.append(f"dropped {format_dropped(health.dropped)}")
    cpu = health.info.get("cpu_us_per_tick")
    if cpu is not None:
        parts.append(f"cpu {cpu:.0f} us/tick")
    return parts


def format_status(records: Iterable[ServiceRecord], now: float) -> list[str]:
    """One compact line per process: phase, pid, uptime, tick rate, counts, restarts.

    A process of several components gets a line of its own for each component's health
    below it.
    """
    records = list(records)
    width = max((len(r.name) for r in records), default=0)
    lines = []
    for r in records:
        parts = [r.name.ljust(width), r.phase.value.ljust(8)]
        if r.running and r.pid is not None:
            parts.append(f"pid {r.pid}")
            if r.started_at is not None:
                parts.append(f"up {now - r.started_at:.0f} s")
        elif r.phase is Phase.WAITING:
            parts.append(f"restart in {max(0.0, r.restart_at - now):.1f} s")
        if not r.running and r.last_exit is not None:
            parts.append(describe_exit(r.last_exit))
        single = len(r.components) == 1
        fresh = r.health_at is not None and now - r.health_at <= HEALTH_STALE_AFTER
        if single and r.running and r.health is not None and fresh:
            parts += _health_parts(r.health)
        elif single and r.phase is Phase.ALIVE:
            parts.append("no health")
        elif not single:
            parts.append("components " + ",".join(r.components))
        parts.append(f"restarts {r.restarts}")
        lines.append("  ".join(parts))
        if single:
            continue
        inner = max(len(c) for c in r.components)
        for component in r.components:
            got = r.healths.get(component)
            sub = ["  " + component.ljust(inner)]
            sub.append("alive" if component in r.present else "no token")
            if r.running and got is not None and now - got[1] <= HEALTH_STALE_AFTER:
                sub += _health_parts(got[0])
            elif r.running:
                sub.append("no health")
            lines.append("  ".join(sub))
    return lines
