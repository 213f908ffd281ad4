"""Detection (paper IV-B): a radar frame's points -> obstacle candidates in local NED.

The stage compensates the ego motion, keeps the dynamic returns, clusters a sliding
window of frames and reports each cluster as a candidate (position, its converted
covariance, the radial velocity and a box). The radar's own velocity is checked
against the static world on the way (:mod:`.ego_motion`).

Modules: :mod:`.layout` (the stage's arrays), :mod:`.window` (points in, the sliding
window out), :mod:`.dbscan` (the clustering), :mod:`.candidates` (a cluster's candidate
and box), :mod:`.ego_motion` (the ego check) and :mod:`.detector` (the owner
:class:`Detector`).
"""

from doa_daemon.pipeline.detection.candidates import converted_position
from doa_daemon.pipeline.detection.detector import Candidates, DetectionCounters, Detector
from doa_daemon.pipeline.detection.layout import COUNTER_NAMES

__all__ = ["COUNTER_NAMES", "Candidates", "DetectionCounters", "Detector", "converted_position"]
