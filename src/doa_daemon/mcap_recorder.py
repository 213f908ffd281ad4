"""``--record FILE.mcap``: the export's channels written live, by a writer process.

The flight path only copies each step out of the pipeline (:func:`~doa_daemon.mcap_channels.snapshot`:
the frame's points, the candidates' boxes, the confirmed tracks, pose and command; a
few kB a frame), packs it with msgpack and hands it to a pipe with one non-blocking
``write``. Everything else, building the Foxglove messages, compressing chunks,
writing the file, happens in a separate process (``python -m doa_daemon.mcap_recorder``)
running :class:`~doa_daemon.mcap_channels.McapChannels`, the conversion ``export`` uses.

Why a process, not a thread: a writer thread holds the interpreter lock while it
builds messages, and the event loop waits for it on every wake-up, up to the switch
interval (5 ms): a thread building SceneUpdates beside a 200 Hz sleep loop made the
loop 2.8 ms late at the median and 5.7 ms at p99 (0.3 / 0.6 ms without it). A process
shares no lock; it drops to ``SCHED_OTHER`` at nice :data:`WRITER_NICE`, off the
daemon's cores, so that it never competes with the flight path (under the unit's
``SCHED_FIFO`` it would otherwise inherit the daemon's real-time priority).

What may go wrong, and what it costs:

- the writer falls behind: the pipe (:data:`PIPE_BYTES`) and then a bounded buffer
  (:data:`QUEUE_BYTES`) fill, and further steps are dropped and counted
  (:attr:`McapRecorder.steps_dropped`), never waited for;
- a write fails (a full disk, a file size limit, an I/O error): the writer reports
  the reason and exits; the recording stops (logged once through ``on_error``), the
  flight does not; the file holds what was written up to its last completed chunk;
- the daemon dies (killed, a crash): the writer reads the end of the pipe, writes the
  summary and footer, and the file opens as usual;
- the writer itself is killed: the file ends at its last completed chunk, which the
  writer completes at least every :data:`FLUSH_PERIOD_S`; MCAP's chunks are complete
  records, so a streaming reader (the ``mcap`` package's ``NonSeekingReader`` with
  ``log_time_order=False``; ``mcap recover`` rewrites such a file whole) reads every
  message up to there. Only the chunk in progress is lost.

An orderly close flushes what is queued, closes the pipe and waits (at most
:data:`CLOSE_TIMEOUT_S`) for the writer to finish the file.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack

from doa_daemon.mcap_channels import snapshot

__all__ = ["CLOSE_TIMEOUT_S", "FLUSH_PERIOD_S", "PIPE_BYTES", "QUEUE_BYTES", "WRITER_NICE",
           "McapRecorder", "is_mcap_target", "recording_paths"]

#: The pipe to the writer: as large as Linux lets an unprivileged process make it
#: (/proc/sys/fs/pipe-max-size, 1 MiB by default): some 0.5 s of frames of 200 points
#: at 100 Hz.
PIPE_BYTES = 1 << 20
#: Steps that did not fit in the pipe wait here; beyond it they are dropped.
QUEUE_BYTES = 1 << 18
#: The writer completes the chunk in progress at least this often: a killed writer
#: loses at most this much of the flight.
FLUSH_PERIOD_S = 1.0
#: How long an orderly close waits for the writer to finish the file.
CLOSE_TIMEOUT_S = 3.0
#: The writer's niceness (SCHED_OTHER): below everything the flight path needs.
WRITER_NICE = 10
_READ_BYTES = 1 << 16
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


def is_mcap_target(text: str) -> bool:
    """``--record``'s argument names an MCAP file (else a directory)."""
    return Path(text).suffix.lower() == ".mcap"


def recording_paths(target: str | Path, name: str) -> tuple[Path, Path | None]:
    """(the msgpack recording, the MCAP file or None) that ``--record TARGET`` writes:
    ``name`` (a stamped ``*.rec``) in the directory TARGET; for ``FILE.mcap``, that
    file and the msgpack recording beside it as ``FILE.rec``, so that the flight can
    still be replayed (``--replay``, ``evaluate``, ``identify`` read msgpack)."""
    if is_mcap_target(str(target)):
        path = Path(target)
        return path.with_suffix(".rec"), path
    return Path(target) / name, None


class McapRecorder:
    """The flight path's side: a writer process fed through a non-blocking pipe.

    Starting it raises ``OSError`` when the process cannot be started; after that
    nothing raises. :meth:`step` takes the core's state after a step (the Core calls
    it, as it calls the msgpack recorder). The first failure (the writer reports a
    write error, or exits, or the pipe breaks) stops the recording and is reported
    once through ``on_error(reason)``; every step after it is counted in
    :attr:`steps_dropped`, as is every step that found the queue full.
    """

    def __init__(self, path: str | Path, started_unix_s: float, frame_period_s: float,
                 dynamic_threshold_mps: float,
                 on_error: Callable[[str], None] | None = None,
                 on_note: Callable[[str], None] | None = None,
                 exclude_cpus: tuple[int, ...] = (), wait: bool = False) -> None:
        self.path = Path(path)
        self.wait = wait                # replay: wait for the writer, drop nothing
        self.on_error = on_error
        self.on_note = on_note          # a refused scheduling request, said once
        self.steps = 0                  # steps handed to the writer
        self.steps_dropped = 0
        self.messages = 0               # the writer's count, known once it finished
        self.failed: str | None = None
        self._closing = False
        self._pending = bytearray()
        self._status = b""
        self._packer = msgpack.Packer(use_bin_type=True)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "doa_daemon.mcap_recorder"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, close_fds=True)
        self._out = self.proc.stdin.fileno()
        self._in = self.proc.stdout.fileno()
        with contextlib.suppress(OSError):      # a smaller pipe only fills sooner
            fcntl.fcntl(self._out, _F_SETPIPE_SZ, PIPE_BYTES)
        os.set_blocking(self._out, False)
        os.set_blocking(self._in, False)
        if not exclude_cpus:
            mine = os.sched_getaffinity(0)
            if len(mine) < (os.cpu_count() or 1):   # pinned (the unit's CPUAffinity=)
                exclude_cpus = tuple(sorted(mine))
        self._send(self._packer.pack(["open", str(self.path), float(started_unix_s),
                                      float(frame_period_s), float(dynamic_threshold_mps),
                                      list(exclude_cpus)]))

    @classmethod
    def for_config(cls, path: str | Path, cfg: Any, started_unix_s: float,
                   **kw: Any) -> McapRecorder:
        """The recorder of a run under ``cfg`` (its frame period and dynamic filter)."""
        return cls(path, started_unix_s, cfg.radar.frame_period_s,
                   cfg.detection.dynamic_threshold_mps,
                   exclude_cpus=tuple(cfg.daemon.cpu_affinity), **kw)

    # -- the flight path's side ------------------------------------------------------
    def step(self, core: Any, frame: Any, cmd: Any, t_ns: int) -> None:
        """Queue one step for the writer; never blocks, never raises."""
        if self.failed is not None or self._closing:
            self.steps_dropped += 1
            return
        self._poll()
        if self.failed is not None:
            self.steps_dropped += 1
            return
        data = self._packer.pack(["step", *snapshot(core, frame, cmd, t_ns)])
        if self.wait:
            self.steps += 1
            self._send(data)
            self._drain_all(None)
            return
        if self._pending and len(self._pending) + len(data) > QUEUE_BYTES:
            self._drain()
            if self._pending and len(self._pending) + len(data) > QUEUE_BYTES:
                self.steps_dropped += 1
                return
        self.steps += 1
        self._send(data)

    def _send(self, data: bytes) -> None:
        self._pending += data
        self._drain()

    def _drain(self) -> None:
        while self._pending and self.failed is None:
            try:
                n = os.write(self._out, self._pending)
            except BlockingIOError:
                return
            except OSError as exc:      # EPIPE: the writer is gone
                self._poll()
                self._fail(self._exit_reason() or f"the MCAP writer's pipe: {exc}")
                return
            del self._pending[:n]

    def _drain_all(self, deadline: float | None) -> None:
        """Write what is queued, waiting for the pipe (until ``deadline``, or the
        writer's report of a failure)."""
        while self._pending and self.failed is None:
            timeout = None if deadline is None else deadline - time.monotonic()
            if timeout is not None and timeout <= 0:
                return
            readable, _, _ = select.select([self._in], [self._out], [], timeout)
            if readable:
                self._poll()
            self._drain()

    def _poll(self) -> None:
        """Read what the writer said so far, without waiting; its end (it exited) is a
        failure unless the recording is being closed."""
        ended = self._read_status()
        self._parse()
        if ended and not self._closing:
            self._fail(self._exit_reason() or "the MCAP writer exited")

    def _read_status(self) -> bool:
        """Take in what the writer's status pipe holds; True at its end (it exited)."""
        while True:
            try:
                data = os.read(self._in, 4096)
            except BlockingIOError:
                return False
            except OSError:
                return True
            if not data:
                return True
            self._status += data

    def _parse(self) -> None:
        """The writer's lines: ``note TEXT``, ``failed REASON``, ``done MESSAGES``."""
        *lines, self._status = self._status.split(b"\n")
        for line in lines:
            kind, _, text = line.decode(errors="replace").partition(" ")
            if kind == "failed":
                self._fail(text)
            elif kind == "note" and self.on_note is not None:
                self.on_note(text)
            elif kind == "done" and text.isdigit():
                self.messages = int(text)

    def _exit_reason(self) -> str | None:
        code = self.proc.poll()
        if code is None:
            return None
        if code < 0:
            return f"the MCAP writer was killed ({signal.Signals(-code).name})"
        return f"the MCAP writer exited (status {code})" if code else None

    def _fail(self, reason: str) -> None:
        if self.failed is not None:
            return
        self.failed = reason
        self._pending.clear()
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        if self.on_error is not None:
            self.on_error(reason)

    # -- the end ---------------------------------------------------------------------
    def close(self) -> None:
        """Hand over what is queued, end the pipe, wait for the writer to finish the
        file (at most CLOSE_TIMEOUT_S); never raises."""
        if self._closing:
            return
        self._closing = True
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        self._drain_all(deadline)
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        while (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([self._in], [], [], remaining)
            if not ready or self._read_status():
                break
        self._status += b"\n"
        self._parse()
        try:
            self.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self._fail(f"the MCAP writer did not finish within {CLOSE_TIMEOUT_S:g} s: "
                       f"{self.path} may lack its summary (it reads up to its last chunk)")
        else:
            reason = self._exit_reason()
            if reason is not None:
                self._fail(reason)
        with contextlib.suppress(OSError):
            self.proc.stdout.close()


# ----------------------------------------------------------------- the writer process
def _lower_priority(exclude_cpus: list[int]) -> list[str]:
    """Leave the flight path's policy and cores; what was refused, for the daemon."""
    refused = []
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        refused.append(f"SCHED_OTHER refused ({exc.strerror}): the writer runs under the "
                       "daemon's real-time policy")
    try:
        os.setpriority(os.PRIO_PROCESS, 0, WRITER_NICE)
    except OSError as exc:
        refused.append(f"nice {WRITER_NICE} refused ({exc.strerror})")
    others = set(range(os.cpu_count() or 1)) - set(exclude_cpus)
    if exclude_cpus and others:
        try:
            os.sched_setaffinity(0, others)
        except OSError as exc:
            refused.append(f"cores {sorted(others)} refused ({exc.strerror}): the writer "
                           "shares the daemon's")
    return refused


def _say(text: str) -> None:
    with contextlib.suppress(OSError):
        os.write(1, text.encode() + b"\n")


def _writer_main() -> int:
    """Read ``open`` then ``step`` messages from stdin until it ends; say on stdout
    what went wrong (``failed REASON``) or how many messages were written (``done N``)."""
    from doa_daemon.mcap_channels import McapChannels, Step

    # Ctrl-C and the service's stop signals reach the whole process group: the daemon
    # ends the pipe once it has stopped, and the end of the pipe ends the file.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    unpacker = msgpack.Unpacker(raw=False)
    writer: McapChannels | None = None
    last_flush = time.monotonic()
    unflushed = False
    while True:
        # the chunk in progress is completed FLUSH_PERIOD_S after the last completion,
        # whether or not more steps come (a radar gone silent: the file is current)
        wait_s = (max(0.0, last_flush + FLUSH_PERIOD_S - time.monotonic()) if unflushed
                  else None)
        ready, _, _ = select.select([0], [], [], wait_s)
        if not ready:
            writer.flush()
            if writer.failed is not None:
                return _stop(writer)
            last_flush, unflushed = time.monotonic(), False
            continue
        data = os.read(0, _READ_BYTES)
        if not data:
            break
        unpacker.feed(data)
        for message in unpacker:
            if message[0] == "open":
                _, path, started, period, threshold, exclude = message
                for note in _lower_priority(exclude):
                    _say(f"note {note}")
                try:
                    writer = McapChannels(path, started, period, threshold,
                                          what="--record FILE.mcap")
                except OSError as exc:
                    _say(f"failed cannot write {path}: {exc.strerror or exc}")
                    return 1
                except Exception as exc:  # noqa: BLE001 - a missing extra, say: reported
                    _say(f"failed {exc}")
                    return 1
            elif message[0] == "step" and writer is not None:
                writer.step(Step.from_snapshot(message[1:]))
            if writer is not None and writer.failed is not None:
                return _stop(writer)
        unflushed = writer is not None
        now = time.monotonic()
        if unflushed and now - last_flush >= FLUSH_PERIOD_S:
            writer.flush()
            last_flush, unflushed = now, False
    return 0 if writer is None else _stop(writer)


def _stop(writer: Any) -> int:
    """Finish the file (as far as it can be) and say how it ended."""
    writer.close()
    if writer.failed is not None:
        _say(f"failed {writer.failed}")
        return 1
    _say(f"done {writer.messages}")
    return 0


if __name__ == "__main__":
    sys.exit(_writer_main())
