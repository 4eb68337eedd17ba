"""The browser dashboard: one more Zenoh client, drawn with viser (replaces the VeriStand GUI).

The dashboard talks to the rig only through Zenoh, on the keys every client uses: it
reads state, status, requests, actuator commands, health and liveliness, and sends the
operator commands the CLI sends (``pendulab op``). It never commands the motors: the
supervisor does.

The fast streams (state, request, actuator: one message per control tick) arrive in
ring channels of one sample that Zenoh fills without calling Python; the dashboard
takes the newest of each 50 times a second. So the 1 kHz loop's processes do no work
for it beyond one more network copy, and the browser gets at most one batch of changes
per frame (the scene at 25 Hz, text and plots at 5 Hz) whatever the tick rate.

Run it with ``pendulab up`` (a service like the others) or alone against a running rig
with ``pendulab dashboard``. It serves on ``127.0.0.1:8080`` unless told otherwise;
served on any other address, a browser must log in with a token before it may operate
the rig (:mod:`pendulab.dashboard.auth`).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import anyio
import numpy as np
import zenoh
from pendulab.dashboard.auth import LoginGate, LoginResult, choose_token
from pendulab.dashboard.model import (
    MODE_BUTTONS,
    PLOTS,
    ZEROING_WARN_RPM,
    DashboardModel,
)
from pendulab.dashboard.scene import FurutaScene, HBridgeScene, click_on_plane
from pendulab.wire import messages as m
from pendulab.wire.bus import Counters, decode_counted, operator_publisher
from pendulab.wire.keys import ROOT, RigKeys, rig_of

log = logging.getLogger("pendulab.dashboard")

#: Frames per second of the dashboard's own loop (sampling the rig for plots and trace).
SAMPLE_HZ = 50.0
#: The scene is redrawn every this many frames (25 Hz).
SCENE_EVERY = 2
#: Most points a plot's series is sent with: a plot on the panel is about 320 pixels
#: wide, and the 10 s window holds 500 samples (what each page decodes and redraws five
#: times a second, with software WebGL on its main thread).
MAX_PLOT_POINTS = 250
#: Text, buttons and plots are refreshed this often [s].
PANEL_PERIOD = 0.2
#: The health table and the list of rigs on the network [s].
HEALTH_PERIOD = 0.5
DISCOVERY_PERIOD = 5.0
#: Shortest pause between two frames [s], also when the loop runs behind.
MIN_FRAME_GAP = 0.004

PLOT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd")
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class RigLink:
    """The Zenoh side of one rig: what the dashboard reads and the commands it sends.

    Parameters
    ----------
    session : zenoh.Session
    rig_id : str
    counters : pendulab.wire.bus.Counters
        Where undecodable messages are counted (the dashboard's health).
    """

    def __init__(self, session: zenoh.Session, rig_id: str, counters: Counters) -> None:
        self.session = session
        self.keys = RigKeys(rig_id)
        self.counters = counters
        ring = zenoh.handlers.RingChannel
        self._fast = {
            m.State: session.declare_subscriber(self.keys.state, ring(1)),
            m.Request: session.declare_subscriber(self.keys.request, ring(1)),
            m.Actuator: session.declare_subscriber(self.keys.actuator, ring(1)),
            m.Status: session.declare_subscriber(self.keys.status, ring(1)),
        }
        self._health = session.declare_subscriber(self.keys.health_all, ring(64))
        self._alive = session.liveliness().declare_subscriber(
            self.keys.alive_all, ring(64), history=True
        )
        self._pubs: dict[str, Any] = {}
        # One sequence per key: a receiver (the logger) counts gaps per key and source.
        self._seq: dict[str, int] = {}
        self._lock = threading.Lock()

    def poll(self, model: DashboardModel, now: float) -> None:
        """Hand everything that arrived since the last poll to ``model``."""
        for kind, sub in self._fast.items():
            sample = sub.try_recv()
            if sample is None:
                continue
            got = decode_counted(sample.payload.to_bytes(), kind, self.counters, None)
            if got is None:
                continue
            body = got[1]
            if isinstance(body, m.State):
                model.on_state(body, now)
            elif isinstance(body, m.Status):
                model.on_status(body)
            elif isinstance(body, m.Request):
                model.on_request(body)
            else:
                model.on_actuator(body)
        while (sample := self._health.try_recv()) is not None:
            got = decode_counted(sample.payload.to_bytes(), m.Health, self.counters, None)
            if got is not None:
                model.on_health(got[1], now)
        while (sample := self._alive.try_recv()) is not None:
            service = str(sample.key_expr).rsplit("/", 1)[-1]
            model.on_alive(service, sample.kind == zenoh.SampleKind.PUT)

    def query_params(self, model: DashboardModel, timeout: float = 1.0) -> bool:
        """Ask the acquisition for the parameter set in use; ``True`` if it answered."""
        for reply in self.session.get(self.keys.params, timeout=timeout):
            if reply.ok is None:
                continue
            got = decode_counted(reply.ok.payload.to_bytes(), m.Params, self.counters, None)
            if got is not None:
                model.on_params(got[1].rig, got[1].name, got[1].values)
                return True
        return False

    def send(self, command: str, body: m.Message) -> None:
        """Put one operator command (the same key and message ``pendulab op`` uses)."""
        with self._lock:
            pub = self._pubs.get(command)
            if pub is None:
                pub = self._pubs[command] = operator_publisher(
                    self.session, self.keys.operator(command)
                )
            seq = self._seq[command] = self._seq.get(command, 0) + 1
            pub.put(m.encode(body, seq=seq, src="dashboard"))
            self.counters.published += 1

    def close(self) -> None:
        """Undeclare the subscribers and publishers."""
        for sub in (*self._fast.values(), self._health, self._alive):
            sub.undeclare()
        with self._lock:
            for pub in self._pubs.values():
                pub.undeclare()
            self._pubs.clear()


def discover_rigs(session: zenoh.Session, timeout: float = 1.0) -> list[str]:
    """The rig ids with at least one live service on the network."""
    rigs = set()
    for reply in session.liveliness().get(f"{ROOT}/*/alive/*", timeout=timeout):
        if reply.ok is not None and (rig := rig_of(str(reply.ok.key_expr))) is not None:
            rigs.add(rig)
    return sorted(rigs)


def plot_points(n: int, most: int = MAX_PLOT_POINTS) -> np.ndarray:
    """Indices of at most ``most`` of ``n`` samples, evenly spaced, the newest always in."""
    if n <= most:
        return np.arange(n)
    stride = -(-n // most)  # ceil
    return np.arange(n - 1, -1, -stride)[::-1]


def _uplot_series(labels: Sequence[str], unit: str) -> tuple[dict[str, Any], ...]:
    first = {"label": "t [s]"}
    rest = [
        {"label": label, "stroke": PLOT_COLORS[i % len(PLOT_COLORS)], "width": 1.5}
        for i, label in enumerate(labels)
    ]
    return (first, *rest)


class Dashboard:
    """The page: the viser server, its controls and scene, fed by a :class:`RigLink`.

    Parameters
    ----------
    server : viser.ViserServer
    session : zenoh.Session
    rig_id : str
        The rig shown first.
    rig : str or None
        Its kind if known (from the configuration).
    counters : pendulab.wire.bus.Counters
    soft_margin : float
        The supervisor's soft-limit margin (fraction of each axis length, sec. 6.4).
    """

    def __init__(
        self,
        server: Any,
        session: zenoh.Session,
        *,
        rig_id: str,
        rig: str | None,
        counters: Counters,
        soft_margin: float = 0.05,
        gate: LoginGate | None = None,
    ) -> None:
        self.server = server
        self.session = session
        self.counters = counters
        self.soft_margin = soft_margin
        self.gate = gate if gate is not None else LoginGate(None)
        self.lock = threading.Lock()
        self.model = DashboardModel(rig_id, rig)
        self.link = RigLink(session, rig_id, counters)
        self.rig_scene: HBridgeScene | FurutaScene | None = None
        self.scene_kind: str | None = None
        self.params_known = False
        self.acquisition_was_alive = False
        self._mode_buttons: dict[str, Any] = {}
        self._plots: list[Any] = []
        self._rig_gui: list[Any] = []
        self._speed_synced = False
        self._hand_buttons: dict[str, Any] = {}
        self._login_boxes: dict[int, Any] = {}
        self._retired: list[RigLink] = []
        self._build_gui()
        if self.gate.required:
            server.on_client_connect(self._ask_to_log_in)
            server.on_client_disconnect(lambda client: self.gate.forget(client.client_id))

    # -- commands ----------------------------------------------------------------------

    def send(self, command: str, body: m.Message, client: Any = None) -> None:
        """Send an operator command to the rig shown, if the browser ``client`` may."""
        client_id = getattr(client, "client_id", None)
        if not self.gate.allows(command, client_id):
            self.gate.refuse()
            self.counters.drop("login", f"{command} from a browser that has not logged in")
            if client is not None:
                client.add_notification(
                    "Log in first",
                    f"Not sent: {command}. Log in with the dashboard's token to operate "
                    "the rig (the e-stop works without).",
                    auto_close_seconds=6.0,
                    color="red",
                )
                self._ask_to_log_in(client)
            return
        with self.lock:
            link = self.link
        try:
            link.send(command, body)
        except zenoh.ZError as exc:  # the network is down: say so, keep serving
            log.warning("cannot send %s: %s", command, exc)

    # -- the page ----------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.title = gui.add_markdown(f"## pendulab · {self.model.rig_id}")
        self.rig_select = gui.add_dropdown(
            "Rig", (self.model.rig_id,), initial_value=self.model.rig_id, hint="rigs on the network"
        )
        self.rig_select.on_update(self._rig_chosen)

        self.estop = gui.add_button(
            "EMERGENCY STOP", color="red", hint="0 V on every motor, latched until re-armed"
        )
        self.estop.on_click(
            lambda e: self.send("estop", m.OperatorEStop(reason="dashboard e-stop"), e.client)
        )
        self.rearm = gui.add_button("Re-arm", color="yellow", hint="clear the fault; stays idle")
        self.rearm.on_click(lambda e: self.send("rearm", m.OperatorRearm(), e.client))
        self.safety = gui.add_markdown("")
        self.voltages = gui.add_markdown("")

        self.modes_folder = gui.add_folder("Mode")
        with self.modes_folder:
            self.mode_note = gui.add_markdown("")

        with gui.add_folder("Zeroing"):
            self.speed = gui.add_slider(
                "Zeroing speed [rpm]", min=10, max=300, step=5, initial_value=100
            )
            self.speed.on_update(self._speed_changed)
            self.speed_warning = gui.add_markdown("", visible=False)
            self.zero_progress = gui.add_progress_bar(0.0, animated=False)
            self.zeroing_text = gui.add_markdown("not zeroed")

        self.servo_folder = gui.add_folder("Servo set-point")
        with self.servo_folder:
            self.setpoint = gui.add_vector2(
                "Set-point x, y [m]", (0.0, 0.0), min=(-0.3, -0.3), max=(0.3, 0.3), step=0.005
            )
            self.send_setpoint = gui.add_button("Send set-point")
            self.send_setpoint.on_click(
                lambda e: self._send_setpoint(*self.setpoint.value, client=e.client)
            )
            self.click_to_set = gui.add_checkbox(
                "Click in the XY plane sets it", False, hint="click the floor of the 3D view"
            )

        with gui.add_folder("View"):
            self.state_text = gui.add_markdown("")
            self.trace_seconds = gui.add_number("XY trace [s]", 10.0, min=1.0, max=120.0, step=1.0)
            self.plot_seconds = gui.add_number("Plot window [s]", 10.0, min=1.0, max=60.0, step=1.0)

        self.plots_folder = gui.add_folder("Plots")

        self.emulation_folder = gui.add_folder("Emulation", visible=False)
        with self.emulation_folder:
            for label, kind, hint in (
                ("Tap the pendulum", "tap", "the seed 001 tap: 4.3e-3 N s on the bob"),
                ("Lift upright and hold", "lift", "as before pressing inverted on the rig"),
                ("Hold where it is", "hold", "the operator's hand holds pendulum and carriage"),
                ("Release", "release", "let go of the pendulum"),
            ):
                button = gui.add_button(label, hint=hint)
                button.on_click(
                    lambda e, k=kind: self.send(
                        "disturbance", m.OperatorDisturbance(kind=k), e.client
                    )
                )
                self._hand_buttons[kind] = button

        with gui.add_folder("Logging"):
            self.log_text = gui.add_markdown("")
            start = gui.add_button("Start logging")
            start.on_click(lambda e: self.send("log", m.OperatorLog(action="start"), e.client))
            stop = gui.add_button("Stop logging")
            stop.on_click(lambda e: self.send("log", m.OperatorLog(action="stop"), e.client))

        with gui.add_folder("Health"):
            self.health = gui.add_markdown("")

        self.server.scene.add_grid(
            "/grid", width=1.0, height=1.0, cell_size=0.05, position=(0, 0, -0.2)
        )
        self.server.scene.on_click()(self._scene_clicked)

    def _build_rig_gui(self, rig: str) -> None:
        """The parts of the page that differ between rigs: mode buttons and plots."""
        for handle in self._rig_gui:
            handle.remove()
        self._rig_gui.clear()
        self._mode_buttons.clear()
        self._plots.clear()
        gui = self.server.gui
        with self.modes_folder:
            for mode, label in MODE_BUTTONS[rig]:
                button = gui.add_button(label)
                button.on_click(
                    lambda e, mo=mode: self.send("mode", m.OperatorMode(mode=mo), e.client)
                )
                self._mode_buttons[mode] = button
                self._rig_gui.append(button)
        with self.plots_folder:
            for title, labels, unit in PLOTS[rig]:
                empty = tuple(np.zeros(2) for _ in range(len(labels) + 1))
                plot = gui.add_uplot(
                    data=empty,
                    series=_uplot_series(labels, unit),
                    title=f"{title} [{unit}]",
                    scales={"x": {"time": False}},
                    aspect=2.2,
                )
                self._plots.append(plot)
                self._rig_gui.append(plot)
        # The Furuta rig zeroes by marking its rest (no drive, no speed), has no carriage
        # to trace, and swings itself up: only the tap acts on it.
        hbridge = rig == "hbridge"
        self.servo_folder.visible = self.speed.visible = self.trace_seconds.visible = hbridge
        for kind, button in self._hand_buttons.items():
            button.visible = hbridge or kind == "tap"

    def _build_scene(self, rig: str) -> None:
        if self.rig_scene is not None:
            self.rig_scene.remove()
        p = self.model.params
        if rig == "hbridge":
            self.rig_scene = HBridgeScene(
                self.server.scene, l_p=p.get("l_p", 0.0915), soft_margin=self.soft_margin
            )
        else:
            self.rig_scene = FurutaScene(
                self.server.scene, l0=p.get("l0", 0.2), l1=p.get("l1", 0.08)
            )
        self.scene_kind = rig

    def _speed_changed(self, event: Any) -> None:
        value = float(self.speed.value)
        self.speed_warning.content = (
            f"**Warning:** above {ZEROING_WARN_RPM:.0f} rpm the axis lengths lose accuracy "
            "(seed 000 sec. 6.5)."
        )
        self.speed_warning.visible = value > ZEROING_WARN_RPM
        client = getattr(event, "client", None)
        if client is not None:  # a person moved it, not a sync
            self.send("zeroing_speed", m.OperatorZeroingSpeed(rpm=value), client)

    def _send_setpoint(self, x: float, y: float, *, client: Any) -> None:
        self.send("setpoint", m.OperatorSetpoint(x=float(x), y=float(y)), client)

    def _ask_to_log_in(self, client: Any) -> None:
        """Show browser ``client`` the login box (once at a time)."""
        if client.client_id in self.gate.authorised or client.client_id in self._login_boxes:
            return
        with client.gui.add_modal("Log in to operate the rig") as modal:
            client.gui.add_markdown(
                "This page is served beyond the rig computer: enter the dashboard's token "
                "to operate the rig. The emergency stop works without it."
            )
            token = client.gui.add_text("Token", "")
            answer = client.gui.add_markdown("")
            log_in = client.gui.add_button("Log in")
            estop = client.gui.add_button("EMERGENCY STOP", color="red")
            watch = client.gui.add_button("Watch only")
        self._login_boxes[client.client_id] = modal

        def close() -> None:
            self._login_boxes.pop(client.client_id, None)
            modal.close()

        def attempt(_: Any) -> None:
            result = self.gate.log_in(client.client_id, str(token.value), time.monotonic())
            token.value = ""
            if result is LoginResult.OK:
                log.info("browser %d logged in", client.client_id)
                close()
            elif result is LoginResult.LOCKED:
                wait = self.gate.locked_for(client.client_id, time.monotonic())
                answer.content = f"**Too many wrong tokens:** try again in {wait:.0f} s."
                log.warning("browser %d locked out after wrong tokens", client.client_id)
            else:
                answer.content = "**Wrong token.**"
                log.warning("browser %d entered a wrong token", client.client_id)

        log_in.on_click(attempt)
        estop.on_click(
            lambda _: self.send("estop", m.OperatorEStop(reason="dashboard e-stop"), client)
        )
        watch.on_click(lambda _: close())

    def _scene_clicked(self, event: Any) -> None:
        if not self.click_to_set.value or self.model.rig != "hbridge":
            return
        hit = click_on_plane(event.ray_origin, event.ray_direction, 0.0)
        if hit is None:
            return
        lo, hi = -0.3, 0.3
        x, y = min(max(hit[0], lo), hi), min(max(hit[1], lo), hi)
        self.setpoint.value = (x, y)
        self._send_setpoint(x, y, client=getattr(event, "client", None))

    def _rig_chosen(self, event: Any) -> None:
        client = getattr(event, "client", None)
        if client is not None and not self.gate.allows("select_rig", client.client_id):
            # The page is shared: a browser that has not logged in may not switch the rig
            # everyone's commands go to.
            self.gate.refuse()
            self.counters.drop("login", "rig choice from a browser that has not logged in")
            self.rig_select.value = self.model.rig_id
            self._ask_to_log_in(client)
            return
        self._select_rig(str(self.rig_select.value))

    def _select_rig(self, rig_id: str) -> None:
        if rig_id == self.model.rig_id:
            return
        with self.lock:
            old = self.link
            self.link = RigLink(self.session, rig_id, self.counters)
            self.model = DashboardModel(rig_id, None)
            self.params_known = False
            self.acquisition_was_alive = False
            # Closed by the frame loop, which may be polling it right now.
            self._retired.append(old)
        self.title.content = f"## pendulab · {rig_id}"
        self._speed_synced = False

    # -- the loop --------------------------------------------------------------------------

    def frame(self, now: float, frame_no: int, *, panel: bool, health: bool) -> None:
        """One pass: read the rig, then update what is due."""
        with self.lock:
            link, model = self.link, self.model
            retired, self._retired = self._retired, []
        for old in retired:
            old.close()
        link.poll(model, now)
        model.sample(now)
        rig = model.rig
        if rig is None:
            if health:
                self.health.content = model.health_markdown(now)
                self.safety.content = model.safety_text(now)
            return
        # Only the scene's few poses go in one atomic batch, so that the carriage and the
        # pendulum move together. Viser sends nothing while any atomic block is open: a
        # frame that held one throughout would, on a loaded machine where frames run
        # back to back, starve the page of every update (seen: the page froze for good
        # while the dashboard ran on).
        if rig != self.scene_kind:
            with self.server.atomic():
                self._build_rig_gui(rig)
                self._build_scene(rig)
        if frame_no % SCENE_EVERY == 0:
            with self.server.atomic():
                self._update_scene(now)
        if panel:
            self._update_panel(now)
        if health:
            self.health.content = model.health_markdown(now)
            self.log_text.content = f"**File:** {model.logger_text()}"
            self.emulation_folder.visible = model.emulated()

    def _update_scene(self, now: float) -> None:
        model, s = self.model, self.model.state
        if s is None or self.rig_scene is None:
            return
        if isinstance(self.rig_scene, HBridgeScene) and len(s.x) >= 6:
            st = model.status
            self.rig_scene.update(
                x=s.x[3],
                y=s.x[4],
                theta_p=s.x[5],
                trace=model.trace_points(now, float(self.trace_seconds.value)),
                axis_lengths=tuple(st.axis_lengths) if st is not None and st.zeroed else (),
                soft_active=tuple(st.soft_limits) if st is not None else (),
                setpoint=(
                    (st.setpoint[0], st.setpoint[1])
                    if st is not None and st.mode == "servo" and len(st.setpoint) == 2
                    else None
                ),
            )
        elif isinstance(self.rig_scene, FurutaScene) and len(s.x) >= 4:
            self.rig_scene.update(alpha=s.x[0], beta=s.x[1])

    def _update_panel(self, now: float) -> None:
        model = self.model
        self.safety.content = model.safety_text(now)
        self.voltages.content = model.voltages_text()
        self.state_text.content = model.state_text()
        not_allowed = []
        for button in model.mode_buttons():
            handle = self._mode_buttons.get(button.mode)
            if handle is None:
                continue
            color = "green" if button.active else (None if button.allowed else "gray")
            if handle.color != color:
                handle.color = color
            if not button.allowed and not button.active:
                not_allowed.append(button.label)
        self.mode_note.content = (
            f"Not allowed now: {', '.join(not_allowed)} (pressing one shows the reason)."
            if not_allowed
            else ""
        )
        zv = model.zeroing_view()
        if not self._speed_synced and model.status is not None:
            self.speed.value = min(max(round(zv.speed_rpm / 5) * 5, 10), 300)
            self._speed_synced = True
        if zv.warning:
            self.speed_warning.content = f"**Warning:** {zv.warning}"
        self.speed_warning.visible = self.speed.visible and (
            bool(zv.warning) or float(self.speed.value) > ZEROING_WARN_RPM
        )
        self.zero_progress.value = 100.0 * (1.0 if zv.zeroed and not zv.phase else zv.progress)
        lines = []
        if zv.phase:
            lines.append(f"**Zeroing:** {zv.phase} ({100 * zv.progress:.0f} %)")
        if zv.zeroed and len(zv.axis_lengths) == 2:
            lines.append(
                f"**Axis lengths:** X {zv.axis_lengths[0] * 1e3:.1f} mm, "
                f"Y {zv.axis_lengths[1] * 1e3:.1f} mm"
            )
        elif zv.zeroed:
            lines.append("**Zeroed**")
        else:
            lines.append("not zeroed")
        if zv.position is not None:
            lines.append(
                f"**Position:** X {zv.position[0] * 1e3:+.1f} mm, Y {zv.position[1] * 1e3:+.1f} mm"
            )
        self.zeroing_text.content = "  \n".join(lines)
        seconds = float(self.plot_seconds.value)
        for plot, (_, _, _, t, values) in zip(
            self._plots, model.plot_windows(now, seconds), strict=False
        ):
            if len(t) < 2:
                continue
            keep = plot_points(len(t))
            clean = np.nan_to_num(values[keep], nan=0.0)
            plot.data = (t[keep], *(clean[:, i] for i in range(clean.shape[1])))

    def refresh_params(self) -> None:
        """Query the parameters when the acquisition (re)appears (blocking: a thread)."""
        with self.lock:
            link, model = self.link, self.model
        alive = "acquisition" in model.alive
        if alive and (not self.params_known or not self.acquisition_was_alive):
            self.params_known = link.query_params(model)
            if self.params_known and self.scene_kind is not None:
                self.scene_kind = None  # redraw with the rig's real dimensions
        self.acquisition_was_alive = alive

    def refresh_rigs(self) -> None:
        """Offer every rig on the network in the selector (blocking: a thread)."""
        rigs = discover_rigs(self.session)
        current = self.model.rig_id
        options = tuple(sorted({*rigs, current}))
        if tuple(self.rig_select.options) != options:
            self.rig_select.options = options
            self.rig_select.value = current

    def close(self) -> None:
        """Undeclare the rig link."""
        self.link.close()


async def serve(
    session: zenoh.Session,
    *,
    host: str,
    port: int,
    rig_id: str,
    rig: str | None,
    counters: Counters,
    soft_margin: float = 0.05,
    on_ready: Any = None,
    ticks: Any = None,
    token_file: str | None = None,
) -> None:
    """Serve the dashboard until cancelled.

    Served beyond loopback, or with a ``token_file``, every browser must log in with the
    token before it may operate the rig (:mod:`pendulab.dashboard.auth`).

    Raises
    ------
    TokenError
        ``token_file`` (or the token in the environment) cannot be used.
    """
    import viser
    from pendulab.dashboard import wakeup

    # Before the server exists: its message buffers must be made with the safe wake-up.
    if not wakeup.install():
        log.warning("this viser's message buffer is not the expected one: a page may freeze")
    exposed = host not in LOOPBACK
    token, source = choose_token(token_file, exposed=exposed)
    gate = LoginGate(token)
    if exposed:
        log.warning(
            "serving on %s:%d: anyone who reaches this address can watch the rig; operating "
            "it needs the token (from %s)",
            host,
            port,
            source,
        )
    if source == "generated":
        # As notebook servers do: the person who started it reads the token here.
        log.warning("dashboard login token: %s", token)
    server = viser.ViserServer(host=host, port=port, label="pendulab", verbose=False)
    server.gui.configure_theme(
        control_layout="fixed", control_width="large", show_share_button=False, show_logo=False
    )
    # No image-based lighting and no shadow maps: on a machine without a GPU (a lab PC, a
    # remote desktop, a headless browser) the page renders with software WebGL, where
    # prefiltering viser's default environment map held the page's main thread for
    # 11-16 s a few seconds after it opened (presses meanwhile did not register), and
    # the cascaded shadow maps cost every frame. A schematic of the rig needs neither.
    server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    server.initial_camera.position = (0.55, -0.75, 0.45)
    server.initial_camera.look_at = (0.0, 0.0, -0.05)
    dash = Dashboard(
        server,
        session,
        rig_id=rig_id,
        rig=rig,
        counters=counters,
        soft_margin=soft_margin,
        gate=gate,
    )
    log.info("dashboard at http://%s:%d/ (rig %s)", host, server.get_port(), rig_id)

    failures = {"frame": 0, "background": 0}

    def failed(where: str, exc: Exception) -> None:
        # One bad frame or query must not take the page down: count it in the health
        # (dropped, kind "error"), log the first few in full, then every thousandth.
        failures[where] += 1
        counters.drop("error", f"{where}: {type(exc).__name__}: {exc}")
        if failures[where] <= 3 or failures[where] % 1000 == 0:
            log.error("%s failed (%d so far)", where, failures[where], exc_info=exc)

    async def background() -> None:
        while True:
            for refresh in (dash.refresh_params, dash.refresh_rigs):
                try:
                    await anyio.to_thread.run_sync(refresh)
                except Exception as exc:
                    failed("background", exc)
            await anyio.sleep(DISCOVERY_PERIOD if dash.params_known else HEALTH_PERIOD)

    period = 1.0 / SAMPLE_HZ
    try:
        async with anyio.create_task_group() as tg:
            tg.start_soon(background)
            if on_ready is not None:
                on_ready(server.get_port())
            frame_no, next_panel, next_health = 0, 0.0, 0.0
            next_frame = time.monotonic()
            while True:
                now = time.monotonic()
                panel, health = now >= next_panel, now >= next_health
                try:
                    dash.frame(now, frame_no, panel=panel, health=health)
                except Exception as exc:
                    failed("frame", exc)
                if panel:
                    next_panel = now + PANEL_PERIOD
                if health:
                    next_health = now + HEALTH_PERIOD
                if ticks is not None:
                    ticks.mark()
                frame_no += 1
                next_frame = max(next_frame + period, time.monotonic())
                # Even when behind, leave viser's sending thread and Zenoh's a moment.
                await anyio.sleep(max(MIN_FRAME_GAP, next_frame - time.monotonic()))
    finally:
        dash.close()
        server.stop()


def run_from_cli(args: argparse.Namespace) -> int:
    """``pendulab dashboard``: the dashboard service alone, against a running rig.

    With ``--connect`` it joins that hub as a client and learns the rig's kind from the
    rig's own messages; otherwise it reads the deployment configuration (``--config``,
    or ``deploy/<rig>-emulated.toml``) and joins its hub as a client.
    """
    from pendulab.app import deployment
    from pendulab.services import dashboard as service
    from pendulab.wire.config import ConfigError

    argv: list[str] = []
    try:
        if args.connect:
            if args.config:
                argv += ["--config", args.config]
            else:
                argv += ["--rig", args.rig or "hbridge", "--learn-rig"]
            argv += ["--zenoh-mode", "client"]
            for endpoint in args.connect:
                argv += ["--connect", endpoint]
        else:
            path, cfg = deployment.load_config(args.config, args.rig)
            argv += ["--config", str(path), *deployment.client_settings(cfg).as_args()]
    except ConfigError as exc:
        print(f"pendulab dashboard: error: {exc}", file=sys.stderr)
        return 2
    if args.rig_id:
        argv += ["--rig-id", args.rig_id]
    if args.host:
        argv += ["--host", args.host]
    if args.port is not None:
        argv += ["--port", str(args.port)]
    if getattr(args, "token_file", None):
        argv += ["--token-file", args.token_file]
    return service.main(argv)
