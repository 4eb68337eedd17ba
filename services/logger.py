"""Logger: every message of the rig, as received, to MCAP files.

It subscribes to ``pendulab/<rig_id>/**`` and hands each sample to a
:class:`pendulab.runlog.RunRecorder`: one channel per key expression, the payload bytes
as received, receive time, header time and sequence number per message, files rotated
by size in ``logger.directory`` (relative to the working directory) and named
``<rig_id>-<UTC start>-<part>.mcap``. The file being written is named in the log output
and is the newest of its rig in the directory (:func:`pendulab.runlog.latest_run`).

Twice a second it closes the chunk in progress and hands it to the operating system,
so a killed logger loses at most the last half second or so; once a second a worker
thread also ``fsync``s the file, for a power cut. Logging starts at once when
``logger.autostart`` is true, and on the operator command ``operator/log`` (start or
stop). Sequence gaps per key and publisher, undecodable payloads (recorded raw all the
same) and the files written are in its health info.

Run: ``python -m pendulab.services.logger --config deploy/hbridge-emulated.toml``
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import anyio
import anyio.lowlevel
from pendulab import __version__
from pendulab.messages import MessageError, OperatorLog, decode
from pendulab.runlog import RunRecorder
from pendulab.services._runtime import Runtime, service_main

#: Longest time a received message waits in memory before it is in the file [s].
FLUSH_PERIOD = 0.5
#: Period of the ``fsync`` that makes the file survive a power cut [s].
SYNC_PERIOD = 1.0
#: Samples the inbox holds: ten seconds of a 1 kHz rig (about five messages a tick),
#: so that a slow disk or a busy machine delays the logger instead of losing data.
INBOX_CAPACITY = 50_000
#: Samples handled between two looks at the flush clock and the other tasks.
BATCH = 1000
#: MCAP file size limit is configured in MB of 10**6 bytes.
MEGABYTE = 1_000_000


def _fsync_and_close(fd: int) -> None:
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class LoggerService:
    """The logger's reactions to samples and commands, around a :class:`RunRecorder`."""

    def __init__(self, rt: Runtime, recorder: RunRecorder) -> None:
        self.rt = rt
        self.recorder = recorder
        self.log_key = rt.keys.operator("log")
        self.write_errors = 0

    def start(self) -> None:
        """Open a new run unless one is open."""
        if self.recorder.recording:
            return
        try:
            self.recorder.start()  # the recorder logs the file it opens
        except OSError as exc:
            self._failed("cannot start a run", exc)

    def stop(self) -> None:
        """Finish the run, if one is open."""
        run = self.recorder.run
        if run is None:
            return
        try:
            self.recorder.stop()
        except OSError as exc:
            self._failed("cannot finish the run", exc)
            return
        self.rt.log.info(
            "stopped run %s: %d messages in %s",
            run.name,
            run.messages,
            ", ".join(p.name for p in run.files),
        )

    def _failed(self, what: str, exc: OSError) -> None:
        # A full or vanished disk must not take the logger down: it says so, reports it
        # in its health and waits for an operator start to try again.
        self.write_errors += 1
        self.rt.log.error("%s: %s; logging stopped until the next start command", what, exc)
        self.recorder.abandon()

    def handle(self, key: str, payload: bytes, received: float) -> None:
        """One sample: a log command is acted on, every sample is recorded."""
        self.rt.counters.received += 1
        action = None
        if key == self.log_key:
            try:
                action = decode(payload, OperatorLog)[1].action
            except MessageError as exc:
                self.rt.counters.drop(exc.kind, exc.detail)
        if action == "start":
            self.start()  # before recording, so the command opens the new run
        if self.recorder.recording:
            try:
                self.recorder.record(key, payload, received)
            except OSError as exc:
                self._failed("cannot write", exc)
            if key == self.rt.keys.sensors:
                self.rt.ticks.mark()
        if action == "stop":
            self.stop()  # after recording, so the run ends with the command

    def flush(self) -> None:
        """Put everything received so far into the file."""
        try:
            self.recorder.flush()
        except OSError as exc:
            self._failed("cannot flush", exc)

    def info(self) -> dict[str, float]:
        """The health info."""
        return {**self.recorder.info(), "write_errors": float(self.write_errors)}


async def run(rt: Runtime) -> None:
    """The logger service."""
    settings = rt.cfg.logger
    directory = Path(settings.directory)
    if not directory.is_absolute():
        directory = Path.cwd() / directory
    recorder = RunRecorder(
        directory,
        rt.cfg.rig_id,
        rotate_bytes=max(1, round(settings.rotate_mb * MEGABYTE)),
        metadata={
            "rig": rt.cfg.rig,
            "params": rt.cfg.params_name,
            "timing": rt.cfg.timing.mode,
            "rate_hz": repr(rt.cfg.timing.rate_hz),
            "config": rt.cfg.source,
            "pendulab": __version__,
        },
    )
    service = LoggerService(rt, recorder)
    inbox = rt.inbox(rt.keys.all, capacity=INBOX_CAPACITY)
    if settings.autostart:
        service.start()
    else:
        rt.log.info("waiting for a start command on %s", service.log_key)

    async def sync_loop() -> None:
        while True:
            await anyio.sleep(SYNC_PERIOD)
            run_writer = recorder.run
            fd = run_writer.dup_fileno() if run_writer is not None else None
            if fd is not None:
                try:
                    await anyio.to_thread.run_sync(_fsync_and_close, fd)
                except OSError as exc:
                    rt.log.warning("fsync failed: %s", exc)

    next_flush = time.monotonic() + FLUSH_PERIOD
    try:
        async with anyio.create_task_group() as tg:
            tg.start_soon(sync_loop)
            rt.info.update(service.info())
            rt.ready()
            while True:
                first = None
                with anyio.move_on_after(max(0.0, next_flush - time.monotonic())):
                    first = await inbox.get()
                if first is not None:
                    service.handle(*first)
                    # The inbox hands out queued samples without yielding to the loop:
                    # take a bounded batch, then let the flush and the health run.
                    for _ in range(BATCH):
                        item = inbox.get_nowait()
                        if item is None:
                            break
                        service.handle(*item)
                now = time.monotonic()
                if now >= next_flush:
                    service.flush()
                    next_flush = now + FLUSH_PERIOD
                rt.info.update(service.info())
                await anyio.lowlevel.checkpoint()
    finally:
        # Stopping (SIGTERM, SIGINT): whatever is still queued goes in, then the footer.
        if recorder.recording:
            for item in inbox.drain():
                service.handle(*item)
            service.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    return service_main("logger", run, argv, description=__doc__.splitlines()[0])


if __name__ == "__main__":
    raise SystemExit(main())
