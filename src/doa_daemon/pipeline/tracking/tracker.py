"""SAFE-IMM multi-target tracker with global-nearest-neighbour association (paper IV-C).

One call per radar frame, :meth:`Tracker.step`, turns the frame's Candidates
(detection's contract, local NED) into Tracks (avoidance's contract: P_i, V_i,
Sigma_i and the mode probabilities), in seams as in Stone Soup, each a Numba
kernel over the preallocated track arrays:

* predictor  -- interaction (:func:`~doa_daemon.pipeline.tracking.imm.mix`) and CV/CA
  prediction (:func:`~doa_daemon.pipeline.tracking.kalman.predict`) to the frame time,
  then the fused predicted state (moment matching with the predicted mode
  probabilities c) that association gates on;
* associator -- every candidate offers its position and radial velocity
  z = (x, y, z, v_r), h(x) = (p, u . v) with u the line of sight from the radar
  (``radar_origin_ned_m``) to the track's predicted position (without the
  Doppler fields: z = (p, v), 6 dof). Gate: d^2 = nu^T S^-1 nu within
  chi2(association_gate_probability, 4); cost d^2 + ln|S|, so that a young wide
  track does not take an established one's candidate; the optimal assignment
  (:func:`~doa_daemon.pipeline.tracking.assignment.solve_assignment`) in which every track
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
  (:func:`~doa_daemon.pipeline.tracking.kalman.radial_second_order`), counted over the
  updates it persists (:func:`_memory`), and the position covariance is taken
  about the prediction's line of sight, not the measured one (:func:`_decorrelate`):
  without either the filter grows optimistic as the cross-range uncertainty grows.
  A model whose NIS exceeds chi2(model_gate_probability, dof) coasts unless it is
  the most probable one (the authors' per-model gate); mode probabilities in the
  log domain; hits, consecutive misses;
* unresolved -- a track that missed may take a candidate whose box explains it,
  as the measurement "the object is somewhere in this box" (:func:`unresolved`):
  two balls within DBSCAN's eps give one cluster between their tracks, and both
  keep their ids instead of a third track starting;
* deleter    -- a track with ``delete_misses`` consecutive misses is freed, and
  remembered for ``reidentify_s`` after its last update;
* excluder   -- an unassigned candidate whose position lies inside the exclusion
  gate of a track that missed, or the association gate of one that took another
  candidate, is taken for that track's object (a rare gate miss, a stray point
  in its cluster, its points split into two clusters) and starts no track
  (:func:`excluder`);
* re-identifier -- an unassigned candidate inside the gate of a remembered track's
  prediction continues it with its id (:func:`reidentifier`): a ball that gives no
  cluster for a few frames, or leaves the view while the vehicle tilts, keeps its
  identity;
* initiator  -- every other candidate starts a track with a new id (a second
  cluster of the same ball in its first frame excepted); the pos/vel covariance
  is the candidate's R (the initial estimate *is* the measurement), CA's
  acceleration starts at zero with ``init_acc_var_m2ps4``.

The candidates' position covariance is scaled, across and along the line of
sight, by factors >= 1 the tracker estimates from its innovations
(:func:`learn_noise`, covariance matching): a radar noisier in angle than
``detection.angle_std_rad`` says is then trusted less, one as configured is not
touched (the configured noise is a floor).

Then the output, through the SAFE gate: when the winner's probability is at
least ``safe_dominance`` and the drift bound B of
:func:`~doa_daemon.pipeline.tracking.imm.safe_bound` on (x, y, z, vx, vy, vz) is at most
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

import time

import numpy as np

from doa_daemon.config import Config, DetectionConfig, TrackerConfig
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.tracking.assignment import AssignmentWork
from doa_daemon.pipeline.tracking.kalman import MODEL_DIMS, N_MEAS, N_RADIAL, N_STATE
from doa_daemon.pipeline.tracking.state import (
    COUNTER_NAMES,
    G_ASSOC,
    G_EXCLUDE,
    G_MODEL,
    I_CONFIRM_HITS,
    I_DELETE_MISSES,
    I_NOISE_SETTLE,
    NOISE_SCALE,
    NOISE_SCALE_ALONG,
    NOISE_SETTLE_HITS,
    NOISE_T_LAST,
    N_FPARAMS,
    N_IPARAMS,
    N_MODELS,
    N_NOISE,
    N_OUT,
    P_INIT_ACC_VAR,
    P_INIT_MU,
    P_MAX_DT,
    P_NOISE_MAX,
    P_NOISE_MEMORY,
    P_NOISE_WEIGHT,
    P_Q_CA,
    P_Q_CV,
    P_REID_S,
    P_RIDGE,
    P_SAFE_BOUND,
    P_SAFE_DOMINANCE,
    STATE_FIELDS,
    TrackerCounters,
    TrackerState,
    Tracks,
)
from doa_daemon.pipeline.tracking.step import tracker_step

__all__ = ["Tracker"]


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
        self._state = TrackerState(*(arrays[name] for name in STATE_FIELDS))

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
        tracker_step(float(t_s), meas, cov, full, vr, vr_var, origin, box_min, box_max,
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
