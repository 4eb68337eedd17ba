"""Run files and logs: the logger's MCAP files (writing, reading back, sequence
accounting, CSV export), the run-file CSV format the identification reads, and the
Foxglove-ready JSON form of a log.

Modules: ``runlog``, ``csv_export``, ``runs``, ``foxglove``.

May import: :mod:`pendulab.wire`, :mod:`pendulab.plant`, :mod:`pendulab.common`.
"""
