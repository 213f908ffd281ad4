"""The daemon's configuration: one typed, validated structure loaded from TOML.

Every number the pipeline uses is a field here, with the letter's value as the
default (Mandaokar and Rinner, sections IV and V). A TOML file overrides any
subset; an unknown key, a wrong type or an out-of-range value is rejected with
the file, the dotted key and the reason (:class:`~doa_daemon.errors.ConfigError`).

    cfg = load_config("doa.toml")      # or load_config(None) for the defaults
    cfg.detection.eps_m                # 0.5
    print(to_toml(cfg))                # the effective configuration, re-loadable

Sections mirror the domain: ``radar`` (ports, wire format), ``mounting`` (radar
on the vehicle), ``detection``, ``ego_check`` (the static world's Doppler against the
ego velocity), ``tracker``, ``avoidance``, ``bounds`` (section III
analysis defaults), ``px4`` (the vehicle link), ``obstacle_distance`` (the static
returns for PX4's Collision Prevention) and ``daemon`` (process wiring).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from doa_daemon.connection import ACCEPTED_FORMS, ConnectionSpec, parse_connection
from doa_daemon.errors import ConfigError

__all__ = [
    "AvoidanceConfig",
    "BoundsConfig",
    "Config",
    "DaemonConfig",
    "DetectionConfig",
    "EgoCheckConfig",
    "MountingConfig",
    "RADAR_FORWARD_UPRIGHT",
    "ObstacleDistanceConfig",
    "Px4Config",
    "RadarConfig",
    "ConnectionSpec",
    "TrackerConfig",
    "config_from_mapping",
    "load_config",
    "obstacle_distance_limits_m",
    "parse_connection",
    "rotation_from_rpy_deg",
    "rpy_deg_from_rotation",
    "to_toml",
]


# Every number must be finite and at most this large in magnitude, unless its key
# says otherwise (``max_abs``, which may be ``math.inf`` for a key that admits
# infinity). An absurd magnitude is never a meaningful setting: 1e400 in TOML is
# inf, and inf or 1e300 seconds turned a timeout into an OverflowError per tick.
DEFAULT_MAX_ABS = 1e6


def param(default: Any, doc: str, *, unit: str = "", ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None,
          choices: tuple[str, ...] | None = None, length: int | None = None,
          max_abs: float = DEFAULT_MAX_ABS) -> Any:
    """A config field: its default, what it is, its unit and its admissible range.

    Bounds apply to a number, or to every number of a (nested) tuple; ``length``
    fixes the length of a tuple; ``choices`` lists the admissible strings;
    ``max_abs`` bounds the magnitude (finite by default, see DEFAULT_MAX_ABS).
    Integer fields that size a buffer carry an upper bound (``le``) too, so that
    no configuration can make start-up allocate absurd memory.
    """
    meta = {"doc": doc, "unit": unit, "ge": ge, "gt": gt, "le": le, "lt": lt,
            "choices": choices, "length": length, "max_abs": max_abs}
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- radar
@dataclass(frozen=True)
class RadarConfig:
    """The TI radar's two UARTs and its data-port wire format (paper IV-A)."""

    cli_port: str = param("/dev/ttyACM0", "configuration (CLI) UART device")
    cli_baud: int = param(115200, "CLI port baud rate", unit="bit/s", gt=0, le=4_000_000)
    data_port: str = param("/dev/ttyACM1", "data UART device (TLV frames)")
    data_baud: int = param(3125000, "data port baud rate; AWR294x MCU+ SDK >= 4.4 uses "
                           "3,125,000, older SDKs 852,272, xWR18xx/68xx 921,600",
                           unit="bit/s", gt=0, le=12_000_000)
    profile_cfg: str = param("", "radar .cfg sent over the CLI port at start "
                             "(empty: the radar is configured by someone else)")
    configure_on_start: bool = param(False, "send profile_cfg to the radar when the daemon starts")
    command_timeout_s: float = param(2.0, "longest wait for a CLI line's 'Done'", unit="s", gt=0)
    dialect: str = param("auto", "data-port header dialect, or 'auto' to detect it from the stream",
                         choices=("auto", "sdk1", "sdk3", "area_scanner_44",
                                  "people_counting_48", "overhead_52"))
    max_points: int = param(152, "points held per frame (buffer size); more are counted and "
                            "dropped. 152 is the most a 10 ms frame of points + side info "
                            "carries at 3.125 Mbaud (doa-daemon radar-profile)", ge=1, le=65535)
    max_frame_bytes: int = param(65536, "largest frame accepted; a longer totalPacketLen is "
                                 "treated as corruption", unit="B", ge=64, le=1 << 24)
    max_tlvs: int = param(64, "most TLVs per frame before the header is treated as corrupt",
                          ge=1, le=4096)
    frame_period_s: float = param(0.010, "radar frame period T_f (paper IV-A: 10 ms)",
                                  unit="s", gt=0)
    output_jitter_s: float = param(
        0.005, "how much later than its place in the frame period a frame may reach the data "
        "port without having waited for the frame path (the radar's processing time varies, "
        "the USB bridge batches bytes): the frame-wait estimate allows this much "
        "(doa_daemon.frame_wait)", unit="s", ge=0, le=1.0)
    measurement_latency_s: float = param(
        0.004, "from the instant a frame measures (the middle of its chirps) to its first "
        "byte on the data UART: the rest of the chirps and the on-chip processing (the "
        "letter's profile: 128 chirps of 20 us, then FFTs, CFAR and angle estimation). A "
        "frame is placed with the ego pose at its last byte's time, less its wire time "
        "and this", unit="s", ge=0, le=0.5)
    sdk1_velocity_resolution_mps: float = param(
        0.295, "SDK 1.x radars only: m/s per dopplerIdx step of their Q-format points, "
        "the Doppler FFT bin of that radar's profile (`doa-daemon radar-profile` prints "
        "it as 'Doppler FFT bin'; it is not the letter's delta-v)", unit="m/s", gt=0)
    frame_slots: int = param(4, "frames the data-port parser keeps valid at once (a ring of "
                             "preallocated frames; a frame is overwritten after this many "
                             "newer ones)", ge=1, le=64)
    max_point_range_m: float = param(
        50.0, "a point farther from the radar than this is damage on the wire, and its "
        "frame is dropped (point_out_of_limits); set it to your profile's maximum range "
        "(`doa-daemon radar-profile`; the letter's AWR2944 profile: 29.3 m)", unit="m", gt=0)
    max_point_speed_mps: float = param(
        40.0, "a point whose |radial velocity| exceeds this is damage on the wire, and its "
        "frame is dropped (point_out_of_limits); set it to your profile's maximum radial "
        "velocity (the letter's AWR2944 profile: 16.2 m/s)", unit="m/s", gt=0)


#: R_br of a radar facing forward, upright (roll = pitch = yaw = 0): its columns are the
#: radar's axes in the body frame, x (right) along body y, y (boresight) along body x,
#: z (up) along -z (body z is down)
RADAR_FORWARD_UPRIGHT = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
#: the mounting keys that give the rotation as angles instead of a matrix
RPY_KEYS = ("roll_deg", "pitch_deg", "yaw_deg")
_RPY_LIMITS_DEG = {"roll_deg": 180.0, "pitch_deg": 90.0, "yaw_deg": 180.0}
#: below this cos(pitch) the pitch is +-90 deg (gimbal lock): roll and yaw turn about
#: the same axis, roll is taken as 0 and yaw carries both. sqrt of the float64 epsilon:
#: the angles' rounding and the lock's approximation then both stay near 1e-8
GIMBAL_LOCK_COS = 1e-8


def _matmul(a, b) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3))
                 for i in range(3))


def rotation_from_rpy_deg(roll_deg: float, pitch_deg: float,
                          yaw_deg: float) -> tuple[tuple[float, ...], ...]:
    """R_br of a radar whose attitude in the body frame is (roll, pitch, yaw) degrees.

    R_br = Rz(yaw) Ry(pitch) Rx(roll) C, C = :data:`RADAR_FORWARD_UPRIGHT`: the
    angles are intrinsic Z-Y-X (aerospace 3-2-1: yaw about body z, down; then pitch
    about the new y; then roll about the new x, the boresight), the rotation PX4's
    ``matrix::Dcm(Euler)`` builds and SENS_BOARD_ROT / SENS_BOARD_{X,Y,Z}_OFF use for
    a sensor's orientation, taking the radar's vectors to the body frame as
    frames.py's R_br does (p_B = R_br p_R + t_b). Positive yaw turns the boresight
    right, positive pitch tilts it up, positive roll lowers the radar's right side.
    """
    phi, theta, psi = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta),
                              math.sin(theta), math.cos(psi), math.sin(psi))
    dcm = ((ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp),
           (ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp),
           (-st, sf * ct, cf * ct))
    rot = _matmul(dcm, RADAR_FORWARD_UPRIGHT)
    return tuple(tuple(min(1.0, max(-1.0, v)) for v in row) for row in rot)


def rpy_deg_from_rotation(rot) -> tuple[float, float, float]:
    """(roll, pitch, yaw) degrees of R_br: the inverse of :func:`rotation_from_rpy_deg`.

    Roll and yaw in [-180, 180], pitch in [-90, 90]; at pitch +-90 deg (gimbal lock,
    :data:`GIMBAL_LOCK_COS`) roll is 0. M = R_br C^T (C is its own inverse); pitch =
    atan2(-M31, hypot(M11, M21)), roll = atan2(M32, M33), yaw = atan2(M21, M11).
    """
    m = _matmul(rot, RADAR_FORWARD_UPRIGHT)
    cos_pitch = math.hypot(m[0][0], m[1][0])
    pitch = math.atan2(-m[2][0], cos_pitch)
    if cos_pitch < GIMBAL_LOCK_COS:
        roll, yaw = 0.0, math.atan2(-m[0][1], m[1][1])
    else:
        roll, yaw = math.atan2(m[2][1], m[2][2]), math.atan2(m[1][0], m[0][0])
    return tuple(math.degrees(a) + 0.0 for a in (roll, pitch, yaw))


@dataclass(frozen=True)
class MountingConfig:
    """Where the radar sits on the vehicle.

    Radar frame (TI): x across (azimuth, right), y along boresight, z up.
    Body frame: FRD (x forward, y right, z down), as PX4. A point p_r in the radar
    frame is p_b = R_br p_r + t_b in the body frame (pipeline/frames.py).

    The rotation is given either as the matrix ``rotation_body_from_radar`` or as the
    radar's attitude ``roll_deg``, ``pitch_deg``, ``yaw_deg`` (intrinsic Z-Y-X, as
    PX4 orients a sensor; 0, 0, 0 is facing forward, upright:
    :func:`rotation_from_rpy_deg`), never both. The angles are read into the matrix,
    which is what the configuration holds; :attr:`rpy_deg` gives them back.
    """

    rotation_body_from_radar: tuple[tuple[float, ...], ...] = param(
        RADAR_FORWARD_UPRIGHT,
        "R_br, rows of the 3x3 rotation taking radar-frame vectors to the body frame "
        "(default: facing forward, upright). Or give the radar's roll_deg, pitch_deg, "
        "yaw_deg in the body frame (intrinsic Z-Y-X, as PX4's SENS_BOARD_ROT; not both)",
        ge=-1.0, le=1.0, length=3)
    offset_body_m: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), "t_b, the radar's origin in the body frame", unit="m", length=3,
        ge=-10.0, le=10.0)

    #: keys read by :meth:`normalise_input` besides the fields
    input_keys = RPY_KEYS

    @classmethod
    def from_rpy_deg(cls, roll_deg: float, pitch_deg: float, yaw_deg: float,
                     **kwargs: Any) -> MountingConfig:
        """The mounting of a radar with this attitude in the body frame."""
        return cls(rotation_body_from_radar=rotation_from_rpy_deg(roll_deg, pitch_deg,
                                                                  yaw_deg), **kwargs)

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of the radar in the body frame, degrees."""
        return rpy_deg_from_rotation(self.rotation_body_from_radar)

    @classmethod
    def normalise_input(cls, data: Mapping[str, Any], prefix: str,
                        source: str) -> Mapping[str, Any]:
        """roll_deg / pitch_deg / yaw_deg (each 0 when left out) become the matrix;
        given with the matrix, they are an error naming both keys."""
        given = [k for k in RPY_KEYS if k in data]
        if not given:
            return data
        matrix_key = f"{prefix}.rotation_body_from_radar"
        if "rotation_body_from_radar" in data:
            raise ConfigError(source, matrix_key, "is given together with "
                              f"{', '.join(f'{prefix}.{k}' for k in given)}: give the "
                              "rotation as the matrix or as roll_deg, pitch_deg, yaw_deg, "
                              "not both")
        angles = {}
        for name in RPY_KEYS:
            key = f"{prefix}.{name}"
            value = _coerce(data.get(name, 0.0), float, key, source)
            limit = _RPY_LIMITS_DEG[name]
            _check_field(value, {"ge": -limit, "le": limit}, key, source)
            angles[name] = value
        out = {k: v for k, v in data.items() if k not in RPY_KEYS}
        out["rotation_body_from_radar"] = rotation_from_rpy_deg(
            angles["roll_deg"], angles["pitch_deg"], angles["yaw_deg"])
        return out

    def toml_comments(self) -> list[str]:
        """The rotation as angles, for ``doa-daemon config`` (comments: the file gives
        the matrix, and both together are an error)."""
        lines = ["# the same rotation as the radar's attitude in the body frame, degrees "
                 "(intrinsic Z-Y-X; give these instead of rotation_body_from_radar):"]
        for name, value in zip(RPY_KEYS, self.rpy_deg, strict=True):
            lines.append(f"# {name} = {round(value, 9) + 0.0!r}")
        return lines

    def check(self) -> Iterator[tuple[str, str]]:
        rot = self.rotation_body_from_radar
        if any(len(row) != 3 for row in rot):
            yield "rotation_body_from_radar", "must be 3 rows of 3 numbers"
            return
        for i in range(3):
            for j in range(3):
                dot = sum(rot[k][i] * rot[k][j] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                    yield "rotation_body_from_radar", "is not orthonormal (R^T R != I)"
                    return
        det = (rot[0][0] * (rot[1][1] * rot[2][2] - rot[1][2] * rot[2][1])
               - rot[0][1] * (rot[1][0] * rot[2][2] - rot[1][2] * rot[2][0])
               + rot[0][2] * (rot[1][0] * rot[2][1] - rot[1][1] * rot[2][0]))
        if det < 0:
            yield "rotation_body_from_radar", "is a reflection (det = -1), not a rotation"


# ----------------------------------------------------------------------- detection
@dataclass(frozen=True)
class DetectionConfig:
    """Dynamic filter, sliding window, DBSCAN and candidate boxes (paper IV-B, V)."""

    dynamic_threshold_mps: float = param(
        0.5, "a point is dynamic when its ego-compensated |radial velocity| reaches this",
        unit="m/s", ge=0)
    window_frames: int = param(
        2, "sliding window W of frames of dynamic points. The letter uses 1; a 0.1 m ball "
        "at 4-5 m returns about one point per frame, which minPts 2 finds in 3-46 % of "
        "single frames but in every pair: with 2 it is seen 60-90 ms earlier and keeps one "
        "track (doa-daemon sim), at no latency (the newest frame is always in)",
        ge=1, le=64)
    eps_m: float = param(0.5, "DBSCAN neighbourhood radius epsilon", unit="m", gt=0)
    min_points: int = param(2, "DBSCAN minPts, counting the point itself (scikit-learn's "
                            "min_samples)", ge=1, le=65535)
    cluster_axes: str = param("xyz", "coordinates DBSCAN measures distance on",
                              choices=("xyz", "xy", "xz", "yz"))
    brute_force_max_points: int = param(
        24, "up to this many points DBSCAN searches neighbours by brute force, above it "
        "on a grid (the measured crossover, benchmarks/bench_detection.py)", ge=0,
        le=65536)
    max_window_points: int = param(1024, "points held by the sliding window (buffer size)",
                                   ge=1, le=65536)
    max_candidates: int = param(32, "obstacle candidates per frame (buffer size)", ge=1,
                                le=1024)
    max_range_m: float = param(15.0, "points beyond this range are ignored (paper IV-A: "
                               "detection considered up to 15 m)", unit="m", gt=0)
    min_range_m: float = param(0.2, "points nearer than this are ignored (antenna leakage)",
                               unit="m", ge=0)
    range_resolution_m: float = param(0.23, "delta-R of the radar profile (paper eq. 5); "
                                      "range std = delta-R / sqrt(12)", unit="m", gt=0)
    angle_std_rad: float = param(
        0.05, "std of a cluster's azimuth/elevation as the radar estimates it (one "
        "measurement: its points share the target's angle error). TI's on-chip estimate "
        "for the 3TX x 4RX profile: azimuth from a 64-point angle FFT over the 8-element "
        "azimuth array, ~0.02-0.03 rad at the 15 dB CFAR threshold; elevation from the "
        "lambda/2 row offset, ~0.04 rad; 0.05 covers the worse axis with margin. Not the "
        "15 deg resolution, which is no std. What a small target adds whatever its range "
        "is detection.cluster_std_m. The tracker widens the angle when its innovations "
        "show more (tracker.cross_range_noise_window)", unit="rad", gt=0)
    cluster_std_m: tuple[float, ...] = param(
        (0.30, 0.18, 0.50), "std of a cluster's centroid about the object that does not "
        "grow with range, in the radar frame (across, boresight, up): the returns of a "
        "small, near target wander over it and its multipath. The letter's Table II "
        "(light, 150 throws): 0.23-0.48 m across, 0.08-0.24 m along, 0.32-0.55 m up at "
        "0-5 m, nearly flat in range, several times what the angle std gives. Added to "
        "each candidate's position covariance and never divided by the points (0: the "
        "angle and range alone). With these the tracker is about consistent on the "
        "letter's radar (benchmarks/track_quality --radar letter: position NEES 3.3-4.5 "
        "for 3, velocity 1.4-3.2; with 0.2 m up, 5.2-6.9 and 3.0-5.0). 0.2 m up had "
        "been chosen when a stale-posed room's scatterers at different heights joined "
        "into fast vertical tracks that triggered; the ego check and the tracks' "
        "provenance (avoidance.trusted_updates) hold those now, and the recorded "
        "clutter episode triggers on its balls alone with either", unit="m", ge=0,
        le=10.0, length=3)
    velocity_resolution_mps: float = param(0.295, "delta-v of the radar profile (paper eq. 3)",
                                           unit="m/s", gt=0)
    min_full_velocity_span_rad: float = param(
        0.35, "least angular spread of a cluster's lines of sight for a least-squares "
        "full-velocity estimate", unit="rad", gt=0)
    cross_range_velocity_std_mps: float = param(
        5.0, "std given to the unobserved velocity components of a radial-only candidate: "
        "the prior of a new track's cross-range velocity (the tracker then measures it "
        "from the positions). 5 m/s: the letter's fastest throw, 8.4 m/s, in a random "
        "direction, 8.4 / sqrt(3) per axis. Looser, the first wrong position of a young "
        "track (the letter's radar errs by 0.5 m) turns its velocity by metres per second",
        unit="m/s", gt=0)
    max_independent_points: int = param(
        1, "most points of a cluster counted as independent measurements when its "
        "position and radial velocity are averaged (1: a cluster is one measurement, "
        "its points share the target's error)", ge=1, le=65535)

    def check(self) -> Iterator[tuple[str, str]]:
        if not self.min_range_m < self.max_range_m:
            yield "min_range_m", (f"{self.min_range_m} m is not below max_range_m "
                                  f"{self.max_range_m} m: the range gate lets nothing in")


# ----------------------------------------------------------------------- ego check
@dataclass(frozen=True)
class EgoCheckConfig:
    """The radar's own velocity from the static world's Doppler, against the ego state.

    Each frame, a robust fit of the points' ego-compensated radial velocities
    (Kellner et al., ITSC 2013) measures how far the ego velocity PX4 reports is
    from the radar's; the equations and verdicts are in ``pipeline/detection/ego_motion.py``.
    """

    enabled: bool = param(True, "check every frame's ego velocity against its static "
                          "returns (and correct or distrust it)")
    min_static_points: int = param(
        6, "fewer usable points than this: the frame is not checked (open sky). 6, not "
        "more: mid-dodge the radar often sees 6-7 static points, and an unchecked frame "
        "compensates with PX4's velocity, late or not (100 ms late, from 45 deg: 0.75 "
        "tracks of static scatterers a throw at 8, 0.33 at 6); the spread the check "
        "asks of them keeps one object from passing for the world", ge=3, le=65535)
    min_inlier_fraction: float = param(
        0.5, "the best rigid velocity must explain at least this share of the frame's "
        "points, else the frame is distrusted (its static world moves in a way no ego "
        "velocity explains: a stale attitude or position)", gt=0, le=1)
    inlier_sigmas: float = param(
        3.0, "a point fits a velocity when its residual radial velocity is within this many "
        "standard deviations (the Doppler's, and the direction error times the speed)",
        gt=0, le=100)
    tolerance_mps: float = param(
        0.25, "a fitted difference up to this is agreement: PX4's velocity is used as is",
        unit="m/s", ge=0, le=10)
    agreement_probability: float = param(
        0.999, "a fitted difference within this chi-square(3) quantile of its own "
        "uncertainty is agreement, whatever its size (the vertical is poorly observed)",
        gt=0, lt=1)
    max_correction_mps: float = param(
        3.0, "a fitted difference beyond this is not corrected: the frame is distrusted",
        unit="m/s", gt=0, le=50)
    prior_std_mps: float = param(
        2.0, "prior std of the horizontal difference (a ridge towards PX4's velocity): "
        "what the frame observes poorly stays with PX4", unit="m/s", gt=0, le=100)
    vertical_prior_std_mps: float = param(
        0.5, "prior std of the vertical difference: the +-20 deg field of view observes "
        "it poorly, and PX4 takes it from its barometer and accelerometers too",
        unit="m/s", gt=0, le=100)
    hypotheses: int = param(24, "random three-point fits tried besides PX4's own velocity "
                            "(RANSAC, deterministic)", ge=0, le=1000)
    min_azimuth_spread_deg: float = param(
        30.0, "the points must surround the radar at least as widely horizontally as a "
        "uniform spread this wide (else the frame is not checked: one object, moving "
        "rigidly, would pass for the world)", unit="deg", gt=0, le=180)
    min_range_span_m: float = param(
        1.0, "... and over at least this much range (an object, however close and wide, "
        "is at one range to within its size)", unit="m", ge=0, le=100)
    hold_s: float = param(
        0.1, "a frame with too few points to be checked takes the verdict (and the "
        "correction) of a frame this recent that corrected or distrusted the ego velocity",
        unit="s", ge=0, le=1.0)

    def check(self) -> Iterator[tuple[str, str]]:
        if self.tolerance_mps >= self.max_correction_mps:
            yield "tolerance_mps", (f"{self.tolerance_mps} is not below max_correction_mps "
                                    f"{self.max_correction_mps}")


# ------------------------------------------------------------------------- tracker
@dataclass(frozen=True)
class TrackerConfig:
    """SAFE-IMM with CV/CA models and GNN association (paper IV-C; SAFE-IMM's code).

    Models, Q and the initial values follow the authors' public SAFE-IMM code
    (notes/algorithms.md); the equations are in ``pipeline/tracking/kalman.py`` and
    ``pipeline/tracking/imm.py``. A new track's position/velocity covariance is its first
    candidate's R (the initial estimate is that measurement).
    """

    max_tracks: int = param(16, "tracks held (buffer size)", ge=1, le=256)
    q_cv: float = param(0.5, "CV process noise: variance of the piecewise-constant white "
                        "acceleration, Q = q [dt^4/4, dt^3/2; dt^3/2, dt^2] per axis",
                        unit="m^2/s^4", gt=0)
    q_ca: float = param(0.2, "CA process noise: white-jerk power spectral density, "
                        "Q = q [dt^5/20, dt^4/8, dt^3/6; ...; dt^3/6, dt^2/2, dt] per axis",
                        unit="m^2/s^5", gt=0)
    init_acc_var_m2ps4: tuple[float, ...] = param(
        (25.0, 25.0, 36.0), "initial variance of the CA acceleration (N, E, D) of a new "
        "track; the mean is zero", unit="m^2/s^4", gt=0, length=3)
    transition: tuple[tuple[float, ...], ...] = param(
        ((0.992, 0.008), (0.015, 0.985)), "Markov mode transition matrix [CV, CA]: row i "
        "holds P(mode j now | mode i before)", ge=0, le=1, length=2)
    initial_mode_prob: tuple[float, ...] = param((0.9, 0.1), "initial [CV, CA] probabilities",
                                                 ge=0, le=1, length=2)
    model_gate_probability: float = param(
        0.999, "per-model gate: a model whose NIS exceeds this chi-square quantile (dof: the "
        "update's dimension, 4 for position and radial velocity, 6 for position and "
        "velocity) keeps its prediction (unless it is the most probable model)", gt=0, lt=1)
    association_gate_probability: float = param(
        0.999, "GNN gate: a candidate can be assigned to a track when the Mahalanobis d^2 of "
        "its position and radial velocity is within this chi-square(4) quantile (6 dof on "
        "position and velocity when the candidates carry no Doppler); the assignment "
        "takes as many gated pairs as it can, of least total d^2 + ln|S|", gt=0, lt=1)
    initiation_exclusion_probability: float = param(
        0.999999, "a candidate left unassigned starts no track when its position lies "
        "within this chi-square(3) quantile of the prediction of a live track that missed "
        "this frame (the same object outside its gate: a rare gate miss, or a cluster that "
        "took in a stray point), or within the association gate of one that took another "
        "candidate (its object split into two clusters)", gt=0, lt=1)
    cross_range_noise_window: int = param(
        50, "updates over which the tracker estimates how much noisier the candidates' "
        "positions are, across and along the line of sight, than their covariance says "
        "(covariance matching on the innovations) and widens it by that; the scales never "
        "go below 1, so the configured detection.angle_std_rad is a floor (0: no "
        "estimate)", ge=0, le=1_000_000)
    max_cross_range_noise_scale: float = param(
        16.0, "largest of those factors on the position variance (16: the angle std up to "
        "4 times the configured)", ge=1, le=10_000)
    noise_memory_s: float = param(
        5.0, "those factors are forgotten (back to 1) when no track has given a sample for "
        "this long: they describe the radar as recent tracks showed it, and an episode "
        "(static scatterers tracked from a stale ego pose) must not widen the next ball's "
        "covariance", unit="s", gt=0, le=3600)
    reidentify_s: float = param(
        0.5, "a track deleted by misses is remembered this long after its last update: an "
        "unassigned candidate inside the gate of its prediction continues it, with its "
        "id, instead of starting a new track (0: never)", unit="s", ge=0, le=60)
    safe_bound_m: float = param(
        0.5, "SAFE gate: output the winning model only while the drift bound B on the jump "
        "of (x, y, z, vx, vy, vz) between mixture and winner stays at or below this; it "
        "bounds the position jump in m and the velocity jump in m/s", unit="m, m/s", gt=0)
    safe_dominance: float = param(0.9, "SAFE gate: least probability of the winning model",
                                  gt=0.5, lt=1)
    confirm_hits: int = param(1, "hits that confirm a track (paper: 1)", ge=1, le=1000)
    delete_misses: int = param(5, "consecutive missed frames that delete a track (paper: 5)",
                               ge=1, le=1000)
    max_dt_s: float = param(0.5, "longest prediction step; a longer gap between frames "
                            "deletes all tracks", unit="s", gt=0)
    covariance_ridge: float = param(1e-9, "ridge added to the diagonal before every Cholesky "
                                    "factorisation (R, S, P_bar, the output covariance)",
                                    unit="m^2 (m^2/s^2 on velocity entries)", gt=0)

    def check(self) -> Iterator[tuple[str, str]]:
        for i, row in enumerate(self.transition):
            if len(row) != 2:
                yield "transition", f"row {i} must have 2 entries"
            elif abs(sum(row) - 1.0) > 1e-9:
                yield "transition", f"row {i} sums to {sum(row)}, not 1"
        if abs(sum(self.initial_mode_prob) - 1.0) > 1e-9:
            yield "initial_mode_prob", f"sums to {sum(self.initial_mode_prob)}, not 1"
        if self.reidentify_s > self.max_dt_s:
            yield "reidentify_s", (f"{self.reidentify_s} s is longer than max_dt_s "
                                   f"({self.max_dt_s} s), the longest prediction step")


# ----------------------------------------------------------------------- avoidance
@dataclass(frozen=True)
class AvoidanceConfig:
    """DR-ACBF: DR-CVaR trigger, acceleration barrier and projection (paper IV-D, V).

    The roles of H, tau and Delta, and the formulation they enter, are documented
    in :mod:`doa_daemon.pipeline.avoidance`.
    """

    horizon_s: float = param(1.0, "prediction horizon H: the barrier constrains an obstacle "
                             "while its closest approach is within H", unit="s", gt=0)
    r_ego_m: float = param(0.5, "radius of the UAV", unit="m", gt=0)
    r_obstacle_m: float = param(0.3, "radius of the obstacle", unit="m", gt=0)
    a_max_mps2: float = param(15.0, "maximum UAV acceleration a (actuator box |a_i| <= a_max "
                              "per NED axis)", unit="m/s^2", gt=0)
    v_max_mps: float = param(7.0, "maximum ego velocity (speed barrier)", unit="m/s", gt=0)
    alpha_total: float = param(0.15, "total risk budget, split equally over the constrained "
                               "obstacles (Cantelli tightening)", gt=0, lt=1)
    cvar_alpha: float = param(0.01, "CVaR risk sensitivity alpha of the trigger (tail "
                              "probability)", gt=0, lt=1)
    wasserstein_radius: float = param(0.05, "Wasserstein (W2) ambiguity radius epsilon_wass "
                                      "around the tracker's Gaussian", unit="m", ge=0)
    clearance_offset_m: float = param(1.0, "lateral clearance offset d_cl the barrier adds "
                                      "to R_sum", unit="m", ge=0)
    smd_lipschitz: float = param(1.5, "sliding-mode differentiator gamma (Lipschitz bound of "
                                 "the obstacle's jerk)", unit="m/s^3", gt=0)
    smd_gains: tuple[float, ...] = param((4.0, 3.0, 2.0), "sliding-mode differentiator "
                                         "gains (L0, L1, L2) of the position, velocity and "
                                         "acceleration corrections", gt=0, length=3)
    smd_regularisation: float = param(1e-2, "alpha_smd: epsilon of the smoothed sign "
                                      "s / (|s| + eps)", unit="m", gt=0)
    smd_max_gap_s: float = param(0.05, "a track update gap longer than this restarts its "
                                 "differentiator", unit="s", gt=0)
    projection_iterations: int = param(15, "Gauss-Southwell iteration budget", ge=1, le=1000)
    projection_relaxation: float = param(1.0, "Gauss-Southwell relaxation factor", gt=0, lt=2)
    projection_tolerance: float = param(1e-9, "projection feasibility tolerance epsilon_proj",
                                        unit="m/s^2", gt=0)
    lateral_only: bool = param(True, "restrict the evasive correction to the horizontal "
                               "plane; vertical keeps the nominal altitude hold (paper: "
                               "space constraints)")
    hold_min_s: float = param(0.3, "shortest manoeuvre hold t_min", unit="s", gt=0)
    hold_max_s: float = param(2.0, "longest manoeuvre hold t_max", unit="s", gt=0)
    reaction_latency_s: float = param(1.5, "tau: span over which the trigger predicts the "
                                      "obstacle (grid 0, Delta, ..., tau)", unit="s", gt=0)
    prediction_step_s: float = param(0.1, "Delta: step of the trigger's prediction grid",
                                     unit="s", gt=0)
    actuation_delay_s: float = param(0.09, "vehicle dead time from command to first "
                                     "motion (paper t_r: 60-100 ms; PX4 SITL: 85-92 ms; "
                                     "`doa-daemon identify` measures it)", unit="s", ge=0,
                                     le=1.0)
    actuation_lag_s: float = param(0.09, "extra effective lag of the vehicle's lateral "
                                   "response after the dead time: moving D takes "
                                   "delay + lag + sqrt(2 D / lateral_accel) (PX4 SITL: "
                                   "0.09 s; 0 for a double integrator)", unit="s", ge=0,
                                   le=1.0)
    lateral_accel_mps2: float = param(
        5.0, "lateral acceleration the vehicle achieves on a full-authority command, "
        "which the timing plans with (PX4 SITL: 6 m/s^2 peak and 5.3 m/s^2 effective "
        "for a 15 m/s^2 command; `doa-daemon identify` measures it). It is not a_max, "
        "the command limit", unit="m/s^2", gt=0)
    timing_margin: float = param(
        1.3, "k_t: the trigger fires when the obstacle could arrive within k_t times the "
        "time the configured vehicle needs to evade, and the barrier plans to clear it "
        "within 1/k_t of the time left; the reserve covers a vehicle slower than "
        "configured (30 % slower needs about 16 % more time)", ge=1.0, le=3.0)
    pass_margin_s: float = param(0.2, "a threat keeps the manoeuvre going until this long "
                                 "after its predicted closest approach", unit="s", ge=0,
                                 le=2.0)
    max_prediction_s: float = param(
        1.0, "longest a threat whose track is lost is predicted (and evaded) on its last "
        "state", unit="s", gt=0, le=5.0)
    reidentify_gate_m: float = param(
        1.0, "a new track within this distance (plus three standard deviations) of a lost "
        "threat's prediction is that threat, not a new trigger", unit="m", ge=0)
    max_threats: int = param(4, "threats one manoeuvre remembers (buffer size)", ge=1,
                             le=32)
    min_obstacle_speed_mps: float = param(
        1.0, "an obstacle slower than this over the ground moves like the static world (a "
        "scatterer tracked from an ego state that was briefly wrong): it never becomes a "
        "threat. A thrown ball flies at 2 m/s and more", unit="m/s", ge=0, le=20)
    trusted_updates: int = param(
        2, "a track updated on a frame whose static world disagreed with the ego state "
        "(the ego check distrusted or corrected it) starts a manoeuvre only after this "
        "many updates on frames it trusts (pipeline.avoidance.provenance): its velocity was "
        "made from the untrusted frames. 1 lets the first trusted update fire, as a "
        "scatterer of a stale-posed room did 0.25 s after the ego check last disagreed in "
        "the recorded flight against real PX4. A track never updated on such a frame is "
        "not held at all", ge=1, le=100)
    no_return_gain_per_s: float = param(
        4.0, "k_ret: until a threat has passed, the velocity away from its path may fall "
        "to zero but not reverse, n . a >= -k_ret (n . v) (the largest braking is k_ret "
        "times that speed)", unit="1/s", gt=0, le=100)
    max_retreat_deg: float = param(
        30.0, "a threat's escape turns back from the perpendicular of its line of sight, "
        "away from it, by the angle phi (at most this) that maximises the miss "
        "1/2 a_lat cos(phi) T(phi)^2, T the time the obstacle needs to arrive while the "
        "vehicle retreats at a_lat sin(phi) (the retreat buys time; 0: the letter's pure "
        "sideways escape)", unit="deg", ge=0, le=60)
    side_known_sigma: float = param(
        1.0, "the first threat's miss along its perpendicular chooses the manoeuvre's side "
        "only when the two sides' worst clearances differ by at least twice this many of "
        "its standard deviations; otherwise the side is not known, and side_hedge_gap "
        "decides", ge=0)
    side_hedge_gap: float = param(
        0.3, "a side that is not known is the one whose escape (the threat's latched "
        "normal, turned back by its retreat) lies the more across the radar's boresight, "
        "|n . b| smaller by more than this: a ball not yet seen comes from the field of "
        "view, travelling away from the boresight, and an escape across it leaves the most "
        "distance from any such ball's path (an escape turned back along it runs down "
        "another ball's path). doa-daemon sim, letter radar, 100 throws a row, contact / "
        "inside R_sum against the miss's side: px4 two balls from opposite sides 27 / 47 "
        "-> 22 / 46 %, at +-25 deg 9 / 26 -> 7 / 18 %, side 45 deg 11 / 24 -> 9 / 25 %, "
        "head-on 5 m/s 7 / 22 both; ideal vehicle opposite 10 / 21 -> 2 / 6 %, +-25 deg "
        "7 / 15 -> 0 / 4 % (0.5 and 0.7 did worse on two balls, 0 made head-on 5 m/s 10 % "
        "contact). 1: never (the miss's side)", ge=0, le=1)
    decision_latency_s: float = param(0.025, "time until the next decision can act: one "
                                      "radar frame (10 ms) plus t_end (15 ms)", unit="s",
                                      ge=0)
    look_gap_s: float = param(
        0.1, "time until the radar may next see the obstacle, added to decision_latency_s "
        "in the trigger's timing: a decision can only act on a ball it sees, and the "
        "letter's radar sees a tennis ball in 4-8 % of its 10 ms frames at 1-5 m (Table "
        "III), one look every 0.08-0.14 s at the median. Without it a slow ball's trigger "
        "waits for the next look after its last chance (doa-daemon sim, px4, 100 head-on "
        "throws at 3 m/s: 3 % contact and 6 % inside R_sum at 0, 0 % and 2 % at 0.1 s, "
        "0 % and 1 % at 0.2 s; faster balls fire at their first look either way). It costs "
        "triggers on pass-bys: 3 m at 3-8.4 m/s, 66 % -> 74 % (0.1 s) -> 85 % (0.2 s). "
        "0 for a radar that sees the ball in every frame", unit="s", ge=0, le=1.0)
    speed_barrier_gain: float = param(10.0, "k_v of the speed barrier "
                                      "v . a <= k_v (v_max^2 - |v|^2) / 2", unit="1/s", gt=0)
    barrier_authority: float = param(0.999, "fraction of the actuator's remaining capability "
                                     "along a barrier normal that one barrier may demand",
                                     gt=0, le=1)
    brake_gain_per_s: float = param(
        4.0, "k_b: once a manoeuvre's threats have passed it settles, the command a brake "
        "on the velocity the manoeuvre added, a = -k_b v_e (|a| <= a_max; the vertical "
        "keeps the altitude hold), instead of coasting on acceleration setpoints",
        unit="1/s", gt=0, le=100)
    brake_when_clear: bool = param(
        True, "brake while the threats are still coming, as far as their clearance "
        "allows: the manoeuvre's nominal is the brake -k_b v_e from the start, and each "
        "threat's row asks the acceleration its clearance needs (n . a >= a_req) instead "
        "of that much on top of the nominal, so the escape ends once the predicted miss "
        "is reached. False: the escape coasts at its speed until the threats have "
        "passed. doa-daemon sim, letter radar, 100 throws a row, px4: the same contact in "
        "every row, inside R_sum within 1 point, excursion median / max head-on 3 m/s "
        "3.8 / 7.1 -> 2.8 / 4.2 m, 5 m/s 3.5 / 7.1 -> 2.7 / 5.2, side 45 deg 3.4 / 6.0 -> "
        "2.7 / 4.0, two balls from opposite sides 3.7 / 6.7 -> 3.1 / 4.7; the ideal "
        "vehicle's maxima 18-38 m -> 3-9 m (pass-bys 22-25 m), at a cost at its fastest "
        "balls: 8.4 m/s 21 -> 23 % contact, 6.5 m/s 9 -> 13 % inside R_sum. Before the "
        "side hedge (side_hedge_gap) it stopped the vehicle on a second ball's path: two "
        "balls 7 -> 11 % contact")
    rest_speed_mps: float = param(
        0.2, "the settling ends once the velocity the manoeuvre added is below this (the "
        "vehicle is at rest), at t_max at the latest; the daemon then holds there and "
        "returns to the nominal path at px4.cruise_speed_mps", unit="m/s", gt=0, le=5.0)
    volume_min_ned_m: tuple[float, ...] = param(
        (), "the flight volume's lower corner (N, E, D) in local NED: an axis-aligned box "
        "that the escape, its braking and the settling never leave (the vehicle's centre "
        "stays r_ego_m inside each face); empty: no volume. A side that is not to be "
        "bounded takes a bound far beyond the flight (e.g. -1000)", unit="m")
    volume_max_ned_m: tuple[float, ...] = param(
        (), "the flight volume's upper corner (N, E, D); empty: no volume", unit="m")
    volume_gain_per_s: float = param(
        4.0, "gamma of each face's barrier h = D - v t_act - v^2 / (2 a_lat) >= 0 (D the "
        "distance to the face, v the speed towards it): dh/dt >= -gamma h bounds the "
        "acceleration towards the face", unit="1/s", gt=0, le=100)
    max_frame_wait_s: float = param(
        0.03, "a radar frame that waited longer than this in the receive buffer (the frame "
        "path was behind: doa_daemon.frame_wait) updates the tracks, but never starts nor "
        "renews a manoeuvre: no evasive setpoint is sent from it", unit="s", gt=0, le=10.0)

    @property
    def r_sum_m(self) -> float:
        """R_sum = r_ego + r_obstacle (paper V: 0.8 m)."""
        return self.r_ego_m + self.r_obstacle_m

    def check(self) -> Iterator[tuple[str, str]]:
        if self.hold_min_s > self.hold_max_s:
            yield "hold_min_s", f"{self.hold_min_s} exceeds hold_max_s {self.hold_max_s}"
        if self.prediction_step_s > self.reaction_latency_s:
            yield "prediction_step_s", (f"{self.prediction_step_s} exceeds reaction_latency_s "
                                        f"{self.reaction_latency_s}")
        lo, hi = self.volume_min_ned_m, self.volume_max_ned_m
        if len(lo) != len(hi) or len(lo) not in (0, 3):
            key = "volume_min_ned_m" if len(lo) not in (0, 3) else "volume_max_ned_m"
            yield key, (f"the volume takes both corners with 3 entries each (N, E, D), or "
                        f"neither; got {len(lo)} and {len(hi)}")
        elif lo:
            for axis, a, b in zip("NED", lo, hi, strict=True):
                if not b - a > 2.0 * self.r_ego_m:
                    yield "volume_max_ned_m", (f"{axis}: {b} is not more than 2 r_ego_m "
                                               f"({2.0 * self.r_ego_m} m) above {a}")

    @property
    def volume(self) -> bool:
        """A flight volume is configured."""
        return len(self.volume_min_ned_m) == 3


@dataclass(frozen=True)
class BoundsConfig:
    """Defaults of the section III analysis (`doa-daemon bounds`, paper Table I)."""

    ranges_m: tuple[float, ...] = param((2.0, 4.0, 5.0, 8.0), "sensing ranges R", unit="m",
                                        gt=0)
    accelerations_mps2: tuple[float, ...] = param((10.0, 25.0, 50.0, 200.0),
                                                  "lateral acceleration budgets a",
                                                  unit="m/s^2", gt=0)
    t_end_s: float = param(0.015, "end-to-end latency t_end = t_det + t_avoid "
                           "(100 Hz sensing + 200 Hz control)", unit="s", ge=0)
    r_sum_m: float = param(0.8, "aggregated radius R_sum", unit="m", gt=0)
    obstacle_speed_mps: float = param(
        8.4, "closing speed of the fastest obstacle the avoidance is for (the letter's "
        "fastest throw, section V: 8.4 m/s); `radar-profile`, `inspect` and `--replay` "
        "say when a radar profile cannot measure or see it in time", unit="m/s", gt=0)


# ------------------------------------------------------------- obstacle distance
@dataclass(frozen=True)
class ObstacleDistanceConfig:
    """The radar's static returns as OBSTACLE_DISTANCE for PX4's Collision Prevention.

    Off by default. When on, the service sends PX4 one MAVLink OBSTACLE_DISTANCE
    (MAV_FRAME_BODY_FRD, 72 sectors of 5 degrees) ``rate_hz`` times a second, each
    sector the nearest static return seen in it since the last message
    (:mod:`~doa_daemon.pipeline.detection.obstacle_map`), and none while the radar delivers no
    frames (PX4 then times the data out). PX4's own parameters: README, "PX4's
    Collision Prevention from the radar".
    """

    enabled: bool = param(False, "send OBSTACLE_DISTANCE to PX4 (its Collision Prevention "
                          "in Position mode, CP_DIST > 0, stops the pilot short of what "
                          "the radar sees)")
    rate_hz: float = param(10.0, "OBSTACLE_DISTANCE rate; PX4 drops a sector not renewed "
                           "within 0.5 s", unit="Hz", ge=10.0, le=20.0)
    band_above_m: float = param(
        0.5, "returns more than this above the vehicle are left out (the ceiling); "
        "measured along gravity, whatever the vehicle's tilt", unit="m", gt=0.0, le=10.0)
    band_below_m: float = param(
        0.5, "returns more than this below the vehicle are left out (the floor, most of "
        "an indoor frame's static returns)", unit="m", gt=0.0, le=10.0)
    field_of_view_deg: float = param(
        160.0, "the radar's horizontal field of view, centred on its boresight (the "
        "letter's radar: +-80 deg); only sectors wholly inside it carry a distance, the "
        "others read 'unknown'", unit="deg", gt=0.0, le=360.0)
    sector_margin_deg: float = param(
        5.0, "a sector also takes the returns this far beyond each of its edges: the "
        "radar's azimuth error (detection.angle_std_rad, 2 sigma ~6 deg) and PX4 "
        "releases with a 10 deg map that read every other sector", unit="deg",
        ge=0.0, le=30.0)
    min_distance_m: float = param(
        0.0, "min_distance sent: nearer returns read as this (0: detection.min_range_m, "
        "the radar's own gate)", unit="m", ge=0.0, le=600.0)
    max_distance_m: float = param(
        0.0, "max_distance sent: returns beyond it are left out and a sector without a "
        "return reads 'nothing within max_distance' (0: detection.max_range_m)",
        unit="m", ge=0.0, le=600.0)


# ----------------------------------------------------------------------------- px4
@dataclass(frozen=True)
class Px4Config:
    """The MAVLink link to PX4 and the setpoint stream (paper Fig. 3: 200 Hz)."""

    connection: str = param("serial:/dev/serial0:921600", "MAVLink link, as pymavlink, MAVSDK "
                            "or MAVROS write it: " + ACCEPTED_FORMS
                            + " (doa_daemon.connection)")
    source_system: int = param(1, "our MAVLink system id (the vehicle's)", ge=1, le=255)
    source_component: int = param(191, "our component id (MAV_COMP_ID_ONBOARD_COMPUTER)",
                                  ge=1, le=255)
    target_system: int = param(1, "the autopilot's system id", ge=1, le=255)
    target_component: int = param(1, "the autopilot's component id", ge=0, le=255)
    setpoint_rate_hz: float = param(200.0, "SET_POSITION_TARGET_LOCAL_NED stream rate",
                                    unit="Hz", gt=2, le=1000)
    heartbeat_timeout_s: float = param(3.0, "the link is lost when no vehicle HEARTBEAT "
                                       "came for this long (PX4 sends 1 Hz)", unit="s", gt=0)
    ego_timeout_s: float = param(0.2, "ego state older than this stops evasive output",
                                 unit="s", gt=0)
    ego_history_samples: int = param(
        64, "samples of each ego stream (position, attitude) kept to place a radar frame "
        "with the pose at its measurement time (64: 0.3 s of attitude at 200 Hz)", ge=2,
        le=4096)
    ego_max_extrapolation_s: float = param(
        0.05, "a frame measured after the newest position sample is placed with that "
        "sample moved on at its velocity for at most this long", unit="s", ge=0, le=1.0)
    allow_mode_switch: bool = param(False, "the daemon may request OFFBOARD itself: only while "
                                    "the vehicle is armed, and never again once the pilot "
                                    "or a failsafe chose another mode (until a restart or "
                                    "SIGUSR1)")
    nominal: str = param("hold", "nominal setpoint: hold the start position, fly waypoints, "
                         "or 'relay' the setpoints of the user's own offboard application "
                         "(MAVSDK, MAVROS, a planner) from relay_connection "
                         "(doa_daemon.px4.relay)", choices=("hold", "waypoints", "relay"))
    relay_connection: str = param(
        "", "nominal = 'relay': the MAVLink endpoint the offboard application talks to, as "
        "px4.connection: 'udpin:127.0.0.1:14541' (the application sends to it: pymavlink "
        "udpout, MAVSDK udpout://, MAVROS udp://@) or 'udpout:127.0.0.1:14541' (the daemon "
        "sends to an application that listens: MAVSDK udpin://, MAVROS udp://:PORT@)")
    relay_timeout_s: float = param(
        0.5, "nominal = 'relay': the application is lost when no valid setpoint came from it "
        "for this long; the daemon then holds where the vehicle is. Keep it below PX4's "
        "COM_OF_LOSS_T (1 s by default), so that the daemon holds before PX4's "
        "offboard-loss failsafe acts", unit="s", gt=0, le=10.0)
    waypoints_ned_m: tuple[tuple[float, ...], ...] = param(
        (), "waypoints in local NED for nominal = 'waypoints'", unit="m")
    cruise_speed_mps: float = param(1.0, "speed limit along the waypoints, and of the "
                                    "return to the path after a manoeuvre", unit="m/s", gt=0)
    resume_hold_s: float = param(
        0.5, "after a manoeuvre the vehicle holds where it came to rest for this long, then "
        "returns to its nominal path (the hold point, or the waypoints) at cruise_speed_mps",
        unit="s", ge=0, le=10.0)
    nominal_kp_per_s2: float = param(4.0, "nominal acceleration a_nom = kp (p_sp - p) + "
                                     "kd (v_sp - v): position gain", unit="1/s^2", gt=0)
    nominal_kd_per_s: float = param(3.0, "nominal acceleration: velocity gain", unit="1/s",
                                    gt=0)
    nominal_accel_limit_mps2: float = param(5.0, "bound on |a_nom| (the avoidance keeps the "
                                            "rest of a_max for evasion)", unit="m/s^2", gt=0)
    ego_stream_rate_hz: float = param(100.0, "rate requested for LOCAL_POSITION_NED and "
                                      "ATTITUDE_QUATERNION", unit="Hz", gt=0, le=500)
    telemetry_period_s: float = param(1.0, "period of the latency histogram publication",
                                      unit="s", gt=0)
    evasive_timeout_s: float = param(
        0.05, "an evasive acceleration is re-sent at most this long after the frame that "
        "decided it; a manoeuvre whose decisions stop (radar silent, frames stalled) or "
        "whose ego state is stale is replaced by a position hold where the vehicle is "
        "(doa_daemon.px4.offboard)", unit="s", gt=0, le=1.0)
    position_limit_m: float = param(
        1000.0, "largest |N|, |E|, |D| of a position setpoint; the setpoint guard replaces "
        "any beyond it (or non-finite) by a hold", unit="m", gt=0)
    signing: str = param("off", "MAVLink 2 signing: 'off'; 'sign' (sign what we send, "
                         "check signed input, accept unsigned); 'require' (also drop "
                         "unsigned and wrongly signed input)",
                         choices=("off", "sign", "require"))
    signing_key_file: str = param("", "the 32-byte signing secret as 64 hex digits, in a "
                                  "file nobody but its owner may read (mode 600 or 400; "
                                  "`doa-daemon keygen FILE` writes one)")
    signing_passphrase_file: str = param(
        "", "instead of signing_key_file: a file (mode 600 or 400) whose one line is the "
        "passphrase the ground station derives its key from (signing_passphrase_kdf). "
        "Never the passphrase itself here: this configuration is no secret, `doa-daemon "
        "config` prints it and every recording keeps a copy")
    signing_passphrase_kdf: str = param(
        "sha256", "how the passphrase becomes the key: 'sha256' (SHA-256 of its UTF-8 "
        "bytes: QGroundControl 4.x-5.x, MAVProxy) or 'pbkdf2-qgc' (QGroundControl's "
        "newer key store: PBKDF2-HMAC-SHA256, its salt, 600,000 iterations)",
        choices=("sha256", "pbkdf2-qgc"))
    signing_state_dir: str = param("/var/lib/doa-daemon", "where the signing timestamp is "
                                   "kept across restarts (the unit's StateDirectory)")
    signing_link_id: int = param(0, "our MAVLink signing link id", ge=0, le=255)
    peer_address: str = param("", "udpin only: accept the vehicle only from IP:PORT "
                              "(empty: the first source that sends a valid, and with "
                              "signing authenticated, message of the target system)")

    def check(self) -> Iterator[tuple[str, str]]:
        try:
            parse_connection(self.connection)
        except ConfigError as exc:
            yield "connection", exc.reason
        for i, wp in enumerate(self.waypoints_ned_m):
            if len(wp) != 3:
                yield "waypoints_ned_m", f"waypoint {i} must have 3 coordinates (N, E, D)"
        if self.nominal == "relay" and not self.relay_connection:
            yield "relay_connection", ("nominal = 'relay' needs the application's endpoint, "
                                       "e.g. relay_connection = \"udpin:127.0.0.1:14541\"")
        if self.relay_connection and self.nominal != "relay":
            yield "relay_connection", (f"is only used with nominal = 'relay' (nominal is "
                                       f"{self.nominal!r}): remove it or set nominal")
        if self.relay_connection:
            try:
                relay = parse_connection(self.relay_connection, "px4.relay_connection")
            except ConfigError as exc:
                yield "relay_connection", exc.reason
            else:
                try:
                    vehicle = parse_connection(self.connection)
                except ConfigError:
                    vehicle = None          # reported above, under px4.connection
                if vehicle is not None and (relay == vehicle or (
                        relay.kind == vehicle.kind != "serial" and relay.number != 0
                        and relay.number == vehicle.number)):
                    yield "relay_connection", ("is the vehicle's own endpoint "
                                               "(px4.connection): the application needs one "
                                               "of its own")
        if self.nominal == "waypoints" and not self.waypoints_ned_m:
            yield "waypoints_ned_m", "nominal = 'waypoints' needs at least one waypoint"
        for i, wp in enumerate(self.waypoints_ned_m):
            if any(abs(c) > self.position_limit_m for c in wp):
                yield "waypoints_ned_m", (f"waypoint {i} lies beyond position_limit_m "
                                          f"{self.position_limit_m}")
        if self.signing_key_file and self.signing_passphrase_file:
            yield "signing_passphrase_file", ("is given together with px4.signing_key_file: "
                                              "one key, from one of them")
        elif self.signing != "off" and not (self.signing_key_file
                                            or self.signing_passphrase_file):
            yield "signing_key_file", (f"signing = {self.signing!r} needs a key file (or "
                                       "px4.signing_passphrase_file)")
        if self.peer_address:
            host, sep, port = self.peer_address.rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
                yield "peer_address", f"{self.peer_address!r} is not IP:PORT"


@dataclass(frozen=True)
class DaemonConfig:
    """Process wiring: logging, recording, fault handling."""

    log_level: str = param("info", "structlog level",
                           choices=("debug", "info", "warning", "error"))
    record_dir: str = param("", "write a msgpack recording of every run here (empty: off; "
                            "a directory: each run's file is named by its start time)")
    radar_silence_s: float = param(0.25, "no frame for this long raises the stalled-sensor "
                                   "warning", unit="s", gt=0)
    reopen_backoff_min_s: float = param(0.1, "first delay before reopening a lost serial port",
                                        unit="s", gt=0)
    reopen_backoff_max_s: float = param(5.0, "longest delay between reopen attempts",
                                        unit="s", gt=0)
    tick_spin_s: float = param(0.0003, "without busy_poll: the 200 Hz timer wakes this early "
                               "and spins to its deadline (hides the platform's wake-up "
                               "jitter; costs tick_spin / period of a core; 0: off)",
                               unit="s", ge=0, lt=0.004)
    busy_poll: bool = param(True, "never sleep in the event loop: poll the radar and MAVLink "
                            "without blocking. Costs one core at 100 %; removes the wake-up "
                            "latency of an idle CPU (here 0.60 -> 0.15 ms median, 1.41 -> "
                            "0.29 ms p99 radar-to-setpoint: benchmarks/results/bench_daemon.md)."
                            " Never under a real-time policy: a real-time task that never "
                            "sleeps would starve the kernel threads it depends on")
    realtime_priority: int = param(
        0, "SCHED_FIFO priority the daemon gives itself at start (1-99); 0: keep the policy "
        "it was started with (the unit's CPUSchedulingPolicy=fifo). Where the system refuses "
        "it (no CAP_SYS_NICE nor RLIMIT_RTPRIO, a system call filter) it is logged once and "
        "the daemon runs on", ge=0, le=99)
    cpu_affinity: tuple[int, ...] = param(
        (), "CPU cores the daemon may run on (empty: any; the unit's CPUAffinity= does the "
        "same); refused: logged once, the daemon runs on", ge=0, le=1023)
    lock_memory: bool = param(
        True, "lock the daemon's memory in RAM (mlockall) after the warm-up, so that no page "
        "fault of the frame path waits for the disk; needs LimitMEMLOCK=infinity (the unit "
        "sets it) or CAP_IPC_LOCK, else logged once and the daemon runs on")
    replay_hover_ned_m: tuple[float, ...] = param(
        (0.0, 0.0, -1.5), "ego position assumed when replaying raw TLV captures (hover; "
        "paper V-D: ~1.5 m)", unit="m", length=3)
    replay_hover_yaw_deg: float = param(0.0, "ego heading assumed when replaying raw TLV "
                                        "captures", unit="deg", ge=-180, le=180)
    log_format: str = param("auto", "log lines as 'journal' (systemd's native protocol, "
                            "with fields), 'json' (for pipes), 'console' (readable text) or "
                            "'auto' (journal when systemd connected stderr to it, console "
                            "on a terminal, JSON otherwise; --log-format overrides)",
                            choices=("auto", "console", "json", "journal"))

    def check(self) -> Iterator[tuple[str, str]]:
        if self.reopen_backoff_min_s > self.reopen_backoff_max_s:
            yield "reopen_backoff_min_s", "exceeds reopen_backoff_max_s"
        if self.record_dir.lower().endswith(".mcap"):
            yield "record_dir", ("a directory, not an MCAP file: a service that restarts would "
                                 "write over its last flight (--record FILE.mcap is for a run "
                                 "started by hand)")


@dataclass(frozen=True)
class Config:
    """The whole configuration; every section defaults to the paper's values."""

    radar: RadarConfig = field(default_factory=RadarConfig)
    mounting: MountingConfig = field(default_factory=MountingConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    ego_check: EgoCheckConfig = field(default_factory=EgoCheckConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    bounds: BoundsConfig = field(default_factory=BoundsConfig)
    px4: Px4Config = field(default_factory=Px4Config)
    obstacle_distance: ObstacleDistanceConfig = field(default_factory=ObstacleDistanceConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)

    def check(self) -> Iterator[tuple[str, str]]:
        lo, hi = obstacle_distance_limits_m(self)
        if not lo < hi:
            yield "obstacle_distance.min_distance_m", (
                f"{lo} m (as resolved) is not below max_distance_m {hi} m")


def obstacle_distance_limits_m(cfg: Config) -> tuple[float, float]:
    """(min_distance, max_distance) of OBSTACLE_DISTANCE [m], a 0 key resolved to the
    detection stage's range gate (``detection.min_range_m`` / ``max_range_m``)."""
    od, det = cfg.obstacle_distance, cfg.detection
    return (od.min_distance_m or det.min_range_m, od.max_distance_m or det.max_range_m)


# ---------------------------------------------------------------------- machinery
def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return f"array of {_type_name(args[0])}"
    return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(tp, str(tp))


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    """Check ``value`` against the annotation ``tp``; return it in canonical form."""
    origin = typing.get_origin(tp)
    if origin is tuple:
        inner = typing.get_args(tp)[0]
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, f"expected {_type_name(tp)}, got "
                              f"{type(value).__name__} {value!r}")
        return tuple(_coerce(v, inner, f"{key}[{i}]", source) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected a boolean, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(source, key, f"{str(value)[:20]}... ({len(str(value))} "
                              "digits) is too large for a number") from None
        if math.isnan(value):
            raise ConfigError(source, key, "NaN is not a value")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} for {key}")


def _numbers(value: Any) -> Iterator[float]:
    if isinstance(value, tuple):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, int | float) and not isinstance(value, bool):
        yield value


def _check_field(value: Any, meta: Mapping[str, Any], key: str, source: str) -> None:
    length = meta.get("length")
    if length is not None and len(value) != length:
        raise ConfigError(source, key, f"must have {length} entries, has {len(value)}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(source, key, f"{value!r} is not one of {', '.join(choices)}")
    max_abs = meta.get("max_abs", DEFAULT_MAX_ABS)
    for v in _numbers(value):
        if isinstance(v, float) and not abs(v) <= max_abs:  # integers: their `le`
            what = ("is not finite" if math.isinf(v)
                    else f"exceeds the largest magnitude {max_abs:g}")
            raise ConfigError(source, key, f"{v} {what}")
        if meta.get("ge") is not None and not v >= meta["ge"]:
            raise ConfigError(source, key, f"{v} is below the minimum {meta['ge']}")
        if meta.get("gt") is not None and not v > meta["gt"]:
            raise ConfigError(source, key, f"{v} must be greater than {meta['gt']}")
        if meta.get("le") is not None and not v <= meta["le"]:
            raise ConfigError(source, key, f"{v} is above the maximum {meta['le']}")
        if meta.get("lt") is not None and not v < meta["lt"]:
            raise ConfigError(source, key, f"{v} must be less than {meta['lt']}")


def _build(cls: type, data: Mapping[str, Any], prefix: str, source: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix, f"expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    known = set(fields) | set(getattr(cls, "input_keys", ()))
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(source, f"{prefix}.{unknown[0]}" if prefix else unknown[0],
                          f"unknown key (known: {', '.join(sorted(known))})")
    normalise = getattr(cls, "normalise_input", None)
    if normalise is not None:   # keys that stand for a field (mounting's angles)
        data = normalise(data, prefix, source)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        key = f"{prefix}.{name}" if prefix else name
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, value, key, source)
            continue
        value = _coerce(value, tp, key, source)
        _check_field(value, f.metadata, key, source)
        kwargs[name] = value
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        for name, reason in check():
            raise ConfigError(source, f"{prefix}.{name}" if prefix else name, reason)
    return obj


def config_from_mapping(data: Mapping[str, Any], source: str = "<config>") -> Config:
    """Build and validate a :class:`Config` from a parsed TOML mapping."""
    return _build(Config, data, "", source)


def load_config(path: str | Path | None) -> Config:
    """Load ``path`` (TOML) over the paper's defaults; ``None`` gives the defaults.

    Raises :class:`ConfigError` naming the file, the key and the reason.
    """
    if path is None:
        return Config()
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(source, "", f"not UTF-8 text (byte offset {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"TOML syntax: {exc}") from None
    return config_from_mapping(data, source)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def to_toml(cfg: Config) -> str:
    """The configuration as TOML with each key's meaning and unit; loads back equal."""
    lines = ["# doa-daemon effective configuration", ""]
    for section in dataclasses.fields(cfg):
        obj = getattr(cfg, section.name)
        lines.append(f"[{section.name}]")
        for f in dataclasses.fields(obj):
            doc = f.metadata.get("doc", "")
            unit = f.metadata.get("unit", "")
            lines.append(f"# {doc}" + (f" [{unit}]" if unit else ""))
            lines.append(f"{f.name} = {_toml_value(getattr(obj, f.name))}")
        comments = getattr(obj, "toml_comments", None)
        if comments is not None:
            lines.extend(comments())
        lines.append("")
    return "\n".join(lines)
