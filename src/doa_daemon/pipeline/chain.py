"""The per-frame chain: detection -> tracker -> trigger -> ACBF -> projection.

One call per radar frame (:meth:`Chain.run_frame`) or per missed frame while the
radar is silent (:meth:`Chain.run_empty`: the tracks coast, age and expire, and
the avoidance keeps acting on them). The chain owns the stages; the stages own
their preallocated buffers; nothing is allocated per frame. Time comes in as
``t_s`` (the frame's monotonic arrival time in seconds), so a replay with the
recorded times reproduces every output bit for bit.
"""

from __future__ import annotations

import numpy as np

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import AvoidanceCommand, Avoider
from doa_daemon.pipeline.detection import Detector
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.tracking import Tracker

__all__ = ["Chain"]


class Chain:
    """Detection, tracking and avoidance sized once from the configuration."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.detector = Detector.from_config(cfg)
        self.tracker = Tracker.from_config(cfg)
        self.avoider = Avoider.from_config(cfg)
        self.stage_times = StageTimes()
        self.n_candidates = 0
        self._no_points = np.zeros((0, 4), dtype=np.float32)

    @property
    def tracks(self):
        return self.tracker.tracks

    @property
    def candidates(self):
        return self.detector.candidates

    def warm_up(self) -> None:
        """Compile (or load from Numba's cache) every kernel before going live."""
        self.detector.warm_up()
        self.tracker.warm_up()
        self.avoider.warm_up()

    def run_frame(self, points_xyzv: np.ndarray, snr_db: np.ndarray | None, ego: EgoState,
                  accel_nominal_ned: np.ndarray, t_s: float,
                  n_points: int | None = None, *, may_start: bool = True) -> AvoidanceCommand:
        """Run every stage on one frame's points (radar frame, rows ``[:n_points]``).

        The frame's static returns check the ego velocity (``pipeline.detection.ego_motion``):
        detection compensates with the velocity the check settles on (PX4's, or the
        radar's own when it corrects PX4's), and the avoidance takes the same as the
        vehicle's velocity, so that the obstacles' velocities and the vehicle's are
        relative to one world. A frame the check distrusts, or one the caller says
        may not (``may_start`` False), starts no manoeuvre; nor does a track updated on
        frames the check distrusted, until it is updated on trusted ones
        (``pipeline.avoidance.provenance``).
        """
        st = self.stage_times
        st.reset()
        det = self.detector
        self.n_candidates = det.run(points_xyzv, snr_db, ego.pos_ned_m, ego.vel_ned_mps,
                                    ego.q_ned_from_body, t_s, st, n_points=n_points)
        self.tracker.step(t_s, det.candidates, st)
        return self.avoider.step(t_s, ego.pos_ned_m, det.radar_velocity_ned_mps,
                                 accel_nominal_ned, self.tracker.tracks, st,
                                 may_start=may_start, ego_trusted=det.ego_may_start,
                                 boresight_ned=det.boresight_ned)

    def run_empty(self, ego: EgoState, accel_nominal_ned: np.ndarray,
                  t_s: float) -> AvoidanceCommand:
        """A frame period without a frame: tracks coast (one miss each)."""
        return self.run_frame(self._no_points, None, ego, accel_nominal_ned, t_s)
