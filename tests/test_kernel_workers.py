"""The kernel's unbound workqueue workers, raised for a serial port read in real time.

On this machine's own kernel (no stand-in for /proc): the workers are found by name,
raised to SCHED_FIFO below the rig's priority, and given back their own policy. Where
the tests run without the privilege, the refusal is what is checked. How much it
matters for the 1 kHz board: ``docs/hardware.md``, "The kernel's workers".
"""

from __future__ import annotations

import os

import pytest
from pendulab.devices.kernel_workers import UNBOUND_PREFIX, WorkerPriority, unbound_workers
from pendulab.wire import config

#: Alone, after the parallel part (deploy/test.sh): these change the machine's kernel
#: workers, which a serial rig in real time elsewhere in the suite raises too.
pytestmark = pytest.mark.realtime


def _comm(pid: int) -> str:
    with open(f"/proc/{pid}/comm") as f:
        return f.read().strip()


def test_the_unbound_workers_are_found_by_name() -> None:
    pids = unbound_workers()
    assert pids, "a Linux kernel always runs some unbound workqueue workers"
    for pid in pids:
        try:
            assert _comm(pid).startswith(UNBOUND_PREFIX)
        except FileNotFoundError:  # it exited since
            continue
    assert os.getpid() not in pids


def test_they_are_raised_below_the_rig_and_given_back() -> None:
    workers = WorkerPriority(config.KERNEL_WORKERS_MAX_PRIORITY)
    before = {}
    for pid in unbound_workers():
        try:
            before[pid] = os.sched_getscheduler(pid)
        except ProcessLookupError:
            continue
    try:
        raised = workers.refresh()
        if workers.refused:  # no privilege: nothing changed, and it says why
            assert raised == 0 and not workers.raised
            return
        assert raised == len(workers.raised) > 0
        for pid in workers.raised:
            try:
                assert os.sched_getscheduler(pid) == os.SCHED_FIFO
                assert os.sched_getparam(pid).sched_priority == config.KERNEL_WORKERS_MAX_PRIORITY
            except ProcessLookupError:
                continue
        assert workers.refresh() == 0  # the same workers are not raised twice
        # A second holder after a kill -9 of the first: it takes them on as its own.
        successor = WorkerPriority(config.KERNEL_WORKERS_MAX_PRIORITY)
        assert successor.refresh() >= len(
            [pid for pid in workers.raised if os.path.exists(f"/proc/{pid}")]
        )
        assert set(workers.raised) & set(unbound_workers()) <= set(successor.raised)
        successor.restore()
    finally:
        kept = dict(workers.raised)
        workers.restore()
    for pid, (policy, _) in kept.items():
        try:
            # Its own policy again (the kernel's SCHED_OTHER where it was taken on from a
            # holder that did not stop cleanly).
            assert os.sched_getscheduler(pid) == policy
            assert before.get(pid) in (policy, os.SCHED_FIFO)
        except ProcessLookupError:
            continue


@pytest.mark.parametrize("priority", [-1, config.KERNEL_WORKERS_MAX_PRIORITY + 1])
def test_a_priority_at_or_above_the_rigs_is_refused(priority: int) -> None:
    assert config.KERNEL_WORKERS_MAX_PRIORITY < 10  # the rig's own SCHED_FIFO priority
    doc = {"rig": "hbridge", "acquisition": {"kernel_workers_priority": priority}}
    with pytest.raises(config.ConfigError, match=f"kernel_workers_priority = {priority} is out"):
        config.from_mapping(doc)
