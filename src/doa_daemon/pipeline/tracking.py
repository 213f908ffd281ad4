"""SAFE-IMM multi-target tracker with global-nearest-neighbour association (paper IV-C).

One call per radar frame, :meth:`Tracker.step`, turns the frame's Candidates
(detection's contract, local NED) into Tracks (avoidance's contract: P_i, V_i,
Sigma_i and the mode probabilities), in five seams as in Stone Soup, each a Numba
kernel over the preallocated track arrays:

* predictor  -- interaction (:func:`~doa_daemon.pipeline.imm.mix`) and CV/CA
  prediction (:func:`~doa_daemon.pipeline.kalman.predict`) to the frame time,
  then the fused predicted state (moment matching with the predicted mode
  probabilities c) that association gates on;
* associator -- Mahalanobis cost d^2 = nu^T S^-1 nu, S = H P H^T + R, gated at
  chi2(association_gate_probability, 6), and the optimal assignment
  (:func:`~doa_daemon.pipeline.assignment.solve_assignment`) in which every track
  may also take its own "missed" column at the gate's cost: a pair is taken only
  when it is inside the gate and the total cost is least;
* updater    -- per-model Joseph update of the associated tracks; a model whose
  NIS exceeds chi2(model_gate_probability, 6) coasts unless it is the most
  probable one (the authors' per-model gate); mode probabilities in the log
  domain; hits, consecutive misses;
* deleter    -- a track with ``delete_misses`` consecutive misses is freed;
* initiator  -- every candidate left unassigned starts a track with a new id;
  the pos/vel covariance is the candidate's R (the initial estimate *is* the
  measurement), CA's acceleration starts at zero with ``init_acc_var_m2ps4``.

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
    N_STATE,
    cholesky,
    innovation,
    joseph_update,
    predict,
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

# Float parameters (one array, filled once from TrackerConfig).
P_Q_CV, P_Q_CA, P_ASSOC_GATE, P_MODEL_GATE = 0, 1, 2, 3
P_SAFE_BOUND, P_SAFE_DOMINANCE, P_MAX_DT, P_RIDGE = 4, 5, 6, 7
P_INIT_ACC_VAR = 8          # 3 entries (N, E, D)
P_INIT_MU = 11              # N_MODELS entries
N_FPARAMS = P_INIT_MU + N_MODELS
I_CONFIRM_HITS, I_DELETE_MISSES = 0, 1
N_IPARAMS = 2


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
    "fparams", "iparams", "trans", "dims", "clock", "next_id", "counters",
    # scratch per track: active rows, predicted mode probabilities c and fused
    # prediction, mixed states, the candidate assigned to each row, log-likelihoods
    "rows", "c_pred", "x_pred", "P_pred", "x0", "P0", "cand_of_row", "log_lik", "x_out",
    # scratch per candidate: symmetrised R, valid rows, taken by a track
    "R", "valid", "taken",
    # scratch of the assignment solver
    "cost", "col4row", "row4col", "u", "v", "shortest", "path", "scanned_rows",
    "scanned_cols", "remaining",
    # scratch of the linear algebra
    "nu", "S", "L", "y", "K", "KR", "T", "Pbar", "d",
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
def _accept_candidates(st, meas, cov, n) -> int:
    """Boundary check: finite z and a positive definite R (no ridge); returns the valid count.

    The symmetrised R of the m-th accepted candidate goes to st.R[m], its row to
    st.valid[m]; a rejected candidate is counted.
    """
    R, L = st.R, st.L
    n_valid = 0
    for j in range(n):
        ok = _all_finite(meas[j]) and _all_finite(cov[j])
        if ok:
            for r in range(N_MEAS):
                for c in range(N_MEAS):
                    R[n_valid, r, c] = 0.5 * cov[j, r, c] + 0.5 * cov[j, c, r]
            ok = cholesky(R[n_valid], N_MEAS, 0.0, L)   # strictly positive definite
        if ok:
            st.valid[n_valid] = j
            n_valid += 1
        else:
            st.counters[C_CAND_REJECTED] += 1
    return n_valid


@numba.njit(cache=True)
def _predictor(st, n_rows, dt):
    """Interaction and prediction of every active track to the frame time.

    Leaves the predicted mode probabilities c in st.c_pred and the fused
    prediction (mean, pos/vel covariance with the spread of the means) that the
    associator gates on in st.x_pred, st.P_pred.
    """
    fp = st.fparams
    x0, P0 = st.x0, st.P0
    for a in range(n_rows):
        k = st.rows[a]
        xs, Ps, c = st.xs[k], st.Ps[k], st.c_pred[k]
        mix(xs, Ps, st.mu[k], st.trans, st.dims, c, x0, P0)
        for m in range(N_MODELS):
            predict(m, x0[m], P0[m], dt, fp[P_Q_CV] if m == MODEL_CV else fp[P_Q_CA])
            # element loops, not slice assignments: an array-to-array slice copy
            # costs some 4 s of Numba compile time per process (not per use)
            for i in range(N_STATE):
                xs[m, i] = x0[m, i]
                for j in range(N_STATE):
                    Ps[m, i, j] = P0[m, i, j]
        mixture_mean(xs, c, N_STATE, st.x_pred[k])
        second_moment(xs, Ps, c, st.x_pred[k], N_MEAS, st.P_pred[k])


@numba.njit(cache=True)
def _associator(st, meas, n_rows, n_valid):
    """GNN: gated Mahalanobis costs and the optimal assignment.

    Row a (track st.rows[a]) gets st.cand_of_row[a] = the index m of its candidate
    in the valid list, or -1 (missed); st.taken[m] marks assigned candidates.
    Columns: the n_valid candidates, then one "missed" column per track whose
    cost, the gate, is only finite on its own row.
    """
    gate = st.fparams[P_ASSOC_GATE]
    ridge = st.fparams[P_RIDGE]
    cost = st.cost
    for a in range(n_rows):
        st.cand_of_row[a] = -1
    for m in range(n_valid):
        st.taken[m] = False
    if n_rows == 0:
        return
    for a in range(n_rows):
        k = st.rows[a]
        x_pred, P_pred = st.x_pred[k], st.P_pred[k]
        for m in range(n_valid):
            z, R = meas[st.valid[m]], st.R[m]
            # Exact pre-gate: d2 >= |nu|^2 / lambda_max(S) >= |nu|^2 / trace(S).
            nu2 = 0.0
            trace_s = N_MEAS * ridge
            for i in range(N_MEAS):
                nu2 += (z[i] - x_pred[i]) ** 2
                trace_s += P_pred[i, i] + R[i, i]
            if nu2 > gate * trace_s:
                cost[a, m] = math.inf
                continue
            ok, d2, _ = innovation(x_pred, P_pred, z, R, ridge, st.nu, st.S, st.L, st.y)
            cost[a, m] = d2 if ok and d2 <= gate else math.inf
        for b in range(n_rows):
            cost[a, n_valid + b] = gate if a == b else math.inf
    for m in range(n_valid):
        inside = False
        for a in range(n_rows):
            if cost[a, m] < math.inf:
                inside = True
                break
        if not inside:
            st.counters[C_GATED_OUT] += 1
    if n_valid == 0:
        return
    if not solve_assignment(cost, n_rows, n_valid + n_rows, st.col4row, st.row4col, st.u,
                            st.v, st.shortest, st.path, st.scanned_rows, st.scanned_cols,
                            st.remaining):
        return  # cannot happen: every row has its finite "missed" column
    for a in range(n_rows):
        col = st.col4row[a]
        if col < n_valid and cost[a, col] < math.inf:
            st.cand_of_row[a] = col
            st.taken[col] = True


@numba.njit(cache=True)
def _updater(st, k, z, R) -> bool:
    """IMM update of track k with measurement z (6,), covariance R; False if numerics failed.

    Every model's likelihood enters the mode probabilities; a model whose NIS is
    beyond the per-model gate keeps its prediction unless it is the most
    probable one (so at least one model always takes the measurement).
    """
    fp = st.fparams
    log_lik = st.log_lik
    best = winner(st.c_pred[k])
    for m in range(N_MODELS):
        x, P = st.xs[k, m], st.Ps[k, m]
        ok, nis, log_det = innovation(x, P, z, R, fp[P_RIDGE], st.nu, st.S, st.L, st.y)
        if not ok:
            log_lik[m] = -math.inf
            continue
        log_lik[m] = -0.5 * (nis + log_det + N_MEAS * LOG_2PI)
        if nis <= fp[P_MODEL_GATE] or m == best:
            joseph_update(x, P, st.nu, R, st.L, st.dims[m], st.K, st.KR, st.T)
    return mode_posterior(st.c_pred[k], log_lik, st.mu[k])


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
            dt = 0.0
    st.clock[0] = t_s
    counters[C_FRAMES] += 1
    return dt


@numba.njit(cache=True)
def _tracker_step(t_s, meas, cov_in, n_in, st):
    """One frame: predict to t_s, associate, update, delete, initiate, output."""
    dt = _frame_dt(st, t_s)
    if dt < 0.0:
        return
    counters = st.counters
    n = min(n_in, meas.shape[0], st.R.shape[0])
    if n_in > n:
        counters[C_CAND_OVERFLOW] += n_in - n
    n_valid = _accept_candidates(st, meas, cov_in, n)

    n_rows = 0
    for k in range(st.status.shape[0]):
        if st.status[k] != STATUS_FREE:
            st.rows[n_rows] = k
            n_rows += 1
    if n_rows > 0 and dt > 0.0:
        _predictor(st, n_rows, dt)
    _associator(st, meas, n_rows, n_valid)

    for a in range(n_rows):
        k = st.rows[a]
        m = st.cand_of_row[a]
        healthy = True
        if m >= 0:
            healthy = _updater(st, k, meas[st.valid[m]], st.R[m])
            st.hits[k] += 1
            st.misses[k] = 0
            st.last_update_s[k] = t_s
            if st.status[k] == STATUS_TENTATIVE and st.hits[k] >= st.iparams[I_CONFIRM_HITS]:
                st.status[k] = STATUS_CONFIRMED
        else:
            st.misses[k] += 1
            for q in range(N_MODELS):
                st.mu[k, q] = st.c_pred[k, q]
        healthy = (healthy and _all_finite(st.xs[k]) and _all_finite(st.Ps[k])
                   and _all_finite(st.mu[k]))
        if healthy and st.misses[k] >= st.iparams[I_DELETE_MISSES]:
            counters[C_DELETED] += 1
            _free_track(st, k)
        elif not (healthy and _output(st, k)):
            counters[C_DROPPED] += 1
            _free_track(st, k)

    free = 0
    capacity = st.status.shape[0]
    for m in range(n_valid):
        if st.taken[m]:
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


# -------------------------------------------------------------------- owner
class Tracker:
    """SAFE-IMM + GNN over ``max_tracks`` preallocated tracks.

    ``tracker.step(t_s, cands, stage_times)`` processes one frame's Candidates
    (any object with ``meas`` (K, 6), ``cov`` (K, 6, 6) float64 arrays and
    ``count``) and returns :attr:`tracks`, updated in place. ``coast(t_s)`` is a
    frame without candidates. Nothing is allocated per frame.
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
        # parameters
        self.association_gate = chi2_quantile(cfg.association_gate_probability, N_MEAS)
        self.model_gate = chi2_quantile(cfg.model_gate_probability, N_MEAS)
        fp = np.zeros(N_FPARAMS)
        fp[P_Q_CV] = cfg.q_cv
        fp[P_Q_CA] = cfg.q_ca
        fp[P_ASSOC_GATE] = self.association_gate
        fp[P_MODEL_GATE] = self.model_gate
        fp[P_SAFE_BOUND] = cfg.safe_bound_m
        fp[P_SAFE_DOMINANCE] = cfg.safe_dominance
        fp[P_MAX_DT] = cfg.max_dt_s
        fp[P_RIDGE] = cfg.covariance_ridge
        fp[P_INIT_ACC_VAR:P_INIT_ACC_VAR + 3] = cfg.init_acc_var_m2ps4
        fp[P_INIT_MU:P_INIT_MU + M] = cfg.initial_mode_prob
        ip = np.zeros(N_IPARAMS, dtype=np.int64)
        ip[I_CONFIRM_HITS] = cfg.confirm_hits
        ip[I_DELETE_MISSES] = cfg.delete_misses
        self._fparams = fp
        self._iparams = ip
        self._trans = np.array(cfg.transition, dtype=np.float64)
        self._dims = np.array(MODEL_DIMS, dtype=np.int64)
        self._clock = np.full(1, np.nan)
        self._next_id = np.ones(1, dtype=np.int64)
        work = AssignmentWork(T, K + T)
        tr = self.tracks
        arrays = {
            "status": tr.status, "track_id": tr.track_id, "pos": tr.pos, "vel": tr.vel,
            "acc": tr.acc, "cov": tr.cov, "mode_prob": tr.mode_prob, "hits": tr.hits,
            "misses": tr.misses, "last_update_s": tr.last_update_s,
            "safe_winner": tr.safe_winner,
            "xs": self._xs, "Ps": self._Ps, "mu": self._mu, "safe_b": self.safe_bound,
            "fparams": fp, "iparams": ip, "trans": self._trans, "dims": self._dims,
            "clock": self._clock, "next_id": self._next_id, "counters": self._counts,
            "rows": np.zeros(T, dtype=np.int64),
            "c_pred": np.zeros((T, M)),
            "x_pred": np.zeros((T, N_STATE)),
            "P_pred": np.zeros((T, N_MEAS, N_MEAS)),
            "x0": np.zeros((M, N_STATE)),
            "P0": np.zeros((M, N_STATE, N_STATE)),
            "cand_of_row": np.zeros(T, dtype=np.int64),
            "log_lik": np.zeros(M),
            "x_out": np.zeros(N_STATE),
            "R": np.zeros((K, N_MEAS, N_MEAS)),
            "valid": np.zeros(K, dtype=np.int64),
            "taken": np.zeros(K, dtype=np.bool_),
            "cost": np.zeros((T, K + T)),
            "col4row": work.col4row, "row4col": work.row4col, "u": work.u, "v": work.v,
            "shortest": work.shortest, "path": work.path,
            "scanned_rows": work.scanned_rows, "scanned_cols": work.scanned_cols,
            "remaining": work.remaining,
            "nu": np.zeros(N_MEAS),
            "S": np.zeros((N_MEAS, N_MEAS)),
            "L": np.zeros((N_STATE, N_STATE)),
            "y": np.zeros(N_MEAS),
            "K": np.zeros((N_STATE, N_MEAS)),
            "KR": np.zeros((N_STATE, N_MEAS)),
            "T": np.zeros((N_STATE, N_STATE)),
            "Pbar": np.zeros((N_OUT, N_OUT)),
            "d": np.zeros(N_OUT),
        }
        self._state = _TrackerState(*(arrays[name] for name in _STATE_FIELDS))

    @classmethod
    def from_config(cls, cfg: Config) -> Tracker:
        """The tracker for the daemon's configuration (capacity from ``detection``)."""
        return cls(cfg.tracker, max_candidates=cfg.detection.max_candidates)

    def step(self, t_s: float, cands, stage_times: StageTimes | None = None) -> Tracks:
        """Process one frame at ``t_s`` [s, monotonic] with its Candidates; returns the Tracks."""
        t0 = time.perf_counter_ns()
        meas, cov = cands.meas, cands.cov
        if not (_is_contract_array(meas, (N_MEAS,)) and _is_contract_array(cov, (N_MEAS, N_MEAS))):
            raise TypeError("Candidates contract: meas must be C-contiguous float64 (K, 6) "
                            f"and cov float64 (K, 6, 6); got meas {meas.dtype}{meas.shape}, "
                            f"cov {cov.dtype}{cov.shape}")
        _tracker_step(float(t_s), meas, cov, int(cands.count), self._state)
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
        """Forget every track and the frame clock; ids keep increasing, counters keep counting."""
        for arr in self.tracks.arrays():
            arr.fill(0)
        self._xs.fill(0.0)
        self._Ps.fill(0.0)
        self._mu.fill(0.0)
        self.safe_bound.fill(0.0)
        self._clock[0] = np.nan

    def warm_up(self) -> None:
        """Compile (or load from cache) the kernels on a scratch tracker of the same shape."""
        scratch = Tracker(self.cfg, max_candidates=self.max_candidates)
        cands = _Candidates(self.max_candidates)
        cands.count = 1
        cands.meas[0] = (5.0, 0.0, -1.0, -3.0, 0.0, 0.0)
        cands.cov[0] = np.eye(N_MEAS) * 0.01
        for i in range(3):
            scratch.step(0.01 * (i + 1), cands)
            cands.meas[0, 0] -= 0.03
        scratch.coast(0.05)


def _is_contract_array(a: np.ndarray, row_shape: tuple[int, ...]) -> bool:
    """float64, C-contiguous, rows of ``row_shape``: anything else would make Numba
    compile a second specialisation in the middle of a flight."""
    return (a.dtype == np.float64 and a.ndim == 1 + len(row_shape)
            and a.shape[1:] == row_shape and a.flags.c_contiguous)


class _Candidates:
    """Minimal holder of the Candidates arrays the tracker reads."""

    def __init__(self, capacity: int) -> None:
        self.meas = np.zeros((capacity, N_MEAS))
        self.cov = np.zeros((capacity, N_MEAS, N_MEAS))
        self.count = 0


_EMPTY = _Candidates(1)
