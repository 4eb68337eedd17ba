"""How long the rig's services take to start, with and without the kept LQR solutions.

Run: ``.venv/bin/python bench/service_start.py [--starts 5] [--layouts loop-process,per-service]``

Each start is a fresh rig (``tests/harness.py`` ``RigProcesses``, the emulated H-bridge
in lockstep at a fifth of real time), timed from the processes' launch to every
component's liveliness token and the supervisor's first state; the CPU is the rig's
processes' own (``/proc/PID/stat``) at that moment. Two conditions, alternated start by
start so that the machine's load falls on both alike:

* ``solved``: ``PENDULAB_CACHE_DIR`` empty, every start imports python-control and
  solves its Riccati equations (the code before solutions were kept);
* ``kept``: a directory of kept solutions, written by one start before the timed ones.

It prints the medians and each condition's ratio to ``solved`` in the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from harness import LAYOUTS, WALL_CLOCK_PACE, RigProcesses  # noqa: E402
from pendulab.control.lqr import CACHE_ENV  # noqa: E402

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def process_cpu(pid: int) -> float:
    """User + system CPU of a process so far [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def one_start(directory: Path, layout: str, cache: str) -> tuple[float, float]:
    """(wall s to ready, CPU s of the rig's processes by then) of one fresh rig."""
    os.environ[CACHE_ENV] = cache
    directory.mkdir(parents=True)
    with RigProcesses(directory, processes=LAYOUTS[layout], timing_extra=WALL_CLOCK_PACE) as rig:
        started = time.monotonic()
        rig.start()
        wall = time.monotonic() - started
        cpu = sum(process_cpu(p.pid) for p in rig.procs.values())
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=5, help="timed starts per condition")
    ap.add_argument("--layouts", default="loop-process,per-service")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="pendulab-bench-") as tmp:
        base = Path(tmp)
        kept = base / "kept-solutions"
        rows = []
        for layout in args.layouts.split(","):
            one_start(base / f"{layout}-warm", layout, str(kept))  # writes the solutions
            figures: dict[str, list[tuple[float, float]]] = {"solved": [], "kept": []}
            for i in range(args.starts):
                for condition, cache in (("solved", ""), ("kept", str(kept))):
                    directory = base / f"{layout}-{condition}-{i}"
                    figures[condition].append(one_start(directory, layout, cache))
            medians = {
                c: (statistics.median(w for w, _ in f), statistics.median(u for _, u in f))
                for c, f in figures.items()
            }
            for condition, (wall, cpu) in medians.items():
                rows.append(
                    f"| {layout} | {condition} | {wall:.2f} | {cpu:.2f} | "
                    f"{wall / medians['solved'][0]:.2f} | {cpu / medians['solved'][1]:.2f} |"
                )
    print(f"{args.starts} starts per condition, medians; ratios to 'solved' in this run")
    print("| layout | LQR solutions | s to ready | CPU s | wall / solved | CPU / solved |")
    print("|---|---|---:|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
