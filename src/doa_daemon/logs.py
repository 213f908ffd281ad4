"""The service's log: journal entries under systemd, JSON in a pipe, text on a terminal.

:func:`configure_logging` sets structlog up once per process. ``fmt`` picks the
renderer: ``"journal"`` (systemd's native protocol: one entry per event with its
fields, ``PRIORITY`` from the level; :mod:`doa_daemon.journal`), ``"json"`` (one
JSON object a line: what tools parse), ``"console"`` (``12:00:01.234 [warning]
trigger  obstacle_id=3 ...``), or ``"auto"``: journal when systemd connected stderr
or the log stream to the journal (``$JOURNAL_STREAM`` matches it, as systemd
documents), else console when the stream is a terminal and JSON otherwise
(``daemon.log_format`` in the configuration, ``--log-format`` on the command
line). All carry the same events and fields.

:class:`AvoidanceLog` is the one place that decides what the avoidance lines say
(``track_confirmed``, ``track_lost``, ``trigger``, ``manoeuvre_started``,
``manoeuvre_ended``): it reads the :class:`~doa_daemon.pipeline.avoidance.AvoidanceCommand`
after each frame. A field the avoider gains (a ``side``, say) is added in
:func:`command_fields` and appears on every such line.
"""

from __future__ import annotations

import logging
import math
import sys
from typing import TextIO

import numpy as np
import structlog

from doa_daemon.journal import (JOURNAL_SOCKET, JournalLoggerFactory, JournalWriter,
                                connected_to_journal, pass_event_dict)
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED

__all__ = ["LOG_FORMATS", "AvoidanceLog", "command_fields", "configure_logging",
           "resolve_format"]

LOG_FORMATS = ("auto", "console", "json", "journal")


def _fileno(stream: TextIO) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, OSError, ValueError):   # io.StringIO, a closed stream
        return None


def resolve_format(fmt: str, stream: TextIO) -> str:
    """``"auto"`` becomes ``"journal"`` when stderr or ``stream`` is systemd's journal
    stream, else ``"console"`` on a terminal and ``"json"`` anywhere else."""
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format {fmt!r} is not one of {', '.join(LOG_FORMATS)}")
    if fmt != "auto":
        return fmt
    fd = _fileno(stream)
    if connected_to_journal((2,) if fd is None else (2, fd)):
        return "journal"
    isatty = getattr(stream, "isatty", None)
    return "console" if isatty is not None and isatty() else "json"


def _json_processors() -> list:
    return [structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,   # keep tracebacks (exc_info)
            structlog.processors.JSONRenderer()]


def _console_processors(colors: bool) -> list:
    return [structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="%H:%M:%S.%f", utc=False),
            _milliseconds,
            structlog.dev.ConsoleRenderer(colors=colors)]


def _milliseconds(_logger, _name, event: dict) -> dict:
    """12:00:01.234567 -> 12:00:01.234 (the console's timestamps)."""
    stamp = event.get("timestamp")
    if isinstance(stamp, str) and len(stamp) == 15:
        event["timestamp"] = stamp[:12]
    return event


def configure_logging(level: str = "info", json: bool | None = None, stream=None,
                      fmt: str = "auto", journal_socket: str = JOURNAL_SOCKET) -> str:
    """structlog to the journal, or to ``stream`` (stdout) as JSON lines or console
    text; returns the format.

    ``json`` (True/False) is the older way to force a format; it wins over ``fmt``.
    ``journal_socket`` is the journal's socket (a test's stand-in); when an entry
    cannot go there it goes to stderr (:class:`~doa_daemon.journal.JournalWriter`).
    """
    stream = stream or sys.stdout
    if json is not None:
        fmt = "json" if json else "console"
    fmt = resolve_format(fmt, stream)
    factory = structlog.PrintLoggerFactory(stream)
    if fmt == "journal":
        processors = [structlog.processors.add_log_level,
                      structlog.processors.format_exc_info, pass_event_dict]
        factory = JournalLoggerFactory(JournalWriter(journal_socket))
    elif fmt == "json":
        processors = _json_processors()
    else:
        isatty = getattr(stream, "isatty", None)
        processors = _console_processors(colors=bool(isatty and isatty()))
    previous = structlog.get_config().get("logger_factory")
    if isinstance(previous, JournalLoggerFactory):
        previous.writer.close()
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, level.upper())),
        logger_factory=factory,
        cache_logger_on_first_use=False,
    )
    return fmt


def _r(x: float, digits: int = 2) -> float | None:
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def _vec(v, digits: int = 2) -> list[float | None]:
    return [_r(x, digits) for x in v]


def command_fields(cmd) -> dict:
    """What every avoidance line says about the command (AvoidanceCommand's fields).

    ``side`` and any field listed in :data:`_OPTIONAL_FIELDS` are included when the
    avoider provides them.
    """
    out = {"obstacle_id": int(cmd.obstacle_id),
           "accel_ned_mps2": _vec(cmd.accel_ned_mps2)}
    for name in _OPTIONAL_FIELDS:
        value = getattr(cmd, name, None)
        if value is None:
            continue
        if isinstance(value, float | np.floating):
            value = _r(value, 3)
        elif isinstance(value, np.integer | np.bool_):
            value = value.item()
        out[name] = value
    if cmd.fallback:
        out["fallback"] = True
    return out


#: AvoidanceCommand fields logged when present (the avoider may add some).
_OPTIONAL_FIELDS = ("side", "widening_m")


class AvoidanceLog:
    """Turns the frame-by-frame decisions into a few lines: tracks, triggers, manoeuvres.

    Call :meth:`step` after each processed frame (the command already sent).
    """

    def __init__(self, log) -> None:
        self.log = log
        self.known: set[int] = set()
        self._active = False
        self._started_ns = 0
        self._frames = 0
        self._peak_mps2 = 0.0
        self._obstacle = -1
        self._bounded = 0

    def step(self, tracks, cmd, ego, t_ns: int, output: str = "sent") -> None:
        """One frame's decision. ``ego``: the EgoState the frame was placed with;
        ``output``: what became of an evasive command ("sent", or why it was not)."""
        confirmed = np.flatnonzero(tracks.status == STATUS_CONFIRMED)
        if len(confirmed) or self.known:
            self._tracks(tracks, confirmed, ego)
        if cmd.triggered:
            self.log.warning("trigger", d_t_m=_r(cmd.d_t_m), d_crit_m=_r(cmd.d_crit_m),
                             **command_fields(cmd), **self._threat(tracks, cmd, ego),
                             output=output)
        if cmd.active:
            a = float(np.linalg.norm(cmd.accel_ned_mps2))
            if not self._active:
                self._active, self._started_ns = True, t_ns
                self._frames, self._peak_mps2, self._bounded = 0, 0.0, 0
                self._obstacle = int(cmd.obstacle_id)
                self.log.info("manoeuvre_started", **command_fields(cmd), output=output)
            self._frames += 1
            self._peak_mps2 = max(self._peak_mps2, a)
            self._bounded += bool(getattr(cmd, "volume_limited", False))
        elif self._active:
            self._active = False
            # a manoeuvre the flight volume bounded: the best escape that stayed inside
            extra = {"frames_bounded_by_volume": self._bounded} if self._bounded else {}
            self.log.info("manoeuvre_ended", obstacle_id=self._obstacle,
                          duration_s=_r((t_ns - self._started_ns) / 1e9, 3),
                          frames=self._frames, peak_accel_mps2=_r(self._peak_mps2), **extra)

    def _tracks(self, tracks, confirmed, ego) -> None:
        ids = {int(tracks.track_id[i]): i for i in confirmed}
        for tid in sorted(set(ids) - self.known):
            i = ids[tid]
            self.log.info("track_confirmed", track_id=tid, pos_ned_m=_vec(tracks.pos[i]),
                          vel_ned_mps=_vec(tracks.vel[i]), **_relative(tracks, i, ego))
        for tid in sorted(self.known - set(ids)):
            self.log.info("track_lost", track_id=tid)
        self.known = set(ids)

    @staticmethod
    def _threat(tracks, cmd, ego) -> dict:
        rows = np.flatnonzero((tracks.track_id == cmd.obstacle_id)
                              & (tracks.status == STATUS_CONFIRMED))
        return _relative(tracks, rows[0], ego) if len(rows) else {}


def _relative(tracks, i: int, ego) -> dict:
    """Range [m] of track i from the vehicle and its closing speed -d|p|/dt [m/s]."""
    rel = tracks.pos[i] - ego.pos_ned_m
    r = float(np.linalg.norm(rel))
    closing = -float(rel @ (tracks.vel[i] - ego.vel_ned_mps)) / r if r > 0 else 0.0
    return {"range_m": _r(r), "closing_mps": _r(closing)}
