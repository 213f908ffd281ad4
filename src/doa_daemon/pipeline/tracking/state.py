"""The tracker's state: the Tracks contract, its counters, and the arrays every kernel shares.

The kernels take the tracker's arrays as one StructRef ``st`` (fields:
:data:`STATE_FIELDS`), the parameters as flat arrays indexed by the constants below.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref

from doa_daemon.pipeline.tracking.kalman import N_MEAS, N_RADIAL

__all__ = [
    "COUNTER_NAMES",
    "C_BAD_TIME",
    "C_CAND_OVERFLOW",
    "C_CAND_REJECTED",
    "C_CREATED",
    "C_DELETED",
    "C_DOPPLER",
    "C_DROPPED",
    "C_EXCLUDED",
    "C_FRAMES",
    "C_FULL",
    "C_GATED_OUT",
    "C_OUT_OF_ORDER",
    "C_REIDENTIFIED",
    "C_RESETS",
    "C_SAFE_WINNER",
    "C_UNRESOLVED",
    "FLAG_DOPPLER",
    "G_ASSOC",
    "G_EXCLUDE",
    "G_MODEL",
    "I_CONFIRM_HITS",
    "I_DELETE_MISSES",
    "I_NOISE_SETTLE",
    "KIND_BOX",
    "KIND_DIMS",
    "KIND_P",
    "KIND_PR",
    "KIND_PV",
    "NOISE_ESTIMATE",
    "NOISE_ESTIMATE_ALONG",
    "NOISE_SCALE",
    "NOISE_SCALE_ALONG",
    "NOISE_SETTLE_HITS",
    "NOISE_T_LAST",
    "N_FPARAMS",
    "N_IPARAMS",
    "N_MODELS",
    "N_NOISE",
    "N_OUT",
    "P_INIT_ACC_VAR",
    "P_INIT_MU",
    "P_MAX_DT",
    "P_NOISE_MAX",
    "P_NOISE_MEMORY",
    "P_NOISE_WEIGHT",
    "P_Q_CA",
    "P_Q_CV",
    "P_REID_S",
    "P_RIDGE",
    "P_SAFE_BOUND",
    "P_SAFE_DOMINANCE",
    "STATE_FIELDS",
    "STATUS_CONFIRMED",
    "STATUS_FREE",
    "STATUS_TENTATIVE",
    "TrackerCounters",
    "TrackerState",
    "Tracks",
    "all_finite",
    "confirm_hit",
    "copy1",
    "copy2",
    "copy3",
    "free_track",
]

STATUS_FREE = 0
STATUS_TENTATIVE = 1
STATUS_CONFIRMED = 2
N_MODELS = 2
N_OUT = 6            # the output (x, y, z, vx, vy, vz) the SAFE bound covers

# Counters (tracker.counters): indices into one int64 array the kernel increments.
COUNTER_NAMES = (
    "frames",                 # frames processed (time accepted)
    "frames_out_of_order",    # dt <= 0: duplicate or out-of-order frame, ignored
    "frames_bad_time",        # non-finite t_s, ignored
    "resets",                 # dt > max_dt_s: all tracks deleted
    "candidates_rejected",    # non-finite measurement or non-SPD covariance, dropped
    "candidates_overflow",    # candidates beyond the tracker's capacity, dropped
    "gated_out",              # candidates outside the gate of every existing track
    "tracks_created",
    "tracks_deleted",         # by consecutive misses or a reset
    "tracks_dropped_numeric",  # would have gone non-finite / non-PD: dropped
    "tracks_full",            # unassigned candidates that found no free slot
    "safe_winner_outputs",    # track outputs that were the winning model
    "initiations_excluded",   # unassigned candidates next to a live track: no new track
    "tracks_reidentified",    # deleted tracks continued by a new candidate (same id)
    "unresolved_updates",     # missed tracks updated with a shared, unresolved cluster
    "doppler_updates",        # model updates with (position, radial velocity)
)
COUNTER_INDEX = {name: i for i, name in enumerate(COUNTER_NAMES)}
C_FRAMES = COUNTER_INDEX["frames"]
C_OUT_OF_ORDER = COUNTER_INDEX["frames_out_of_order"]
C_BAD_TIME = COUNTER_INDEX["frames_bad_time"]
C_RESETS = COUNTER_INDEX["resets"]
C_CAND_REJECTED = COUNTER_INDEX["candidates_rejected"]
C_CAND_OVERFLOW = COUNTER_INDEX["candidates_overflow"]
C_GATED_OUT = COUNTER_INDEX["gated_out"]
C_CREATED = COUNTER_INDEX["tracks_created"]
C_DELETED = COUNTER_INDEX["tracks_deleted"]
C_DROPPED = COUNTER_INDEX["tracks_dropped_numeric"]
C_FULL = COUNTER_INDEX["tracks_full"]
C_SAFE_WINNER = COUNTER_INDEX["safe_winner_outputs"]
C_EXCLUDED = COUNTER_INDEX["initiations_excluded"]
C_REIDENTIFIED = COUNTER_INDEX["tracks_reidentified"]
C_UNRESOLVED = COUNTER_INDEX["unresolved_updates"]
C_DOPPLER = COUNTER_INDEX["doppler_updates"]

# Float parameters (one array, filled once from TrackerConfig).
(P_Q_CV, P_Q_CA, P_SAFE_BOUND, P_SAFE_DOMINANCE, P_MAX_DT, P_RIDGE, P_REID_S,
 P_NOISE_WEIGHT, P_NOISE_MAX, P_NOISE_MEMORY) = range(10)
P_INIT_ACC_VAR = 10         # 3 entries (N, E, D)
P_INIT_MU = 13              # N_MODELS entries
N_FPARAMS = P_INIT_MU + N_MODELS
I_CONFIRM_HITS, I_DELETE_MISSES, I_NOISE_SETTLE = 0, 1, 2
N_IPARAMS = 3
# the position noise scales (one array): across the line of sight, the scale in force
# and its running estimate; along it, the same; the time of the last sample (NaN: none)
NOISE_SCALE, NOISE_ESTIMATE, NOISE_SCALE_ALONG, NOISE_ESTIMATE_ALONG, NOISE_T_LAST = range(5)
N_NOISE = 5
# per-frame flags: the candidates are the detector's (Doppler, boxes, origin)
FLAG_DOPPLER = 0
# Gates (one (3, N_MEAS + 1) array: row, then the measurement's dimension m):
# chi-square quantiles of the association, the per-model and the exclusion gates.
G_ASSOC, G_MODEL, G_EXCLUDE = 0, 1, 2

#: hits before a track's innovations enter the cross-range noise estimate (its
#: prediction then comes from measurements, not from the initial prior)
NOISE_SETTLE_HITS = 5

# Measurement kinds: what a candidate gives the update (module docstring).
KIND_PV = 0          # (x, y, z, vx, vy, vz): least-squares velocity, or no Doppler given
KIND_PR = 1          # (x, y, z, v_r): position and the radial velocity
KIND_P = 2           # (x, y, z): position only (a line of sight undefined at the radar)
KIND_BOX = 3         # (x, y, z) somewhere in the candidate's box: an unresolved cluster
KIND_DIMS = (N_MEAS, N_RADIAL, 3, 3)


class Tracks:
    """The Tracks contract (docs/architecture.md): capacity T = ``tracker.max_tracks``.

    Rows with ``status == STATUS_FREE`` hold zeros. Local NED, float64.
    """

    __slots__ = ("acc", "cov", "hits", "last_update_s", "misses", "mode_prob", "pos",
                 "safe_winner", "status", "track_id", "vel")

    def __init__(self, capacity: int) -> None:
        self.status = np.zeros(capacity, dtype=np.int8)
        self.track_id = np.zeros(capacity, dtype=np.int64)
        self.pos = np.zeros((capacity, 3))
        self.vel = np.zeros((capacity, 3))
        self.acc = np.zeros((capacity, 3))
        self.cov = np.zeros((capacity, N_OUT, N_OUT))
        self.mode_prob = np.zeros((capacity, N_MODELS))
        self.hits = np.zeros(capacity, dtype=np.int32)
        self.misses = np.zeros(capacity, dtype=np.int32)
        self.last_update_s = np.zeros(capacity)
        self.safe_winner = np.zeros(capacity, dtype=np.bool_)

    @property
    def capacity(self) -> int:
        return self.status.shape[0]

    def active(self) -> np.ndarray:
        """Row indices of tentative and confirmed tracks (allocates: not for the hot path)."""
        return np.flatnonzero(self.status != STATUS_FREE)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (self.status, self.track_id, self.pos, self.vel, self.acc, self.cov,
                self.mode_prob, self.hits, self.misses, self.last_update_s, self.safe_winner)


class TrackerCounters:
    """Read-only view of the tracker's event counters (names in :data:`COUNTER_NAMES`)."""

    __slots__ = ("_values",)

    def __init__(self, values: np.ndarray) -> None:
        self._values = values

    def __getitem__(self, name: str) -> int:
        return int(self._values[COUNTER_INDEX[name]])

    def __getattr__(self, name: str) -> int:
        try:
            return int(self._values[COUNTER_INDEX[name]])
        except KeyError:
            raise AttributeError(name) from None

    def as_dict(self) -> dict[str, int]:
        return {name: int(self._values[i]) for i, name in enumerate(COUNTER_NAMES)}

    def __repr__(self) -> str:
        return f"TrackerCounters({self.as_dict()})"


# ------------------------------------------------------------------ kernels
# The seams below take the tracker's arrays as one StructRef ``st`` (fields:
# :data:`STATE_FIELDS`). Numba's dispatcher and its reference counting cost
# about 30-130 ns per array crossing a call boundary; with some 50 arrays per
# frame that was 4 us of pure overhead on an empty frame (a tenth of the stage
# budget), against 0.9 us for one struct. The maths (kalman, imm, assignment)
# takes plain arrays.
STATE_FIELDS = (
    # the Tracks contract
    "status", "track_id", "pos", "vel", "acc", "cov", "mode_prob", "hits", "misses",
    "last_update_s", "safe_winner",
    # model-conditioned state (T, M, 9), (T, M, 9, 9), (T, M); SAFE bound per track
    "xs", "Ps", "mu", "safe_b",
    # parameters and persistent scalars
    "fparams", "iparams", "gates", "trans", "dims", "clock", "next_id", "counters", "noise",
    # the memory of deleted tracks (capacity T): id, status, hits, the time the
    # states refer to, the last update, model states and probabilities
    "lost_valid", "lost_id", "lost_status", "lost_hits", "lost_t", "lost_last_update_s",
    "lost_xs", "lost_Ps", "lost_mu",
    # scratch per track: active rows, predicted mode probabilities c and fused
    # prediction, mixed states, the candidate assigned to each row, log-likelihoods
    "rows", "c_pred", "x_pred", "P_pred", "x0", "P0", "cand_of_row", "row_ok", "log_lik",
    "x_out",
    # scratch of the re-identification: remembered rows, their predictions
    "lost_rows", "lost_c", "lost_xs_pred", "lost_Ps_pred", "lost_x_pred", "lost_P_pred",
    # scratch per candidate: symmetrised R, radial velocity and its variance, the
    # least-squares flag, the box's centre and squared half-widths, valid rows,
    # taken by a track, next to a track, still open
    "R", "vr", "vr_var", "full", "box_c", "box_w2", "valid", "taken", "excluded", "open",
    # scratch of the association: Mahalanobis d^2 per (track, candidate), and the
    # assignment solver's
    "d2", "cost", "col4row", "row4col", "u", "v", "shortest", "path", "scanned_rows",
    "scanned_cols", "remaining",
    # scratch of the measurement and the linear algebra
    "z", "hx", "H", "Rm", "Rp", "Qrot", "Hxx", "A6", "PHt", "nu", "S", "L", "y", "K", "KR",
    "T", "Pbar", "d",
    # per-frame flags
    "flags",
)


@structref.register
class _TrackerStateType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class TrackerState(structref.StructRefProxy):
    """The tracker's arrays, in :data:`STATE_FIELDS` order (shared with the owner)."""

    def __new__(cls, *arrays):
        # Numba's own proxy constructor is an uncached njit: 1.5-2.5 s of compiling
        # at every start. This one is cached like every other kernel.
        return _new_tracker_state(*arrays)


structref.define_proxy(TrackerState, _TrackerStateType, list(STATE_FIELDS))


@numba.njit(cache=True)
def _new_tracker_state(*arrays):
    return TrackerState(*arrays)


@numba.njit(cache=True)
def copy1(dst, src):
    """dst[:] = src, as a loop: an array-to-array slice assignment costs seconds of
    Numba compile time per process (not per use)."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@numba.njit(cache=True)
def copy2(dst, src):
    """dst[:, :] = src for the leading dst.shape of src, as loops (see :func:`copy1`)."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@numba.njit(cache=True)
def copy3(dst, src):
    """dst[:, :, :] = src, as loops (see :func:`copy1`)."""
    for i in range(dst.shape[0]):
        copy2(dst[i], src[i])


@numba.njit(cache=True)
def all_finite(a) -> bool:
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@numba.njit(cache=True)
def free_track(st, k):
    """Deleter: return slot k to the free pool; its rows become zeros."""
    st.status[k] = STATUS_FREE
    st.track_id[k] = 0
    st.pos[k, :] = 0.0
    st.vel[k, :] = 0.0
    st.acc[k, :] = 0.0
    st.cov[k, :, :] = 0.0
    st.mode_prob[k, :] = 0.0
    st.hits[k] = 0
    st.misses[k] = 0
    st.last_update_s[k] = 0.0
    st.safe_winner[k] = False
    st.xs[k, :, :] = 0.0
    st.Ps[k, :, :, :] = 0.0
    st.mu[k, :] = 0.0
    st.safe_b[k] = 0.0


@numba.njit(cache=True)
def confirm_hit(st, k, t_s):
    st.hits[k] += 1
    st.misses[k] = 0
    st.last_update_s[k] = t_s
    if st.status[k] == STATUS_TENTATIVE and st.hits[k] >= st.iparams[I_CONFIRM_HITS]:
        st.status[k] = STATUS_CONFIRMED
