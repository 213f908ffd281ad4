"""Log lines: JSON off a terminal, text on one; the avoidance lines say what happened."""

from __future__ import annotations

import io
import json
import os
import types

import numpy as np
import pytest
import structlog
from structlog.testing import capture_logs

from doa_daemon.logs import AvoidanceLog, command_fields, configure_logging, resolve_format
from doa_daemon.pipeline.avoidance import AvoidanceCommand, TrackArrays
from doa_daemon.pipeline.ego import EgoState


@pytest.fixture(autouse=True)
def _restore_structlog():
    yield
    structlog.reset_defaults()


def _tty():
    master, slave = os.openpty()
    return os.fdopen(master, "rb", buffering=0), open(slave, "w")  # noqa: SIM115


def test_auto_is_json_in_a_pipe_and_text_on_a_terminal() -> None:
    pipe = io.StringIO()
    assert configure_logging(stream=pipe) == "json"
    structlog.get_logger().warning("radar_silent", hint="no bytes")
    record = json.loads(pipe.getvalue())
    assert record["event"] == "radar_silent" and record["level"] == "warning"
    reader, tty = _tty()
    try:
        assert configure_logging(stream=tty) == "console"
        structlog.get_logger().warning("radar_silent", hint="no bytes")
        tty.flush()
        text = reader.read(4096).decode()
    finally:
        reader.close()
        tty.close()
    assert "radar_silent" in text and "hint" in text and "{" not in text


@pytest.mark.parametrize("fmt", ["json", "console"])
def test_a_format_can_be_forced(fmt) -> None:
    out = io.StringIO()
    assert configure_logging(stream=out, fmt=fmt) == fmt
    structlog.get_logger().info("ready", setpoint_rate_hz=200.0)
    text = out.getvalue()
    assert ("{" in text) == (fmt == "json") and "ready" in text


def test_an_unknown_format_is_refused() -> None:
    with pytest.raises(ValueError, match="log format"):
        resolve_format("xml", io.StringIO())


def _scene():
    tracks = TrackArrays(4)
    ego = EgoState()
    ego.assign((0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 1)
    return tracks, ego


def _confirm(tracks, slot: int, track_id: int, pos, vel) -> None:
    tracks.status[slot], tracks.track_id[slot] = 2, track_id
    tracks.pos[slot], tracks.vel[slot] = pos, vel


def test_a_throw_reads_as_track_trigger_manoeuvre_end() -> None:
    tracks, ego = _scene()
    cmd = AvoidanceCommand()
    with capture_logs() as logs:
        av = AvoidanceLog(structlog.get_logger())
        av.step(tracks, cmd, ego, 0)                           # nothing yet
        _confirm(tracks, 0, 7, (4.0, -0.2, -1.5), (-8.0, 0.0, 0.0))
        av.step(tracks, cmd, ego, 10_000_000)
        cmd.triggered = cmd.active = True
        cmd.d_t_m, cmd.d_crit_m, cmd.obstacle_id = 3.2, 1.8, 7
        cmd.accel_ned_mps2[:] = (0.1, 15.0, 0.0)
        av.step(tracks, cmd, ego, 20_000_000)
        cmd.triggered = False
        for k in range(3, 53):                                  # 0.5 s of manoeuvre
            av.step(tracks, cmd, ego, k * 10_000_000)
        cmd.active = False
        tracks.status[0] = 0
        av.step(tracks, cmd, ego, 530_000_000)
    events = [e["event"] for e in logs]
    assert events == ["track_confirmed", "trigger", "manoeuvre_started", "track_lost",
                      "manoeuvre_ended"]
    confirmed, trigger, _, _, ended = logs
    assert confirmed["track_id"] == 7 and confirmed["range_m"] == pytest.approx(4.0, abs=0.01)
    assert confirmed["closing_mps"] == pytest.approx(8.0, abs=0.1)
    assert trigger["log_level"] == "warning"
    assert (trigger["d_t_m"], trigger["d_crit_m"], trigger["obstacle_id"]) == (3.2, 1.8, 7)
    assert trigger["accel_ned_mps2"] == [0.1, 15.0, 0.0] and trigger["output"] == "sent"
    assert ended["duration_s"] == pytest.approx(0.51) and ended["frames"] == 51
    assert ended["peak_accel_mps2"] == pytest.approx(15.0, abs=0.01)


def test_a_field_the_avoider_adds_appears_on_its_lines() -> None:
    cmd = types.SimpleNamespace(obstacle_id=3, accel_ned_mps2=np.array([0.0, -9.0, 0.0]),
                                fallback=False, widening_m=0.125, side="left")
    fields = command_fields(cmd)
    assert fields["side"] == "left" and fields["widening_m"] == 0.125
    assert "fallback" not in fields
    cmd.fallback = True
    assert command_fields(cmd)["fallback"] is True


def test_non_finite_numbers_become_null_not_nan() -> None:
    cmd = AvoidanceCommand()
    cmd.accel_ned_mps2[:] = (np.nan, 1.0, np.inf)
    assert command_fields(cmd)["accel_ned_mps2"] == [None, 1.0, None]
