"""Avoidance (paper IV-D): tracks and the ego state -> the evasive acceleration.

Modules: :mod:`.trigger` (the DR-CVaR trigger, per obstacle) with
:mod:`.differentiator` (the acceleration envelope), the barrier (:mod:`.layout` its
arrays, :mod:`.threats` the threats it remembers, :mod:`.escape` the side and the
escape's geometry, :mod:`.rows` one half-space per obstacle and per face of the
flight volume, :mod:`.barrier` the committed manoeuvre), :mod:`.projection` (the
minimally invasive command), :mod:`.bounds` (the perception limits of section III)
and :mod:`.avoider` (the owner :class:`Avoider`).
"""

from doa_daemon.pipeline.avoidance.avoider import (
    AvoidanceCommand,
    Avoider,
    TrackArrays,
    TracksLike,
)

__all__ = ["AvoidanceCommand", "Avoider", "TrackArrays", "TracksLike"]
