"""The detection stage's arrays: a stored point's columns, the ego buffer, the counters."""

from __future__ import annotations

__all__ = [
    "COUNTER_NAMES",
    "C_BAD_EGO",
    "C_BAD_SNR",
    "C_CANDIDATES",
    "C_CANDIDATE_OVERFLOW",
    "C_CLUSTERS",
    "C_DYNAMIC",
    "C_EGO_UNCHECKED",
    "C_EMPTY",
    "C_FRAMES",
    "C_FULL_VELOCITY",
    "C_INPUT_OVERFLOW",
    "C_NONFINITE",
    "C_NONFINITE_SNR",
    "C_OUT_OF_RANGE",
    "C_REJECTED",
    "C_REPEATED",
    "C_STATIC",
    "C_WINDOW_OVERFLOW",
    "EGO_POS",
    "EGO_Q",
    "EGO_SIZE",
    "EGO_VEL",
    "N_COLUMNS",
    "SNR",
    "UX",
    "UY",
    "UZ",
    "VR",
    "X",
    "Y",
    "Z",
]

# Columns of a stored (window) point: NED position, NED line of sight, the
# ego-compensated radial velocity and the SNR (NaN when unknown).
X, Y, Z, UX, UY, UZ, VR, SNR = range(8)
N_COLUMNS = 8

# Entries of the ego-state buffer: position, velocity (NED), quaternion (w, x, y, z).
EGO_POS, EGO_VEL, EGO_Q = 0, 3, 6
EGO_SIZE = 10

COUNTER_NAMES = (
    "frames",                  # frames given to run()
    "empty_frames",            # frames without a point
    "bad_ego_frames",          # skipped: ego position/velocity/attitude not usable
    "rejected_frames",         # point array not (n, >= 4) numbers: taken as empty
    "nonfinite_points",        # dropped: x, y, z or v not finite
    "nonfinite_snr",           # kept, but their SNR not finite (left out of the mean)
    "bad_snr_frames",          # SNR array not (>= n,): the frame used without SNR
    "input_overflow_points",   # dropped: beyond the detector's max_points
    "out_of_range_points",     # dropped: range outside [min_range_m, max_range_m]
    "static_points",           # |ego-compensated v_r| below the threshold
    "dynamic_points",          # entered the window
    "window_overflow_points",  # dropped: the window's max_window_points was full
    "clusters",                # DBSCAN clusters found
    "candidate_overflow",      # clusters beyond max_candidates (the farthest dropped)
    "candidates",              # candidates output
    "full_velocity_candidates",  # of which with a least-squares velocity
    "ego_unchecked_frames",    # too few static returns to check the ego velocity
    "ego_agreeing_frames",     # the static world's Doppler agrees with the ego velocity
    "ego_corrected_frames",    # compensated with the radar's own velocity instead
    "ego_distrusted_frames",   # the static world disagrees beyond a correction
    "repeated_clusters",       # clusters of the window's older frames only: measured before
)
(C_FRAMES, C_EMPTY, C_BAD_EGO, C_REJECTED, C_NONFINITE, C_NONFINITE_SNR, C_BAD_SNR,
 C_INPUT_OVERFLOW, C_OUT_OF_RANGE, C_STATIC, C_DYNAMIC, C_WINDOW_OVERFLOW, C_CLUSTERS,
 C_CANDIDATE_OVERFLOW, C_CANDIDATES, C_FULL_VELOCITY, C_EGO_UNCHECKED, C_EGO_AGREES,
 C_EGO_CORRECTED, C_EGO_DISTRUSTED, C_REPEATED) = range(len(COUNTER_NAMES))
