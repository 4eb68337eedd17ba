"""Supervisor: the only publisher of actuator commands.

Per state message (one per tick, handled on Zenoh's thread as it arrives) it waits for
the controller's request for that tick (up to ``request_timeout_ms``), applies the rules
of :mod:`pendulab.supervisor` (mode, zeroing, soft limits, clamp, watchdogs) and
publishes the actuator command. It handles the operator commands (mode, zeroing speed,
set-point, e-stop, re-arm), publishes its status on every change and ten times a second,
and keeps zeroing results and the mode in a small state file so that they survive its
own restart.

Run: ``python -m pendulab.services.supervisor --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import anyio
import anyio.to_thread
import numpy as np
from pendulab import params as params_mod
from pendulab.fileio import atomic_write_text
from pendulab.messages import (
    Actuator,
    Freshness,
    Message,
    OperatorEStop,
    OperatorMode,
    OperatorRearm,
    OperatorSetpoint,
    OperatorZeroingSpeed,
    Request,
    State,
)
from pendulab.services._runtime import Runtime, service_main
from pendulab.supervisor import SafetySettings, StateFileError, Supervisor, load_state_file

STATUS_PERIOD = 0.1  # s
#: Shortest sleep of the timer thread [s]: a late request's tick goes out at most this
#: much after its deadline.
MIN_TIMER_WAIT = 1e-4


def state_file(rt: Runtime) -> Path:
    """Where zeroing results and the mode are kept."""
    configured = rt.cfg.supervisor.state_file
    if configured:
        return Path(configured)
    base = Path(rt.cfg.source).parent if rt.cfg.source.endswith(".toml") else Path.cwd()
    return base / f".{rt.cfg.rig_id}-supervisor.json"


def make_supervisor(rt: Runtime) -> Supervisor:
    """The core object, restored from the state file when there is one."""
    p = params_mod.load(rt.cfg.params_name, rig=rt.cfg.rig)
    sc = rt.cfg.supervisor
    scale = rt.cfg.timeout_scale
    limit = p.E if rt.cfg.rig == "hbridge" else p.u_max
    settings = SafetySettings(
        rig=rt.cfg.rig,
        command_limit=limit,
        soft_margin=sc.soft_margin,
        state_timeout=scale * sc.state_timeout_ms / 1e3,
        request_timeout=scale * sc.request_timeout_ms / 1e3,
        pendulum_zeroing=sc.pendulum_zeroing,
        max_request_age=sc.max_request_age_ticks,
    )
    sup = Supervisor(settings, p, zeroing_speed_rpm=sc.zeroing_speed_rpm)
    path = state_file(rt)
    try:
        saved = load_state_file(path, rt.cfg.rig)
    except StateFileError as exc:
        # Start latched and unzeroed, and keep the file for whoever wants to look at it:
        # the next save would overwrite it.
        kept = path.with_name(path.name + ".unusable")
        with contextlib.suppress(OSError):
            os.replace(path, kept)
        rt.log.error("state file unusable, kept as %s: %s", kept, exc)
        sup.trip(f"state file unusable ({exc.detail}): zero again")
        return sup
    if saved is not None:
        sup.restore(saved)
        rt.log.warning("restored from %s: %s", path, sup.fault)
    return sup


class SupervisorShell:
    """The supervisor's I/O around its core object, on three kinds of thread.

    States and requests, one each per tick, are handled on Zenoh's threads as they
    arrive (:meth:`Runtime.on_message`): handing each to the event loop first cost about
    half a core at 1 kHz, more than the three other services of the loop together.
    Everything that depends on time passing (a request that does not come in time, a
    state that does not come at all, the periodic status) is done by a timer thread
    (:meth:`run_timers`), and the rare operator commands by the event loop. One lock
    keeps them from interleaving: the core object and the publishers are used under it
    only.

    Parameters
    ----------
    rt : Runtime
    sup : pendulab.supervisor.Supervisor
    path : Path
        The state file.
    """

    def __init__(self, rt: Runtime, sup: Supervisor, path: Path) -> None:
        self.rt = rt
        self.sup = sup
        self.path = path
        self.actuator_pub = rt.publisher(rt.keys.actuator)
        self.status_pub = rt.publisher(rt.keys.status)
        # The timer thread waits on this condition; a new deadline wakes it.
        self.lock = threading.Condition(threading.Lock())
        self.pending: int | None = None  # tick whose actuator command is still to be sent
        self.deadline = math.inf
        self.published_changes = -1
        self.saved: str | None = None
        self.last_status = 0.0
        k = rt.keys
        self.operator_types: dict[str, type[Message]] = {
            k.operator("mode"): OperatorMode,
            k.operator("zeroing_speed"): OperatorZeroingSpeed,
            k.operator("setpoint"): OperatorSetpoint,
            k.operator("estop"): OperatorEStop,
            k.operator("rearm"): OperatorRearm,
        }

    # -- under the lock --------------------------------------------------------------

    def _publish_actuator(self) -> None:
        u, reason = self.sup.command(time.monotonic())
        self.actuator_pub.put(
            Actuator(tick=max(self.sup.tick, 0), u=tuple(np.asarray(u).tolist()),
                     armed=self.sup.armed, reason=reason),
            sim_t=None,
        )  # fmt: skip
        self.pending, self.deadline = None, math.inf

    def _publish_status(self, force: bool = False) -> None:
        sup = self.sup
        if not force and sup.changes == self.published_changes:
            return
        self.published_changes = sup.changes
        self.last_status = time.monotonic()
        self.status_pub.put(sup.status())
        text = json.dumps(sup.persistent(), indent=1)
        if text != self.saved:
            try:
                atomic_write_text(self.path, text)
            except OSError as exc:
                # Not worth stopping the rig for: without the file a restarted
                # supervisor comes back unzeroed, which is safe. Counted and logged.
                self.rt.counters.drop("state_file", f"cannot write {self.path}: {exc}")
            else:
                self.saved = text

    # -- Zenoh's threads -------------------------------------------------------------

    def on_state(self, header: Any, state: State) -> None:
        """A state for a new tick: command it now, or once its request is here."""
        rt = self.rt
        if state.rig != rt.cfg.rig:
            rt.counters.drop("rig", f"{state.rig} state on a {rt.cfg.rig} rig")
            return
        now = time.monotonic()
        with self.lock:
            problem = self.sup.state_problem(state)
            if problem:
                rt.counters.drop("shape", problem)
                return
            if self.pending is not None:
                self._publish_actuator()  # a new tick overtook the old one
            self.sup.on_state(state, now)
            if self.sup.needs_request and not self.sup.has_request():
                self.pending = self.sup.tick
                self.deadline = now + self.sup.settings.request_timeout
                self.lock.notify()  # the timer thread sends it if the request is late
            else:
                self._publish_actuator()
            self._publish_status()
        rt.ticks.mark()

    def on_request(self, header: Any, request: Request) -> None:
        """A controller request: the pending tick's command goes out once it is here."""
        with self.lock:
            self.sup.on_request(request)
            if self.pending is not None and self.sup.has_request():
                self._publish_actuator()

    # -- the event loop --------------------------------------------------------------

    def on_operator(self, key: str, payload: bytes) -> None:
        """An operator command (mode, zeroing speed, set-point, e-stop, re-arm)."""
        kind = self.operator_types.get(key)
        if kind is None:
            return
        got = self.rt.decode(payload, kind)
        if got is None:
            return
        body = got[1]
        sup = self.sup
        with self.lock:
            if isinstance(body, OperatorMode):
                sup.request_mode(body.mode)
            elif isinstance(body, OperatorZeroingSpeed):
                sup.set_zeroing_speed(body.rpm)
            elif isinstance(body, OperatorSetpoint):
                sup.set_setpoint(body.x, body.y)
            elif isinstance(body, OperatorEStop):
                sup.estop(body.reason)
                self._publish_actuator()
            elif isinstance(body, OperatorRearm):
                sup.rearm()
            self._publish_status()
            self.lock.notify()  # a mode that moves the rig may make a stale state matter

    # -- the timer thread ------------------------------------------------------------

    def on_time(self, now: float) -> None:
        """What is due at ``now``: a late request's tick, a stale state, the status."""
        with self.lock:
            if self.pending is not None and now >= self.deadline:
                self._publish_actuator()  # the request did not come: zero this tick (or trip)
            was_armed = self.sup.armed
            self.sup.check_timeouts(now)
            if was_armed and not self.sup.armed:
                self._publish_actuator()  # latched: tell the acquisition at once
            self._publish_status(force=now - self.last_status >= STATUS_PERIOD)
            self.rt.info.update(
                {"late_requests": float(self.sup.late_requests), "armed": float(self.sup.armed)}
            )

    def next_due(self, now: float) -> float:
        """When :meth:`on_time` has something to do next (call under the lock).

        Always later than ``now`` right after :meth:`on_time`: a pending tick was sent,
        the status was published, and a state already stale either tripped the rig or
        does not matter (it is not moving; an operator command that starts it wakes the
        timer). A due time not in the future would make the timer thread spin, and
        under a real-time policy that keeps a core from everything else.
        """
        due = min(self.deadline, self.last_status + STATUS_PERIOD)
        stale = self.sup.state_time + self.sup.settings.state_timeout
        return min(due, stale) if stale > now else due

    def run_timers(self, stop: threading.Event) -> None:
        """The timer thread's loop, until ``stop`` is set."""
        try:
            while not stop.is_set():
                with self.lock:
                    now = time.monotonic()
                    # At most the status period (also to see ``stop``), at least a tenth
                    # of a millisecond: whatever is due, this thread never spins.
                    wait = min(max(self.next_due(now) - now, MIN_TIMER_WAIT), STATUS_PERIOD)
                    self.lock.wait(wait)
                self.on_time(time.monotonic())
        except BaseException:
            self.rt.log.exception("supervisor timer failed")
            raise


async def run(rt: Runtime) -> None:
    """The supervisor service."""
    sup = make_supervisor(rt)
    shell = SupervisorShell(rt, sup, state_file(rt))
    k = rt.keys
    operators = rt.inbox(k.operator_all, capacity=256)
    with shell.lock:
        shell._publish_status(force=True)
    stop = threading.Event()
    timers = threading.Thread(
        target=shell.run_timers, args=(stop,), name="supervisor-timers", daemon=True
    )
    timers.start()
    rt.on_message(k.state, State, shell.on_state, Freshness(rt.cfg.max_message_age))
    rt.on_message(k.request, Request, shell.on_request, Freshness(rt.cfg.max_message_age))
    rt.ready()
    try:
        while True:
            item = None
            with anyio.move_on_after(0.5):
                item = await operators.get()
            if item is not None:
                shell.on_operator(item[0], item[1])
            if not timers.is_alive():
                # Exit: the launcher restarts the service, and meanwhile the
                # acquisition's watchdog holds the motors at 0 V.
                raise RuntimeError("the supervisor's timer thread stopped")
    finally:
        stop.set()
        with shell.lock:
            shell.lock.notify()
        await anyio.to_thread.run_sync(timers.join, 2.0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("supervisor", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
