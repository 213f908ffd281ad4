"""When the radar's obstacle sectors go to PX4: OBSTACLE_DISTANCE at its rate.

:class:`ObstaclePublisher` folds each processed frame's static returns into an
:class:`~doa_daemon.pipeline.detection.obstacle_map.ObstacleMap` and, on the service's 200 Hz
tick, sends one OBSTACLE_DISTANCE every ``obstacle_distance.rate_hz`` period: the
nearest return per sector over that period. No sockets and no clock: time is passed
in, the message goes out through the ``send`` callable it is given.

While the radar delivers nothing (or only frames without a usable pose) no message
is sent, rather than one of "unknown" sectors. PX4 treats both alike: it drops each
sector 0.5 s after its last reading (``RANGE_STREAM_TIMEOUT_US``), then has no
obstacle data, lets the pilot move nowhere in Position mode ("No obstacle data, not
moving") and switches to Hold after 5 s (``TIMEOUT_HOLD_US``). Silence lets PX4's own
timeout decide, and never presents old sectors as new. A frame placed with an ego
state older than ``px4.ego_timeout_s`` is not folded in either: its sectors would be
turned by an old heading.
"""

from __future__ import annotations

from collections.abc import Callable

from doa_daemon.config import Config
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.pipeline.detection.obstacle_map import ObstacleMap
from doa_daemon.px4 import messages

__all__ = ["PX4_OBSTACLE_TIMEOUT_NS", "ObstaclePublisher"]

#: PX4 CollisionPrevention's RANGE_STREAM_TIMEOUT_US: a sector not renewed within it
#: is unknown again.
PX4_OBSTACLE_TIMEOUT_NS = 500_000_000


class ObstaclePublisher:
    """The obstacle map and its publication schedule (module docstring).

    :meth:`frame` after each processed frame, :meth:`tick` every setpoint period;
    ``tick`` returns ``"paused"`` once when no frame has come for PX4's timeout
    (PX4 is then without obstacle data), ``"resumed"`` once when messages flow again,
    else None. ``sent``, ``send_failed`` and ``skipped`` (periods without a frame)
    count what it did.
    """

    def __init__(self, cfg: Config, send: Callable[[object], bool]) -> None:
        self.map = ObstacleMap.from_config(cfg)
        self.period_ns = int(round(1e9 / cfg.obstacle_distance.rate_hz))
        self._send = send
        self._next_ns = 0
        self._last_frame_ns = 0
        self.paused = False
        self.sent = 0
        self.send_failed = 0
        self.skipped = 0

    def warm_up(self) -> None:
        self.map.warm_up()

    def frame(self, points, n_points: int, detector, ego: EgoState, t_ns: int) -> bool:
        """Fold in a processed frame (``detector`` ran on it, placed with ``ego``);
        False when it carried no usable static world (no pose: not counted)."""
        n = detector.static_mask_points
        if n < 0:
            return False
        folded = self.map.add_frame(points, min(n, n_points), detector.static_mask,
                                    detector.rot_ned_from_radar, detector.origin_ned_m,
                                    ego.pos_ned_m, ego.q_ned_from_body)
        if folded < 0:
            return False
        self._last_frame_ns = t_ns
        return True

    def tick(self, now_ns: int, time_usec: int) -> str | None:
        """Send the period's message when one is due (stamped ``time_usec``)."""
        if self._next_ns == 0:
            self._next_ns = now_ns + self.period_ns
            self.map.reset()     # the first period starts now
            return None
        if now_ns < self._next_ns:
            return None
        self._next_ns += self.period_ns
        if self._next_ns <= now_ns:          # fell behind by a period: start afresh
            self._next_ns = now_ns + self.period_ns
        distances = self.map.take()
        if distances is None:
            self.skipped += 1
            if not self.paused and now_ns - self._last_frame_ns >= PX4_OBSTACLE_TIMEOUT_NS:
                self.paused = True
                return "paused"
            return None
        m = self.map
        if self._send(messages.obstacle_distance(time_usec, distances, m.min_cm, m.max_cm)):
            self.sent += 1
        else:
            self.send_failed += 1
        if self.paused:
            self.paused = False
            return "resumed"
        return None
