"""SAFE-IMM multi-target tracker with global-nearest-neighbour association (paper IV-C).

One call per radar frame, :meth:`Tracker.step`, turns the frame's Candidates
(detection's contract, local NED) into Tracks (avoidance's contract: P_i, V_i,
Sigma_i and the mode probabilities), in seams as in Stone Soup, each a Numba
kernel over the preallocated track arrays:

* predictor  -- interaction (:func:`~doa_daemon.pipeline.imm.mix`) and CV/CA
  prediction (:func:`~doa_daemon.pipeline.kalman.predict`) to the frame time,
  then the fused predicted state (moment matching with the predicted mode
  probabilities c) that association gates on;
* associator -- every candidate offers its position and radial velocity
  z = (x, y, z, v_r), h(x) = (p, u . v) with u the line of sight from the radar
  (``radar_origin_ned_m``) to the track's predicted position (without the
  Doppler fields: z = (p, v), 6 dof). Gate: d^2 = nu^T S^-1 nu within
  chi2(association_gate_probability, 4); cost d^2 + ln|S|, so that a young wide
  track does not take an established one's candidate; the optimal assignment
  (:func:`~doa_daemon.pipeline.assignment.solve_assignment`) in which every track
  may also take its own "missed" column, priced above any assignment with one
  gated pair less (:func:`_missed_cost`): as many gated pairs as possible, of
  least total cost;
* updater    -- per-model (extended) Kalman update in Joseph form with the
  candidate's measurement: (position, radial velocity) for a Doppler-only
  candidate, linearised at each model's own prediction, H_vr = [(v - (u . v) u)^T
  / rho, u^T, 0], so the range-rate curvature r'' = |v_perp|^2 / r, which carries
  the miss distance, reaches the state; (position, velocity) for a
  least-squares candidate. The Doppler's variance carries the second moment of
  the linearisation's quadratic remainder
  (:func:`~doa_daemon.pipeline.kalman.radial_second_order`), counted over the
  updates it persists (:func:`_memory`), and the position covariance is taken
  about the prediction's line of sight, not the measured one (:func:`_decorrelate`):
  without either the filter grows optimistic as the cross-range uncertainty grows.
  A model whose NIS exceeds chi2(model_gate_probability, dof) coasts unless it is
  the most probable one (the authors' per-model gate); mode probabilities in the
  log domain; hits, consecutive misses;
* unresolved -- a track that missed may take a candidate whose box explains it,
  as the measurement "the object is somewhere in this box" (:func:`_unresolved`):
  two balls within DBSCAN's eps give one cluster between their tracks, and both
  keep their ids instead of a third track starting;
* deleter    -- a track with ``delete_misses`` consecutive misses is freed, and
  remembered for ``reidentify_s`` after its last update;
* excluder   -- an unassigned candidate whose position lies inside the exclusion
  gate of a track that missed, or the association gate of one that took another
  candidate, is taken for that track's object (a rare gate miss, a stray point
  in its cluster, its points split into two clusters) and starts no track
  (:func:`_excluder`);
* re-identifier -- an unassigned candidate inside the gate of a remembered track's
  prediction continues it with its id (:func:`_reidentifier`): a ball that gives no
  cluster for a few frames, or leaves the view while the vehicle tilts, keeps its
  identity;
* initiator  -- every other candidate starts a track with a new id (a second
  cluster of the same ball in its first frame excepted); the pos/vel covariance
  is the candidate's R (the initial estimate *is* the measurement), CA's
  acceleration starts at zero with ``init_acc_var_m2ps4``.

The candidates' position covariance is scaled, across and along the line of
sight, by factors >= 1 the tracker estimates from its innovations
(:func:`_learn_noise`, covariance matching): a radar noisier in angle than
``detection.angle_std_rad`` says is then trusted less, one as configured is not
touched (the configured noise is a floor).

Then the output, through the SAFE gate: when the winner's probability is at
least ``safe_dominance`` and the drift bound B of
:func:`~doa_daemon.pipeline.imm.safe_bound` on (x, y, z, vx, vy, vz) is at most
``safe_bound_m``, the winning model's posterior (mean and covariance, as the
authors' winner-takes-all output); otherwise the moment-matched mixture, whose
covariance includes the spread of the model means. The mixture is the right
posterior while the models disagree; once one model dominates and B certifies
that dropping the others moves the estimate by at most ``safe_bound_m``, the
mixture's covariance would only add the rivals' share and spread (a CA model
kept at 5-15 % by the transition prior made a straight target's output 10-20 %
underconfident in the NEES test), so the winner's own covariance is reported.

Time: dt = t_s - (previous frame's t_s). A frame with dt <= 0 (duplicate or out
of order) or a non-finite t_s is counted and ignored; dt > ``max_dt_s`` deletes
all tracks (counted as a reset) instead of predicting absurdly far. Lost frames
simply make dt longer; a received frame without a candidate for a track is a miss.

Numerics: covariances are symmetrised, updated in Joseph form, factorised
after a ridge; non-finite or non-positive-definite candidates are counted and
dropped at the boundary, and a track whose state would go non-finite or whose
output covariance is not positive definite is dropped and counted, so no NaN
ever leaves the tracker.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref

from doa_daemon.config import Config, DetectionConfig, TrackerConfig
from doa_daemon.pipeline.assignment import AssignmentWork, solve_assignment
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.imm import (
    mix,
    mixture_mean,
    mode_posterior,
    safe_bound,
    second_moment,
    winner,
)
from doa_daemon.pipeline.kalman import (
    LOG_2PI,
    MODEL_CA,
    MODEL_CV,
    MODEL_DIMS,
    N_MEAS,
    N_RADIAL,
    N_STATE,
    cholesky,
    innovation,
    joseph_update,
    line_of_sight,
    linear_measurement,
    predict,
    radial_measurement,
    radial_second_order,
)
from doa_daemon.pipeline.latency import StageTimes

__all__ = [
    "COUNTER_NAMES",
    "STATUS_CONFIRMED",
    "STATUS_FREE",
    "STATUS_TENTATIVE",
    "Tracker",
    "TrackerCounters",
    "Tracks",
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
_C = {name: i for i, name in enumerate(COUNTER_NAMES)}
C_FRAMES = _C["frames"]
C_OUT_OF_ORDER = _C["frames_out_of_order"]
C_BAD_TIME = _C["frames_bad_time"]
C_RESETS = _C["resets"]
C_CAND_REJECTED = _C["candidates_rejected"]
C_CAND_OVERFLOW = _C["candidates_overflow"]
C_GATED_OUT = _C["gated_out"]
C_CREATED = _C["tracks_created"]
C_DELETED = _C["tracks_deleted"]
C_DROPPED = _C["tracks_dropped_numeric"]
C_FULL = _C["tracks_full"]
C_SAFE_WINNER = _C["safe_winner_outputs"]
C_EXCLUDED = _C["initiations_excluded"]
C_REIDENTIFIED = _C["tracks_reidentified"]
C_UNRESOLVED = _C["unresolved_updates"]
C_DOPPLER = _C["doppler_updates"]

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
        return int(self._values[_C[name]])

    def __getattr__(self, name: str) -> int:
        try:
            return int(self._values[_C[name]])
        except KeyError:
            raise AttributeError(name) from None

    def as_dict(self) -> dict[str, int]:
        return {name: int(self._values[i]) for i, name in enumerate(COUNTER_NAMES)}

    def __repr__(self) -> str:
        return f"TrackerCounters({self.as_dict()})"


# ------------------------------------------------------------------ kernels
# The seams below take the tracker's arrays as one StructRef ``st`` (fields:
# :data:`_STATE_FIELDS`). Numba's dispatcher and its reference counting cost
# about 30-130 ns per array crossing a call boundary; with some 50 arrays per
# frame that was 4 us of pure overhead on an empty frame (a tenth of the stage
# budget), against 0.9 us for one struct. The maths (kalman, imm, assignment)
# takes plain arrays.
_STATE_FIELDS = (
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


class _TrackerState(structref.StructRefProxy):
    """The tracker's arrays, in :data:`_STATE_FIELDS` order (shared with the owner)."""

    def __new__(cls, *arrays):
        # Numba's own proxy constructor is an uncached njit: 1.5-2.5 s of compiling
        # at every start. This one is cached like every other kernel.
        return _new_tracker_state(*arrays)


structref.define_proxy(_TrackerState, _TrackerStateType, list(_STATE_FIELDS))


@numba.njit(cache=True)
def _new_tracker_state(*arrays):
    return _TrackerState(*arrays)


@numba.njit(cache=True)
def _copy1(dst, src):
    """dst[:] = src, as a loop: an array-to-array slice assignment costs seconds of
    Numba compile time per process (not per use)."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@numba.njit(cache=True)
def _copy2(dst, src):
    """dst[:, :] = src for the leading dst.shape of src, as loops (see :func:`_copy1`)."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@numba.njit(cache=True)
def _copy3(dst, src):
    """dst[:, :, :] = src, as loops (see :func:`_copy1`)."""
    for i in range(dst.shape[0]):
        _copy2(dst[i], src[i])


@numba.njit(cache=True)
def _all_finite(a) -> bool:
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


@numba.njit(cache=True)
def _free_track(st, k):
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
def _cross_range_basis(p, origin, e) -> bool:
    """e[0], e[1]: an orthonormal basis normal to the line of sight from origin to p."""
    rho, u0, u1, u2 = line_of_sight(origin, p)
    if rho == 0.0:
        return False
    # e0 = u x (0, 0, 1) unless u is (nearly) vertical, then u x (1, 0, 0)
    a0, a1, a2 = u1, -u0, 0.0
    if a0 * a0 + a1 * a1 < 1e-6:
        a0, a1, a2 = 0.0, u2, -u1
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e[0, 0], e[0, 1], e[0, 2] = a0 / na, a1 / na, a2 / na
    e[1, 0] = u1 * e[0, 2] - u2 * e[0, 1]
    e[1, 1] = u2 * e[0, 0] - u0 * e[0, 2]
    e[1, 2] = u0 * e[0, 1] - u1 * e[0, 0]
    return True


@numba.njit(cache=True)
def _project2(A, e, out):
    """out (2, 2) = e A e^T for the leading 3 x 3 of A."""
    for i in range(2):
        for j in range(2):
            s = 0.0
            for r in range(3):
                for c in range(3):
                    s += e[i, r] * A[r, c] * e[j, c]
            out[i, j] = s


@numba.njit(cache=True)
def _widen(R, z, origin, extra_cross, extra_along, work):
    """R[:3, :3] += extra_cross Pi R Pi + extra_along (u^T R u) u u^T, u the line of sight
    to z and Pi = I - u u^T.

    Pi R Pi = e^T (e R e^T) e with e the cross-range basis; ``work`` (6, 6) scratch
    (rows 0-1: e, rows 2-3: e R e^T).
    """
    e = work[:2, :3]
    if not _cross_range_basis(z, origin, e):
        return
    c = work[2:4, :2]
    _project2(R, e, c)
    _, u0, u1, u2 = line_of_sight(origin, z)
    u = (u0, u1, u2)
    along = 0.0
    for r in range(3):
        for col in range(3):
            along += u[r] * R[r, col] * u[col]
    for r in range(3):
        for col in range(3):
            s = 0.0
            for i in range(2):
                for j in range(2):
                    s += e[i, r] * c[i, j] * e[j, col]
            R[r, col] += extra_cross * s + extra_along * along * u[r] * u[col]


@numba.njit(cache=True)
def _learn_noise(st, k, z, cov, origin, t_s):
    """One sample of each position noise scale from track k's position innovation.

    Covariance matching (Mehra, "Approaches to adaptive filtering", IEEE TAC 17(5),
    1972): across the line of sight (basis e), the innovation nu_c = e (z - x_pred)
    has E[nu_c nu_c^T] = e P_pred e^T + kappa C with C = e R e^T, R the candidate's
    own (configured) covariance, so

        kappa_hat = (nu_c^T C^-1 nu_c - tr(C^-1 e P_pred e^T)) / 2

    is an unbiased sample of kappa, the factor by which the radar's cross-range
    noise exceeds the configured one; along the line of sight u likewise,
    ((u . nu)^2 - u^T P_pred u) / u^T R u. (The along-range factor matters once
    the angles are noisier than configured: the detector's converted measurement
    puts an angle-noise term r sigma_a^2 along the range.) Their running means
    (weight 1 / ``cross_range_noise_window``) are the estimates; the scales in
    force are those, clipped to [1, ``max_cross_range_noise_scale``]: the
    configured noise is a floor, so the tracker can only become less confident
    than configured. Tracks with fewer than NOISE_SETTLE_HITS hits do not count
    (their prediction is still the initial prior's). The estimate is the radar's as
    the tracks of the last ``noise_memory_s`` showed it: without a sample for that
    long it is forgotten (:func:`_forget_noise`).
    """
    w = st.fparams[P_NOISE_WEIGHT]
    if not w > 0.0 or st.hits[k] < st.iparams[I_NOISE_SETTLE]:
        return
    work = st.A6
    e = work[:2, :3]
    if not _cross_range_basis(z, origin, e):
        return
    c = work[2:4, :2]
    cp = work[4:6, :2]
    _project2(cov, e, c)
    _project2(st.P_pred[k], e, cp)
    det = c[0, 0] * c[1, 1] - c[0, 1] * c[1, 0]
    if not det > 0.0:
        return
    n0 = 0.0
    n1 = 0.0
    x = st.x_pred[k]
    _, u0, u1, u2 = line_of_sight(origin, z)
    u = (u0, u1, u2)
    na = 0.0
    ra = 0.0
    pa = 0.0
    for r in range(3):
        n0 += e[0, r] * (z[r] - x[r])
        n1 += e[1, r] * (z[r] - x[r])
        na += u[r] * (z[r] - x[r])
        for col in range(3):
            ra += u[r] * cov[r, col] * u[col]
            pa += u[r] * st.P_pred[k][r, col] * u[col]
    # C^-1 = [[c11, -c01], [-c10, c00]] / det
    nis = (c[1, 1] * n0 * n0 - (c[0, 1] + c[1, 0]) * n0 * n1 + c[0, 0] * n1 * n1) / det
    tr = (c[1, 1] * cp[0, 0] - c[0, 1] * cp[1, 0] - c[1, 0] * cp[0, 1] + c[0, 0] * cp[1, 1]) / det
    sample = 0.5 * (nis - tr)
    sample_along = (na * na - pa) / ra if ra > 0.0 else math.nan
    top = st.fparams[P_NOISE_MAX]
    if math.isfinite(sample) or math.isfinite(sample_along):
        st.noise[NOISE_T_LAST] = t_s
    if math.isfinite(sample):
        est = (1.0 - w) * st.noise[NOISE_ESTIMATE] + w * sample
        st.noise[NOISE_ESTIMATE] = est
        st.noise[NOISE_SCALE] = min(max(est, 1.0), top)
    if math.isfinite(sample_along):
        est = (1.0 - w) * st.noise[NOISE_ESTIMATE_ALONG] + w * sample_along
        st.noise[NOISE_ESTIMATE_ALONG] = est
        st.noise[NOISE_SCALE_ALONG] = min(max(est, 1.0), top)


@numba.njit(cache=True)
def _forget_noise(st, t_s):
    """Forget the noise scales' estimate after ``noise_memory_s`` without a sample.

    The scales describe the radar as recent tracks showed it. Kept for ever they
    carry one episode into the next: innovations of static scatterers that a stale
    ego pose made look like moving tracks had put them at 1.9 and 3.7 in a flight
    against real PX4, and a ball thrown 8 s later was tracked with covariances two
    to four times too wide. After a quiet spell the tracker is as configured again,
    exactly as a fresh one.
    """
    t_last = st.noise[NOISE_T_LAST]
    if math.isfinite(t_last) and t_s - t_last > st.fparams[P_NOISE_MEMORY]:
        st.noise[NOISE_SCALE] = 1.0
        st.noise[NOISE_ESTIMATE] = 1.0
        st.noise[NOISE_SCALE_ALONG] = 1.0
        st.noise[NOISE_ESTIMATE_ALONG] = 1.0
        st.noise[NOISE_T_LAST] = math.nan


@numba.njit(cache=True)
def _accept_candidates(st, meas, cov, full, vr, vr_var, origin, box_min, box_max, doppler,
                       n) -> int:
    """Boundary check: finite z and a positive definite R (no ridge); returns the valid count.

    With the detector's candidates (``doppler``), also a finite radial velocity of
    positive finite variance and a finite box. The symmetrised R of the m-th
    accepted candidate goes to st.R[m], its row to st.valid[m], its radial
    velocity, variance and least-squares flag to st.vr[m], st.vr_var[m],
    st.full[m] (without the Doppler every candidate counts as a full (position,
    velocity) measurement), its box's centre and squared half-widths to
    st.box_c[m], st.box_w2[m]; a rejected candidate is counted. With the
    detector's candidates, the position covariance across the line of sight is
    and along it are scaled by the noise scales (:func:`_learn_noise`).
    """
    R, L = st.R, st.L
    n_valid = 0
    for j in range(n):
        ok = _all_finite(meas[j]) and _all_finite(cov[j])
        if ok and doppler:
            ok = (math.isfinite(vr[j]) and math.isfinite(vr_var[j]) and vr_var[j] > 0.0
                  and _all_finite(box_min[j]) and _all_finite(box_max[j]))
        if ok:
            for r in range(N_MEAS):
                for c in range(N_MEAS):
                    R[n_valid, r, c] = 0.5 * cov[j, r, c] + 0.5 * cov[j, c, r]
            ok = cholesky(R[n_valid], N_MEAS, 0.0, L)   # strictly positive definite
        if ok and doppler and (st.noise[NOISE_SCALE] > 1.0 or st.noise[NOISE_SCALE_ALONG] > 1.0):
            _widen(R[n_valid], meas[j], origin, st.noise[NOISE_SCALE] - 1.0,
                   st.noise[NOISE_SCALE_ALONG] - 1.0, st.Hxx)
        if ok:
            st.valid[n_valid] = j
            st.vr[n_valid] = vr[j] if doppler else 0.0
            st.vr_var[n_valid] = vr_var[j] if doppler else 0.0
            st.full[n_valid] = full[j] or not doppler
            for i in range(3):
                st.box_c[n_valid, i] = 0.5 * (box_min[j, i] + box_max[j, i]) if doppler else 0.0
                st.box_w2[n_valid, i] = (0.25 * (box_max[j, i] - box_min[j, i]) ** 2
                                         if doppler else 0.0)
            n_valid += 1
        else:
            st.counters[C_CAND_REJECTED] += 1
    return n_valid


@numba.njit(cache=True)
def _decorrelate(st, x, z, mc, origin):
    """st.Rp = candidate mc's position covariance turned from its measured line of sight
    to x's (the prediction's): Q R Q^T, Q the rotation taking one onto the other.

    The detector states R at the measured angles (its converted measurement's
    covariance given the measurement). Its thin direction, the range, then lies
    along the measured line of sight, which errs by the very angle error R
    describes: R is correlated with the error, and a filter fed it grows
    optimistic as the angle noise grows (mean NEES / dof 2.6 at 0.1 rad, 3.6 at
    0.26 rad in the straight-target test, position alone). Taken about the
    prediction, which the current error does not know, the covariance is
    decorrelated, as in Bordonaro, Willett and Bar-Shalom, "Decorrelated unbiased
    converted measurement Kalman filter", IEEE TAES 50(2), 2014 (who evaluate the
    conversion at the prediction; turning the stated R is the same for a
    covariance whose shape is the range's and the angles' about the line of sight).
    """
    R = st.R[mc]
    na, a0, a1, a2 = line_of_sight(origin, z)
    nb, b0, b1, b2 = line_of_sight(origin, x)
    for i in range(3):
        for j in range(3):
            st.Rp[i, j] = R[i, j]
    if na == 0.0 or nb == 0.0:
        return
    c = a0 * b0 + a1 * b1 + a2 * b2
    if not c > -0.5:                 # more than 120 deg apart: not the same object's R
        return
    v0, v1, v2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    f = 1.0 / (1.0 + c)
    Q = st.Qrot                      # Rodrigues: I + [v]x + [v]x^2 / (1 + c)
    Q[0, 0] = 1.0 - f * (v1 * v1 + v2 * v2)
    Q[1, 1] = 1.0 - f * (v0 * v0 + v2 * v2)
    Q[2, 2] = 1.0 - f * (v0 * v0 + v1 * v1)
    Q[0, 1] = -v2 + f * v0 * v1
    Q[1, 0] = v2 + f * v0 * v1
    Q[0, 2] = v1 + f * v0 * v2
    Q[2, 0] = -v1 + f * v0 * v2
    Q[1, 2] = -v0 + f * v1 * v2
    Q[2, 1] = v0 + f * v1 * v2
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                for l in range(3):
                    acc += Q[i, k] * R[k, l] * Q[j, l]
            st.Rp[i, j] = acc
    for i in range(3):
        for j in range(i + 1, 3):
            m = 0.5 * (st.Rp[i, j] + st.Rp[j, i])
            st.Rp[i, j] = m
            st.Rp[j, i] = m


@numba.njit(cache=True)
def _measurement(st, x, P, z_in, mc, kind, origin, persist=1.0) -> bool:
    """z, h(x), H, R of candidate mc (valid index; z_in its meas row) at x ~ (x, P) in
    st.z, st.hx, st.H, st.Rm for the measurement ``kind``; False if it is undefined.

    The radial velocity's variance carries the second moment of the linearisation's
    quadratic remainder (:func:`~doa_daemon.pipeline.kalman.radial_second_order`).
    KIND_BOX: the object is somewhere in the candidate's box, z = its centre and
    R = R_pos + diag(w^2 / 3), w the half-widths (a uniform spread over the box).
    With the detector's candidates the position covariance is taken about x's line
    of sight (:func:`_decorrelate`).
    """
    m = KIND_DIMS[kind]
    remainder = 0.0
    if st.flags[FLAG_DOPPLER]:
        _decorrelate(st, x, z_in, mc, origin)
    else:
        _copy2(st.Rp, st.R[mc])
    if kind == KIND_PR:
        if not radial_measurement(x, origin, st.hx, st.H):
            return False
        mean2, var2 = radial_second_order(x, P, origin, st.Hxx, st.A6)
        remainder = (mean2 * mean2 + var2) * _memory(st, x, P, origin, persist)
    else:
        linear_measurement(x, m, st.hx, st.H)
    R = st.R[mc]
    for i in range(m):
        for j in range(m):
            if i < 3 and j < 3:
                st.Rm[i, j] = st.Rp[i, j]
            else:
                st.Rm[i, j] = R[i, j] if kind == KIND_PV else 0.0
    for i in range(min(m, 3) if kind == KIND_PR else m):
        st.z[i] = z_in[i]
    if kind == KIND_BOX:
        for i in range(3):
            st.z[i] = st.box_c[mc, i]
            st.Rm[i, i] += st.box_w2[mc, i] / 3.0
    if kind == KIND_PR:
        st.z[3] = st.vr[mc]
        st.Rm[3, 3] = st.vr_var[mc] + remainder
    return True


@numba.njit(cache=True)
def _persistence(st, hits) -> float:
    """The most updates a track's linearisation remainder can persist over: its hits
    and this one (see :func:`_memory`)."""
    return float(hits + 1)


@numba.njit(cache=True)
def _memory(st, x, P, origin, most) -> float:
    """The updates over which the linearisation remainder of the Doppler is counted.

    The remainder e^T Hxx e / 2 is a function of the estimation error e, which
    changes little from one 10 ms frame to the next: to the filter it is a bias,
    not white noise. A bias b repeated over N updates averages to b, while N
    independent errors of variance b^2 would average to b^2 / N; counting it as
    N b^2 per update keeps the average honest. The error is an average over the
    measurements the filter currently remembers, about N = tr(Pi R Pi) /
    tr(Pi P Pi) of them across the line of sight (R the position measurement's,
    P the prediction's covariance), and it decorrelates over as many updates;
    never more than the track's own (``most``), never less than one. (Counted as
    white, the Doppler made the straight-target test's mean NEES / dof 1.2 at
    0.1 rad of angle noise and 5.6 at 0.2 rad.)
    """
    e = st.Qrot                     # scratch: rows 0-1 the cross-range basis at x
    if not _cross_range_basis(x, origin, e):
        return 1.0
    tr_r = 0.0
    tr_p = 0.0
    for i in range(2):
        for r in range(3):
            for c in range(3):
                tr_r += e[i, r] * st.Rp[r, c] * e[i, c]
                tr_p += e[i, r] * P[r, c] * e[i, c]
    if not (tr_p > 0.0 and tr_r > 0.0):
        return most
    return min(max(tr_r / tr_p, 1.0), most)


@numba.njit(cache=True)
def _predict_models(st, xs, Ps, mu, c, dt, xs_out, Ps_out, x_fused, P_fused):
    """Interaction and CV/CA prediction by dt of (xs, Ps, mu) into (xs_out, Ps_out), c
    the predicted mode probabilities; the fused mean (9) and pos/vel covariance (6, 6)
    with the spread of the means, which association gates on."""
    fp = st.fparams
    x0, P0 = st.x0, st.P0
    mix(xs, Ps, mu, st.trans, st.dims, c, x0, P0)
    for m in range(N_MODELS):
        predict(m, x0[m], P0[m], dt, fp[P_Q_CV] if m == MODEL_CV else fp[P_Q_CA])
        _copy1(xs_out[m], x0[m])
        _copy2(Ps_out[m], P0[m])
    mixture_mean(xs_out, c, N_STATE, x_fused)
    second_moment(xs_out, Ps_out, c, x_fused, N_MEAS, P_fused)


@numba.njit(cache=True)
def _predictor(st, n_rows, dt):
    """Interaction and prediction of every active track to the frame time (c in st.c_pred,
    the fused prediction in st.x_pred, st.P_pred)."""
    for a in range(n_rows):
        k = st.rows[a]
        _predict_models(st, st.xs[k], st.Ps[k], st.mu[k], st.c_pred[k], dt, st.xs[k],
                        st.Ps[k], st.x_pred[k], st.P_pred[k])


@numba.njit(cache=True)
def _pair_cost(st, x_pred, P_pred, meas, mc, kind, origin, exclude_gate,
               persist) -> tuple[float, float]:
    """(d^2, d^2 + ln|S|) of candidate mc against a fused prediction; (inf, inf) outside
    the exclusion gate (an exact pre-gate on the position marginal saves the solve)."""
    ridge = st.fparams[P_RIDGE]
    z, R = meas[st.valid[mc]], st.R[mc]
    # d^2 >= d^2 of the position marginal >= |nu_p|^2 / lambda_max(S_pp) >= |nu_p|^2 / tr(S_pp)
    nu2 = 0.0
    trace_s = 3.0 * ridge
    for i in range(3):
        nu2 += (z[i] - x_pred[i]) ** 2
        trace_s += P_pred[i, i] + R[i, i]
    if nu2 > exclude_gate * trace_s:
        return math.inf, math.inf
    if not _measurement(st, x_pred, P_pred, z, mc, kind, origin, persist):
        return math.inf, math.inf
    ok, d2, log_det = innovation(x_pred, P_pred, st.z, st.hx, st.H, st.Rm, KIND_DIMS[kind],
                                 N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
    if not ok:
        return math.inf, math.inf
    return d2, d2 + log_det


@numba.njit(cache=True)
def _missed_cost(cost, n_rows, n_cols) -> float:
    """The cost of leaving a row unassigned: above any assignment with one pair less.

    With c_min <= every finite pair cost <= c_max, k + 1 pairs cost at most
    (k + 1) c_max and k pairs at least k c_min, so M = c_max + n_rows (c_max - c_min)
    + 1 makes the assignment take as many gated pairs as it can and, among those,
    the least total cost (the usual GNN with gates).
    """
    lo = math.inf
    hi = -math.inf
    for a in range(n_rows):
        for m in range(n_cols):
            c = cost[a, m]
            if c < math.inf:
                lo = min(lo, c)
                hi = max(hi, c)
    if hi == -math.inf:
        return 0.0
    return hi + n_rows * (hi - lo) + 1.0


@numba.njit(cache=True)
def _assign(st, n_rows, n_cols, out):
    """Least-cost assignment of rows to the first n_cols columns of st.cost, each row with
    its own "missed" column; out[a] = the column of row a or -1."""
    cost = st.cost
    miss = _missed_cost(cost, n_rows, n_cols)
    for a in range(n_rows):
        for b in range(n_rows):
            cost[a, n_cols + b] = miss if a == b else math.inf
        out[a] = -1
    if n_cols == 0:
        return
    if not solve_assignment(cost, n_rows, n_cols + n_rows, st.col4row, st.row4col, st.u,
                            st.v, st.shortest, st.path, st.scanned_rows, st.scanned_cols,
                            st.remaining):
        return  # cannot happen: every row has its finite "missed" column
    for a in range(n_rows):
        col = st.col4row[a]
        if col < n_cols and cost[a, col] < math.inf:
            out[a] = col


@numba.njit(cache=True)
def _associator(st, meas, n_rows, n_valid, kind, origin):
    """GNN: gated costs d^2 + ln|S| and the optimal assignment.

    Row a (track st.rows[a]) gets st.cand_of_row[a] = the index m of its candidate
    in the valid list, or -1 (missed); st.taken[m] marks assigned candidates;
    st.d2[a, m] keeps every d^2 within the exclusion gate for :func:`_excluder`.
    """
    m_dim = KIND_DIMS[kind]
    gate = st.gates[G_ASSOC, m_dim]
    exclude = st.gates[G_EXCLUDE, m_dim]
    cost = st.cost
    for m in range(n_valid):
        st.taken[m] = False
        st.excluded[m] = False
    for a in range(n_rows):
        st.cand_of_row[a] = -1
    if n_rows == 0:
        return
    for a in range(n_rows):
        k = st.rows[a]
        for m in range(n_valid):
            d2, c = _pair_cost(st, st.x_pred[k], st.P_pred[k], meas, m, kind, origin, exclude,
                               _persistence(st, st.hits[k]))
            st.d2[a, m] = d2
            cost[a, m] = c if d2 <= gate else math.inf
    for m in range(n_valid):
        inside = False
        for a in range(n_rows):
            if cost[a, m] < math.inf:
                inside = True
                break
        if not inside:
            st.counters[C_GATED_OUT] += 1
    _assign(st, n_rows, n_valid, st.cand_of_row)
    for a in range(n_rows):
        if st.cand_of_row[a] >= 0:
            st.taken[st.cand_of_row[a]] = True


@numba.njit(cache=True)
def _excluder(st, meas, n_rows, n_valid, origin):
    """Mark the unassigned candidates that are a live track's object seen again
    (st.excluded): they start no track.

    Position alone decides (3 dof, the fused prediction): a cluster that took in a
    stray point keeps its centroid but not its mean Doppler, and it is still the
    same ball. Against a track that missed this frame the exclusion gate applies
    (a rare gate miss of its object); against one that took a candidate, the
    association gate (its object split into two clusters, which angle noise does
    to a small ball's few points). A second ball closer than that to a track is
    not told apart from it by position anyway.
    """
    exclude = st.gates[G_EXCLUDE, 3]
    split = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    for m in range(n_valid):
        if st.taken[m] or st.excluded[m]:
            continue
        for a in range(n_rows):
            k = st.rows[a]
            if st.status[k] == STATUS_FREE:
                continue
            if not st.d2[a, m] < math.inf:        # beyond the pre-gate of every kind
                continue
            _measurement(st, st.x_pred[k], st.P_pred[k], meas[st.valid[m]], m, KIND_P,
                         origin)
            ok, d2, _ = innovation(st.x_pred[k], st.P_pred[k], st.z, st.hx, st.H, st.Rm, 3,
                                   N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
            if ok and d2 <= (exclude if st.cand_of_row[a] < 0 else split):
                st.excluded[m] = True
                st.counters[C_EXCLUDED] += 1
                break


@numba.njit(cache=True)
def _split_of_new(st, meas, m, n_new, origin) -> bool:
    """Whether candidate m lies inside the association gate (position, 3 dof) of a
    candidate that started a track in this frame (st.open[:n_new]): the first frame of
    a ball split into two clusters."""
    gate = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    z = meas[st.valid[m]]
    for i in range(n_new):
        first = st.open[i]
        zf = meas[st.valid[first]]
        _measurement(st, zf, st.R[first], z, m, KIND_P, origin)
        ok, d2, _ = innovation(zf, st.R[first], st.z, st.hx, st.H, st.Rm, 3, 3, ridge, st.nu,
                               st.PHt, st.S, st.L, st.y)
        if ok and d2 <= gate:
            return True
    return False


@numba.njit(cache=True)
def _updater(st, k, z_in, mc, kind, origin) -> bool:
    """IMM update of track k with candidate mc (z_in its meas row); False if numerics failed.

    The measurement ``kind``: (position, radial velocity) for a Doppler-only
    candidate, linearised at each model's own prediction (position alone if the
    line of sight is undefined for a model); (position, velocity) for a
    least-squares one or without the Doppler; the box for an unresolved
    cluster (:func:`_unresolved`). Every model's likelihood enters the mode
    probabilities; a model whose NIS is beyond the per-model gate keeps its
    prediction unless it is the most probable one (so at least one model always
    takes the measurement).
    """
    fp = st.fparams
    log_lik = st.log_lik
    if kind == KIND_PR:
        for m in range(N_MODELS):
            if not radial_measurement(st.xs[k, m], origin, st.hx, st.H):
                kind = KIND_P
    m_dim = KIND_DIMS[kind]
    best = winner(st.c_pred[k])
    for m in range(N_MODELS):
        x, P = st.xs[k, m], st.Ps[k, m]
        n = st.dims[m]
        _measurement(st, x, P, z_in, mc, kind, origin, _persistence(st, st.hits[k]))
        ok, nis, log_det = innovation(x, P, st.z, st.hx, st.H, st.Rm, m_dim, n, fp[P_RIDGE],
                                      st.nu, st.PHt, st.S, st.L, st.y)
        if not ok:
            log_lik[m] = -math.inf
            continue
        log_lik[m] = -0.5 * (nis + log_det + m_dim * LOG_2PI)
        if nis <= st.gates[G_MODEL, m_dim] or m == best:
            joseph_update(x, P, st.nu, st.H, st.Rm, st.L, st.PHt, m_dim, n, st.K, st.KR, st.T)
            if kind == KIND_PR:
                st.counters[C_DOPPLER] += 1
    return mode_posterior(st.c_pred[k], log_lik, st.mu[k])


@numba.njit(cache=True)
def _kind(st, mc) -> int:
    """The update's measurement for candidate mc: (p, v) if least squares, else (p, v_r)."""
    return KIND_PV if st.full[mc] else KIND_PR


@numba.njit(cache=True)
def _unresolved(st, t_s, meas, n_rows, n_valid, origin):
    """Update each track that missed with an unassigned candidate whose box explains it.

    Two balls closer than DBSCAN's eps give one cluster between their tracks,
    outside both gates: without this, both tracks would coast to deletion and the
    merged cluster would start a third track. A track that missed takes, of the
    candidates, the one of least d^2 (3 dof) within the association
    gate as the measurement "the object is in this box" (KIND_BOX: the box's
    centre, R_pos plus the box's uniform spread), an unresolved measurement in
    the sense of Daum and Fitzgerald, "The importance of resolution in multiple
    target tracking", SPIE 2235, 1994. Several tracks may share one, including
    one that another track took (that track's ball and this one's are in the same
    cluster); a shared candidate starts no track (st.excluded). The row's
    numerical health goes to st.row_ok[a].
    """
    gate = st.gates[G_ASSOC, 3]
    ridge = st.fparams[P_RIDGE]
    for a in range(n_rows):
        k = st.rows[a]
        if st.cand_of_row[a] >= 0 or st.status[k] == STATUS_FREE:
            continue
        best = -1
        best_d2 = math.inf
        for m in range(n_valid):
            _measurement(st, st.x_pred[k], st.P_pred[k], meas[st.valid[m]], m, KIND_BOX,
                         origin)
            ok, d2, _ = innovation(st.x_pred[k], st.P_pred[k], st.z, st.hx, st.H, st.Rm, 3,
                                   N_MEAS, ridge, st.nu, st.PHt, st.S, st.L, st.y)
            if ok and d2 <= gate and d2 < best_d2:
                best = m
                best_d2 = d2
        if best < 0:
            continue
        st.excluded[best] = True
        st.cand_of_row[a] = best
        st.row_ok[a] = _updater(st, k, meas[st.valid[best]], best, KIND_BOX, origin)
        _confirm_hit(st, k, t_s)
        st.counters[C_UNRESOLVED] += 1


@numba.njit(cache=True)
def _initiator(st, k, t_s, z, R):
    """Start track k from measurement z with covariance R (pos/vel) and the next id."""
    fp = st.fparams
    st.xs[k, :, :] = 0.0
    st.Ps[k, :, :, :] = 0.0
    for m in range(N_MODELS):
        for r in range(N_MEAS):
            st.xs[k, m, r] = z[r]
            for c in range(N_MEAS):
                st.Ps[k, m, r, c] = R[r, c]
        st.mu[k, m] = fp[P_INIT_MU + m]
    for i in range(3):
        st.Ps[k, MODEL_CA, N_MEAS + i, N_MEAS + i] = fp[P_INIT_ACC_VAR + i]
    st.track_id[k] = st.next_id[0]
    st.next_id[0] += 1
    st.hits[k] = 1
    st.misses[k] = 0
    st.last_update_s[k] = t_s
    confirmed = st.hits[k] >= st.iparams[I_CONFIRM_HITS]
    st.status[k] = STATUS_CONFIRMED if confirmed else STATUS_TENTATIVE
    st.counters[C_CREATED] += 1


@numba.njit(cache=True)
def _output(st, k) -> bool:
    """Fill track k's Tracks row through the SAFE gate; False if not finite or not PD."""
    fp = st.fparams
    xs, Ps, mu, x_out, cov = st.xs[k], st.Ps[k], st.mu[k], st.x_out, st.cov[k]
    w = winner(mu)
    b = safe_bound(xs, Ps, mu, w, N_OUT, fp[P_RIDGE], st.Pbar, st.L, st.d)
    use_winner = mu[w] >= fp[P_SAFE_DOMINANCE] and b <= fp[P_SAFE_BOUND]
    if use_winner:
        for i in range(N_STATE):
            x_out[i] = xs[w, i]
        for i in range(N_OUT):
            for j in range(N_OUT):
                cov[i, j] = Ps[w, i, j]
    else:
        mixture_mean(xs, mu, N_STATE, x_out)
        second_moment(xs, Ps, mu, x_out, N_OUT, cov)
    if not _all_finite(x_out) or not _all_finite(cov):
        return False
    if not cholesky(cov, N_OUT, fp[P_RIDGE], st.L):
        return False
    for i in range(3):
        st.pos[k, i] = x_out[i]
        st.vel[k, i] = x_out[3 + i]
        st.acc[k, i] = x_out[6 + i]
    for m in range(N_MODELS):
        st.mode_prob[k, m] = mu[m]
    st.safe_winner[k] = use_winner
    st.safe_b[k] = b if math.isfinite(b) else -1.0
    if use_winner:
        st.counters[C_SAFE_WINNER] += 1
    return True


@numba.njit(cache=True)
def _remember(st, k, t_s):
    """Keep deleted track k (its states as predicted to t_s) for re-identification.

    The memory holds as many tracks as the tracker; when it is full the entry
    updated longest ago gives way.
    """
    if not st.fparams[P_REID_S] > 0.0:
        return
    e = -1
    for i in range(st.lost_valid.shape[0]):
        if not st.lost_valid[i]:
            e = i
            break
    if e < 0:
        e = 0
        for i in range(1, st.lost_valid.shape[0]):
            if st.lost_last_update_s[i] < st.lost_last_update_s[e]:
                e = i
    st.lost_valid[e] = True
    st.lost_id[e] = st.track_id[k]
    st.lost_status[e] = st.status[k]
    st.lost_hits[e] = st.hits[k]
    st.lost_t[e] = t_s
    st.lost_last_update_s[e] = st.last_update_s[k]
    _copy2(st.lost_xs[e], st.xs[k])
    _copy3(st.lost_Ps[e], st.Ps[k])
    _copy1(st.lost_mu[e], st.mu[k])


@numba.njit(cache=True)
def _forget_all(st):
    for e in range(st.lost_valid.shape[0]):
        st.lost_valid[e] = False


@numba.njit(cache=True)
def _free_slot(st) -> int:
    for k in range(st.status.shape[0]):
        if st.status[k] == STATUS_FREE:
            return k
    return -1


@numba.njit(cache=True)
def _confirm_hit(st, k, t_s):
    st.hits[k] += 1
    st.misses[k] = 0
    st.last_update_s[k] = t_s
    if st.status[k] == STATUS_TENTATIVE and st.hits[k] >= st.iparams[I_CONFIRM_HITS]:
        st.status[k] = STATUS_CONFIRMED


@numba.njit(cache=True)
def _reidentifier(st, t_s, meas, n_valid, kind, origin, doppler):
    """Continue deleted tracks with the open candidates that fall inside their gates.

    Open: neither assigned nor excluded. A remembered track last updated within
    ``reidentify_s`` is predicted (interaction and CV/CA) from the time of its
    states to t_s; the open candidates are assigned to these predictions as to
    live tracks (same costs, same gate), and a matched one restarts the track in
    a free slot with its id, status and hits, updated with the candidate.
    """
    reid = st.fparams[P_REID_S]
    gate = st.gates[G_ASSOC, KIND_DIMS[kind]]
    n_open = 0
    for m in range(n_valid):
        if not (st.taken[m] or st.excluded[m]):
            st.open[n_open] = m
            n_open += 1
    n_lost = 0
    for e in range(st.lost_valid.shape[0]):
        if st.lost_valid[e] and t_s - st.lost_last_update_s[e] > reid:
            st.lost_valid[e] = False
        elif st.lost_valid[e] and st.lost_t[e] < t_s:
            st.lost_rows[n_lost] = e
            n_lost += 1
    if n_open == 0 or n_lost == 0:
        return
    for i in range(n_lost):
        e = st.lost_rows[i]
        _predict_models(st, st.lost_xs[e], st.lost_Ps[e], st.lost_mu[e], st.lost_c[e],
                        t_s - st.lost_t[e], st.lost_xs_pred[e], st.lost_Ps_pred[e],
                        st.lost_x_pred[e], st.lost_P_pred[e])
        for j in range(n_open):
            d2, c = _pair_cost(st, st.lost_x_pred[e], st.lost_P_pred[e], meas, st.open[j],
                               kind, origin, gate, _persistence(st, st.lost_hits[e]))
            st.cost[i, j] = c if d2 <= gate else math.inf
    _assign(st, n_lost, n_open, st.cand_of_row)
    for i in range(n_lost):
        col = st.cand_of_row[i]
        if col < 0:
            continue
        k = _free_slot(st)
        if k < 0:
            st.counters[C_FULL] += 1
            continue
        e = st.lost_rows[i]
        mc = st.open[col]
        st.lost_valid[e] = False
        st.taken[mc] = True
        _copy2(st.xs[k], st.lost_xs_pred[e])
        _copy3(st.Ps[k], st.lost_Ps_pred[e])
        _copy1(st.c_pred[k], st.lost_c[e])
        _copy1(st.mu[k], st.lost_c[e])
        st.track_id[k] = st.lost_id[e]
        st.status[k] = st.lost_status[e]
        st.hits[k] = st.lost_hits[e]
        healthy = _updater(st, k, meas[st.valid[mc]], mc, _kind(st, mc), origin)
        _confirm_hit(st, k, t_s)
        st.counters[C_REIDENTIFIED] += 1
        healthy = (healthy and _all_finite(st.xs[k]) and _all_finite(st.Ps[k])
                   and _all_finite(st.mu[k]))
        if not (healthy and _output(st, k)):
            st.counters[C_DROPPED] += 1
            _free_track(st, k)


@numba.njit(cache=True)
def _frame_dt(st, t_s) -> float:
    """dt since the previous frame; -1 to ignore the frame. Resets on a long gap."""
    counters = st.counters
    if not math.isfinite(t_s):
        counters[C_BAD_TIME] += 1
        return -1.0
    dt = 0.0
    last = st.clock[0]
    if math.isfinite(last):
        dt = t_s - last
        if not dt > 0.0:
            counters[C_OUT_OF_ORDER] += 1
            return -1.0
        if dt > st.fparams[P_MAX_DT]:
            counters[C_RESETS] += 1
            for k in range(st.status.shape[0]):
                if st.status[k] != STATUS_FREE:
                    counters[C_DELETED] += 1
                    _free_track(st, k)
            _forget_all(st)
            dt = 0.0
    st.clock[0] = t_s
    counters[C_FRAMES] += 1
    return dt


@numba.njit(cache=True)
def _tracker_step(t_s, meas, cov_in, full, vr, vr_var, origin, box_min, box_max, doppler,
                  n_in, st):
    """One frame: predict to t_s, associate, update, delete, re-identify, initiate, output."""
    dt = _frame_dt(st, t_s)
    if dt < 0.0:
        return
    counters = st.counters
    st.flags[FLAG_DOPPLER] = doppler
    _forget_noise(st, t_s)
    n = min(n_in, meas.shape[0], st.R.shape[0])
    if n_in > n:
        counters[C_CAND_OVERFLOW] += n_in - n
    n_valid = _accept_candidates(st, meas, cov_in, full, vr, vr_var, origin, box_min, box_max,
                                 doppler, n)
    kind = KIND_PR if doppler else KIND_PV     # what association compares

    n_rows = 0
    for k in range(st.status.shape[0]):
        if st.status[k] != STATUS_FREE:
            st.rows[n_rows] = k
            n_rows += 1
    if n_rows > 0 and dt > 0.0:
        _predictor(st, n_rows, dt)
    _associator(st, meas, n_rows, n_valid, kind, origin)

    for a in range(n_rows):
        k = st.rows[a]
        m = st.cand_of_row[a]
        st.row_ok[a] = True
        if m >= 0:
            if doppler:
                _learn_noise(st, k, meas[st.valid[m]], cov_in[st.valid[m]], origin, t_s)
            st.row_ok[a] = _updater(st, k, meas[st.valid[m]], m, _kind(st, m), origin)
            _confirm_hit(st, k, t_s)
    if doppler:
        _unresolved(st, t_s, meas, n_rows, n_valid, origin)
    for a in range(n_rows):
        k = st.rows[a]
        if st.cand_of_row[a] < 0:
            st.misses[k] += 1
            for q in range(N_MODELS):
                st.mu[k, q] = st.c_pred[k, q]
        healthy = (st.row_ok[a] and _all_finite(st.xs[k]) and _all_finite(st.Ps[k])
                   and _all_finite(st.mu[k]))
        if healthy and st.misses[k] >= st.iparams[I_DELETE_MISSES]:
            counters[C_DELETED] += 1
            _remember(st, k, t_s)
            _free_track(st, k)
        elif not (healthy and _output(st, k)):
            counters[C_DROPPED] += 1
            _free_track(st, k)

    _excluder(st, meas, n_rows, n_valid, origin)
    _reidentifier(st, t_s, meas, n_valid, kind, origin, doppler)

    free = 0
    capacity = st.status.shape[0]
    n_new = 0
    for m in range(n_valid):
        if st.taken[m] or st.excluded[m]:
            continue
        if _split_of_new(st, meas, m, n_new, origin):
            st.excluded[m] = True
            counters[C_EXCLUDED] += 1
            continue
        while free < capacity and st.status[free] != STATUS_FREE:
            free += 1
        if free == capacity:
            counters[C_FULL] += 1
            continue
        _initiator(st, free, t_s, meas[st.valid[m]], st.R[m])
        if not _output(st, free):
            counters[C_DROPPED] += 1
            _free_track(st, free)
        else:
            st.open[n_new] = m
            n_new += 1


# -------------------------------------------------------------------- owner
class Tracker:
    """SAFE-IMM + GNN over ``max_tracks`` preallocated tracks.

    ``tracker.step(t_s, cands, stage_times)`` processes one frame's Candidates
    and returns :attr:`tracks`, updated in place. ``cands`` is detection's
    :class:`~doa_daemon.pipeline.detection.Candidates` or any object with
    ``meas`` (K, 6), ``cov`` (K, 6, 6) float64 arrays and ``count``; with
    ``full_velocity`` (K,) bool, ``radial_velocity_mps``,
    ``radial_velocity_var_mps2`` (K,) and ``radar_origin_ned_m`` (3,) float64 as
    well, the Doppler is applied (module docstring), without them every
    candidate is a (position, velocity) measurement. ``coast(t_s)`` is a frame
    without candidates. Nothing is allocated per frame.
    """

    def __init__(self, cfg: TrackerConfig, *,
                 max_candidates: int = DetectionConfig.max_candidates) -> None:
        if max_candidates < 1:
            raise ValueError(f"max_candidates must be >= 1, got {max_candidates}")
        self.cfg = cfg
        self.max_candidates = max_candidates
        T, K, M = cfg.max_tracks, max_candidates, N_MODELS
        self.tracks = Tracks(T)
        self._counts = np.zeros(len(COUNTER_NAMES), dtype=np.int64)
        self.counters = TrackerCounters(self._counts)
        # model-conditioned state
        self._xs = np.zeros((T, M, N_STATE))
        self._Ps = np.zeros((T, M, N_STATE, N_STATE))
        self._mu = np.zeros((T, M))
        self.safe_bound = np.zeros(T)  # last SAFE bound B per track [m, m/s]; -1 if none
        # parameters: the gates by the measurement's dimension m (1..6)
        self._gates = np.zeros((3, N_MEAS + 1))
        for m in range(1, N_MEAS + 1):
            self._gates[G_ASSOC, m] = chi2_quantile(cfg.association_gate_probability, m)
            self._gates[G_MODEL, m] = chi2_quantile(cfg.model_gate_probability, m)
            self._gates[G_EXCLUDE, m] = max(
                chi2_quantile(cfg.initiation_exclusion_probability, m),
                self._gates[G_ASSOC, m])
        fp = np.zeros(N_FPARAMS)
        fp[P_Q_CV] = cfg.q_cv
        fp[P_Q_CA] = cfg.q_ca
        fp[P_SAFE_BOUND] = cfg.safe_bound_m
        fp[P_SAFE_DOMINANCE] = cfg.safe_dominance
        fp[P_MAX_DT] = cfg.max_dt_s
        fp[P_RIDGE] = cfg.covariance_ridge
        fp[P_REID_S] = cfg.reidentify_s
        window = cfg.cross_range_noise_window
        fp[P_NOISE_WEIGHT] = 1.0 / window if window > 0 else 0.0
        fp[P_NOISE_MAX] = cfg.max_cross_range_noise_scale
        fp[P_NOISE_MEMORY] = cfg.noise_memory_s
        fp[P_INIT_ACC_VAR:P_INIT_ACC_VAR + 3] = cfg.init_acc_var_m2ps4
        fp[P_INIT_MU:P_INIT_MU + M] = cfg.initial_mode_prob
        ip = np.zeros(N_IPARAMS, dtype=np.int64)
        ip[I_CONFIRM_HITS] = cfg.confirm_hits
        ip[I_DELETE_MISSES] = cfg.delete_misses
        ip[I_NOISE_SETTLE] = NOISE_SETTLE_HITS
        self._fparams = fp
        self._iparams = ip
        self._trans = np.array(cfg.transition, dtype=np.float64)
        self._dims = np.array(MODEL_DIMS, dtype=np.int64)
        self._clock = np.full(1, np.nan)
        self._next_id = np.ones(1, dtype=np.int64)
        self._noise = np.ones(N_NOISE)
        self._noise[NOISE_T_LAST] = np.nan
        # the memory of deleted tracks
        self._lost_valid = np.zeros(T, dtype=np.bool_)
        self._lost = {
            "lost_valid": self._lost_valid,
            "lost_id": np.zeros(T, dtype=np.int64),
            "lost_status": np.zeros(T, dtype=np.int8),
            "lost_hits": np.zeros(T, dtype=np.int32),
            "lost_t": np.zeros(T),
            "lost_last_update_s": np.zeros(T),
            "lost_xs": np.zeros((T, M, N_STATE)),
            "lost_Ps": np.zeros((T, M, N_STATE, N_STATE)),
            "lost_mu": np.zeros((T, M)),
        }
        # the inputs the kernel takes when a Candidates object has no Doppler
        self._no_full = np.zeros(K, dtype=np.bool_)
        self._no_vr = np.zeros(K)
        self._no_origin = np.zeros(3)
        self._no_box = np.zeros((K, 3))
        work = AssignmentWork(T, K + T)
        tr = self.tracks
        arrays = {
            "status": tr.status, "track_id": tr.track_id, "pos": tr.pos, "vel": tr.vel,
            "acc": tr.acc, "cov": tr.cov, "mode_prob": tr.mode_prob, "hits": tr.hits,
            "misses": tr.misses, "last_update_s": tr.last_update_s,
            "safe_winner": tr.safe_winner,
            "xs": self._xs, "Ps": self._Ps, "mu": self._mu, "safe_b": self.safe_bound,
            "fparams": fp, "iparams": ip, "gates": self._gates, "trans": self._trans,
            "dims": self._dims, "clock": self._clock, "next_id": self._next_id,
            "counters": self._counts, "noise": self._noise,
            **self._lost,
            "rows": np.zeros(T, dtype=np.int64),
            "c_pred": np.zeros((T, M)),
            "x_pred": np.zeros((T, N_STATE)),
            "P_pred": np.zeros((T, N_MEAS, N_MEAS)),
            "x0": np.zeros((M, N_STATE)),
            "P0": np.zeros((M, N_STATE, N_STATE)),
            "cand_of_row": np.zeros(T, dtype=np.int64),
            "row_ok": np.zeros(T, dtype=np.bool_),
            "log_lik": np.zeros(M),
            "x_out": np.zeros(N_STATE),
            "lost_rows": np.zeros(T, dtype=np.int64),
            "lost_c": np.zeros((T, M)),
            "lost_xs_pred": np.zeros((T, M, N_STATE)),
            "lost_Ps_pred": np.zeros((T, M, N_STATE, N_STATE)),
            "lost_x_pred": np.zeros((T, N_STATE)),
            "lost_P_pred": np.zeros((T, N_MEAS, N_MEAS)),
            "R": np.zeros((K, N_MEAS, N_MEAS)),
            "vr": np.zeros(K),
            "vr_var": np.zeros(K),
            "full": np.zeros(K, dtype=np.bool_),
            "box_c": np.zeros((K, 3)),
            "box_w2": np.zeros((K, 3)),
            "valid": np.zeros(K, dtype=np.int64),
            "taken": np.zeros(K, dtype=np.bool_),
            "excluded": np.zeros(K, dtype=np.bool_),
            "open": np.zeros(K, dtype=np.int64),
            "d2": np.zeros((T, K)),
            "cost": np.zeros((T, K + T)),
            "col4row": work.col4row, "row4col": work.row4col, "u": work.u, "v": work.v,
            "shortest": work.shortest, "path": work.path,
            "scanned_rows": work.scanned_rows, "scanned_cols": work.scanned_cols,
            "remaining": work.remaining,
            "z": np.zeros(N_MEAS),
            "hx": np.zeros(N_MEAS),
            "H": np.zeros((N_MEAS, N_STATE)),
            "Rm": np.zeros((N_MEAS, N_MEAS)),
            "Rp": np.zeros((3, 3)),
            "Qrot": np.zeros((3, 3)),
            "Hxx": np.zeros((N_MEAS, N_MEAS)),
            "A6": np.zeros((N_MEAS, N_MEAS)),
            "PHt": np.zeros((N_STATE, N_MEAS)),
            "nu": np.zeros(N_MEAS),
            "S": np.zeros((N_MEAS, N_MEAS)),
            "L": np.zeros((N_STATE, N_STATE)),
            "y": np.zeros(N_MEAS),
            "K": np.zeros((N_STATE, N_MEAS)),
            "KR": np.zeros((N_STATE, N_MEAS)),
            "T": np.zeros((N_STATE, N_STATE)),
            "Pbar": np.zeros((N_OUT, N_OUT)),
            "d": np.zeros(N_OUT),
            "flags": np.zeros(1, dtype=np.bool_),
        }
        self._state = _TrackerState(*(arrays[name] for name in _STATE_FIELDS))

    @classmethod
    def from_config(cls, cfg: Config) -> Tracker:
        """The tracker for the daemon's configuration (capacity from ``detection``)."""
        return cls(cfg.tracker, max_candidates=cfg.detection.max_candidates)

    @property
    def cross_range_noise_scale(self) -> float:
        """The factor on the candidates' cross-range position variance in force (>= 1):
        how much noisier than configured the radar's angles have shown themselves."""
        return float(self._noise[NOISE_SCALE])

    @property
    def along_range_noise_scale(self) -> float:
        """The factor on the candidates' position variance along the line of sight (>= 1)."""
        return float(self._noise[NOISE_SCALE_ALONG])

    @property
    def association_gate(self) -> float:
        """The association gate of this tracker's measurements with the Doppler (4 dof)."""
        return float(self._gates[G_ASSOC, N_RADIAL])

    def step(self, t_s: float, cands, stage_times: StageTimes | None = None) -> Tracks:
        """Process one frame at ``t_s`` [s, monotonic] with its Candidates; returns the Tracks."""
        t0 = time.perf_counter_ns()
        meas, cov = cands.meas, cands.cov
        if not (_is_contract_array(meas, (N_MEAS,)) and _is_contract_array(cov, (N_MEAS, N_MEAS))):
            raise TypeError("Candidates contract: meas must be C-contiguous float64 (K, 6) "
                            f"and cov float64 (K, 6, 6); got meas {meas.dtype}{meas.shape}, "
                            f"cov {cov.dtype}{cov.shape}")
        full = getattr(cands, "full_velocity", None)
        doppler = full is not None
        if doppler:
            vr, vr_var = cands.radial_velocity_mps, cands.radial_velocity_var_mps2
            origin = cands.radar_origin_ned_m
            box_min, box_max = cands.box_min, cands.box_max
            k = meas.shape[0]
            if not (full.dtype == np.bool_ and full.shape == (k,) and full.flags.c_contiguous
                    and _is_contract_array(vr, ()) and vr.shape[0] == k
                    and _is_contract_array(vr_var, ()) and vr_var.shape[0] == k
                    and _is_contract_array(box_min, (3,)) and box_min.shape[0] == k
                    and _is_contract_array(box_max, (3,)) and box_max.shape[0] == k
                    and origin.dtype == np.float64 and origin.shape == (3,)
                    and origin.flags.c_contiguous):
                raise TypeError(
                    "Candidates contract: full_velocity must be bool (K,), "
                    "radial_velocity_mps and radial_velocity_var_mps2 float64 (K,), "
                    "box_min and box_max float64 (K, 3), radar_origin_ned_m float64 (3,), "
                    f"with K = {k}; got full_velocity {full.dtype}{full.shape}, "
                    f"radial_velocity_mps {vr.dtype}{vr.shape}, "
                    f"radial_velocity_var_mps2 {vr_var.dtype}{vr_var.shape}, "
                    f"box_min {box_min.dtype}{box_min.shape}, "
                    f"box_max {box_max.dtype}{box_max.shape}, "
                    f"radar_origin_ned_m {origin.dtype}{origin.shape}")
        else:
            full, vr, vr_var, origin = self._no_full, self._no_vr, self._no_vr, self._no_origin
            box_min = box_max = self._no_box
        _tracker_step(float(t_s), meas, cov, full, vr, vr_var, origin, box_min, box_max,
                      doppler, int(cands.count), self._state)
        if stage_times is not None:
            stage_times.set("tracker", time.perf_counter_ns() - t0)
        return self.tracks

    def coast(self, t_s: float, stage_times: StageTimes | None = None) -> Tracks:
        """A frame at ``t_s`` without candidates: predict, count a miss for every track."""
        return self.step(t_s, _EMPTY, stage_times)

    @property
    def model_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Model-conditioned means (T, 2, 9), covariances (T, 2, 9, 9), probabilities (T, 2)."""
        return self._xs, self._Ps, self._mu

    def reset(self) -> None:
        """Forget every track (the deleted ones too) and the frame clock; ids keep
        increasing, counters keep counting."""
        for arr in self.tracks.arrays():
            arr.fill(0)
        self._xs.fill(0.0)
        self._Ps.fill(0.0)
        self._mu.fill(0.0)
        self.safe_bound.fill(0.0)
        self._lost_valid.fill(False)
        self._clock[0] = np.nan

    def warm_up(self) -> None:
        """Compile (or load from cache) the kernels on a scratch tracker of the same shape."""
        scratch = Tracker(self.cfg, max_candidates=self.max_candidates)
        cands = _DopplerCandidates(self.max_candidates)
        cands.count = 1
        cands.meas[0] = (5.0, 0.0, -1.0, -3.0, 0.0, 0.0)
        cands.cov[0] = np.eye(N_MEAS) * 0.01
        cands.radial_velocity_mps[0] = -3.0
        cands.radial_velocity_var_mps2[0] = 0.01
        for i in range(3):
            scratch.step(0.01 * (i + 1), cands)
            cands.meas[0, 0] -= 0.03
        scratch.coast(0.05)
        plain = _Candidates(self.max_candidates)
        plain.count = 1
        plain.meas[0] = cands.meas[0]
        plain.cov[0] = cands.cov[0]
        scratch.step(0.06, plain)


def _is_contract_array(a: np.ndarray, row_shape: tuple[int, ...]) -> bool:
    """float64, C-contiguous, rows of ``row_shape``: anything else would make Numba
    compile a second specialisation in the middle of a flight."""
    return (a.dtype == np.float64 and a.ndim == 1 + len(row_shape)
            and a.shape[1:] == row_shape and a.flags.c_contiguous)


class _Candidates:
    """Minimal holder of the Candidates arrays the tracker reads (no Doppler)."""

    def __init__(self, capacity: int) -> None:
        self.meas = np.zeros((capacity, N_MEAS))
        self.cov = np.zeros((capacity, N_MEAS, N_MEAS))
        self.count = 0


class _DopplerCandidates(_Candidates):
    """... and the Doppler's arrays."""

    def __init__(self, capacity: int) -> None:
        super().__init__(capacity)
        self.full_velocity = np.zeros(capacity, dtype=np.bool_)
        self.radial_velocity_mps = np.zeros(capacity)
        self.radial_velocity_var_mps2 = np.zeros(capacity)
        self.radar_origin_ned_m = np.zeros(3)
        self.box_min = np.zeros((capacity, 3))
        self.box_max = np.zeros((capacity, 3))


_EMPTY = _Candidates(1)
