"""Supervisor: the only publisher of actuator commands.

Per state message (one per tick) it waits for the controller's request for that tick
(up to ``request_timeout_ms``), applies the rules of :mod:`pendulab.supervisor`
(mode, zeroing, soft limits, clamp, watchdogs) and publishes the actuator command. It
handles the operator commands (mode, zeroing speed, set-point, e-stop, re-arm),
publishes its status on every change and ten times a second, and keeps zeroing results
and the mode in a small state file so that they survive its own restart.

Run: ``python -m pendulab.services.supervisor --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import anyio
import numpy as np
from pendulab import params as params_mod
from pendulab.fileio import atomic_write_text
from pendulab.messages import (
    Actuator,
    Freshness,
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


async def run(rt: Runtime) -> None:
    """The supervisor service."""
    sup = make_supervisor(rt)
    path = state_file(rt)
    actuator_pub = rt.publisher(rt.keys.actuator)
    status_pub = rt.publisher(rt.keys.status)
    k = rt.keys
    # Room for a long stall's backlog: when behind, the loop takes the newest state and
    # every request (see below), so nothing queued is wasted, but a dropped request
    # would read as a silent controller.
    inbox = rt.inbox(k.state, k.request, k.operator_all, capacity=4096)
    fresh_state, fresh_request = (
        Freshness(rt.cfg.max_message_age),
        Freshness(rt.cfg.max_message_age),
    )
    operator_types = {
        k.operator("mode"): OperatorMode,
        k.operator("zeroing_speed"): OperatorZeroingSpeed,
        k.operator("setpoint"): OperatorSetpoint,
        k.operator("estop"): OperatorEStop,
        k.operator("rearm"): OperatorRearm,
    }
    pending: int | None = None  # tick whose actuator command is still to be sent
    deadline = math.inf
    published_changes = -1
    saved: str | None = None
    last_status = 0.0
    skipped = 0

    def publish_actuator() -> None:
        nonlocal pending, deadline
        u, reason = sup.command(time.monotonic())
        actuator_pub.put(
            Actuator(tick=max(sup.tick, 0), u=tuple(np.asarray(u).tolist()),
                     armed=sup.armed, reason=reason),
            sim_t=None,
        )  # fmt: skip
        pending, deadline = None, math.inf

    def publish_status(force: bool = False) -> None:
        nonlocal published_changes, saved, last_status
        if not force and sup.changes == published_changes:
            return
        published_changes = sup.changes
        last_status = time.monotonic()
        status_pub.put(sup.status())
        text = json.dumps(sup.persistent(), indent=1)
        if text != saved:
            try:
                atomic_write_text(path, text)
            except OSError as exc:
                # Not worth stopping the rig for: without the file a restarted
                # supervisor comes back unzeroed, which is safe. Counted and logged.
                rt.counters.drop("state_file", f"cannot write {path}: {exc}")
            else:
                saved = text

    def valid_state(payload: bytes) -> State | None:
        """The state in ``payload``, or ``None`` (the rejection counted)."""
        got = rt.decode(payload, State, fresh_state)
        if got is None:
            return None
        if got[1].rig != rt.cfg.rig:
            rt.counters.drop("rig", f"{got[1].rig} state on a {rt.cfg.rig} rig")
            return None
        problem = sup.state_problem(got[1])
        if problem:
            rt.counters.drop("shape", problem)
            return None
        return got[1]

    def take_state(state: State, now: float) -> None:
        nonlocal pending, deadline
        if pending is not None:
            publish_actuator()  # a new tick overtook the old one
        sup.on_state(state, now)
        rt.ticks.mark()
        if sup.needs_request and not sup.has_request():
            pending, deadline = sup.tick, now + sup.settings.request_timeout
        else:
            publish_actuator()

    def handle(key: str, payload: bytes, now: float) -> None:
        nonlocal pending, deadline
        if key == k.request:
            got_r = rt.decode(payload, Request, fresh_request)
            if got_r is None:
                return
            sup.on_request(got_r[1])
            if pending is not None and sup.has_request():
                publish_actuator()
        elif key in operator_types:
            got_o = rt.decode(payload, operator_types[key])
            if got_o is None:
                return
            body = got_o[1]
            if isinstance(body, OperatorMode):
                sup.request_mode(body.mode)
            elif isinstance(body, OperatorZeroingSpeed):
                sup.set_zeroing_speed(body.rpm)
            elif isinstance(body, OperatorSetpoint):
                sup.set_setpoint(body.x, body.y)
            elif isinstance(body, OperatorEStop):
                sup.estop(body.reason)
                publish_actuator()
            elif isinstance(body, OperatorRearm):
                sup.rearm()

    publish_status(force=True)
    rt.ready()
    while True:
        now = time.monotonic()
        wait = min(deadline, now + sup.settings.state_timeout, last_status + STATUS_PERIOD) - now
        item = None
        with anyio.move_on_after(max(wait, 0.0)):
            item = await inbox.get()
        now = time.monotonic()
        if item is None:
            if pending is not None and now >= deadline:
                publish_actuator()  # the request did not come: zero this tick (or trip)
            else:
                was_armed = sup.armed
                sup.check_timeouts(now)
                if was_armed and not sup.armed:
                    publish_actuator()  # latched: tell the acquisition at once
            publish_status(force=now - last_status >= STATUS_PERIOD)
            continue
        # Behind? Take everything queued; of the states only the newest valid one matters
        # (the controller answers the newest, and an old tick's command is no use now).
        # Every state is decoded first: a rejected payload that happens to arrive last
        # must neither hide the real newest state (its tick would get no command) nor
        # escape being counted.
        batch = [item, *inbox.drain()]
        states = {
            index: state
            for index, (key, payload, _) in enumerate(batch)
            if key == k.state and (state := valid_state(payload)) is not None
        }
        newest_state = max(states, default=-1)
        skipped += max(0, len(states) - 1)
        for index, (key, payload, _) in enumerate(batch):
            if key == k.state:
                if index == newest_state:
                    take_state(states[index], now)
                continue
            handle(key, payload, now)
        publish_status()
        rt.info.update(
            {
                "late_requests": float(sup.late_requests),
                "armed": float(sup.armed),
                "skipped_states": float(skipped),
            }
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("supervisor", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
