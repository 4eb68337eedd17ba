"""The ``pendulab`` command line.

``pendulab demo`` (the default) runs the headless simulated demo; ``linearize`` and
``lqr`` print the numbers a control engineer wants to check against the seeds;
``params`` lists the shipped parameter sets. ``up`` runs the rig's services under the
launcher; ``get`` and ``sub`` read the live rig as JSON lines; ``export`` turns a
logged run (MCAP) into the CSVs the identification tools read. Errors in files or
arguments print one line naming the problem and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from pendulab.plant import params as params_mod
from pendulab.plant.params import ParameterError

if TYPE_CHECKING:
    import numpy as np
    from pendulab.wire.bus import ZenohSettings

# NumPy is imported by the commands that compute (linearize, lqr), not here: the live
# commands (`pendulab get`, `sub`, `op`) start in about half the time without it, and
# `pendulab get` beside a running rig must answer within a second.

RIGS = ("hbridge", "furuta")
#: Samples ``pendulab sub`` holds while its output is slower than the rig; beyond it the
#: oldest are dropped (and counted) rather than letting memory grow without bound.
SUB_BACKLOG = 10_000


def _complex_pairs(values: np.ndarray) -> list[list[float]]:
    import numpy as np

    return [[float(v.real), float(v.imag)] for v in np.asarray(values, dtype=complex)]


def _format_matrix(name: str, M: np.ndarray) -> str:
    import numpy as np

    rows = [" ".join(f"{v: .5g}".rjust(12) for v in row) for row in np.atleast_2d(M)]
    return f"{name} =\n" + "\n".join("  " + r for r in rows)


def _format_eigenvalues(name: str, ev: np.ndarray) -> str:
    import numpy as np

    parts = []
    for v in np.asarray(ev, dtype=complex):
        parts.append(f"{v.real:.6g}" if abs(v.imag) < 1e-9 else f"{v.real:.6g}{v.imag:+.6g}j")
    return f"{name}: " + ", ".join(parts)


def _load_params(rig: str, source: str | None) -> tuple[Any, str]:
    name = source or params_mod.default_set(rig)
    return params_mod.load(name, rig=rig), name


def _parse_diagonal(text: str | None, option: str) -> np.ndarray | None:
    import numpy as np

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ParameterError(f"{option} must be comma-separated numbers, got {text!r}") from None
    if not all(np.isfinite(values)) or any(v < 0 for v in values):
        raise ParameterError(f"{option} entries must be finite and >= 0, got {text!r}")
    return np.array(values)


def cmd_linearize(args: argparse.Namespace) -> dict[str, Any]:
    """A, B, eigenvalues and controllability rank of a rig at an equilibrium."""
    from pendulab.plant.linearize import linearize

    p, source = _load_params(args.rig, args.params)
    model = linearize(p, args.at)
    return {
        "rig": args.rig,
        "at": args.at,
        "params": source,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "A": model.A.tolist(),
        "B": model.B.tolist(),
        "eigenvalues": _complex_pairs(model.eigenvalues),
        "controllability_rank": model.controllability_rank,
        "n_states": int(model.A.shape[0]),
    }


def _design(args: argparse.Namespace) -> tuple[Any, Any, str, str]:
    """Design with the seed's weights (or the given ones) on the linearised rig."""
    from pendulab.control.lqr import lqr, lqrd
    from pendulab.plant.linearize import linearize

    p, source = _load_params(args.rig, args.params)
    if args.rate is not None and not args.rate > 0:
        raise ParameterError(f"--rate must be positive, got {args.rate}")
    if args.rig == "hbridge":
        from pendulab.control.hbridge import published_weights

        mode = "simple" if args.at == "down" else "inverted"
        Q0, R0 = published_weights(mode)
        weights = f"Table {'5.2.2' if mode == 'simple' else '5.2.4'}"
    else:
        from pendulab.control.furuta import DEFAULT_Q, DEFAULT_R

        Q0, R0 = DEFAULT_Q, DEFAULT_R
        weights = "eq. 5.14" + ("" if args.at == "up" else " (designed for upright)")
    model = linearize(p, args.at)
    n, m = model.B.shape
    Q = _parse_diagonal(args.Q, "--Q")
    R = _parse_diagonal(args.R, "--R")
    if Q is not None and Q.size != n:
        raise ParameterError(f"--Q needs {n} entries for the {args.rig} rig, got {Q.size}")
    if R is not None and R.size != m:
        raise ParameterError(f"--R needs {m} entries for the {args.rig} rig, got {R.size}")
    if Q is not None or R is not None:
        weights = "given"
    Qd = Q0 if Q is None else Q
    Rd = R0 if R is None else R
    try:
        design = lqr(model, Qd, Rd) if args.rate is None else lqrd(model, Qd, Rd, 1.0 / args.rate)
    except Exception as exc:  # the Riccati solvers raise several types for bad weights
        raise ParameterError(f"no LQR solution for these weights: {exc}") from None
    return design, model, source, weights


def cmd_lqr(args: argparse.Namespace) -> dict[str, Any]:
    """LQR gain (continuous or digital) and the closed-loop eigenvalues."""
    import numpy as np

    design, model, source, weights = _design(args)
    return {
        "rig": args.rig,
        "at": args.at,
        "params": source,
        "weights": weights,
        "rate_hz": args.rate,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "A": model.A.tolist(),
        "B": model.B.tolist(),
        "Q": np.diag(design.Q).tolist(),
        "R": np.diag(design.R).tolist(),
        "K": np.asarray(design.K).tolist(),
        "eigenvalues": _complex_pairs(model.eigenvalues),
        "closed_loop_eigenvalues": _complex_pairs(design.closed_loop_eigenvalues),
        "convention": "u = -K (x - x_ref)",
    }


def _print_text(result: dict[str, Any]) -> None:
    import numpy as np

    print(f"rig {result['rig']} at {result['at']}, parameters {result['params']}")
    print("states: " + ", ".join(result["state_names"]))
    print("inputs: " + ", ".join(result["input_names"]))
    print(_format_matrix("A", np.array(result["A"])))
    print(_format_matrix("B", np.array(result["B"])))
    ev = np.array([complex(*v) for v in result["eigenvalues"]])
    print(_format_eigenvalues("open-loop eigenvalues", ev))
    if "controllability_rank" in result:
        print(f"controllability rank: {result['controllability_rank']} of {result['n_states']}")
    if "K" in result:
        kind = "continuous" if result["rate_hz"] is None else f"digital at {result['rate_hz']:g} Hz"
        print(f"LQR ({kind}, weights {result['weights']}), {result['convention']}")
        print("Q diag: " + ", ".join(f"{v:g}" for v in result["Q"]))
        print("R diag: " + ", ".join(f"{v:g}" for v in result["R"]))
        print(_format_matrix("K", np.array(result["K"])))
        cl = np.array([complex(*v) for v in result["closed_loop_eigenvalues"]])
        print(_format_eigenvalues("closed-loop eigenvalues", cl))


def cmd_params(args: argparse.Namespace) -> None:
    """List the shipped parameter sets, or show one as a complete parameter file."""
    if args.name is None:
        for name in params_mod.builtin_names():
            print(name)
        return
    print(params_mod.to_toml(params_mod.load(args.name)), end="")


def cmd_demo(args: argparse.Namespace) -> None:
    """Headless simulated demo: H-bridge inverted balance and Furuta swing-up."""
    from pendulab.app.demo import main as demo_main

    demo_main(json_output=args.json)


# ------------------------------------------------------------------- the live rig


def _error(command: str, text: str) -> None:
    print(f"pendulab {command}: error: {text}", file=sys.stderr)


def cmd_up(args: argparse.Namespace) -> int:
    """Start the rig's services, show their health, restart crashed ones, stop on a signal."""
    from pendulab.app import launcher
    from pendulab.wire.config import ConfigError

    try:
        return launcher.up(
            config=args.config,
            rig=args.rig,
            timing=args.timing,
            restart=not args.no_restart,
            only=args.only,
            log_dir=args.log_dir,
            status_every=args.status_every,
            liveliness_grace=args.liveliness_grace,
        )
    except ConfigError as exc:
        _error("up", str(exc))
        return 2


def _live_settings(args: argparse.Namespace) -> ZenohSettings:
    """Client settings for ``get`` / ``sub``: ``--connect``, else the configuration's hub."""
    from pendulab.app import deployment
    from pendulab.wire.bus import ZenohSettings

    if args.connect:
        if args.config is not None or args.rig is not None:
            from pendulab.wire.config import ConfigError

            raise ConfigError("give --connect or --config/--rig, not both")
        return ZenohSettings(mode="client", connect=tuple(args.connect))
    _, cfg = deployment.load_config(args.config, args.rig)
    return deployment.client_settings(cfg)


def _open_live(command: str, args: argparse.Namespace) -> tuple[Any, str] | int:
    """Check the key expression and the settings, then open a client session.

    Returns the session and the key expression, or the exit status on failure: 2 for a
    bad argument or configuration, 1 when the rig cannot be reached.
    """
    import zenoh
    from pendulab.app.deployment import zenoh_error_text
    from pendulab.wire.config import ConfigError

    try:
        key = str(zenoh.KeyExpr(args.keyexpr))
    except zenoh.ZError as exc:
        _error(command, zenoh_error_text(exc))
        return 2
    try:
        settings = _live_settings(args)
        conf = settings.to_config()
    except ConfigError as exc:
        _error(command, str(exc))
        return 2
    except zenoh.ZError as exc:
        _error(command, f"bad --connect endpoint: {zenoh_error_text(exc)}")
        return 2
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join(settings.connect)
        _error(
            command,
            f"cannot reach the rig at {where} (is `pendulab up` running?): {zenoh_error_text(exc)}",
        )
        return 1
    return session, key


def sample_json(key: str, payload: bytes) -> str:
    """One received payload as a JSON line: the decoded message with its key.

    A payload that is not a valid pendulab message becomes
    ``{"key": ..., "error": ..., "bytes": n}``.
    """
    from pendulab.wire import messages

    try:
        header, body = messages.decode_any(payload)
    except messages.MessageError as exc:
        return json.dumps({"key": key, "error": str(exc), "bytes": len(payload)})
    return json.dumps({"key": key, **messages.to_jsonable(header, body)})


def _write_line(line: str) -> bool:
    """Print and flush one line; ``False`` once the reader has gone (closed pipe)."""
    try:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # Keep the interpreter from failing again when it flushes stdout at exit.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return False
    return True


def cmd_get(args: argparse.Namespace) -> int:
    """Query the live rig and print every reply as a JSON line."""
    if not args.timeout > 0:
        _error("get", f"--timeout must be positive, got {args.timeout}")
        return 2
    opened = _open_live("get", args)
    if isinstance(opened, int):
        return opened
    session, key = opened
    replies = 0
    with session:
        for reply in session.get(key, timeout=args.timeout):
            replies += 1
            if reply.ok is not None:
                line = sample_json(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
            else:
                payload = reply.err.payload.to_bytes()
                text = payload.decode("utf-8", errors="replace")[:200]
                line = json.dumps(
                    {"key": key, "error": f"query error: {text}", "bytes": len(payload)}
                )
            if not _write_line(line):
                return 0
    if replies == 0:
        _error("get", f"no reply for {key} within {args.timeout:g} s")
        return 1
    return 0


def cmd_sub(args: argparse.Namespace) -> int:
    """Subscribe to the live rig and print every sample as a JSON line."""
    if args.count is not None and args.count < 1:
        _error("sub", f"--count must be at least 1, got {args.count}")
        return 2
    if args.duration is not None and not args.duration > 0:
        _error("sub", f"--duration must be positive, got {args.duration}")
        return 2
    opened = _open_live("sub", args)
    if isinstance(opened, int):
        return opened
    session, key = opened
    samples: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=SUB_BACKLOG)
    dropped = [0]
    dropped_lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        # Runs on a Zenoh thread: hand over and return; decoding happens in main.
        item = (str(sample.key_expr), sample.payload.to_bytes())
        try:
            samples.put_nowait(item)
        except queue.Full:
            with dropped_lock:
                dropped[0] += 1

    printed = 0
    deadline = time.monotonic() + args.duration if args.duration is not None else None
    with session:
        subscriber = session.declare_subscriber(key, on_sample)
        try:
            while args.count is None or printed < args.count:
                wait = 0.5
                if deadline is not None:
                    wait = min(wait, deadline - time.monotonic())
                    if wait <= 0:
                        break
                try:
                    sample_key, payload = samples.get(timeout=wait)
                except queue.Empty:
                    continue
                if not _write_line(sample_json(sample_key, payload)):
                    return 0
                printed += 1
        except KeyboardInterrupt:
            return 0
        finally:
            subscriber.undeclare()
    if dropped[0]:
        print(
            f"pendulab sub: dropped {dropped[0]} samples (output slower than the rig)",
            file=sys.stderr,
        )
    if args.count is not None and printed < args.count:
        _error("sub", f"got {printed} of {args.count} samples in {args.duration:g} s")
        return 1
    return 0


def _add_live_parsers(sub: Any) -> None:
    up = sub.add_parser("up", help="start the rig's services, watch them, restart crashed ones")
    up.add_argument(
        "--rig",
        choices=RIGS,
        help="use deploy/<rig>-emulated.toml (default hbridge) unless --config",
    )
    up.add_argument("--config", help="deployment configuration (TOML)")
    up.add_argument(
        "--timing",
        choices=("lockstep", "realtime"),
        help="override the configuration's timing mode",
    )
    up.add_argument("--no-restart", action="store_true", help="leave a failed service down")
    up.add_argument("--only", metavar="S1,S2", help="start only these of the config's services")
    up.add_argument("--log-dir", help="where <service>.log goes (default <logger.directory>/logs)")
    up.add_argument(
        "--status-every",
        type=float,
        default=5.0,
        metavar="S",
        help="seconds between status lines (default 5)",
    )
    up.add_argument(
        "--liveliness-grace",
        type=float,
        metavar="S",
        help="restart a running service whose liveliness token is gone this long (default 3)",
    )
    up.set_defaults(func=cmd_up)

    for name, helptext in (
        ("get", "query a key expression of the live rig, print replies as JSON lines"),
        ("sub", "subscribe to a key expression of the live rig, print samples as JSON lines"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("keyexpr", help="e.g. 'pendulab/rig1/state' or 'pendulab/rig1/**'")
        p.add_argument("--rig", choices=RIGS, help="use the rig's default configuration")
        p.add_argument("--config", help="deployment configuration naming the hub")
        p.add_argument(
            "--connect",
            action="append",
            metavar="ENDPOINT",
            help="hub endpoint, e.g. tcp/127.0.0.1:7447 (instead of a config)",
        )
        if name == "get":
            p.add_argument(
                "--timeout",
                type=float,
                default=2.0,
                metavar="S",
                help="longest wait for replies (default 2)",
            )
            p.set_defaults(func=cmd_get)
        else:
            p.add_argument("--count", type=int, metavar="N", help="stop after N samples")
            p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
            p.set_defaults(func=cmd_sub)


# ------------------------------------------------------------------- operator commands

OPERATOR_HELP = """operator command and its arguments:
  mode NAME [--at-tick N]
                         idle | zeroing | simple | inverted | servo | swingup;
                         --at-tick: enter it with the state of tick N (the status's
                         tick tells where the rig is), the same moment in every
                         lockstep run
  zeroing-speed RPM      zeroing speed of the motors (above 150 rpm: a warning)
  setpoint X Y           cart servo set-point in the zeroed frame [m]
  estop [REASON]         emergency stop: 0 V, latched
  rearm                  clear a latched fault (the rig then stays idle)
  tap | hold | lift | release | push-low | push-high
                         disturbances and the operator's hand, in emulation
                         (lift: raise the pendulum upright and hold it)
  log start|stop         start or stop the logger"""


def operator_message(words: Sequence[str], at_tick: int | None = None) -> tuple[str, Any]:
    """The operator key's command name and the message for ``pendulab op`` words.

    Parameters
    ----------
    words : sequence of str
        The command and its arguments.
    at_tick : int, optional
        ``--at-tick``: the tick a mode is entered at (``mode`` only).

    Raises
    ------
    ParameterError
        The words do not form a command; the message says what is expected.
    """
    from pendulab.wire import messages as m

    if not words:
        raise ParameterError("name an operator command (see pendulab op --help)")
    cmd, rest = words[0], list(words[1:])
    if at_tick is not None and cmd != "mode":
        raise ParameterError(f"--at-tick applies to mode only, not to {cmd!r}")

    def number(text: str, what: str) -> float:
        try:
            return float(text)
        except ValueError:
            raise ParameterError(f"{what} must be a number, got {text!r}") from None

    try:
        if cmd == "mode" and len(rest) == 1:
            return "mode", m.OperatorMode(mode=rest[0], at_tick=-1 if at_tick is None else at_tick)
        if cmd == "zeroing-speed" and len(rest) == 1:
            return "zeroing_speed", m.OperatorZeroingSpeed(rpm=number(rest[0], "RPM"))
        if cmd == "setpoint" and len(rest) == 2:
            x, y = number(rest[0], "X"), number(rest[1], "Y")
            return "setpoint", m.OperatorSetpoint(x=x, y=y)
        if cmd == "estop":
            return "estop", m.OperatorEStop(reason=" ".join(rest) or "operator e-stop")
        if cmd == "rearm" and not rest:
            return "rearm", m.OperatorRearm()
        if cmd in ("tap", "hold", "lift", "release", "push-low", "push-high") and not rest:
            return "disturbance", m.OperatorDisturbance(kind=cmd.replace("-", "_"))
        if cmd == "log" and len(rest) == 1:
            return "log", m.OperatorLog(action=rest[0])
    except m.MessageError as exc:  # a value the message type refuses
        raise ParameterError(f"{cmd}: {exc.detail}") from None
    raise ParameterError(f"not an operator command: {' '.join(words)!r} (see pendulab op --help)")


def cmd_op(args: argparse.Namespace) -> int:
    """Send one operator command to the live rig, then print the supervisor's status."""
    import time

    from pendulab.wire import messages as m
    from pendulab.wire.bus import query_latest
    from pendulab.wire.keys import RigKeys

    try:
        command, body = operator_message(args.words, args.at_tick)
        body = type(body).from_fields(body.to_fields())  # the receiver's validation
    except (ParameterError, m.MessageError) as exc:
        _error("op", str(exc))
        return 2
    args.keyexpr = "pendulab/**"
    opened = _open_live("op", args)
    if isinstance(opened, int):
        return opened
    session, _ = opened
    from pendulab.app import deployment
    from pendulab.wire.bus import operator_publisher

    rig_id = args.rig_id or deployment.load_config(args.config, args.rig)[1].rig_id
    keys = RigKeys(rig_id)
    with session:
        pub = operator_publisher(session, keys.operator(command))
        deadline = time.monotonic() + 3.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        if not pub.matching_status.matching:
            _error("op", f"nobody listens on {keys.operator(command)} (is the rig up?)")
            return 1
        pub.put(m.encode(body, seq=int(time.time() * 1e3), src="cli"))
        time.sleep(0.3)
        for key, payload in query_latest(session, keys.status, timeout=2.0):
            _write_line(sample_json(key, payload))
        pub.undeclare()
    return 0


def _add_operator_parser(sub: Any) -> None:
    op = sub.add_parser(
        "op",
        help="send an operator command to the live rig",
        description=OPERATOR_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    op.add_argument("words", nargs="+", help="the command and its arguments")
    op.add_argument(
        "--at-tick",
        type=int,
        metavar="N",
        help="mode only: enter it with the state of tick N (-1: at once, the default)",
    )
    op.add_argument("--rig", choices=RIGS, help="use the rig's default configuration")
    op.add_argument("--config", help="deployment configuration naming the hub and rig id")
    op.add_argument("--rig-id", help="rig id (default: the configuration's)")
    op.add_argument("--connect", action="append", metavar="ENDPOINT", help="hub endpoint")
    op.set_defaults(func=cmd_op)


# ------------------------------------------------------------------- run files


def cmd_export(args: argparse.Namespace) -> int:
    """Write a logged run (its MCAP files, in order) as run-file CSVs, a Foxglove MCAP, or both."""
    from pendulab.logs.csv_export import export_csv
    from pendulab.logs.runlog import RunLogError

    if args.csv is None and args.foxglove is None:
        args.export_parser.error("give --csv DIR, --foxglove OUT.mcap or both")
    if args.foxglove is not None:
        # First: a run the CSVs cannot be made of (no sensors) still converts.
        from pendulab.logs.foxglove import export_foxglove

        converted = _exported(export_foxglove, args.runs, args.foxglove, RunLogError)
        if converted is None:
            return 2
        for topic, count in converted.messages.items():
            names = ", ".join(name for key, name in converted.channels if key == topic)
            print(f"{converted.path}: {topic}: {count} messages ({names})")
    if args.csv is not None:
        result = _exported(export_csv, args.runs, args.csv, RunLogError)
        if result is None:
            return 2
        for name, path in result.written.items():
            print(f"{path}: {result.rows[name]} rows")
    return 0


def _exported(export: Any, runs: list[str], target: str, bad_run: type[Exception]) -> Any:
    """``export(runs, target)``, its warnings on stderr; ``None`` (said) on a bad run or
    a target that cannot be written."""
    try:
        result = export(runs, target)
    except bad_run as exc:
        _error("export", str(exc))
        return None
    except OSError as exc:
        _error("export", f"cannot write to {target}: {exc.strerror or exc}")
        return None
    for text in result.warnings:
        print(f"pendulab export: warning: {text}", file=sys.stderr)
    return result


def _add_export_parser(sub: Any) -> None:
    export = sub.add_parser(
        "export", help="write a logged run as CSVs for identification, or as JSON for Foxglove"
    )
    export.add_argument(
        "runs", nargs="+", metavar="RUN.mcap", help="the run's files in order (rotated parts)"
    )
    export.add_argument("--csv", metavar="DIR", help="directory for the CSVs")
    export.add_argument(
        "--foxglove",
        metavar="OUT.mcap",
        help="MCAP file to write with JSON messages and a JSON Schema per channel, "
        "which the Foxglove app decodes",
    )
    export.set_defaults(func=cmd_export, export_parser=export)


def cmd_dashboard(args: argparse.Namespace) -> int:
    """Serve the browser dashboard against a running rig."""
    from pendulab.dashboard.app import run_from_cli

    return run_from_cli(args)


def _add_dashboard_parser(sub: Any) -> None:
    dash = sub.add_parser("dashboard", help="serve the browser dashboard against a running rig")
    dash.add_argument("--rig", choices=RIGS, help="use deploy/<rig>-emulated.toml unless --config")
    dash.add_argument("--config", help="deployment configuration naming the hub and the port")
    dash.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="hub endpoint, e.g. tcp/127.0.0.1:7447 (instead of the config's)",
    )
    dash.add_argument(
        "--host",
        help="address to serve on (default the config's, 127.0.0.1); beyond loopback, "
        "browsers must log in with the dashboard's token to operate the rig",
    )
    dash.add_argument("--port", type=int, help="port to serve on (default the config's, 8080)")
    dash.add_argument(
        "--token-file",
        help="file holding the login token (default: the config's dashboard.token_file; "
        "served beyond loopback without one, a token is made up and logged)",
    )
    dash.add_argument("--rig-id", help="rig shown first (default the configuration's)")
    dash.set_defaults(func=cmd_dashboard)


def _add_identify_parser(sub: Any) -> None:
    # Imported here: the procedures' own modules (scipy, numba, matplotlib) load only
    # when a procedure runs, not when the command line is built.
    from pendulab.app.identify_cli import add_identify_parser

    add_identify_parser(sub)


def _add_security_parser(sub: Any) -> None:
    """``pendulab credentials`` (the secure profile's identities): see pendulab.wire.security."""
    from pendulab.wire.security import add_parser

    add_parser(sub)


def cmd_diagnose(args: argparse.Namespace) -> int:
    """Diagnose a run against the nominal model: where it misses, and the missing effect."""
    import math
    from pathlib import Path

    from pendulab.identify import diagnose as diag
    from pendulab.logs.runs import load_run
    from pendulab.sensing import augmented as augment

    if not 0.1 <= args.holdout <= 0.6:
        raise ParameterError(f"--holdout must be in [0.1, 0.6], got {args.holdout}")
    if args.window is not None and not (math.isfinite(args.window) and args.window > 0):
        raise ParameterError(f"--window must be a positive number of seconds, got {args.window}")
    run = load_run(args.run, args.rig)
    source = args.params or params_mod.default_set(args.rig)
    model = augment.load_model(source, rig=args.rig)
    settings = diag.Settings(window=args.window, holdout=args.holdout)
    progress = (lambda line: print(f"  {line}", file=sys.stderr)) if args.verbose else None
    if args.iterate:
        return _diagnose_iterate(args, run, model, settings, source, progress)
    if args.max_passes is not None:
        raise ParameterError("--max-passes needs --iterate")
    result = diag.diagnose(run, model, settings=settings, params_source=source, progress=progress)
    doc = result.as_json()
    augmented = args.augmented or (
        str(Path(args.report) / "augmented.toml") if args.report else None
    )
    try:
        if augmented and result.winner:
            Path(augmented).parent.mkdir(parents=True, exist_ok=True)
            doc["augmented_file"] = str(diag.write_augmented(result, Path(augmented)))
        if args.report:
            written = Path(doc["augmented_file"]) if "augmented_file" in doc else None
            doc["report"] = str(diag.write_report(result, Path(args.report), written))
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(diag.jsonable(doc), indent=2) + "\n")
    except OSError as exc:
        _error("diagnose", f"cannot write {exc.filename or ''}: {exc.strerror or exc}")
        return 2
    print(diag.summary_text(result))
    for key, what in (("augmented_file", "augmented model"), ("report", "report")):
        if key in doc:
            print(f"{what}: {doc[key]}")
    if args.json:
        print(f"result: {args.json}")
    return 0


def _diagnose_iterate(
    args: argparse.Namespace, run: Any, model: Any, settings: Any, source: str, progress: Any
) -> int:
    """``diagnose --iterate``: passes until ``none`` (docs/diagnose.md, "Several effects")."""
    from pathlib import Path

    from pendulab.identify import diagnose as diag

    passes = diag.DEFAULT_MAX_PASSES if args.max_passes is None else args.max_passes
    if passes < 1:
        raise ParameterError(f"--max-passes must be at least 1, got {passes}")
    result = diag.diagnose_iteratively(
        run, model, settings=settings, max_passes=passes, params_source=source, progress=progress
    )
    doc = result.as_json()
    augmented = args.augmented or (
        str(Path(args.report) / "augmented.toml") if args.report else None
    )
    try:
        if augmented and result.found:
            Path(augmented).parent.mkdir(parents=True, exist_ok=True)
            doc["augmented_file"] = str(diag.write_iteration_augmented(result, Path(augmented)))
        if args.report:
            written = Path(doc["augmented_file"]) if "augmented_file" in doc else None
            doc["report"] = str(diag.write_iteration_report(result, Path(args.report), written))
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(diag.jsonable(doc), indent=2) + "\n")
    except OSError as exc:
        _error("diagnose", f"cannot write {exc.filename or ''}: {exc.strerror or exc}")
        return 2
    print(diag.iteration_summary(result))
    for key, what in (("augmented_file", "augmented model"), ("report", "report")):
        if key in doc:
            print(f"{what}: {doc[key]}")
    if args.json:
        print(f"result: {args.json}")
    return 0


def _add_diagnose_parser(sub: Any) -> None:
    diagnose = sub.add_parser(
        "diagnose",
        help="find where the nominal model misses a run and which effect it lacks",
        description="Simulate the nominal model with a run's inputs, localise the residual, "
        "fit the library of candidate effects (docs/diagnose.md), confirm the winner on a "
        "held-out part, and write the augmented model.",
    )
    diagnose.add_argument("run", metavar="RUN", help="run CSV or logger MCAP file")
    diagnose.add_argument("--rig", choices=("hbridge", "furuta", "pendulum"), required=True)
    diagnose.add_argument("--params", help="nominal parameter file or shipped set (default: rig's)")
    diagnose.add_argument("--json", metavar="OUT.json", help="write the result as JSON")
    diagnose.add_argument("--report", metavar="DIR", help="write an HTML report with figures")
    diagnose.add_argument(
        "--augmented",
        metavar="OUT.toml",
        help="where to write the augmented parameter file (default DIR/augmented.toml)",
    )
    diagnose.add_argument(
        "--holdout", type=float, default=0.3, help="fraction held out (default 0.3)"
    )
    diagnose.add_argument("--window", type=float, help="window length [s] (default per rig)")
    diagnose.add_argument("--verbose", action="store_true", help="report each candidate")
    diagnose.add_argument(
        "--iterate",
        action="store_true",
        help="add the effect found and diagnose again, until none (or --max-passes)",
    )
    diagnose.add_argument(
        "--max-passes",
        type=int,
        metavar="N",
        help="with --iterate: most passes (default 4)",
    )
    diagnose.set_defaults(func=cmd_diagnose)


#: The commands that talk to the live rig in a fraction of a second: their command line
#: is parsed by a parser of theirs alone (:func:`build_parser`).
LIVE_COMMANDS = ("get", "sub", "op")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of the ``pendulab`` command.

    ``only`` (one of :data:`LIVE_COMMANDS`): a parser of the live commands alone, which
    parses their command lines as the whole one does. Building the others imports the
    identification procedures' and the credentials' modules, a fifth of what a
    ``pendulab get`` took to start.
    """
    parser = argparse.ArgumentParser(
        prog="pendulab", description="Pendulum control test rigs: models, control, operation."
    )
    sub = parser.add_subparsers(dest="command")
    if only in LIVE_COMMANDS:
        _add_live_parsers(sub)
        _add_operator_parser(sub)
        return parser

    demo = sub.add_parser("demo", help="run the headless simulated demo (default)")
    demo.add_argument("--json", action="store_true", help="print the results as JSON")
    demo.set_defaults(func=cmd_demo)

    for name, helptext in (
        ("linearize", "print A, B, eigenvalues and controllability rank"),
        ("lqr", "print the LQR gain and the closed-loop eigenvalues"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--rig", choices=RIGS, required=True)
        p.add_argument("--at", choices=("down", "up"), required=True, help="equilibrium")
        p.add_argument("--params", help="parameter file (TOML) or shipped set name")
        p.add_argument("--json", action="store_true", help="write JSON to stdout")
        if name == "lqr":
            p.add_argument("--rate", type=float, help="control rate [Hz] for a digital design")
            p.add_argument("--Q", help="state weight diagonal, comma-separated")
            p.add_argument("--R", help="input weight diagonal, comma-separated")
        p.set_defaults(func=cmd_linearize if name == "linearize" else cmd_lqr)

    params = sub.add_parser("params", help="list shipped parameter sets or print one")
    params.add_argument("name", nargs="?", help="a shipped set or a parameter file")
    params.set_defaults(func=cmd_params)

    _add_live_parsers(sub)
    _add_operator_parser(sub)
    _add_export_parser(sub)
    _add_security_parser(sub)
    _add_dashboard_parser(sub)
    _add_diagnose_parser(sub)
    _add_identify_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pendulab`` console script."""
    words = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=words[0] if words else None)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["demo", *(argv or [])])
    try:
        result = args.func(args)
    except ParameterError as exc:
        print(f"pendulab: error: {exc}", file=sys.stderr)
        return 2
    if isinstance(result, int):
        return result  # the live commands return their exit status
    if isinstance(result, dict):
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_text(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
