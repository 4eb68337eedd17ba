"""Host -> device -> host over a pseudo-terminal, at 200 Hz (Furuta) and 1 kHz (H-bridge).

Run: ``.venv/bin/python bench/serial_roundtrip.py [--seconds 3] [--ticks 1000]``

The device is the emulator (``python -m pendulab.devices.device``) in a process of its
own, as a board is; the host is :class:`pendulab.devices.serial_backend.SerialBackend`
in this one. Per rig it prints:

* ``link``: the device in lockstep, so a step is one round trip: COMMAND written, the
  device's tick (its plant step included), SENSOR read and mapped to ``Sensors``;
  p50 and p99 [ms].
* ``confirm``: the device in real time, paced by its clock, the host stepping as the
  acquisition would: from a COMMAND written to the SENSOR frame that reports it applied
  (about one tick: the device applies it at its next tick), p50 and p99 [ms], and the
  fraction of commands late (not applied at the tick after the one they answered),
  with the backend's own counts of late frames, skipped frames and sequence gaps.
* ``host CPU``: this process's CPU per step of the serial backend (thread time: the
  framing, the decoding, the mapping; waiting excluded), in lockstep, with the compiled
  receive path (``C``, the backend's default when its library builds) and with the
  Python one, in alternated runs against the same device, and the emulated backend's
  step in the same run (the plant and the sensors, in process): the cost of the link
  for the host, and what the host no longer computes.
* ``receive path``: the host's work per SENSOR frame, apart from the system calls and
  the link: COBS and CRC and the layout (``decode``, by the compiled receive path and by
  the Python one), the counts unwrapped to 64 bits (``unwrap``), and the frame made the
  acquisition's ``Sensors`` (``map``), on frames in the connected device's own layout
  (its encoders, sub-samples and outputs, the counts moving a few counts a sample as a
  joint in motion does); the fastest of seven runs of 2000 frames, in microseconds.
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pendulab.devices.serial_backend import SerialBackend
from pendulab.plant import params as params_mod
from pendulab.sensing.emulator import FurutaEmulator, HBridgeEmulator, HBridgeGeometry, HBridgeRig

ROOT = Path(__file__).resolve().parents[1]
RIGS = {
    # rig: (control period [s], command limit, a command of the right size)
    "furuta": (5e-3, 6900.0, lambda k: np.array([round(1500 * math.sin(k / 30))])),
    "hbridge": (1e-3, 24.4, lambda k: np.array([3.0 * math.sin(k / 300), 0.0])),
}


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


class Device:
    """The emulator in a process of its own, on a link in a temporary folder."""

    def __init__(self, rig: str, mode: str, folder: Path) -> None:
        self.link = folder / f"{rig}-{mode}.tty"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pendulab.devices.device", "--rig", rig, "--mode", mode,
             "--link", str(self.link)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        deadline = time.monotonic() + 60.0
        while not self.link.exists():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"the {rig} device emulator did not start")
            time.sleep(0.05)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


def host(rig: str, port: str, decoder: str = "auto") -> SerialBackend:
    period, limit, _ = RIGS[rig]
    return SerialBackend(port, rig, control_period=period, command_limit=limit, decoder=decoder)


def link_round_trip(
    rig: str, folder: Path, ticks: int, decoder: str = "auto"
) -> tuple[list[float], list[float]]:
    """Lockstep: wall time and host CPU time per step [s]."""
    dev = Device(rig, "lockstep", folder)
    try:
        be = host(rig, str(dev.link), decoder)
        command = RIGS[rig][2]
        be.step(command(0))
        wall, cpu = [], []
        for k in range(ticks):
            u = command(k)
            t0, c0 = time.perf_counter(), time.thread_time()
            be.step(u)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        be.close()
        return wall, cpu
    finally:
        dev.close()


def confirm(rig: str, folder: Path, seconds: float) -> dict[str, float]:
    """Real time: command-to-confirmation latency and the late fraction."""
    dev = Device(rig, "realtime", folder)
    try:
        be = host(rig, str(dev.link))
        period, _, command = RIGS[rig]
        sent: dict[int, float] = {}
        latency: list[float] = []
        late = 0
        s = be.step(command(0))
        n = round(seconds / period)
        for k in range(n):
            sent[s.tick] = time.perf_counter()  # the command this step writes answers s
            answered = s.tick
            s = be.step(command(k))
            now = time.perf_counter()
            if s.applied_seq in sent:
                latency.append(now - sent.pop(s.applied_seq))
            if s.applied_seq != answered:
                late += 1  # missed the tick after the one it answered
            for old in [t for t in sent if t < s.tick - 10]:
                del sent[old]
        c = be.counters
        be.close()
        return {
            "p50": pct(latency, 0.50),
            "p99": pct(latency, 0.99),
            "late": late / n,
            "ticks": n,
            "late_frames": c["late_frames"],
            "skipped": c["frames_skipped"],
            "gaps": c["seq_gaps"],
            "errors": sum(c[k] for k in ("crc_errors", "cobs_errors", "short_frames")),
        }
    finally:
        dev.close()


def receive_path(rig: str, folder: Path, frames: int = 2000) -> dict[str, float]:
    """The host's CPU per SENSOR frame by stage [s] (fastest of seven runs)."""
    import random

    from pendulab.devices.c_core import CSensorDecoder
    from pendulab.devices.protocol import SensorFrame, decode_frame, encode_frame

    dev = Device(rig, "lockstep", folder)
    try:
        be = host(rig, str(dev.link))
        caps = be.caps
        assert caps is not None
        rng = random.Random(5)
        counts = [rng.randrange(-(1 << 20), 1 << 20) for _ in caps.encoders]
        chunks = []
        for k in range(frames):
            rows = []
            for e in range(len(counts)):
                row = []
                for _ in range(caps.sub_samples):
                    counts[e] += rng.randrange(-7, 8)
                    row.append(counts[e])
                rows.append(tuple(row))
            frame = SensorFrame(
                seq=k + 1, t_us=(k + 1) * caps.tick_us, cmd_tick=k, counts=tuple(rows),
                adc=(0,) * len(caps.adcs), applied=(0,) * len(caps.outputs),
            )  # fmt: skip
            chunks.append(encode_frame(frame)[1:-1])
        compiled = CSensorDecoder()
        best = {"decode": math.inf, "decode_py": math.inf, "unwrap": math.inf, "map": math.inf}
        for _ in range(7):
            be._reset_link()  # no frame before: each run unwraps from the same start
            be.caps = caps
            spent = dict.fromkeys(best, 0)
            for start in range(0, frames, 200):  # the backend queues 256 frames at most
                tp = time.thread_time_ns()
                [decode_frame(chunk) for chunk in chunks[start : start + 200]]
                t0 = time.thread_time_ns()
                decoded = [compiled(chunk) for chunk in chunks[start : start + 200]]
                t1 = time.thread_time_ns()
                for frame in decoded:
                    be._on_sensor(frame, 0.0)  # type: ignore[arg-type]
                t2 = time.thread_time_ns()
                readings = list(be._queue)
                be._queue.clear()
                for reading in readings:
                    be._sensors(reading)
                t3 = time.thread_time_ns()
                stages = ("decode_py", t0 - tp), ("decode", t1 - t0), ("unwrap", t2 - t1), (
                    "map", t3 - t2,
                )  # fmt: skip
                for stage, ns in stages:
                    spent[stage] += ns
            for stage, ns in spent.items():
                best[stage] = min(best[stage], ns * 1e-9 / frames)
        be.close()
        return best
    finally:
        dev.close()


def emulated_cost(rig: str, ticks: int) -> list[float]:
    """The emulated backend's step, in process [s of CPU]."""
    from pendulab.services.acquisition import FurutaBackend, HBridgeBackend

    period, _, command = RIGS[rig]
    backend: FurutaBackend | HBridgeBackend
    if rig == "furuta":
        p = params_mod.load("furuta-thesis")
        backend = FurutaBackend(
            FurutaEmulator(p, state=np.array([0.0, 0.5, 0.0, 0.0]), control_period=period), 1
        )
    else:
        p = params_mod.load("hbridge-thesis")
        emu = HBridgeEmulator(p, state=np.array([0, 0, 0, 0.07, -0.05, 0.3]), control_period=period)
        backend = HBridgeBackend(HBridgeRig(emu, HBridgeGeometry()), 1)
    backend.step(command(0))  # JIT warm-up
    cpu = []
    for k in range(ticks):
        c0 = time.thread_time()
        backend.step(command(k))
        cpu.append(time.thread_time() - c0)
    return cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0, help="real-time run per rig")
    ap.add_argument("--ticks", type=int, default=1000, help="lockstep steps per rig")
    args = ap.parse_args()
    gc.collect()
    gc.freeze()  # as the services do: no 100 ms full collection inside a tick
    print(f"python {sys.version.split()[0]}; the device emulator in a process of its own")
    print(
        f"{'rig':8} {'rate':>7} | {'link p50':>8} {'p99':>7} | {'confirm p50':>11} {'p99':>7} "
        f"{'late':>6} {'late fr.':>8} {'skipped':>7} {'gaps':>4} {'bad':>4} | "
        f"{'host CPU C':>10} {'Python':>8} {'emulated':>8}"
    )
    paths = {}
    with tempfile.TemporaryDirectory(prefix="pendulab-bench-") as tmp:
        folder = Path(tmp)
        for rig in ("furuta", "hbridge"):
            paths[rig] = receive_path(rig, folder)
            # Alternated, so that both decoders see the same minutes of this machine.
            cpu_by = {"c": [], "python": []}
            wall: list[float] = []
            for decoder in ("c", "python", "c", "python"):
                w, c = link_round_trip(rig, folder, max(1, args.ticks // 2), decoder)
                cpu_by[decoder] += c
                if decoder == "c":
                    wall += w
            rt = confirm(rig, folder, args.seconds)
            emu = emulated_cost(rig, args.ticks)
            rate = 1.0 / RIGS[rig][0]
            p50, p99 = 1e3 * pct(wall, 0.5), 1e3 * pct(wall, 0.99)
            print(
                f"{rig:8} {rate:5.0f}Hz | {p50:6.3f}ms {p99:5.3f}ms"
                f" | {1e3 * rt['p50']:9.3f}ms {1e3 * rt['p99']:5.3f}ms {100 * rt['late']:5.2f}%"
                f" {rt['late_frames']:8.0f} {rt['skipped']:7.0f} {rt['gaps']:4.0f}"
                f" {rt['errors']:4.0f} | {1e6 * statistics.median(cpu_by['c']):8.1f}us"
                f" {1e6 * statistics.median(cpu_by['python']):6.1f}us"
                f" {1e6 * statistics.median(emu):6.1f}us"
            )
    print(
        "link: lockstep step = one round trip; confirm: real time, COMMAND to the SENSOR "
        "frame reporting it applied; late: commands that missed the next tick; host CPU: "
        "median per step, serial backend (compiled receive path, Python one) vs emulated "
        "backend"
    )
    print(
        f"receive path per SENSOR frame [us] | {'decode C':>8} {'unwrap':>7} {'map':>7} "
        f"{'sum':>7} | {'decode Python':>13} {'sum':>7}"
    )
    for rig, stages in paths.items():
        us = {k: 1e6 * v for k, v in stages.items()}
        rest = us["unwrap"] + us["map"]
        print(
            f"{rig:8} {1.0 / RIGS[rig][0]:5.0f}Hz {'':>18} | {us['decode']:8.1f} "
            f"{us['unwrap']:7.1f} {us['map']:7.1f} {us['decode'] + rest:7.1f} | "
            f"{us['decode_py']:13.1f} {us['decode_py'] + rest:7.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
