"""Run logs: the logger's MCAP files, reading them back, sequence gaps.

Everything here is plain functions and small classes over files and bytes, testable
without Zenoh; ``services/logger.py`` feeds a :class:`RunRecorder` from the bus. The CSV
export of a run (what ``pendulab export`` calls) is
:func:`pendulab.logs.csv_export.export_csv`, which reads through :func:`iter_logged`.

A run is what the logger records between a start and a stop. Its files sit in one
directory, named ``<rig_id>-<UTC start>-<part>.mcap`` (e.g.
``rig1-20261213T083000Z-000.mcap``); the part number counts the rotated files of the
run, so sorting the names of a run gives its order, and the newest run of a rig is the
one with the latest stamp (:func:`find_runs`, :func:`latest_run`). Each file holds:

* a ``pendulab.run`` metadata record (rig id, run name, part, clocks, whatever the
  logger adds, e.g. rig and parameter set), written and flushed when the file opens;
* one channel per key expression, message encoding ``"msgpack"``, no schema: the
  payloads are the pendulab wire messages (:mod:`pendulab.wire.messages`) byte for byte as
  they arrived, undecodable ones included;
* per message: ``log_time`` the receive time, ``publish_time`` the header's monotonic
  time ``t`` (the receive time when the header is unreadable), both in nanoseconds on
  the Unix epoch (the monotonic clock is mapped onto it by one offset per logger
  process, stored in the metadata, so the two stay comparable and never jump with the
  wall clock), and ``sequence`` the header's ``seq`` (modulo 2**32, MCAP's width).

Files are chunked (zstd) and the writer closes a chunk at every :meth:`RunWriter.flush`,
which the logger calls twice a second. A file whose writer was killed has no summary
and no footer; the seeking reader of the mcap library (``mcap.reader.make_reader``)
then fails on it outright, because it starts from the footer. The library's sequential
``StreamReader`` reads such a file from the front and yields every record up to the
cut, then raises at the incomplete record (``EndOfFile`` or ``struct.error`` depending
on where the cut falls); a chunk is yielded only once it is complete. So
:func:`iter_logged` reads sequentially and treats an exception at the tail as the end
of an unfinished file: what is recovered is exactly the complete chunks, i.e.
everything up to the last flush before the kill.
"""

from __future__ import annotations

import logging
import math
import os
import re
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import msgpack
from pendulab import __version__
from pendulab._compat import moved_names
from pendulab.wire.keys import check_rig_id
from pendulab.wire.messages import (
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    Header,
)

log = logging.getLogger("pendulab.logs.runlog")

#: The channels' message encoding: pendulab's msgpack wire format.
MESSAGE_ENCODING = "msgpack"
#: Name of the metadata record every file starts with.
METADATA_NAME = "pendulab.run"
MCAP_MAGIC = b"\x89MCAP0\r\n"

_HEADER_FIELDS = frozenset(("v", "type", "seq", "t", "sim_t", "src"))
_UINT32 = 2**32
_MAX_CHANNELS = 2**16 - 1
_UINT64_MAX = 2**64 - 1
_PART = re.compile(
    r"^(?P<rig_id>[A-Za-z0-9_-]{1,64})-(?P<stamp>\d{8}T\d{6}Z)-(?P<part>\d{3,})\.mcap$"
)
_STAMP_FORMAT = "%Y%m%dT%H%M%SZ"
# The largest record the reader will load: far above a chunk of ours (<= 1 MiB plus one
# message), far below what would exhaust memory when a damaged length field is read.
_RECORD_SIZE_LIMIT = 256 * 2**20


class RunLogError(ValueError):
    """A run file cannot be used; the message names the file and the problem."""


# ---------------------------------------------------------------------------- headers


def peek_header(payload: bytes) -> Header | None:
    """The header of a wire message, or ``None`` if it cannot be read.

    Only the header is read and checked, by the rules of
    :func:`pendulab.wire.messages.decode_any` (schema version, ``seq`` a non-negative
    integer, ``t`` finite, ``sim_t`` finite or nil, ``src`` a short string, ``type`` a
    string); the body is skipped unread, it is the receivers' business. That keeps the
    logger's cost per message low: a thousand ticks a second bring about five thousand.
    A payload above :data:`~pendulab.wire.messages.MAX_PAYLOAD_BYTES` is refused as every
    receiver refuses it.
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        return None
    # Unpacking the whole message in C is about three times faster than reading the
    # header field by field in Python (3.4 against 9 us for a state message); a body the
    # fast path cannot unpack is skipped by the slow one, as before.
    try:
        doc = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:  # msgpack raises several unrelated exception types
        fields = _header_fields(payload)
        if fields is None:
            return None
    else:
        if type(doc) is not dict:
            return None
        fields = doc
    seq, t, sim_t, src, kind = (fields.get(k) for k in ("seq", "t", "sim_t", "src", "type"))
    version = fields.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        return None  # True and 1.0 equal 1 but are no schema version
    if type(seq) is not int or seq < 0:
        return None  # type() rather than isinstance(): a bool is no sequence number
    if type(t) not in (int, float) or not math.isfinite(t):
        return None
    if sim_t is not None and (type(sim_t) not in (int, float) or not math.isfinite(sim_t)):
        return None
    if type(src) is not str or len(src) > 64 or type(kind) is not str:
        return None
    return Header(seq=seq, t=float(t), sim_t=sim_t, src=src, type=kind)


def _header_fields(payload: bytes) -> dict[str, Any] | None:
    """The header fields of a message map, its body skipped unread; ``None`` if the
    header cannot be read."""
    fields: dict[str, Any] = {}
    try:
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=True)
        unpacker.feed(payload)
        for _ in range(unpacker.read_map_header()):
            name = unpacker.unpack()
            if name in _HEADER_FIELDS:
                fields[name] = unpacker.unpack()
                if len(fields) == len(_HEADER_FIELDS):
                    break  # the encoder writes the header first: the body stays unread
            else:
                unpacker.skip()
    except Exception:  # msgpack raises several unrelated exception types
        return None
    return fields


# ---------------------------------------------------------------------------- sequences


@dataclass
class StreamSequence:
    """Sequence accounting of one publisher on one key."""

    last_seq: int
    last_t: float
    messages: int = 1
    gaps: int = 0
    missed: int = 0
    restarts: int = 0
    reordered: int = 0


@dataclass
class SequenceTracker:
    """Counts sequence gaps per (key, publisher).

    A message whose ``seq`` is not the previous one plus one is a gap (``missed`` adds
    up the numbers skipped), except when the number goes back (or repeats) with a later
    timestamp: the publisher restarted and counts from zero again, which is counted as
    a restart. A number that goes back without a later timestamp is a duplicate or an
    out-of-order delivery ("reordered"); it does not move the stream's position.
    """

    streams: dict[tuple[str, str], StreamSequence] = field(default_factory=dict)
    gaps: int = 0
    missed: int = 0
    restarts: int = 0
    reordered: int = 0

    def observe(self, key: str, header: Header) -> str:
        """Account one message; return ``"first"``, ``"next"``, ``"gap"``, ``"restart"``
        or ``"reordered"``."""
        stream = self.streams.get((key, header.src))
        if stream is None:
            self.streams[(key, header.src)] = StreamSequence(header.seq, header.t)
            return "first"
        stream.messages += 1
        expected = stream.last_seq + 1
        if header.seq >= expected:
            outcome = "next"
            if header.seq > expected:
                stream.gaps += 1
                stream.missed += header.seq - expected
                self.gaps += 1
                self.missed += header.seq - expected
                outcome = "gap"
        elif header.t > stream.last_t:
            stream.restarts += 1
            self.restarts += 1
            outcome = "restart"
        else:
            stream.reordered += 1
            self.reordered += 1
            return "reordered"
        stream.last_seq, stream.last_t = header.seq, header.t
        return outcome

    def forget_streams(self) -> None:
        """Drop the per-stream positions (keep the totals): after a pause in logging the
        numbers skipped meanwhile are not gaps."""
        self.streams.clear()


def sequence_gaps(messages: Iterable[LoggedMessage]) -> SequenceTracker:
    """Sequence accounting of logged messages (those with a readable header)."""
    tracker = SequenceTracker()
    for message in messages:
        header = peek_header(message.payload)
        if header is not None:
            tracker.observe(message.key, header)
    return tracker


# ---------------------------------------------------------------------------- file names


def run_stamp(when: datetime) -> str:
    """``YYYYMMDDTHHMMSSZ`` of a time (converted to UTC)."""
    return when.astimezone(UTC).strftime(_STAMP_FORMAT)


def part_name(rig_id: str, stamp: str, part: int) -> str:
    """File name of one part of a run, e.g. ``rig1-20261213T083000Z-000.mcap``."""
    return f"{check_rig_id(rig_id)}-{stamp}-{part:03d}.mcap"


@dataclass(frozen=True, order=True)
class PartName:
    """The parts of a run file's name."""

    rig_id: str
    stamp: str
    part: int

    @property
    def run(self) -> str:
        """The run's name, ``<rig_id>-<stamp>``."""
        return f"{self.rig_id}-{self.stamp}"


def parse_part_name(name: str) -> PartName | None:
    """The rig id, stamp and part of a run file name, or ``None`` if it is not one."""
    match = _PART.match(name)
    if match is None:
        return None
    return PartName(match["rig_id"], match["stamp"], int(match["part"]))


def find_runs(directory: str | Path, rig_id: str | None = None) -> dict[str, list[Path]]:
    """The runs in a directory: run name -> its files in order, oldest run first."""
    runs: dict[str, list[tuple[int, Path]]] = {}
    directory = Path(directory)
    if not directory.is_dir():
        return {}
    for path in directory.iterdir():
        parsed = parse_part_name(path.name)
        if parsed is None or (rig_id is not None and parsed.rig_id != rig_id):
            continue
        runs.setdefault(parsed.run, []).append((parsed.part, path))
    ordered = sorted(runs.items(), key=lambda item: (item[0].rsplit("-", 1)[1], item[0]))
    return {run: [p for _, p in sorted(parts)] for run, parts in ordered}


def latest_run(directory: str | Path, rig_id: str) -> list[Path]:
    """The files of a rig's most recent run (the one being written, if any), in order."""
    runs = find_runs(directory, rig_id)
    return list(runs.values())[-1] if runs else []


# ---------------------------------------------------------------------------- writing


class _CountingStream:
    """A write-only stream that counts the bytes through it: the file's size, without
    asking the file system after every message."""

    def __init__(self, file: Any) -> None:
        self.file = file
        self.written = 0

    def write(self, data: bytes) -> int:
        self.file.write(data)
        self.written += len(data)
        return len(data)

    def tell(self) -> int:
        # The file is created empty and never seeked, so its position is its size.
        return self.written

    def flush(self) -> None:
        self.file.flush()


def _library() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER

    return f"pendulab/{__version__}; {LIBRARY_IDENTIFIER}"


class RunWriter:
    """The MCAP files of one run, rotated by size.

    Parameters
    ----------
    directory : str or Path
        Where the files go (created if missing).
    rig_id : str
        Rig id, the first part of the file names.
    rotate_bytes : int
        A new file is started once the current one exceeds this size.
    started : datetime, optional
        Start of the run, for the names (now when omitted). If a run of this rig
        already carries that stamp, the stamp moves on by a second until it is free, so
        that no file is ever overwritten.
    metadata : mapping of str to str, optional
        Added to the ``pendulab.run`` metadata record of every file.
    """

    def __init__(
        self,
        directory: str | Path,
        rig_id: str,
        *,
        rotate_bytes: int,
        started: datetime | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self._writer_class = Writer
        self._compression = CompressionType.ZSTD
        self.directory = Path(directory)
        self.rig_id = check_rig_id(rig_id)
        if rotate_bytes <= 0:
            raise ValueError(f"rotate_bytes must be positive, got {rotate_bytes}")
        self.rotate_bytes = int(rotate_bytes)
        # Chunks are closed by size as well as by flush: small enough that rotation
        # overshoots the limit by little, large enough to compress well.
        self.chunk_size = min(2**20, max(2**10, self.rotate_bytes // 8))
        self.metadata = dict(metadata or {})
        self.directory.mkdir(parents=True, exist_ok=True)
        when = (started or datetime.now(UTC)).astimezone(UTC)
        while any(self.directory.glob(f"{self.rig_id}-{run_stamp(when)}-*.mcap")):
            when += timedelta(seconds=1)
        self.started = when
        self.stamp = run_stamp(when)
        self.files: list[Path] = []
        self.messages = 0
        self.file_messages = 0
        self._file: Any = None
        self._stream: _CountingStream | None = None
        self._writer: Any = None
        self._channels: dict[str, int] = {}
        self._open_next()

    @property
    def name(self) -> str:
        """The run's name, ``<rig_id>-<stamp>``."""
        return f"{self.rig_id}-{self.stamp}"

    @property
    def path(self) -> Path | None:
        """The file being written, ``None`` once closed."""
        return self.files[-1] if self._writer is not None else None

    @property
    def file_bytes(self) -> int:
        """Bytes of the current file handed to the operating system so far."""
        return self._stream.written if self._stream is not None else 0

    def _open_next(self) -> None:
        path = self.directory / part_name(self.rig_id, self.stamp, len(self.files))
        file = open(path, "xb")  # noqa: SIM115 - closed in _close_current; "x": never overwrite
        self._file = file
        self._stream = _CountingStream(file)
        self._writer = self._writer_class(
            self._stream, chunk_size=self.chunk_size, compression=self._compression
        )
        self._channels = {}
        self.file_messages = 0
        self._writer.start(profile="", library=_library())
        meta = {
            "rig_id": self.rig_id,
            "run": self.name,
            "part": str(len(self.files)),
            "previous": self.files[-1].name if self.files else "",
            "started_utc": self.started.isoformat(),
            "message_encoding": "msgpack: pendulab.wire.messages wire format, payloads as received",
            "log_time": "receive time [ns since the Unix epoch]",
            "publish_time": "header t (monotonic clock) on the Unix epoch [ns]; "
            "receive time when the header is unreadable",
            "sequence": "header seq modulo 2**32",
            **self.metadata,
        }
        self._writer.add_metadata(METADATA_NAME, meta)
        self.files.append(path)
        # Flushed at once: even a logger killed right now leaves a readable (empty) file.
        self._writer.flush()
        log.info("recording run %s to %s", self.name, path)

    def write(
        self, key: str, payload: bytes, *, log_time: int, publish_time: int, sequence: int
    ) -> None:
        """Append one message; once the file exceeds the size limit, the next one opens."""
        if self._writer is None:
            raise RuntimeError(f"run {self.name} is closed")
        channel = self._channels.get(key)
        if channel is None:
            if len(self._channels) >= _MAX_CHANNELS:
                # MCAP numbers channels with 16 bits: a flood of distinct keys moves on
                # to a new file rather than failing.
                self._close_current()
                self._open_next()
            channel = self._writer.register_channel(key, MESSAGE_ENCODING, 0)
            self._channels[key] = channel
        self._writer.add_message(
            channel, log_time=log_time, data=payload, publish_time=publish_time, sequence=sequence
        )
        self.messages += 1
        self.file_messages += 1
        self._rotate_if_full()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the operating system.

        After this a killed process loses nothing written so far (the file stays
        readable up to here with a sequential reader); to survive a power cut as well,
        ``fsync`` it (see :meth:`dup_fileno`).
        """
        if self._writer is None:
            return
        self._writer.flush()
        self._rotate_if_full()

    def dup_fileno(self) -> int | None:
        """A duplicate descriptor of the current file, for an ``fsync`` on another
        thread that must not race with the file's closing; the caller closes it."""
        return os.dup(self._file.fileno()) if self._writer is not None else None

    def _rotate_if_full(self) -> None:
        if self._stream is not None and self._stream.written > self.rotate_bytes:
            self._close_current()
            self._open_next()

    def _close_current(self) -> None:
        writer, file = self._writer, self._file
        self._writer = None
        try:
            writer.finish()
            file.flush()
            os.fsync(file.fileno())
        finally:
            file.close()
        log.info(
            "closed %s: %d messages, %d bytes",
            self.files[-1],
            self.file_messages,
            self._stream.written if self._stream is not None else 0,
        )

    def close(self) -> None:
        """Finish the current file (summary and footer) and close it."""
        if self._writer is not None:
            self._close_current()

    def abandon(self) -> None:
        """Close the file without finishing it (after a write error)."""
        file, self._writer = self._file, None
        if file is not None:
            try:
                file.close()
            except OSError:
                log.debug("closing %s failed", self.files[-1], exc_info=True)


def _to_ns(seconds: float, offset_ns: int) -> int | None:
    """Seconds on the monotonic clock -> ns on the Unix epoch; ``None`` if out of range."""
    ns = round(seconds * 1e9) + offset_ns
    return ns if 0 <= ns <= _UINT64_MAX else None


class RunRecorder:
    """What the logger does with each sample: header, sequence accounting, MCAP.

    Parameters
    ----------
    directory : str or Path
        Where runs are written.
    rig_id : str
    rotate_bytes : int
        See :class:`RunWriter`.
    metadata : mapping of str to str, optional
        Added to every file's metadata record (rig, parameter set ...).
    monotonic_to_unix_ns : int, optional
        ``time.time_ns() - time.monotonic_ns()``, measured once when omitted. One offset
        for the whole process keeps log and publish times on one clock that does not
        jump with the wall clock.
    """

    def __init__(
        self,
        directory: str | Path,
        rig_id: str,
        *,
        rotate_bytes: int,
        metadata: Mapping[str, str] | None = None,
        monotonic_to_unix_ns: int | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.rig_id = check_rig_id(rig_id)
        self.rotate_bytes = rotate_bytes
        if monotonic_to_unix_ns is None:
            monotonic_to_unix_ns = time.time_ns() - time.monotonic_ns()
        self.offset_ns = monotonic_to_unix_ns
        self.metadata = {**dict(metadata or {}), "monotonic_to_unix_ns": str(self.offset_ns)}
        self.tracker = SequenceTracker()
        self.run: RunWriter | None = None
        self.recorded = 0
        self.undecodable = 0
        self.files_before = 0  # files of the runs already closed

    @property
    def recording(self) -> bool:
        """Whether a run is open."""
        return self.run is not None

    def start(self, started: datetime | None = None) -> RunWriter:
        """Open a new run (or return the one open)."""
        if self.run is None:
            self.tracker.forget_streams()
            self.run = RunWriter(
                self.directory,
                self.rig_id,
                rotate_bytes=self.rotate_bytes,
                started=started,
                metadata=self.metadata,
            )
        return self.run

    def stop(self) -> None:
        """Finish and close the run, if one is open."""
        run, self.run = self.run, None
        if run is not None:
            self.files_before += len(run.files)
            run.close()

    def abandon(self) -> None:
        """Give the run up without finishing its file (after a write error)."""
        run, self.run = self.run, None
        if run is not None:
            self.files_before += len(run.files)
            run.abandon()

    def record(self, key: str, payload: bytes, received: float) -> Header | None:
        """Write one sample; return its header (``None`` if unreadable).

        Parameters
        ----------
        key : str
            The key expression it came on.
        payload : bytes
            Exactly as received.
        received : float
            Receive time on the monotonic clock [s].
        """
        if self.run is None:
            raise RuntimeError("not recording: call start() first")
        header = peek_header(payload)
        log_time = _to_ns(received, self.offset_ns)
        if log_time is None:
            log_time = time.time_ns()
        publish_time, sequence = log_time, 0
        if header is None:
            self.undecodable += 1
        else:
            published = _to_ns(header.t, self.offset_ns)
            publish_time = log_time if published is None else published
            sequence = header.seq % _UINT32
            self.tracker.observe(key, header)
        self.run.write(
            key, payload, log_time=log_time, publish_time=publish_time, sequence=sequence
        )
        self.recorded += 1
        return header

    def flush(self) -> None:
        """See :meth:`RunWriter.flush`."""
        if self.run is not None:
            self.run.flush()

    def info(self) -> dict[str, float]:
        """Numbers for the logger's health."""
        run = self.run
        return {
            "logging": float(run is not None),
            "recorded": float(self.recorded),
            "undecodable": float(self.undecodable),
            "gaps": float(self.tracker.gaps),
            "missed": float(self.tracker.missed),
            "restarts": float(self.tracker.restarts),
            "reordered": float(self.tracker.reordered),
            "files": float(self.files_before + (len(run.files) if run else 0)),
            "file_bytes": float(run.file_bytes if run else 0),
        }


# ---------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class LoggedMessage:
    """One message as the logger stored it."""

    key: str
    payload: bytes
    log_time: int
    publish_time: int
    sequence: int
    message_encoding: str = MESSAGE_ENCODING


@dataclass
class FileReport:
    """What reading one file found."""

    path: Path
    messages: int = 0
    finished: bool = False
    metadata: dict[str, str] = field(default_factory=dict)
    problem: str = ""


def iter_logged(
    paths: Iterable[str | Path], reports: list[FileReport] | None = None
) -> Iterator[LoggedMessage]:
    """Every message of a run's files, file by file, in the order they were recorded.

    An unfinished file (its writer was killed, or is still writing) yields what its
    complete chunks hold, and its report says so; see the module docstring for why the
    sequential reader is used.

    Parameters
    ----------
    paths : iterable of str or Path
        The files, in order.
    reports : list, optional
        Receives one :class:`FileReport` per file as it is read.

    Raises
    ------
    RunLogError
        A file is missing, unreadable or not an MCAP file.
    """
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import CRCValidationError, StreamReader

    for name in paths:
        path = Path(name)
        report = FileReport(path)
        if reports is not None:
            reports.append(report)
        try:
            file = open(path, "rb")  # noqa: SIM115 - closed below, also on early exit
        except FileNotFoundError:
            raise RunLogError(f"{path}: no such file") from None
        except OSError as exc:
            raise RunLogError(f"{path}: cannot read ({exc.strerror or exc})") from None
        with file:
            magic = file.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                if MCAP_MAGIC.startswith(magic):  # cut off before even its header
                    report.problem = "unfinished: empty"
                    continue
                raise RunLogError(f"{path}: not an MCAP file")
            file.seek(0)
            size = os.fstat(file.fileno()).st_size
            channels: dict[int, str] = {}
            encodings: dict[int, str] = {}
            reader = StreamReader(file, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT)
            try:
                for record in reader.records:
                    if isinstance(record, Message):
                        topic = channels.get(record.channel_id)
                        if topic is None:
                            report.problem = f"message on unknown channel {record.channel_id}"
                            continue
                        report.messages += 1
                        yield LoggedMessage(
                            key=topic,
                            payload=bytes(record.data),
                            log_time=record.log_time,
                            publish_time=record.publish_time,
                            sequence=record.sequence,
                            message_encoding=encodings[record.channel_id],
                        )
                    elif isinstance(record, Channel):
                        channels[record.id] = record.topic
                        encodings[record.id] = record.message_encoding
                    elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                        report.metadata = dict(record.metadata)
                    elif isinstance(record, Footer):
                        report.finished = True
            except Exception as exc:  # the reader raises many types at a cut-off tail
                # It hit the incomplete record where the file was cut off (or a damaged
                # chunk, whose CRC check fails): everything before it has been read.
                kind = "damaged" if isinstance(exc, CRCValidationError) else "unfinished"
                report.problem = (
                    f"{kind}: stops at byte {file.tell()} of {size} "
                    f"({type(exc).__name__}); {report.messages} messages read before it"
                )


def read_logged(paths: Iterable[str | Path]) -> tuple[list[LoggedMessage], list[FileReport]]:
    """:func:`iter_logged` into a list, with the reports."""
    reports: list[FileReport] = []
    return list(iter_logged(paths, reports)), reports


# ---------------------------------------------------------------------------- moved names

#: Names that moved to :mod:`pendulab.logs.csv_export`; the old names go in the next release.
_MOVED_TO_CSV_EXPORT = frozenset(
    (
        "FURUTA_ARM_COUNTS_PER_REV",
        "HBRIDGE_COUNTS_PER_REV",
        "RIG_COLUMNS",
        "ExportResult",
        "export_csv",
    )
)


__getattr__ = moved_names(__name__, dict.fromkeys(_MOVED_TO_CSV_EXPORT, "pendulab.logs.csv_export"))
