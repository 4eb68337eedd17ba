"""The suite's order: the longest test files first, for the parallel part's workers.

``deploy/test.sh`` runs the non-real-time tests on pytest-xdist workers a file at a time
(``--dist loadfile``), handing out the files in collection order
(``--no-loadscope-reorder``; xdist's default order is by number of tests, which put the
longest file, five tests of a minute, last, and one worker ran on alone for half a
minute after the others had finished). Longest first is the classic greedy schedule:
the short files at the end fill in around the long ones. Within a file the order stays
as written, and so do the files not named here, after these.
"""

from __future__ import annotations

import pytest

#: The parallel part's files by their wall time on a worker, longest first (measured
#: with three workers on the two cores here: 71, 65, 50, 40, 30, 25, 23, 23, 21 and
#: 16 s; every other file takes under 15 s). Stale figures cost only time.
LONGEST_FIRST = (
    "test_diagnose_iterate.py",
    "test_rig_services.py",
    "test_serial_rig.py",
    "test_diagnose.py",
    "test_launcher.py",
    "test_diagnose_truth.py",
    "test_envelope_fuzz.py",
    "test_service_fuzz.py",
    "test_loop_process.py",
    "test_logger_service.py",
    "test_messages_property.py",
    "test_firmware.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    # A stable sort: each file's tests stay together and in their order.
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))
