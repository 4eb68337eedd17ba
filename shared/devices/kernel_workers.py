"""The kernel's unbound workqueue workers, which hand a serial port's bytes to its reader.

A byte that reaches a serial port (a USB CDC-ACM board's URB, a pseudo-terminal's
write) is put in the tty's flip buffer, and a kernel worker of the unbound workqueue
(``kworker/u*``, an ordinary SCHED_OTHER thread) moves it to the line discipline, where
``read`` finds it. On a host whose rig processes run at a real-time priority, that
worker waits for a core: on a 2-core machine, with the 1 kHz H-bridge board, the logger
and the dashboard, 1.1-2.1 % of the board's frames came two at once, 2-3 ms after the
one before, and the older was superseded. With those workers at SCHED_FIFO 9, below
the rig's 10, none was in two 15 s runs (``docs/hardware.md``, "The kernel's workers").

:class:`WorkerPriority` raises them for as long as a serial acquisition runs in real
time, keeps the workers the kernel starts later raised too (:meth:`~WorkerPriority.refresh`),
and gives each back its own policy at the end (:meth:`~WorkerPriority.restore`). It
needs the privilege the rig's own real-time priority needs (root or CAP_SYS_NICE).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

#: The name the kernel gives its unbound workqueue workers (``kworker/u8:3-events_unbound``).
UNBOUND_PREFIX = "kworker/u"
#: kthreadd: every kernel thread is its child.
KTHREADD_PID = 2


def _comm(proc: Path, pid: int) -> str:
    try:
        return (proc / str(pid) / "comm").read_text().strip()
    except OSError:  # gone meanwhile
        return ""


def unbound_workers(proc: Path = Path("/proc")) -> list[int]:
    """The process ids of the kernel's unbound workqueue workers now."""
    try:
        children = (proc / str(KTHREADD_PID) / "task" / str(KTHREADD_PID) / "children").read_text()
        pids = [int(p) for p in children.split()]
    except (OSError, ValueError):  # no children file (an older kernel): every process
        pids = [int(p.name) for p in proc.iterdir() if p.name.isdigit()]
    return [pid for pid in pids if _comm(proc, pid).startswith(UNBOUND_PREFIX)]


@dataclass
class WorkerPriority:
    """Holds the unbound workers at SCHED_FIFO ``priority`` and gives them back.

    Attributes
    ----------
    priority : int
        The real-time priority given (1-99; below the rig's own, so that no kernel work
        takes a core from it).
    raised : dict
        pid -> (its policy, its priority) before, for each worker this raised.
    refused : str
        Why the kernel refused (no privilege), or "".
    """

    priority: int
    raised: dict[int, tuple[int, int]] = field(default_factory=dict)
    refused: str = ""

    def refresh(self, proc: Path = Path("/proc")) -> int:
        """Raise the workers not raised yet; how many it took on now.

        A worker already at SCHED_FIFO ``priority`` was raised by an acquisition that did
        not stop cleanly (a kill -9): it is taken on, to be given the kernel's own policy
        for its workers (SCHED_OTHER) at the end. A worker at any other real-time policy
        or priority (someone tuned it) is left as it is.
        """
        if self.refused:
            return 0
        count = 0
        for pid in unbound_workers(proc):
            if pid in self.raised:
                continue
            try:
                policy = os.sched_getscheduler(pid)
                before = os.sched_getparam(pid).sched_priority
                if policy == os.SCHED_FIFO and before == self.priority:
                    self.raised[pid] = (os.SCHED_OTHER, 0)
                    count += 1
                    continue
                if policy in (os.SCHED_FIFO, os.SCHED_RR):
                    continue
                os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(self.priority))
            except ProcessLookupError:  # it exited meanwhile
                continue
            except PermissionError as exc:
                self.refused = f"{exc.strerror or exc}"
                return count
            self.raised[pid] = (policy, before)
            count += 1
        return count

    def restore(self, proc: Path = Path("/proc")) -> int:
        """Give each raised worker that still runs its own policy back; how many."""
        count = 0
        for pid, (policy, before) in self.raised.items():
            if not _comm(proc, pid).startswith(UNBOUND_PREFIX):
                continue  # exited, and its pid may be another process's now
            try:
                os.sched_setscheduler(pid, policy, os.sched_param(before))
            except (ProcessLookupError, PermissionError):
                continue
            count += 1
        self.raised.clear()
        return count
