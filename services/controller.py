"""Controller: the law of the current mode, once per state, as a request to the supervisor.

It never commands the actuator: its requests go to the supervisor, which decides. The
laws are designed once at start-up (python-control is imported here and nowhere on
the per-tick path) and reset on every mode change.

H-bridge modes: ``simple`` (digital LQR about hanging, Table 5.2.2), ``inverted``
(Table 5.2.4), ``servo`` (the hanging regulator tracking the operator's set-point with
a ramped reference). Furuta modes: ``swingup`` (simplified energy swing-up of seed 001
sec. 4.1 with the switch to LQR at 10 degrees, sec. 4.2) and ``inverted`` (LQR only).

Run: ``python -m pendulab.services.controller --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
from pendulab import params as params_mod
from pendulab.laws import ControlLaw
from pendulab.messages import Freshness, Header, Request, State, Status
from pendulab.services._runtime import Runtime, service_main

#: Set-point ramp of the cart servo [m/s]: keeps large moves inside the voltage limit.
SERVO_RAMP = 0.25


def build_laws(rig: str, p: Any, dt: float) -> dict[str, ControlLaw]:
    """One law per moving mode of ``rig``, designed for control period ``dt``."""
    if rig == "hbridge":
        from pendulab import hbridge_control as hc

        rate = 1.0 / dt
        return {
            "simple": hc.regulator(p, "simple", rate),
            "inverted": hc.regulator(p, "inverted", rate),
            "servo": hc.cart_servo(p, "simple", rate, max_setpoint_speed=SERVO_RAMP),
        }
    from pendulab import furuta_control as fc

    design = fc.design_lqr(p, dt=dt)  # one design, two law objects (separate memory)
    balance = fc.balance_law(p, design)
    swing = fc.SwitchingController(fc.EnergySwingUp(u_max=p.u_max), balance, control_period=dt)
    return {"swingup": swing, "inverted": fc.balance_law(p, design)}


def reference_for(mode: str, status: Status | None) -> np.ndarray | None:
    """The law's reference: the servo set-point, else the law's own operating point."""
    if mode == "servo" and status is not None and len(status.setpoint) == 2:
        return np.array(status.setpoint, dtype=float)
    return None


async def run(rt: Runtime) -> None:
    """The controller service."""
    p = params_mod.load(rt.cfg.params_name, rig=rt.cfg.rig)
    laws = build_laws(rt.cfg.rig, p, rt.cfg.control_period)
    pub = rt.publisher(rt.keys.request)
    lock = threading.Lock()  # mode, set-point and the laws' memory, shared with the loop
    status: Status | None = None
    mode = "idle"

    def on_state(header: Header, state: State) -> None:
        rt.ticks.mark()
        with lock:
            law = laws.get(mode)
            if law is None or state.rig != rt.cfg.rig:
                return  # idle, zeroing or fault: the supervisor needs no request
            x = np.asarray(state.x, dtype=float)
            u = np.atleast_1d(law.step(x, reference_for(mode, status)))
            current = mode
            phase = str(getattr(law, "phase", ""))
        if not np.all(np.isfinite(u)):
            rt.counters.drop("nonfinite", f"law {current} produced {u}")
            return
        request = Request(tick=state.tick, u=tuple(u.tolist()), mode=current, phase=phase)
        pub.put(request, sim_t=header.sim_t)

    rt.on_message(rt.keys.state, State, on_state, Freshness(rt.cfg.max_message_age))
    status_inbox = rt.inbox(rt.keys.status, capacity=8)
    rt.log.info("laws ready for modes %s", ", ".join(laws))
    rt.ready()
    while True:
        _, payload, _ = await status_inbox.get()
        got = rt.decode(payload, Status)
        if got is None:
            continue
        with lock:
            status = got[1]
            if status.mode != mode:
                mode = status.mode
                if mode in laws:
                    laws[mode].reset()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("controller", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
