"""Ground truth for ``evaluate``: the truth CSV format, its writer and its reader.

One file holds the motion-capture (MOCAP) truth of a session: the vehicle and every
thrown ball, sampled on the recording's own clock. The simulator writes it
(:class:`TruthWriter`), a MOCAP exporter can too. Format ``doa-daemon-truth/1``:

- comment lines start with ``#``; the first line should be ``# doa-daemon-truth/1``;
- then a header line with exactly these columns, in this order::

      t_s,object,throw,x_m,y_m,z_m,qw,qx,qy,qz,radius_m

- one row per sample: ``t_s`` seconds on the recording's clock (the daemon's monotonic
  time, i.e. a recording's ``t_ns`` / 1e9; a MOCAP clock is shifted onto it with
  ``evaluate --truth-time-offset``); ``object`` is ``vehicle`` or ``ball``; ``throw`` the
  integer id of the throw a ball row belongs to (required for balls, empty or an id for
  the vehicle); ``x_m, y_m, z_m`` the position in the local NED frame of the recording
  (PX4's LOCAL_POSITION_NED) [m]: the vehicle's body origin, the ball's centre (or its
  marker, see ``evaluate --marker-cap-radius``); ``qw..qz`` the vehicle's attitude,
  body (FRD) to NED, required for vehicle rows and empty for balls; ``radius_m`` the
  ball's radius [m] (required for balls, empty for the vehicle).

Rows need not be sorted; each object's samples are sorted by time on reading. Every
number must be finite. A bad line stops the reader with the file, the line number and
what is wrong (:class:`~doa_daemon.errors.InputError`).

    with TruthWriter("truth.csv") as w:
        w.vehicle(t_s, pos_ned_m, q_ned_from_body)
        w.ball(t_s, throw, centre_ned_m, radius_m)
    truth = read_truth("truth.csv")
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from doa_daemon.errors import InputError

__all__ = ["COLUMNS", "FORMAT", "Truth", "TruthRow", "TruthWriter", "read_truth",
           "write_truth"]

FORMAT = "doa-daemon-truth/1"
COLUMNS = ("t_s", "object", "throw", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz",
           "radius_m")
OBJECTS = ("vehicle", "ball")


@dataclass(frozen=True)
class TruthRow:
    """One truth sample (module docstring)."""

    t_s: float
    object: str                        # "vehicle" | "ball"
    pos_ned_m: tuple[float, float, float]
    throw: int | None = None           # required for balls
    q_ned_from_body: tuple[float, float, float, float] | None = None  # vehicle rows
    radius_m: float | None = None      # ball rows

    def cells(self) -> list[str]:
        q = self.q_ned_from_body
        return [repr(float(self.t_s)), self.object,
                "" if self.throw is None else str(int(self.throw)),
                *(repr(float(v)) for v in self.pos_ned_m),
                *(("",) * 4 if q is None else (repr(float(v)) for v in q)),
                "" if self.radius_m is None else repr(float(self.radius_m))]


class TruthWriter:
    """Writes a truth CSV row by row (the simulator's side of the format)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = open(self.path, "w", newline="")  # noqa: SIM115
        self._file.write(f"# {FORMAT}: local NED [m], t_s on the recording's clock\n")
        self._csv = csv.writer(self._file, lineterminator="\n")
        self._csv.writerow(COLUMNS)
        self.rows = 0

    def row(self, row: TruthRow) -> None:
        _check_row(row, str(self.path), None)
        self._csv.writerow(row.cells())
        self.rows += 1

    def vehicle(self, t_s: float, pos_ned_m: Sequence[float],
                q_ned_from_body: Sequence[float], throw: int | None = None) -> None:
        self.row(TruthRow(float(t_s), "vehicle", _vec(pos_ned_m, 3), throw,
                          _vec(q_ned_from_body, 4)))

    def ball(self, t_s: float, throw: int, centre_ned_m: Sequence[float],
             radius_m: float) -> None:
        self.row(TruthRow(float(t_s), "ball", _vec(centre_ned_m, 3), int(throw),
                          radius_m=float(radius_m)))

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_truth(path: str | Path, rows: Iterable[TruthRow]) -> int:
    """Write ``rows`` as a truth CSV; returns the number of rows."""
    with TruthWriter(path) as w:
        for row in rows:
            w.row(row)
        return w.rows


def _vec(values: Sequence[float], n: int) -> tuple:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"expected {n} numbers, got {len(out)}")
    return out


def _check_row(row: TruthRow, source: str, line: int | None) -> None:
    def bad(reason: str) -> InputError:
        return InputError(source, reason, line=line)

    if row.object not in OBJECTS:
        raise bad(f"object is {row.object!r}, not one of {', '.join(OBJECTS)}")
    numbers = [row.t_s, *row.pos_ned_m, *(row.q_ned_from_body or ()),
               *(() if row.radius_m is None else (row.radius_m,))]
    if not all(math.isfinite(v) for v in numbers):
        raise bad("a number is not finite")
    if row.object == "ball":
        if row.throw is None or row.throw < 0:
            raise bad("a ball row needs its throw id (an integer >= 0)")
        if row.radius_m is None or not row.radius_m > 0:
            raise bad("a ball row needs radius_m > 0")
        if row.q_ned_from_body is not None:
            raise bad("a ball row has no attitude (leave qw..qz empty)")
    else:
        if row.q_ned_from_body is None:
            raise bad("a vehicle row needs its attitude qw, qx, qy, qz")
        if abs(math.sqrt(sum(v * v for v in row.q_ned_from_body)) - 1.0) > 1e-3:
            raise bad("the vehicle's attitude is not a unit quaternion")
        if row.radius_m is not None:
            raise bad("a vehicle row has no radius_m (leave it empty)")


@dataclass
class Truth:
    """A read truth file: per object, time-sorted arrays."""

    source: str
    vehicle_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vehicle_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vehicle_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    ball_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ball_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ball_throw: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ball_radius_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def throws(self) -> list[int]:
        return sorted(set(int(t) for t in self.ball_throw))

    def shifted(self, dt_s: float) -> Truth:
        """The same truth with its clock moved by ``dt_s`` (a MOCAP clock offset)."""
        return Truth(self.source, self.vehicle_t_s + dt_s, self.vehicle_pos_ned_m,
                     self.vehicle_q, self.ball_t_s + dt_s, self.ball_pos_ned_m,
                     self.ball_throw, self.ball_radius_m)


def _cell(cells: list[str], i: int, source: str, line: int, what: str) -> float | None:
    text = cells[i].strip()
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(source, f"{COLUMNS[i]} is {text!r}, not {what}", line=line) from None


def read_truth(path: str | Path) -> Truth:
    """Read a truth CSV (module docstring); InputError names the file and line."""
    source = str(path)
    try:
        f = open(path, newline="")  # noqa: SIM115
    except OSError as exc:
        raise InputError(source, f"cannot read: {exc.strerror or exc}") from None
    vehicle: list[tuple[float, tuple, tuple]] = []
    balls: list[tuple[float, tuple, int, float]] = []
    header_seen = False
    with f:
        try:
            lines = list(enumerate(csv.reader(f), start=1))
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputError(source, f"not a CSV file ({exc})") from None
    for line, cells in lines:
        if not cells or (cells[0].lstrip().startswith("#")):
            continue
        if not header_seen:
            if tuple(c.strip() for c in cells) != COLUMNS:
                raise InputError(source, "the header must be " + ",".join(COLUMNS),
                                 line=line)
            header_seen = True
            continue
        if len(cells) != len(COLUMNS):
            raise InputError(source, f"{len(cells)} cells, expected {len(COLUMNS)}", line=line)
        t = _cell(cells, 0, source, line, "a number")
        if t is None:
            raise InputError(source, "t_s is empty", line=line)
        obj = cells[1].strip()
        throw_f = _cell(cells, 2, source, line, "an integer")
        if throw_f is not None and not float(throw_f).is_integer():
            raise InputError(source, f"throw is {cells[2]!r}, not an integer", line=line)
        pos = [_cell(cells, i, source, line, "a number") for i in (3, 4, 5)]
        if any(v is None for v in pos):
            raise InputError(source, "x_m, y_m and z_m are required", line=line)
        q = [_cell(cells, i, source, line, "a number") for i in (6, 7, 8, 9)]
        if any(v is None for v in q) and not all(v is None for v in q):
            raise InputError(source, "qw, qx, qy, qz: all four or none", line=line)
        radius = _cell(cells, 10, source, line, "a number")
        row = TruthRow(t, obj, tuple(pos), None if throw_f is None else int(throw_f),
                       None if q[0] is None else tuple(q), radius)
        _check_row(row, source, line)
        if obj == "vehicle":
            vehicle.append((row.t_s, row.pos_ned_m, row.q_ned_from_body))
        else:
            balls.append((row.t_s, row.pos_ned_m, int(row.throw), float(row.radius_m)))
    if not header_seen:
        raise InputError(source, "no header line (" + ",".join(COLUMNS) + ")")
    truth = Truth(source)
    if vehicle:
        vehicle.sort(key=lambda r: r[0])
        truth.vehicle_t_s = np.array([r[0] for r in vehicle])
        truth.vehicle_pos_ned_m = np.array([r[1] for r in vehicle])
        truth.vehicle_q = np.array([r[2] for r in vehicle])
    if balls:
        balls.sort(key=lambda r: (r[2], r[0]))
        truth.ball_t_s = np.array([r[0] for r in balls])
        truth.ball_pos_ned_m = np.array([r[1] for r in balls])
        truth.ball_throw = np.array([r[2] for r in balls], dtype=np.int64)
        truth.ball_radius_m = np.array([r[3] for r in balls])
    return truth
