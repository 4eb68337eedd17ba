"""Recorded runs: the run CSVs and logger MCAP files the analysis tools read.

A run is a time series of one rig's recorded inputs and measured channels. Its CSV has a
header row, time ``t`` in seconds and SI units (``docs/formats.md``):

========== =========================================== =====================
rig        columns                                      inputs
========== =========================================== =====================
pendulum   ``t,theta``                                  none (free swing)
furuta     ``t,u,alpha,beta``                           ``u`` [PWM counts]
hbridge    ``t,v1,v2,theta_m1,theta_m2,theta_p``        ``v1, v2`` [V]
========== =========================================== =====================

Row ``k`` holds the measurement at ``t_k`` and the input held over the period that ends
there, ``(t_{k-1}, t_k]``, which is what the logger records (the acquisition applies a
command for one period, then publishes the readings at the period's end with the
command it applied). Columns beyond the rig's are ignored; lines starting with ``#``
are comments. Time must be strictly increasing, every value a finite number.

A logger MCAP file is read through :func:`pendulab.logs.csv_export.export_csv`: the rig's CSV
(``hbridge`` or ``furuta``) of the run it belongs to, all rotated parts in order. A
``pendulum`` run from an MCAP is the H-bridge rig's ``t, theta_p`` with the carriage
standing still (it is refused if the motors turned).

Every problem is a :class:`RunFileError` (a :class:`~pendulab.plant.params.ParameterError`,
so the command line prints it on one line and exits with status 2) naming the file,
the line and the column.
"""

from __future__ import annotations

import csv
import io
import math
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pendulab.common.fileio import atomic_open
from pendulab.plant.params import ParameterError

#: Column names of each rig's run CSV, ``t`` first.
RUN_COLUMNS: dict[str, tuple[str, ...]] = {
    "pendulum": ("t", "theta"),
    "furuta": ("t", "u", "alpha", "beta"),
    "hbridge": ("t", "v1", "v2", "theta_m1", "theta_m2", "theta_p"),
}
#: Recorded inputs of each rig (held over the period ending at each row's time).
INPUT_CHANNELS: dict[str, tuple[str, ...]] = {
    "pendulum": (),
    "furuta": ("u",),
    "hbridge": ("v1", "v2"),
}
#: Measured channels of each rig, in CSV order.
MEASURED_CHANNELS: dict[str, tuple[str, ...]] = {
    rig: tuple(c for c in cols[1:] if c not in INPUT_CHANNELS[rig])
    for rig, cols in RUN_COLUMNS.items()
}
#: Units of every column, for plots and reports.
CHANNEL_UNITS: dict[str, str] = {
    "t": "s",
    "theta": "rad",
    "u": "counts",
    "alpha": "rad",
    "beta": "rad",
    "v1": "V",
    "v2": "V",
    "theta_m1": "rad",
    "theta_m2": "rad",
    "theta_p": "rad",
}
#: Fewest rows a run may have.
MIN_ROWS = 3
#: A pendulum run taken from an H-bridge log: the most either motor may turn [rad]
#: (a few encoder counts) for the carriage to count as fixed.
FIXED_CARRIAGE_TOLERANCE = 0.02

_MCAP_MAGIC = b"\x89MCAP0\r\n"


class RunFileError(ParameterError):
    """A run file cannot be used; the message names the file, line and column."""


@dataclass(frozen=True)
class Run:
    """One rig's recorded run.

    Attributes
    ----------
    rig : str
        ``"pendulum"``, ``"furuta"`` or ``"hbridge"``.
    t : numpy.ndarray, shape (n,)
        Sample times [s], strictly increasing.
    channels : Mapping[str, numpy.ndarray]
        Every column of the rig but ``t`` (inputs and measurements), each shape ``(n,)``.
    source : str
        Where the run came from, for messages and reports.
    """

    rig: str
    t: np.ndarray
    channels: Mapping[str, np.ndarray]
    source: str = ""

    def __getitem__(self, name: str) -> np.ndarray:
        """The column ``name`` (``"t"`` or a channel)."""
        if name == "t":
            return self.t
        return self.channels[name]

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the recorded inputs."""
        return INPUT_CHANNELS[self.rig]

    @property
    def measured_names(self) -> tuple[str, ...]:
        """Names of the measured channels."""
        return MEASURED_CHANNELS[self.rig]

    @property
    def inputs(self) -> np.ndarray:
        """Recorded inputs, shape ``(n, n_inputs)`` (``n_inputs`` may be 0)."""
        if not self.input_names:
            return np.empty((self.t.size, 0))
        return np.column_stack([self.channels[c] for c in self.input_names])

    @property
    def measured(self) -> np.ndarray:
        """Measured channels, shape ``(n, n_measured)``."""
        return np.column_stack([self.channels[c] for c in self.measured_names])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def sample_period(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    def __len__(self) -> int:
        return int(self.t.size)

    def slice(self, start: int, stop: int) -> Run:
        """Rows ``start:stop`` as a run of their own."""
        return Run(
            self.rig,
            self.t[start:stop],
            {k: v[start:stop] for k, v in self.channels.items()},
            self.source,
        )


def _check_rig(rig: str) -> None:
    if rig not in RUN_COLUMNS:
        raise RunFileError(f"unknown rig {rig!r}; expected one of {', '.join(RUN_COLUMNS)}")


def from_arrays(rig: str, t: np.ndarray, source: str = "arrays", **channels: np.ndarray) -> Run:
    """Build a validated run from arrays.

    Parameters
    ----------
    rig : str
    t : array_like, shape (n,)
        Sample times [s], strictly increasing.
    source : str
        Name used in messages.
    **channels : array_like, shape (n,)
        Every column of the rig but ``t``; others are refused.

    Returns
    -------
    Run

    Raises
    ------
    RunFileError
        A column is missing, unknown, of the wrong length, not finite, or time does not
        strictly increase.
    """
    _check_rig(rig)
    wanted = RUN_COLUMNS[rig][1:]
    missing = [c for c in wanted if c not in channels]
    if missing:
        raise RunFileError(f"{source}: missing column(s) {', '.join(map(repr, missing))}")
    unknown = sorted(set(channels) - set(wanted))
    if unknown:
        raise RunFileError(
            f"{source}: unknown column(s) {', '.join(map(repr, unknown))} for rig {rig!r}"
        )
    t = np.array(t, dtype=float)
    data = {"t": t, **{c: np.array(channels[c], dtype=float) for c in wanted}}
    for name, values in data.items():
        if values.shape != t.shape or values.ndim != 1:
            raise RunFileError(
                f"{source}: column {name!r} has shape {values.shape}, expected {t.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise RunFileError(
                f"{source}: row {bad[0]}: column {name!r} is {values[bad[0]]} (not finite)"
            )
    _check_time(t, source, first_line=0, what="row")
    return _frozen(rig, t, {c: data[c] for c in wanted}, source)


def _frozen(rig: str, t: np.ndarray, channels: dict[str, np.ndarray], source: str) -> Run:
    for values in (t, *channels.values()):
        values.setflags(write=False)
    return Run(rig, t, channels, source)


def _check_time(t: np.ndarray, source: str, *, first_line: int, what: str = "line") -> None:
    if t.size < MIN_ROWS:
        raise RunFileError(f"{source}: {t.size} rows; a run needs at least {MIN_ROWS}")
    _check_increasing(t, source, [first_line + k for k in range(t.size)], what)


def _check_increasing(t: np.ndarray, source: str, numbers: Sequence[int], what: str) -> None:
    """Times must strictly increase; the error names the sample (``what`` ``numbers[k]``)."""
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        kind = "repeated" if step[bad[0]] == 0.0 else "goes back (unsorted)"
        raise RunFileError(
            f"{source}: {what} {numbers[k]}: time t = {float(t[k])!r} {kind} after "
            f"t = {float(t[k - 1])!r} on {what} {numbers[k - 1]}; times must strictly increase"
        )


def _read_csv(path: Path, rig: str) -> Run:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise RunFileError(f"{path}: not a text CSV file") from None
    except OSError as exc:
        raise RunFileError(f"{path}: cannot read ({exc.strerror})") from None
    return parse_csv(text, rig, source=str(path))


def parse_csv(text: str, rig: str, *, source: str = "run") -> Run:
    """Parse the text of a run CSV.

    Parameters
    ----------
    text : str
        The file's contents.
    rig : str
        Which rig's columns to expect.
    source : str
        Name used in messages (the file's path).

    Returns
    -------
    Run

    Raises
    ------
    RunFileError
        Names the line and column of the first problem.
    """
    _check_rig(rig)
    wanted = RUN_COLUMNS[rig]
    lines = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise RunFileError(f"{source}: empty file; expected a header row {','.join(wanted)}")
    header_line, header_text = lines[0]
    header = [name.strip() for name in next(csv.reader(io.StringIO(header_text)))]
    repeated = sorted({n for n in header if header.count(n) > 1})
    if repeated:
        raise RunFileError(
            f"{source}: line {header_line}: column(s) {', '.join(map(repr, repeated))} "
            "appear more than once"
        )
    missing = [c for c in wanted if c not in header]
    if missing:
        hint = " (is there a header row?)" if _is_number(header[0]) else ""
        raise RunFileError(
            f"{source}: line {header_line}: missing column(s) {', '.join(map(repr, missing))} "
            f"for rig {rig!r}; expected {','.join(wanted)}{hint}"
        )
    index = [header.index(c) for c in wanted]
    numbers = np.empty((len(lines) - 1, len(wanted)))
    for row, (number, line) in enumerate(lines[1:]):
        fields = next(csv.reader(io.StringIO(line)))
        if len(fields) != len(header):
            raise RunFileError(
                f"{source}: line {number}: {len(fields)} fields, the header has {len(header)}"
            )
        for j, (name, col) in enumerate(zip(wanted, index, strict=True)):
            field = fields[col].strip()
            try:
                value = float(field)
            except ValueError:
                raise RunFileError(
                    f"{source}: line {number}, column {name!r}: not a number: {field!r}"
                ) from None
            if not math.isfinite(value):
                raise RunFileError(
                    f"{source}: line {number}, column {name!r}: {field} is not a finite number"
                )
            numbers[row, j] = value
    t = numbers[:, 0].copy()
    _check_increasing(t, source, [number for number, _ in lines[1:]], "line")
    if t.size < MIN_ROWS:
        raise RunFileError(f"{source}: {t.size} data rows; a run needs at least {MIN_ROWS}")
    channels = {name: numbers[:, j].copy() for j, name in enumerate(wanted) if j > 0}
    return _frozen(rig, t, channels, source)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_mcap(path: Path) -> bool:
    try:
        with path.open("rb") as file:
            return file.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC
    except OSError:
        return False


def _run_parts(path: Path) -> list[Path]:
    """The MCAP files of the run ``path`` belongs to, in order (just ``path`` if its
    name is not a logger part name)."""
    from pendulab.logs.runlog import find_runs, parse_part_name

    parsed = parse_part_name(path.name)
    if parsed is None:
        return [path]
    parts = find_runs(path.parent, parsed.rig_id).get(parsed.run, [])
    return parts if path in parts else [path]


def _read_mcap(path: Path, rig: str) -> Run:
    from pendulab.logs.csv_export import export_csv
    from pendulab.logs.runlog import RunLogError

    kind = "hbridge" if rig == "pendulum" else rig
    parts = _run_parts(path)
    with tempfile.TemporaryDirectory(prefix="pendulab-run-") as tmp:
        try:
            export_csv(parts, tmp)
        except RunLogError as exc:
            raise RunFileError(str(exc)) from None
        found = sorted(Path(tmp).glob(f"*{kind}.csv"))
        if not found:
            present = ", ".join(sorted(p.name for p in Path(tmp).glob("*.csv"))) or "nothing"
            raise RunFileError(f"{path}: no {kind} sensors in the run (it holds {present})")
        if len(found) > 1:
            names = ", ".join(p.name[: -len(f"-{kind}.csv")] for p in found)
            raise RunFileError(
                f"{path}: the run holds several {kind} rigs ({names}); export it with "
                "pendulab export and pick one CSV"
            )
        source = f"{path} ({found[0].name})"
        run = parse_csv(found[0].read_text(encoding="utf-8"), kind, source=source)
    if rig != "pendulum":
        return run
    moved = max(float(np.ptp(run["theta_m1"])), float(np.ptp(run["theta_m2"])))
    if moved > FIXED_CARRIAGE_TOLERANCE:
        raise RunFileError(
            f"{path}: the carriage moved (a motor turned {moved:.3g} rad): not a fixed-pivot "
            "pendulum run; diagnose it with --rig hbridge"
        )
    return _frozen("pendulum", run.t.copy(), {"theta": run["theta_p"].copy()}, source)


def load_run(path: str | Path, rig: str) -> Run:
    """Load a run CSV or a logger MCAP file.

    Parameters
    ----------
    path : str or Path
        A run CSV (``docs/formats.md``) or an MCAP file written by the logger (the other
        parts of a rotated run are found beside it by name).
    rig : str
        ``"pendulum"``, ``"furuta"`` or ``"hbridge"``.

    Returns
    -------
    Run

    Raises
    ------
    RunFileError
        The file is missing or unreadable, a column is missing, a value is not a finite
        number, or time does not strictly increase; the message names the line and
        column.
    """
    _check_rig(rig)
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"{path}: no such run file")
    if _is_mcap(path):
        return _read_mcap(path, rig)
    if path.suffix.lower() == ".mcap":
        raise RunFileError(f"{path}: not an MCAP file (wrong magic bytes)")
    return _read_csv(path, rig)


def write_csv(run: Run, path: str | Path) -> Path:
    """Write a run as its rig's CSV (the format :func:`load_run` reads).

    Parameters
    ----------
    run : Run
    path : str or Path

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    columns = RUN_COLUMNS[run.rig]
    table = np.column_stack([run[c] for c in columns])
    with atomic_open(path, "w", newline="\n") as file:
        file.write(",".join(columns) + "\n")
        # repr of a float is the shortest text that reads back to the same number.
        file.writelines(",".join(repr(float(v)) for v in row) + "\n" for row in table)
    return path
