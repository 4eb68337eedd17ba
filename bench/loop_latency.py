"""Closed-loop latency of the services in real time, against the bare Zenoh transport.

Run: ``.venv/bin/python bench/loop_latency.py [--seconds 60] [--rig hbridge]``

Starts acquisition, estimator, supervisor and controller as separate processes in real
time (1 kHz for the H-bridge), puts the rig in a moving mode (simple-pendulum
regulation, pre-zeroed), and reads the acquisition's own figures after ``--seconds``:
the distribution of sensor-publish -> actuator-receipt latency for the same tick, the
ticks whose command came too late for the next period, missed deadlines, and the CPU
time of each service. In the same run it measures the bare transport: a four-process
ring of plain Zenoh callback subscribers (the floor a four-hop loop starts from), so
the services' figure reads as a ratio to what Zenoh itself costs on this machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from harness import CORE, RigProcesses, free_port  # noqa: E402
from pendulab import messages as m  # noqa: E402

RING = r"""
import sys, time, threading, json, zenoh
from pendulab.bus import ZenohSettings
idx, n, seconds, port = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
hub = f"tcp/127.0.0.1:{port}"
if idx == 0:
    s = ZenohSettings(listen=(hub,))
else:
    s = ZenohSettings(connect=(hub,), listen=("tcp/127.0.0.1:0",))
with zenoh.open(s.to_config()) as session:
    pub = session.declare_publisher(f"ring/{(idx + 1) % n}", express=True)
    if idx == 0:
        done = threading.Event()
        sub = session.declare_subscriber("ring/0", lambda sample: done.set())
        time.sleep(3.0)
        lat, end = [], time.monotonic() + seconds
        next_t = time.monotonic()
        while time.monotonic() < end:
            next_t += 1e-3
            while time.monotonic() < next_t:
                time.sleep(0)
            t0 = time.monotonic(); done.clear(); pub.put(b"x" * 600)
            if done.wait(0.5):
                lat.append(time.monotonic() - t0)
        print(json.dumps(lat))
    else:
        echo = lambda sample: pub.put(sample.payload.to_bytes())  # noqa: E731
        sub = session.declare_subscriber(f"ring/{idx}", echo)
        time.sleep(seconds + 5.0)
"""


def bare_ring(seconds: float, n: int = 4) -> np.ndarray:
    """Loop latencies [s] of an ``n``-process ring of plain callback subscribers at 1 kHz."""
    port = str(free_port())
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    others = [
        subprocess.Popen([sys.executable, "-c", RING, str(i), str(n), str(seconds), port], env=env)
        for i in range(1, n)
    ]
    out = subprocess.run(
        [sys.executable, "-c", RING, "0", str(n), str(seconds), port],
        capture_output=True, text=True, env=env, timeout=seconds + 60,
    )  # fmt: skip
    for p in others:
        p.wait(timeout=30)
    return np.array(json.loads(out.stdout.strip().splitlines()[-1]))


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s], from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def services_run(seconds: float, watchdog_ms: float, tolerant: bool) -> dict[str, object]:
    """Run the services in real time and collect the acquisition's latency figures."""
    tmp = Path(tempfile.mkdtemp(prefix="pendulab-bench-"))
    saved = {
        "mode": "idle", "zeroing_speed_rpm": 150.0, "setpoint": [0.0, 0.0], "epoch": None,
        "zeroing": {"origin": [0.0, 0.0], "axis_lengths": [0.5, 0.4], "pendulum_zero": 0.0},
    }  # fmt: skip
    (tmp / "supervisor-state.json").write_text(json.dumps(saved))
    extra = (
        "[acquisition]\nstart_x = 0.0\nstart_y = 0.0\nstart_angle_deg = 10.0\n"
        f"watchdog_ms = {watchdog_ms}\n"
    )
    # The emulated deployment's setting for a shared machine (deploy/*.toml).
    supervisor_extra = (
        "max_request_age_ticks = 50\nstate_timeout_ms = 250.0\nrequest_timeout_ms = 0.5"
        if tolerant
        else ""
    )
    with RigProcesses(
        tmp, timing="realtime", extra_config=extra, supervisor_extra=supervisor_extra
    ) as rig:
        rig.start()
        rig.operator("rearm", m.OperatorRearm())
        rig.wait_for(lambda: rig.status().armed, 10, "re-arm")
        rig.operator("mode", m.OperatorMode(mode="simple"))
        rig.wait_for(lambda: rig.status().mode == "simple", 10, "simple mode")
        time.sleep(2.0)  # let start-up transients pass before measuring
        cpu0 = {s: cpu_seconds(rig.procs[s].pid) for s in CORE}
        h0 = rig.health("acquisition")
        t0 = time.monotonic()
        time.sleep(seconds)
        elapsed = time.monotonic() - t0
        cpu = {s: (cpu_seconds(rig.procs[s].pid) - cpu0[s]) / elapsed for s in CORE}
        h1 = rig.health("acquisition")
        status = rig.status()
    ticks = h1.info["tick"] - h0.info["tick"]
    late = h1.info["late_commands"] - h0.info["late_commands"]
    return {
        "ticks": ticks,
        "late": late,
        "overruns": h1.info["overruns"] - h0.info["overruns"],
        "p50_us": h1.info.get("latency_p50_us", math.nan),
        "p99_us": h1.info.get("latency_p99_us", math.nan),
        "max_us": h1.info.get("latency_max_us", math.nan),
        "cpu": cpu,
        "still_armed": status.armed,
        "fault": status.fault,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--watchdog-ms", type=float, default=20.0, help="acquisition watchdog for the run"
    )
    parser.add_argument(
        "--tolerant",
        action="store_true",
        help="supervisor: requests held up to 50 ticks, state timeout 250 ms (the emulated "
        "deployment's settings for a shared machine)",
    )
    args = parser.parse_args()
    ring = bare_ring(min(args.seconds, 20.0)) * 1e6
    run = services_run(args.seconds, args.watchdog_ms, args.tolerant)
    print(f"{args.seconds:g} s at 1 kHz, H-bridge, real time, 2-core machine\n")
    print("| path | p50 us | p99 us | max us |")
    print("|---|---:|---:|---:|")
    print(
        f"| bare Zenoh ring, 4 processes, callbacks (baseline) | {np.percentile(ring, 50):.0f} "
        f"| {np.percentile(ring, 99):.0f} | {ring.max():.0f} |"
    )
    print(
        f"| services: sensors published -> actuator received | {run['p50_us']:.0f} "
        f"| {run['p99_us']:.0f} | {run['max_us']:.0f} |"
    )
    ratio = run["p50_us"] / np.percentile(ring, 50)
    print(f"\nservices / bare ring at p50: {ratio:.1f}x")
    late_pct = 100.0 * run["late"] / max(run["ticks"], 1)
    print(
        f"ticks: {run['ticks']:.0f}; command not back before the next period: "
        f"{run['late']:.0f} ({late_pct:.2f} %); missed deadlines (overruns): "
        f"{run['overruns']:.0f}"
    )
    print("CPU per service (fraction of one core): " + ", ".join(
        f"{s} {c:.2f}" for s, c in run["cpu"].items()))  # fmt: skip
    print(
        f"acquisition watchdog {args.watchdog_ms:g} ms; supervisor still armed at the end: "
        f"{run['still_armed']} {run['fault']}"
    )


if __name__ == "__main__":
    main()
