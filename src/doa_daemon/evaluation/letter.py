"""The letter's measured radar, as figures to hold a simulated one against.

Tables II and III of the letter (stationary experiment, light condition; 50 throws of
each ball, from 5 m): the std of the detection error per axis in each distance bin,
all ball sizes together, and the share of throws whose ball was detected in each bin,
per ball size. The letter's axes are its MOCAP frame's, into which it turns the radar's
coordinates: x along the throws (the radar's boresight), y across, z up. So its x
error, 0.08-0.24 m, is the range's (the profile's resolution is 0.23 m), and y and z,
0.23-0.58 m at 1-5 m, are the angles' (5-8 deg): an azimuth from 8 virtual antennas,
an elevation from two rows. Held against ``evaluate``'s radar-frame errors (x across,
y boresight, z up), its x and y change places (:data:`TABLE2_LIGHT_STD_RADAR_M`).
:func:`compare`
scores an :class:`~doa_daemon.evaluation.metrics.Evaluation` of a simulated copy
(:func:`doa_daemon.evaluation.campaign.letter_stationary_spec`) against them, per
ball size, with the tolerances the simulator is calibrated to: each std within
``STD_TOLERANCE`` (30 %) of the letter's, each detection rate within
``RATE_TOLERANCE_POINTS`` (10 points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from doa_daemon.evaluation.metrics import Evaluation, axis_stats, distance_bins

__all__ = ["RATE_TOLERANCE_POINTS", "STD_TOLERANCE", "TABLE2_LIGHT_N", "TABLE2_LIGHT_STD_M",
           "TABLE2_LIGHT_STD_RADAR_M", "TABLE3_LIGHT_DETECTION", "LetterComparison",
           "compare"]

#: Table II, light (N = 150 throws): std (x along, y across, z up) [m] per bin 0-1,
#: 1-2, 2-3, 3-5 m, in the letter's frame
TABLE2_LIGHT_STD_M = ((0.24, 0.48, 0.32), (0.20, 0.23, 0.46), (0.19, 0.23, 0.53),
                      (0.08, 0.38, 0.55))
#: the same in the radar frame evaluate reports (x across, y boresight, z up)
TABLE2_LIGHT_STD_RADAR_M = tuple((y, x, z) for x, y, z in TABLE2_LIGHT_STD_M)
#: Table II, light: the samples n per bin (for the share of frames a ball is seen in)
TABLE2_LIGHT_N = (116, 260, 336, 684)
#: Table III, light (N = 50 a ball): detection rate [%] per bin, per ball size
TABLE3_LIGHT_DETECTION = {"<=0.1": (50.0, 78.0, 84.0, 96.0),
                          "<=0.2": (42.0, 84.0, 96.0, 98.0),
                          "<=0.3": (44.0, 64.0, 86.0, 96.0)}
STD_TOLERANCE = 0.30
RATE_TOLERANCE_POINTS = 10.0


@dataclass
class LetterComparison:
    """One ball size against the letter: per bin, the std in the radar frame (x across,
    y boresight, z up) and its ratio to Table II's, the detection rate and its
    difference from Table III's, the samples."""

    size: str
    std_m: list[tuple[float, float, float]]
    std_ratio: list[tuple[float, float, float]]
    detection: list[float]
    detection_diff: list[float]
    samples: list[int]

    @property
    def passed(self) -> bool:
        ratios = np.array(self.std_ratio, dtype=float)
        return bool(np.all(np.abs(ratios - 1.0) <= STD_TOLERANCE)
                    and np.all(np.abs(self.detection_diff) <= RATE_TOLERANCE_POINTS))


def compare(ev: Evaluation) -> list[LetterComparison]:
    """Each ball size of ``ev`` against Tables II and III (module docstring)."""
    samples = ev.samples
    err = np.asarray(samples.get("error_radar_m", np.zeros((0, 3))), dtype=float)
    dist = np.asarray(samples.get("distance_m", np.zeros(0)), dtype=float)
    sizes = np.asarray(samples.get("size", []))
    out = []
    for size in ev.sizes:
        if size not in TABLE3_LIGHT_DETECTION:
            continue
        sel = sizes == size
        b = distance_bins(dist[sel], ev.bins_m)
        stds, ratios, ns = [], [], []
        for k, ref in enumerate(TABLE2_LIGHT_STD_RADAR_M):
            e = err[sel][b == k]
            std = tuple(axis_stats(e)["std"])
            stds.append(std)
            ratios.append(tuple(s / r for s, r in zip(std, ref, strict=True)))
            ns.append(int(len(e)))
        rates = list(ev.detection_rate[size])
        diffs = [r - ref for r, ref in zip(rates, TABLE3_LIGHT_DETECTION[size], strict=True)]
        out.append(LetterComparison(size, stds, ratios, rates, diffs, ns))
    return out
