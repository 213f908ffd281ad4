"""Tracking (paper IV-C): candidates -> confirmed tracks, SAFE-IMM with GNN association.

Modules: :mod:`.kalman` (the CV/CA models in one 9-D layout and the measurement
updates), :mod:`.imm` (mixing, mode posterior, the SAFE bound), :mod:`.assignment`
(the rectangular assignment), and the tracker itself: :mod:`.state` (the per-track
arrays every kernel shares), :mod:`.noise` (the radar's noise, learnt per track),
:mod:`.association` (gating, assignment, exclusion, re-identification, initiation),
:mod:`.step` (one frame: predict, associate, update, output) and :mod:`.tracker`
(the owner :class:`Tracker`).
"""

from doa_daemon.pipeline.tracking.state import (
    COUNTER_NAMES,
    STATUS_CONFIRMED,
    STATUS_FREE,
    STATUS_TENTATIVE,
    TrackerCounters,
    Tracks,
)
from doa_daemon.pipeline.tracking.tracker import Tracker

__all__ = ["COUNTER_NAMES", "STATUS_CONFIRMED", "STATUS_FREE", "STATUS_TENTATIVE", "Tracker",
           "TrackerCounters", "Tracks"]
