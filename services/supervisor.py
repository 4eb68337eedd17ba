"""Supervisor: the only publisher of actuator commands.

Per state message (one per tick, handled on Zenoh's thread as it arrives) it waits for
the controller's request for that tick (up to ``request_timeout_ms``), applies the rules
of :mod:`pendulab.safety.supervisor` (mode, zeroing, soft limits, clamp, watchdogs) and
publishes the actuator command. It handles the operator commands (mode, zeroing speed,
set-point, e-stop, re-arm), publishes its status on every change and ten times a second,
and keeps zeroing results and the mode in a small state file so that they survive its
own restart. Its last act on a clean stop (SIGTERM, SIGINT) is to mark the file so: it
then comes back idle and armed, while after a crash it comes back latched.

Run: ``python -m pendulab.services.supervisor --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import collections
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
from pendulab.common.fileio import LatestTextWriter, atomic_write_text
from pendulab.plant import params as params_mod
from pendulab.safety.supervisor import SafetySettings, StateFileError, Supervisor, load_state_file
from pendulab.services._runtime import Runtime, service_main
from pendulab.wire import config as config_mod
from pendulab.wire.messages import (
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

STATUS_PERIOD = 0.1  # s
#: Shortest sleep of the timer thread [s]: a late request's tick goes out at most this
#: much after its deadline.
MIN_TIMER_WAIT = 1e-4


def state_file(rt: Runtime) -> Path:
    """Where zeroing results and the mode are kept."""
    return config_mod.state_path(rt.cfg, rt.cfg.supervisor.state_file, "supervisor")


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
        request_timeout=rt.cfg.request_wait,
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
        if sup.armed:
            rt.log.info(
                "restored from %s after a clean stop: idle, %s",
                path,
                "zeroing kept" if sup.zeroed else "not zeroed",
            )
        else:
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
    sup : pendulab.safety.supervisor.Supervisor
    path : Path
        The state file.
    """

    def __init__(self, rt: Runtime, sup: Supervisor, path: Path) -> None:
        self.rt = rt
        self.sup = sup
        self.path = path
        self.actuator_pub = rt.publisher(rt.keys.actuator)
        self.status_pub = rt.publisher(rt.keys.status)
        # The timer thread waits on this condition; a new deadline wakes it. The two
        # per-tick handlers take its lock directly (``mutex``, the same lock): the
        # condition's own ``with`` is a Python-level call on each side, twice a tick.
        self.mutex = threading.Lock()
        self.lock = threading.Condition(self.mutex)
        self.pending: int | None = None  # tick whose actuator command is still to be sent
        self.deadline = math.inf
        self.published_changes = -1
        #: The latest operator re-arm's mark, carried by every command (0: none yet): the
        #: acquisition re-arms its watchdog on the first armed command with a new one.
        self.rearm_mark = 0
        #: The state file, written off the lock (:meth:`_publish_status`).
        self.writer = LatestTextWriter(path, self._state_file_failed)
        self.last_status = 0.0
        #: Set by :meth:`close`: the handlers still called until the subscribers go (the
        #: runtime undeclares them after ``run`` returns) do nothing, so the file marked
        #: clean stays the last word and no command follows it.
        self.closed = False
        #: Failures of the other components of this process, not yet latched
        #: (:meth:`on_component_fault`).
        self.component_faults: collections.deque[str] = collections.deque()
        k = rt.keys
        self.operator_types: dict[str, type[Message]] = {
            k.operator("mode"): OperatorMode,
            k.operator("zeroing_speed"): OperatorZeroingSpeed,
            k.operator("setpoint"): OperatorSetpoint,
            k.operator("estop"): OperatorEStop,
            k.operator("rearm"): OperatorRearm,
        }

    # -- under the lock --------------------------------------------------------------

    def _latch_component_faults(self) -> bool:
        """Trip on the failures reported since the last command; whether there were any."""
        tripped = False
        while self.component_faults:
            self.sup.trip(self.component_faults.popleft())
            tripped = True
        return tripped

    def _publish_actuator(self) -> None:
        if self.component_faults:
            self._latch_component_faults()  # never a command after a reported failure
        u, reason = self.sup.command_values(time.monotonic())
        self.actuator_pub.put(
            Actuator(
                tick=max(self.sup.tick, 0), u=u, armed=self.sup.armed, reason=reason,
                rearm_mark=self.rearm_mark,
            ),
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
        # The first write after start also clears the previous run's clean-stop mark:
        # a crash from now on must read as a crash. Written on the writer's thread: this
        # may be the loop's thread, and a write with its syncs takes up to tens of ms.
        self.writer.submit(json.dumps(sup.persistent(), indent=1))

    def _state_file_failed(self, exc: OSError) -> None:
        # Not worth stopping the rig for: without the file a restarted supervisor comes
        # back unzeroed, which is safe. Counted and logged.
        self.rt.counters.drop("state_file", f"cannot write {self.path}: {exc}")

    def flush_state_file(self, timeout: float = 10.0) -> bool:
        """Wait until the state file holds the last status's state (not under the lock)."""
        return self.writer.flush(timeout)

    def close(self, clean: bool) -> None:
        """Stop handling anything; on a clean stop, mark the state file clean.

        Called once, as the shell's last act, after the timer thread has stopped: under
        the lock, so that no handler's command or file write comes after it. Without a
        clean stop (``run`` failed) the file keeps what the run last wrote, which a
        restart reads as a crash.
        """
        with self.lock:
            if self.closed:
                return
            self.closed = True
            self.writer.close()  # what it holds goes first: the mark must be the last word
            if not clean:
                return
            try:
                text = json.dumps(self.sup.persistent(clean_stop=True), indent=1)
                atomic_write_text(self.path, text)
            except OSError as exc:
                self._state_file_failed(exc)
                return
            self.rt.log.info("stopped cleanly; %s says so", self.path)

    # -- Zenoh's threads -------------------------------------------------------------

    def on_state(self, header: Any, state: State) -> None:
        """A state for a new tick: command it now, or once its request is here."""
        rt = self.rt
        if state.rig != rt.cfg.rig:
            rt.counters.drop("rig", f"{state.rig} state on a {rt.cfg.rig} rig")
            return
        now = time.monotonic()
        with self.mutex:
            if self.closed:
                return
            problem = self.sup.state_problem(state)
            if problem:
                rt.counters.drop("shape", problem)
                return
            if self.pending is not None:
                self._publish_actuator()  # a new tick overtook the old one
            self.sup.on_state(state, now, checked=True)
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
        with self.mutex:
            if self.closed:
                return
            if header is None:  # no header known (a bench calling the shell)
                self.sup.on_request(request)
            else:
                self.sup.on_request(request, header.seq, header.src)
            if self.pending is not None and self.sup.has_request():
                self._publish_actuator()

    def on_component_fault(self, reason: str) -> None:
        """A component of this process failed on a message (any thread): 0 V, latched.

        The failure is queued and latched at once when the lock is free, else by whoever
        holds it before its next command (:meth:`_publish_actuator`): the report may come
        from inside this shell's own put (a component it delivers to failed), where
        waiting for the lock would wait for ever.
        """
        self.component_faults.append(reason)
        if self.lock.acquire(blocking=False):
            try:
                if not self.closed and self._latch_component_faults():
                    self._publish_actuator()
                    self._publish_status()
            finally:
                self.lock.release()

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
            if self.closed:
                return
            if isinstance(body, OperatorMode):
                sup.request_mode(body.mode, body.at_tick)
            elif isinstance(body, OperatorZeroingSpeed):
                sup.set_zeroing_speed(body.rpm)
            elif isinstance(body, OperatorSetpoint):
                sup.set_setpoint(body.x, body.y)
            elif isinstance(body, OperatorEStop):
                sup.estop(body.reason)
                self._publish_actuator()
            elif isinstance(body, OperatorRearm):
                sup.rearm()
                # Unique across this supervisor's restarts (a count would start again).
                self.rearm_mark = max(time.time_ns(), self.rearm_mark + 1)
            self._publish_status()
            self.lock.notify()  # a mode that moves the rig may make a stale state matter

    # -- the timer thread ------------------------------------------------------------

    def on_time(self, now: float) -> None:
        """What is due at ``now``: a late request's tick, a stale state, the status."""
        with self.lock:
            if self.closed:
                return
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
    rt.on_component_fault(shell.on_component_fault)
    rt.ready()
    clean = False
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
    except anyio.get_cancelled_exc_class():
        # Cancelled: on SIGTERM or SIGINT (a clean stop, the runtime says so), or because
        # another component of this process failed (a crash, as is anything else that
        # ends this loop).
        clean = bool(rt.stop_signal)
        raise
    finally:
        stop.set()
        with shell.lock:
            shell.lock.notify()
        # Shielded: in a cancelled scope the wait would end at once, and the file must
        # be marked after the timer thread's last command, not before.
        with anyio.CancelScope(shield=True):
            await anyio.to_thread.run_sync(timers.join, 2.0)
        shell.close(clean)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("supervisor", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
