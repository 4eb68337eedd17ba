"""CSV export of run logs: the logger's MCAP files into the run-file CSVs.

:func:`export_csv` reads a logged run (:func:`pendulab.logs.runlog.iter_logged`) and
writes, per rig, ``<rig>.csv`` from the Sensors messages and ``state.csv`` from the State
messages, in the run-file CSV format the identification tools read (:data:`RIG_COLUMNS`,
read back by :mod:`pendulab.logs.runs`). ``pendulab export`` calls it.

Attributes
----------
HBRIDGE_COUNTS_PER_REV : int
    Encoder counts per revolution of the H-bridge rig's encoders.
FURUTA_ARM_COUNTS_PER_REV : int
    Encoder counts per revolution of the Furuta arm, at the arm.
RIG_COLUMNS : dict of str to tuple of str
    Column names of the run-file CSV of each rig kind.

See Also
--------
pendulab.logs.runlog : the MCAP run files, their reader and the sequence accounting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pendulab.common.fileio import AtomicFile
from pendulab.logs.runlog import FileReport, RunLogError, SequenceTracker, iter_logged
from pendulab.wire.keys import RigKeys, rig_of
from pendulab.wire.messages import Header, MessageError, Sensors, State, Status, decode_any

__all__ = [
    "FURUTA_ARM_COUNTS_PER_REV",
    "HBRIDGE_COUNTS_PER_REV",
    "RIG_COLUMNS",
    "ExportResult",
    "export_csv",
]

#: H-bridge encoders: 500 lines, x4 decoding (``HBridgeStateEstimator.counts_per_rev``).
HBRIDGE_COUNTS_PER_REV = 2000
#: Furuta arm encoder at the arm (``FurutaStateEstimator.arm_counts_per_rev``).
FURUTA_ARM_COUNTS_PER_REV = 5200
#: Column names of the run-file CSVs the identification tools read.
RIG_COLUMNS = {
    "hbridge": ("t", "v1", "v2", "theta_m1", "theta_m2", "theta_p"),
    "furuta": ("t", "u", "alpha", "beta"),
}


@dataclass
class ExportResult:
    """What :func:`export_csv` wrote and what it noticed."""

    written: dict[str, Path] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    reports: list[FileReport] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


class _CsvSink:
    """One CSV written row by row into a temporary file
    (:class:`pendulab.common.fileio.AtomicFile`), renamed into place only when the whole
    run has been read (:meth:`commit`), or removed (:meth:`discard`)."""

    def __init__(self, directory: Path, columns: Sequence[str]) -> None:
        self.directory = directory
        self.columns = tuple(columns)
        self.rows = 0
        self._file: AtomicFile | None = None

    def write(self, row: Sequence[float]) -> None:
        if self._file is None:
            self._file = AtomicFile(self.directory, "export", newline="\n")
            self._file.write(",".join(self.columns) + "\n")
        # repr of a float is the shortest text that reads back to the same number.
        self._file.write(",".join(repr(float(v)) for v in row) + "\n")
        self.rows += 1

    def commit(self, path: Path) -> None:
        """Flush, sync and rename the file to ``path``."""
        assert self._file is not None
        self._file.commit(path)
        self._file = None

    def discard(self) -> None:
        """Remove the temporary file, if any."""
        if self._file is not None:
            self._file.discard()
        self._file = None


@dataclass
class _RigRun:
    """The CSVs of one rig (rig id, kind) being written."""

    rig_id: str
    kind: str
    rig_csv: _CsvSink
    state_csv: _CsvSink
    beta: float | None = None
    epochs: list[int] = field(default_factory=list)


@dataclass
class _RigIdContext:
    """Per rig id: its keys, the time origin and the supervisor's pendulum zero."""

    keys: RigKeys
    t0: float | None = None
    pendulum_zero: float = 0.0


def _time(header: Header, ctx: _RigIdContext) -> float:
    if header.sim_t is not None:
        return float(header.sim_t)
    if ctx.t0 is None:
        ctx.t0 = header.t
    return header.t - ctx.t0


def _hbridge_row(t: float, s: Sensors, pendulum_zero: float) -> tuple[float, ...] | None:
    if len(s.counts) != 3 or not all(s.counts):
        return None
    v1, v2 = s.applied if len(s.applied) == 2 else (math.nan, math.nan)
    scale = 2.0 * math.pi / HBRIDGE_COUNTS_PER_REV
    return (
        t,
        v1,
        v2,
        s.counts[0][-1] * scale,
        s.counts[1][-1] * scale,
        s.counts[2][-1] * scale - pendulum_zero,
    )


def _furuta_row(t: float, s: Sensors, run: _RigRun) -> tuple[float, ...] | None:
    if len(s.counts) != 1 or not s.counts[0] or not s.analog:
        return None
    reading = float(s.analog[0])
    # The potentiometer reads (-pi, pi]: continue from the previous angle by the
    # shortest way round, so a pendulum that swings over the top keeps counting.
    beta = reading
    if run.beta is not None:
        beta = run.beta + math.remainder(reading - run.beta, 2.0 * math.pi)
    run.beta = beta
    u = s.applied[0] if s.applied else math.nan
    return (t, u, s.counts[0][-1] * 2.0 * math.pi / FURUTA_ARM_COUNTS_PER_REV, beta)


def _state_names(kind: str) -> tuple[str, ...]:
    if kind == "hbridge":
        from pendulab.plant.hbridge import STATE_NAMES
    else:
        from pendulab.plant.furuta import STATE_NAMES
    return tuple(STATE_NAMES)


def export_csv(paths: Sequence[str | Path], directory: str | Path) -> ExportResult:
    """Write the run-file CSVs of a logged run.

    Per rig in the run, ``<rig>.csv`` from the Sensors messages, one row per tick:

    * H-bridge ``t,v1,v2,theta_m1,theta_m2,theta_p``: the voltages applied over the
      period (Sensors ``applied``) [V], the motor shaft angles from the last encoder
      count of the tick [rad], the pendulum angle from hanging [rad] (minus the
      supervisor's ``pendulum_zero`` once its status says zeroed, else as counted);
    * Furuta ``t,u,alpha,beta``: the command [PWM counts], the arm angle as counted
      [rad], the pendulum angle from hanging, unwrapped [rad];

    and ``state.csv``, ``t`` and the estimator's state (``STATE_NAMES`` of the rig's
    model) from the State messages. ``t`` is the simulation time when the header has
    one, else the monotonic time since the rig's first Sensors or State message [s].
    Were there several rigs (rig ids or kinds) in the files, the names are
    ``<rig_id>-<rig>.csv`` and ``<rig_id>-<rig>-state.csv``.

    Parameters
    ----------
    paths : sequence of str or Path
        The run's MCAP files in order (a rotated run has several).
    directory : str or Path
        Where the CSVs go (created if missing). Rows stream into temporary files that
        are renamed into place once the whole run has been read: a failed export
        leaves nothing behind, and memory does not grow with the run's length.

    Returns
    -------
    ExportResult

    Raises
    ------
    RunLogError
        No files, a file that is missing or not MCAP, or no Sensors messages in the run.
    """
    if not paths:
        raise RunLogError("no run files given")
    directory = Path(directory)
    existed = directory.exists()
    result = ExportResult()
    runs: dict[tuple[str, str], _RigRun] = {}
    try:
        _export_rows(paths, directory, result, runs)
        _commit(directory, result, runs)
    except BaseException:
        for run in runs.values():
            run.rig_csv.discard()
            run.state_csv.discard()
        if not existed and directory.is_dir() and not any(directory.iterdir()):
            directory.rmdir()
        raise
    return result


def _export_rows(
    paths: Sequence[str | Path],
    directory: Path,
    result: ExportResult,
    runs: dict[tuple[str, str], _RigRun],
) -> None:
    contexts: dict[str, _RigIdContext] = {}
    sensor_ticks = SequenceTracker()
    topics: set[str] = set()

    def skip(reason: str) -> None:
        result.skipped[reason] = result.skipped.get(reason, 0) + 1

    def rig_run(rig_id: str, kind: str) -> _RigRun:
        run = runs.get((rig_id, kind))
        if run is None:
            run = runs[(rig_id, kind)] = _RigRun(
                rig_id,
                kind,
                _CsvSink(directory, RIG_COLUMNS[kind]),
                _CsvSink(directory, ("t", *_state_names(kind))),
            )
        return run

    for message in iter_logged(paths, result.reports):
        topics.add(message.key)
        rig_id = rig_of(message.key)
        if rig_id is None:
            continue
        ctx = contexts.get(rig_id)
        if ctx is None:
            ctx = contexts[rig_id] = _RigIdContext(RigKeys(rig_id))
        if message.key not in (ctx.keys.sensors, ctx.keys.state, ctx.keys.status):
            continue
        try:
            header, body = decode_any(message.payload)
        except MessageError as exc:
            skip(f"undecodable ({exc.kind})")
            continue
        if isinstance(body, Status) and message.key == ctx.keys.status:
            ctx.pendulum_zero = float(body.pendulum_zero or 0.0) if body.zeroed else 0.0
        elif isinstance(body, Sensors) and message.key == ctx.keys.sensors:
            run = rig_run(rig_id, body.rig)
            if not run.epochs or run.epochs[-1] != body.epoch:
                run.epochs.append(body.epoch)
            t = _time(header, ctx)
            if body.rig == "hbridge":
                row = _hbridge_row(t, body, ctx.pendulum_zero)
            else:
                row = _furuta_row(t, body, run)
            if row is None:
                skip(f"{body.rig} sensors of the wrong shape")
                continue
            run.rig_csv.write(row)
            sensor_ticks.observe(message.key, header)
        elif isinstance(body, State) and message.key == ctx.keys.state:
            run = rig_run(rig_id, body.rig)
            if len(body.x) != len(run.state_csv.columns) - 1:
                skip(f"{body.rig} state of the wrong length")
                continue
            run.state_csv.write((_time(header, ctx), *body.x))
        else:
            skip("unexpected message type")

    if not any(run.rig_csv.rows for run in runs.values()):
        names = ", ".join(str(p) for p in paths)
        if not any((rig := rig_of(t)) and t == RigKeys(rig).sensors for t in topics):
            raise RunLogError(f"{names}: no sensors channel (pendulab/<rig>/sensors) in the run")
        raise RunLogError(f"{names}: no readable Sensors messages in the run")
    for report in result.reports:
        if report.problem:
            result.warnings.append(f"{report.path}: {report.problem}")
    if sensor_ticks.missed:
        result.warnings.append(
            f"{sensor_ticks.missed} sensor messages missing from the log in "
            f"{sensor_ticks.gaps} gaps"
        )


def _commit(directory: Path, result: ExportResult, runs: dict[tuple[str, str], _RigRun]) -> None:
    with_rows = [run for run in runs.values() if run.rig_csv.rows or run.state_csv.rows]
    plain = len(with_rows) == 1
    for run in with_rows:
        if len(run.epochs) > 1:
            result.warnings.append(
                f"{run.rig_id}: the acquisition restarted {len(run.epochs) - 1} times "
                "(new encoder epoch): counts and simulation time start again there"
            )
        rig_name = f"{run.kind}.csv" if plain else f"{run.rig_id}-{run.kind}.csv"
        state_name = "state.csv" if plain else f"{run.rig_id}-{run.kind}-state.csv"
        for name, sink in ((rig_name, run.rig_csv), (state_name, run.state_csv)):
            if sink.rows:
                sink.commit(directory / name)
                result.written[name] = directory / name
                result.rows[name] = sink.rows
