"""Configuration: paper defaults, TOML round trip, and errors that name file, key, reason."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, config_from_mapping, load_config, to_toml
from doa_daemon.errors import ConfigError


def test_defaults_are_the_papers_values() -> None:
    cfg = Config()
    assert cfg.detection.dynamic_threshold_mps == 0.5
    # the one departure: W = 2 frames, not the letter's 1 (a tennis ball at 4-5 m gives
    # one point a frame; config.py and doa-daemon sim say why)
    assert cfg.detection.window_frames == 2
    assert cfg.detection.eps_m == 0.5 and cfg.detection.min_points == 2
    assert cfg.tracker.confirm_hits == 1 and cfg.tracker.delete_misses == 5
    a = cfg.avoidance
    assert (a.horizon_s, a.a_max_mps2, a.v_max_mps) == (1.0, 15.0, 7.0)
    assert a.r_sum_m == pytest.approx(0.8)
    assert (a.alpha_total, a.cvar_alpha, a.wasserstein_radius) == (0.15, 0.01, 0.05)
    assert (a.smd_lipschitz, a.smd_gains, a.smd_regularisation) == (1.5, (4.0, 3.0, 2.0), 1e-2)
    assert (a.projection_iterations, a.projection_relaxation, a.projection_tolerance) == (
        15, 1.0, 1e-9)
    assert (a.hold_min_s, a.hold_max_s, a.reaction_latency_s, a.prediction_step_s) == (
        0.3, 2.0, 1.5, 0.1)
    assert a.clearance_offset_m == 1.0
    assert cfg.px4.setpoint_rate_hz == 200.0
    assert cfg.radar.frame_period_s == 0.010


def test_toml_round_trip(tmp_path) -> None:
    text = to_toml(Config())
    path = tmp_path / "doa.toml"
    path.write_text(text)
    assert load_config(path) == Config()
    assert tomllib.loads(text)["detection"]["eps_m"] == 0.5


def test_partial_file_overrides_only_its_keys(tmp_path) -> None:
    path = tmp_path / "doa.toml"
    path.write_text("[detection]\neps_m = 0.7\n[px4]\nconnection = 'udpin:127.0.0.1:14540'\n")
    cfg = load_config(path)
    assert cfg.detection.eps_m == 0.7
    assert cfg.px4.connection == "udpin:127.0.0.1:14540"
    assert cfg.detection.min_points == 2


@pytest.mark.parametrize(
    ("text", "key", "fragment"),
    [
        ("[detection]\nepsm = 1.0\n", "detection.epsm", "unknown key"),
        ("[detectoin]\n", "detectoin", "unknown key"),
        ("[detection]\neps_m = 'wide'\n", "detection.eps_m", "expected a number"),
        ("[detection]\nmin_points = 2.5\n", "detection.min_points", "expected an integer"),
        ("[detection]\nmin_points = true\n", "detection.min_points", "expected an integer"),
        ("[detection]\neps_m = -0.5\n", "detection.eps_m", "greater than 0"),
        ("[tracker]\ntransition = [[0.9, 0.2], [0.1, 0.9]]\n", "tracker.transition", "sums to"),
        ("[radar]\ndialect = 'sdk9'\n", "radar.dialect", "not one of"),
        ("[mounting]\noffset_body_m = [0, 0]\n", "mounting.offset_body_m", "3 entries"),
        ("[mounting]\nrotation_body_from_radar = [[1,0,0],[0,1,0],[0,0,-1]]\n",
         "mounting.rotation_body_from_radar", "reflection"),
        ("[mounting]\nrotation_body_from_radar = [[1,0,0],[1,0,0],[0,0,1]]\n",
         "mounting.rotation_body_from_radar", "orthonormal"),
        ("[avoidance]\nhold_min_s = 3.0\n", "avoidance.hold_min_s", "exceeds"),
        ("[px4]\nnominal = 'waypoints'\n", "px4.waypoints_ned_m", "at least one"),
        ("[px4]\nwaypoints_ned_m = [[1, 2]]\n", "px4.waypoints_ned_m", "3 coordinates"),
        ("detection = 3\n", "detection", "expected a table"),
    ],
)
def test_bad_values_name_file_key_and_reason(tmp_path, text, key, fragment) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == key
    assert fragment in info.value.reason
    assert str(path) in str(info.value)


def test_syntax_error_and_missing_file_name_the_file(tmp_path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[detection\n")
    with pytest.raises(ConfigError, match="broken.toml: TOML syntax"):
        load_config(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")


_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                     st.floats(allow_nan=True), st.text(max_size=5))
_VALUES = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=4), max_leaves=8)


@settings(max_examples=300, deadline=None)
@given(section=st.sampled_from([f.name for f in dataclasses.fields(Config)]),
       data=st.data())
def test_any_value_is_accepted_or_rejected_with_config_error(section, data) -> None:
    """Property: arbitrary values never raise anything but ConfigError."""
    cls = type(getattr(Config(), section))
    key = data.draw(st.sampled_from([f.name for f in dataclasses.fields(cls)]))
    value = data.draw(_VALUES)
    if value is None:
        value = {}
    try:
        cfg = config_from_mapping({section: {key: value}})
    except ConfigError as exc:
        assert exc.key.startswith(f"{section}.{key}")
    else:
        assert isinstance(cfg, Config)


def test_cli_config_prints_effective_configuration(tmp_path, capsys) -> None:
    from doa_daemon.cli import main

    path = tmp_path / "doa.toml"
    path.write_text("[avoidance]\na_max_mps2 = 12.0\n")
    assert main(["config", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert tomllib.loads(out)["avoidance"]["a_max_mps2"] == 12.0
    path.write_text("[avoidance]\na_max_mps2 = 0\n")
    assert main(["config", "--config", str(path)]) == 2
    assert "avoidance.a_max_mps2" in capsys.readouterr().err


# -- issue 10 item 3: nothing absurd gets past the loader -------------------------------
def _float_keys() -> list[tuple[str, str]]:
    keys = []
    for section in dataclasses.fields(Config):
        cls = type(getattr(Config(), section.name))
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if tp is float or (typing.get_origin(tp) is tuple
                               and float in _leaf_types(tp)):
                keys.append((section.name, f.name))
    return keys


def _leaf_types(tp) -> set:
    if typing.get_origin(tp) is tuple:
        return set().union(*(_leaf_types(a) for a in typing.get_args(tp) if a is not ...))
    return {tp}


def _shaped_like(default, x: float):
    if isinstance(default, tuple):
        if not default:
            return [[x, 0.0, 0.0]]
        return [_shaped_like(d, x) for d in default]
    return x


@pytest.mark.parametrize("value", [math.inf, -math.inf, 1e300, -1e300])
def test_every_float_key_rejects_infinity_and_absurd_magnitudes(value) -> None:
    """45 float keys accepted inf (a_max = inf commanded (inf, inf, 0) m/s^2)."""
    keys = _float_keys()
    assert len(keys) >= 45
    for section, key in keys:
        default = getattr(getattr(Config(), section), key)
        with pytest.raises(ConfigError, match=f"{section}.{key}"):
            config_from_mapping({section: {key: _shaped_like(default, value)}})


def test_inf_written_in_toml_and_a_400_digit_number_are_config_errors(tmp_path) -> None:
    path = tmp_path / "doa.toml"
    for text, key in (("[avoidance]\na_max_mps2 = inf\n", "avoidance.a_max_mps2"),
                      ("[px4]\nheartbeat_timeout_s = inf\n", "px4.heartbeat_timeout_s"),
                      ("[mounting]\noffset_body_m = [inf, 0, 0]\n", "mounting.offset_body_m"),
                      ("[px4]\nego_timeout_s = " + "9" * 400 + "\n", "px4.ego_timeout_s"),
                      ("[mounting]\noffset_body_m = [" + "9" * 400 + ", 0, 0]\n",
                       "mounting.offset_body_m")):
        path.write_text(text)
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_config(path)


def test_every_integer_key_has_an_upper_bound() -> None:
    """Buffer sizes up to 2**62 were accepted: a MemoryError traceback at start."""
    for section in dataclasses.fields(Config):
        cls = type(getattr(Config(), section.name))
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if hints[f.name] is int:
                assert f.metadata["le"] is not None, f"{section.name}.{f.name}"
                with pytest.raises(ConfigError, match=f"{section.name}.{f.name}"):
                    config_from_mapping({section.name: {f.name: 2**62}})


# -- the radar's mounting as roll, pitch, yaw -------------------------------------------
from doa_daemon.config import (  # noqa: E402
    RADAR_FORWARD_UPRIGHT,
    MountingConfig,
    rotation_from_rpy_deg,
    rpy_deg_from_rotation,
)

_ANGLES = st.tuples(st.floats(-180, 180), st.floats(-90, 90), st.floats(-180, 180))


def _np(rot):
    import numpy as np

    return np.array(rot, dtype=float)


@settings(max_examples=300, deadline=None)
@given(rpy=_ANGLES)
def test_rpy_is_intrinsic_zyx_as_scipy_computes_it(rpy) -> None:
    """R_br = Rz(yaw) Ry(pitch) Rx(roll) C, scipy's intrinsic 'ZYX' (PX4's Dcm(Euler))."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    roll, pitch, yaw = rpy
    expected = (Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()
                @ _np(RADAR_FORWARD_UPRIGHT))
    np.testing.assert_allclose(_np(rotation_from_rpy_deg(roll, pitch, yaw)), expected,
                               atol=1e-12)


def test_rpy_means_what_a_pilot_expects() -> None:
    """0, 0, 0 is the default mounting; yaw 90 looks right; pitch 20 looks up; roll 90
    puts the radar's right side down. The boresight is the radar's y."""
    import numpy as np

    assert rotation_from_rpy_deg(0, 0, 0) == MountingConfig().rotation_body_from_radar
    assert MountingConfig().rpy_deg == (0.0, 0.0, 0.0)
    boresight = (0.0, 1.0, 0.0)
    np.testing.assert_allclose(_np(rotation_from_rpy_deg(0, 0, 90)) @ boresight,
                               (0, 1, 0), atol=1e-12)            # body y: right
    up = _np(rotation_from_rpy_deg(0, 20, 0)) @ boresight
    assert up[2] < 0 and math.isclose(math.degrees(math.atan2(-up[2], up[0])), 20.0)
    right = _np(rotation_from_rpy_deg(90, 0, 0)) @ (1.0, 0.0, 0.0)
    np.testing.assert_allclose(right, (0, 0, 1), atol=1e-12)     # body z: down


def _rotation(q):
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


_QUATERNIONS = st.tuples(*[st.floats(-1, 1)] * 4).filter(
    lambda q: sum(c * c for c in q) > 1e-3)


@settings(max_examples=500, deadline=None)
@given(q=_QUATERNIONS, lock=st.sampled_from([None, 90.0, -90.0]), yaw=st.floats(-180, 180))
def test_matrix_to_rpy_to_matrix_is_the_same_rotation(q, lock, yaw) -> None:
    """Property: any rotation (and the gimbal-locked ones, pitch +-90) survives the
    round trip; the angles are in their ranges."""
    import numpy as np

    rot = _rotation(q) if lock is None else rotation_from_rpy_deg(0.0, lock, yaw)
    roll, pitch, yaw_out = rpy_deg_from_rotation(rot)
    assert -180 <= roll <= 180 and -90 <= pitch <= 90 and -180 <= yaw_out <= 180
    np.testing.assert_allclose(_np(rotation_from_rpy_deg(roll, pitch, yaw_out)), _np(rot),
                               atol=1e-7)


def test_rpy_keys_give_the_matrix_and_config_prints_both(tmp_path, capsys) -> None:
    from doa_daemon.cli import main

    path = tmp_path / "doa.toml"
    path.write_text("[mounting]\nyaw_deg = 90\npitch_deg = -10.5\n")
    cfg = load_config(path)
    assert cfg.mounting == MountingConfig.from_rpy_deg(0.0, -10.5, 90.0)
    assert cfg.mounting.rpy_deg == pytest.approx((0.0, -10.5, 90.0))
    assert main(["config", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    mounting = out.split("[mounting]")[1].split("\n[")[0]
    assert "rotation_body_from_radar = [[" in mounting
    assert "# roll_deg = 0.0" in mounting and "# pitch_deg = -10.5" in mounting
    assert "# yaw_deg = 90.0" in mounting
    reloaded = tmp_path / "effective.toml"
    reloaded.write_text(out)
    assert load_config(reloaded) == cfg        # the printed file loads back the same


@pytest.mark.parametrize("rpy_key", ["roll_deg", "pitch_deg", "yaw_deg"])
def test_the_matrix_and_an_angle_together_are_an_error_naming_both(rpy_key) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"mounting": {rpy_key: 5.0, "rotation_body_from_radar":
                                          [list(r) for r in RADAR_FORWARD_UPRIGHT]}})
    assert info.value.key == "mounting.rotation_body_from_radar"
    assert f"mounting.{rpy_key}" in info.value.reason and "not both" in info.value.reason


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(["roll_deg", "pitch_deg", "yaw_deg"]), value=_VALUES)
def test_any_angle_value_is_accepted_or_a_config_error_naming_it(key, value) -> None:
    try:
        cfg = config_from_mapping({"mounting": {key: value}})
    except ConfigError as exc:
        assert exc.key == f"mounting.{key}"
    else:
        limit = 90 if key == "pitch_deg" else 180
        assert abs(value) <= limit and not isinstance(value, bool)
        assert cfg.mounting.check is not None
        assert dict(zip(("roll_deg", "pitch_deg", "yaw_deg"), cfg.mounting.rpy_deg,
                        strict=True))[key] == pytest.approx(value, abs=1e-9) or (
            abs(value) == 180 or abs(value) == 90)


def test_a_range_gate_that_lets_nothing_in_is_refused() -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_mapping({"detection": {"min_range_m": 15.0, "max_range_m": 15.0}})
    assert exc.value.key == "detection.min_range_m"


def test_obstacle_distance_limits_that_cross_are_refused() -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_mapping({"obstacle_distance": {"min_distance_m": 10.0,
                                                   "max_distance_m": 5.0}})
    assert exc.value.key == "obstacle_distance.min_distance_m"
