"""The real daemon process end to end: a pty radar paced at its baud, a fake PX4 on UDP.

Each test starts ``python -m doa_daemon`` (the service itself) against
:class:`~doa_daemon.sim.hil.RadarPty` and :class:`~doa_daemon.sim.sitl.FakeVehicle`.
Latency here is measured outside the daemon: from the frame's last byte written
into the pty to the kernel receive time of the setpoint it caused.
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.px4.messages import TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION
from doa_daemon.sim.hil import DaemonProcess, FakeRadarCli, RadarPty, cli_done
from doa_daemon.sim.sitl import FakeVehicle
from doa_daemon.sim.scene import ThrowScene, scene_frames

READY_TIMEOUT_S = 240  # a cold Numba cache compiles everything first
#: How long a test waits for one of the daemon's events: a bound against hanging, not
#: a speed requirement (beside two busy loops per core an event came 2+ s late).
EVENT_WAIT_S = 30.0


@pytest.fixture(scope="module", autouse=True)
def _warm_cache() -> None:
    """Compile the kernels into the shared cache once, so each daemon starts fast."""
    Core(Config()).warm_up()


class Rig:
    def __init__(self, tmp_path, overrides=None, env=None) -> None:
        self.radar = RadarPty(str(tmp_path / "radar-data"), 3_125_000)
        self.radar.plug()
        # As deployed (README: a dedicated core), the daemon gets a core of its own
        # and the harness (vehicle threads, pty writer) the others, where there are.
        self._affinity = os.sched_getaffinity(0)
        cores = sorted(self._affinity)
        prefix: tuple[str, ...] = ()
        if len(cores) >= 2 and shutil.which("taskset"):
            prefix = ("taskset", "-c", str(cores[-1]))
            os.sched_setaffinity(0, set(cores[:-1]))
        self.daemon = DaemonProcess(str(tmp_path), self.radar.link,
                                    overrides=overrides or {}, env=env, prefix=prefix)
        self.vehicle = FakeVehicle(self.daemon.port).start()
        self.daemon.wait_for("ready", READY_TIMEOUT_S)
        self.daemon.wait_for("vehicle_link_up", EVENT_WAIT_S)

    def close(self) -> None:
        code = self.daemon.stop()
        self.vehicle.stop()
        self.radar.unplug()
        os.sched_setaffinity(0, self._affinity)
        assert code == 0, "".join(self.daemon.raw_lines[-20:])
        assert not self.daemon.events("internal_error"), self.daemon.events("internal_error")

    def setpoints(self, mask: int, since_ns: int = 0):
        return [r for r in self.vehicle.messages("SET_POSITION_TARGET_LOCAL_NED")
                if r.msg.type_mask == mask and r.t_realtime_ns >= since_ns]


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(env=None, **overrides):
        r = Rig(tmp_path, overrides, env)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def _throws(n: int, start_s: float = 0.0, **scene) -> list[tuple[float, bytes]]:
    out = []
    for j in range(n):
        for t, data in scene_frames(ThrowScene(seed=j + 1, **scene)):
            out.append((start_s + 2.0 * j + t, data))
    return out


def _nominal_only(r: Rig):
    """6 s of frames without a ball: the nominal setpoints' receive times [ms]."""
    t0 = time.time_ns()
    # 6 s, about 1,200 periods: scheduling interference on a shared 2-core machine
    # comes in bursts, and a p99 over a 2 s window was decided by a single burst.
    r.radar.play(_throws(3, ball=False)).result()
    nominal = r.setpoints(TYPE_MASK_POSITION, t0)
    assert not r.setpoints(TYPE_MASK_ACCELERATION), "evasion without an obstacle"
    assert not r.vehicle.messages("OBSTACLE_DISTANCE"), "obstacle_distance is off by default"
    return np.array([m.t_realtime_ns for m in nominal]) / 1e6


def test_without_a_ball_only_nominal_setpoints_flow(rig) -> None:
    r = rig()
    times_ms = _nominal_only(r)
    # behaviour, on any machine: the stream flows the whole time, never pausing for
    # anything near PX4's offboard-loss timeout (1 s); its period is the timing
    # tier's business (below)
    span_s = (times_ms[-1] - times_ms[0]) / 1e3
    gap_ms = float(np.diff(times_ms).max())
    assert span_s > 5.0 and gap_ms < 500.0, (span_s, gap_ms, len(times_ms))


@pytest.mark.timing
def test_the_200_hz_stream_keeps_its_period(rig) -> None:
    r = rig()
    times_ms = _nominal_only(r)
    periods = np.diff(times_ms)
    assert len(times_ms) >= 0.95 * 200 * (times_ms[-1] - times_ms[0]) / 1e3
    deviation = np.abs(periods - 5.0)
    p99 = float(np.percentile(deviation, 99))
    diag = [{k: e.get(k) for k in ("tick_late_max_ms", "ticks_late_over_0p5ms", "t_end_ms")}
            for e in r.daemon.events("latency")]
    assert p99 <= 0.5, (f"200 Hz period deviates {p99:.3f} ms at p99 "
                        f"(max {deviation.max():.3f}); daemon: {diag}")


def test_a_thrown_ball_gets_an_evasive_acceleration_away_from_it(rig) -> None:
    r = rig()
    r.radar.play(_throws(3)).result()
    evasive = r.setpoints(TYPE_MASK_ACCELERATION)
    assert len(evasive) > 50
    # the ball passes 0.3 m west of the vehicle (-E); first seen at 5 m ahead, that
    # side is not yet known when the evasion must start: it is a lateral push at
    # nearly full authority, east or west, and keeps its side
    first = evasive[0].msg
    assert abs(first.afy) > 5.0 and abs(first.afz) < 1.0, (first.afx, first.afy, first.afz)
    side = np.sign(first.afy)
    assert all(np.sign(m.msg.afy) == side for m in evasive[:50] if abs(m.msg.afy) > 1.0)
    assert max(abs(m.msg.afx) for m in evasive) <= 15.0 + 1e-3
    assert r.daemon.wait_for("manoeuvre_ended", EVENT_WAIT_S)
    # one readable line per trigger and per manoeuvre, with what a user needs
    trigger = r.daemon.events("trigger")[0]
    assert trigger["level"] == "warning" and trigger["output"] == "sent"
    assert 0 < trigger["d_crit_m"] < trigger["d_t_m"] < 8.0
    assert trigger["obstacle_id"] >= 1 and abs(trigger["accel_ned_mps2"][1]) > 5.0
    assert trigger["closing_mps"] > 5.0
    started = r.daemon.events("manoeuvre_started")
    ended = r.daemon.events("manoeuvre_ended")
    assert len(started) == len(ended) >= 1
    assert ended[0]["obstacle_id"] == started[0]["obstacle_id"]
    assert 0.2 <= ended[0]["duration_s"] <= 2.5 and ended[0]["peak_accel_mps2"] > 5.0
    assert r.daemon.events("track_confirmed")


@pytest.mark.timing
def test_last_byte_to_setpoint_latency_is_within_budget(rig) -> None:
    r = rig()
    written = r.radar.play(_throws(3)).result()
    evasive = r.setpoints(TYPE_MASK_ACCELERATION)
    # latency: the first setpoint carrying a new stamp vs the frame written just before
    first_of_stamp: dict[int, int] = {}
    for m in evasive:
        first_of_stamp.setdefault(m.msg.time_boot_ms, m.t_realtime_ns)
    writes = np.array(written)
    lat_us = []
    for t in first_of_stamp.values():
        k = int(np.searchsorted(writes, t)) - 1
        lat_us.append((t - writes[k]) / 1e3)
    lat = np.array(lat_us)
    p99 = float(np.percentile(lat, 99))
    assert len(lat) > 100
    assert p99 < 1500, (f"last byte -> setpoint: p50 {np.median(lat):.0f} us, "
                        f"p99 {p99:.0f} us, max {lat.max():.0f} us")


def test_obstacle_distance_from_the_simulated_room_reaches_px4(rig) -> None:
    """Enabled, the service sends OBSTACLE_DISTANCE at its rate while the radar delivers,
    its sectors the room's walls within one range bin (decoded by pymavlink)."""
    from test_px4_obstacles import RADAR, check_room_sectors

    from doa_daemon.pipeline.detection.obstacle_map import ObstacleMap
    from doa_daemon.sim.scene import Room

    r = rig(obstacle_distance={"enabled": True, "rate_hz": 10.0}, radar={"max_points": 256})
    room = Room()
    frames = list(scene_frames(ThrowScene(ball=False, room=room, duration_s=3.0),
                               params=RADAR))
    t0 = time.time_ns()
    r.radar.play(frames).result()
    got = [m for m in r.vehicle.messages("OBSTACLE_DISTANCE") if m.t_realtime_ns >= t0]
    # 10 Hz while the frames flow: about 30 in 3 s (a bound against a stream that
    # does not flow, not a timing requirement)
    assert len(got) >= 15
    cfg = r.daemon.config
    # the first message's period began before the frames did: it holds the nearest of the
    # few returns seen so far (in about 1 run in 6, a sector 0.3-0.5 m beyond its wall's
    # nearest point); the room is judged on the periods the stream filled
    check_room_sectors([m.msg for m in got[1:]], room, cfg,
                       ObstacleMap.from_config(cfg).covered)
    # the radar stops: so do the messages (PX4 times the sectors out itself)
    r.daemon.wait_for("obstacle_distance_paused", EVENT_WAIT_S, count=2)   # start, end
    n = len(r.vehicle.messages("OBSTACLE_DISTANCE"))
    time.sleep(0.5)
    assert len(r.vehicle.messages("OBSTACLE_DISTANCE")) == n


def test_garbage_on_the_mavlink_socket_is_counted_and_survived(rig) -> None:
    r = rig()
    before = len(r.setpoints(TYPE_MASK_POSITION))
    rng = np.random.default_rng(0)
    for _ in range(200):
        r.vehicle.send_raw(rng.integers(0, 256, int(rng.integers(1, 300)),
                                        dtype=np.uint8).tobytes())
    r.vehicle.send_raw(b"\xfd" * 280)  # false MAVLink starts
    t_sent = time.time_ns()
    time.sleep(1.5)
    latency = r.daemon.wait_for("latency", EVENT_WAIT_S)[-1]
    assert latency["mavlink_bad_bytes"] > 1000
    # the stream went on: setpoints after the garbage, never pausing near PX4's 1 s
    # failsafe (how many per second is the timing tier's business)
    after = np.array([m.t_realtime_ns for m in r.setpoints(TYPE_MASK_POSITION)]) / 1e9
    assert len(after) > before and (after > t_sent / 1e9).sum() > 1
    assert float(np.diff(after).max()) < 0.5
    assert r.daemon.proc.poll() is None


def test_a_silent_radar_is_reported_once_and_its_return_noticed(rig) -> None:
    r = rig(daemon={"radar_silence_s": 0.2})
    r.radar.play(_throws(1, duration_s=0.6)).result()
    time.sleep(0.6)
    silent = r.daemon.wait_for("radar_silent", EVENT_WAIT_S)
    time.sleep(0.5)
    assert len(r.daemon.events("radar_silent")) == len(silent)  # once per transition
    before = len(r.daemon.events("radar_frames_resumed"))
    r.radar.play(_throws(1, duration_s=0.3)).result()
    assert r.daemon.wait_for("radar_frames_resumed", EVENT_WAIT_S, count=before + 1)


def _t(record: dict) -> float:
    from datetime import datetime

    return datetime.fromisoformat(record["timestamp"].replace("Z", "+00:00")).timestamp()


def test_silence_counts_from_ready_and_its_hint_follows_the_bytes(rig) -> None:
    r = rig(daemon={"radar_silence_s": 0.3})
    ready = r.daemon.events("ready")[0]
    first = r.daemon.wait_for("radar_silent", EVENT_WAIT_S)[0]
    # not the false alarm 5 ms after READY (the warm-up is not silence)
    assert _t(first) - _t(ready) >= 0.3 - 0.01, (first, ready)
    assert first["bytes_since_frame"] == 0 and "no bytes" in first["hint"]
    # bytes now arrive but never parse (a radar at another baud): the hint changes
    rng = np.random.default_rng(3)
    for _ in range(20):
        noise = rng.integers(0, 256, 200, dtype=np.uint8).tobytes().replace(b"\x02", b"")
        os.write(r.radar.master, noise)
        time.sleep(0.01)
    second = r.daemon.wait_for("radar_silent", EVENT_WAIT_S, count=2)[1]
    assert second["bytes_since_frame"] > 0 and "none parse" in second["hint"]
    assert "radar.data_baud" in second["hint"]
    time.sleep(0.3)
    assert len(r.daemon.events("radar_silent")) == 2       # not once per tick


def test_a_vehicle_never_heard_is_reported_once_with_a_hint(tmp_path) -> None:
    radar = RadarPty(str(tmp_path / "radar-data"), 3_125_000)
    radar.plug()
    daemon = DaemonProcess(str(tmp_path), radar.link,
                           overrides={"px4": {"heartbeat_timeout_s": 0.5}})
    try:
        ready = daemon.wait_for("ready", READY_TIMEOUT_S)[0]
        warning = daemon.wait_for("vehicle_not_heard", EVENT_WAIT_S)[0]
        assert warning["level"] == "warning" and _t(warning) - _t(ready) >= 0.5 - 0.01
        assert "nothing arrives" in warning["hint"] and "14540" in warning["hint"]
        time.sleep(1.0)
        assert len(daemon.events("vehicle_not_heard")) == 1
    finally:
        assert daemon.stop() == 0
        radar.unplug()


def test_the_latency_line_is_short(rig) -> None:
    import json

    r = rig()
    r.radar.play(_throws(1, duration_s=1.5)).result()
    lines = r.daemon.wait_for("latency", EVENT_WAIT_S, count=2)
    for line in lines:
        assert len(json.dumps(line)) < 400, line
    last = lines[-1]
    assert last["frames"] > 0 and len(last["t_end_ms"]) == 3
    assert last["t_end_ms"][0] <= last["t_end_ms"][1] <= last["t_end_ms"][2]


def test_a_ball_during_radar_silence_tracks_coast_and_expire(rig) -> None:
    r = rig(daemon={"radar_silence_s": 0.1})
    # frames stop in mid-flight, with a confirmed track heading for the vehicle
    r.radar.play(_throws(1, duration_s=0.45)).result()
    ended = r.daemon.wait_for("manoeuvre_ended", EVENT_WAIT_S)
    assert ended and r.daemon.events("radar_silent")


def test_killing_the_pty_mid_frame_then_replugging_recovers(rig) -> None:
    r = rig(daemon={"reopen_backoff_min_s": 0.05})
    frames = _throws(1, duration_s=0.3)
    for _, data in frames[:10]:
        r.radar.write_paced(data)
    r.radar.write_paced(frames[10][1][:100])   # half a frame...
    r.radar.unplug()                              # ...and the cable is pulled
    r.daemon.wait_for("radar_port_lost", EVENT_WAIT_S)
    time.sleep(0.3)
    r.radar.plug()                                # a new pty behind the same name
    r.daemon.wait_for("radar_port_open", EVENT_WAIT_S, count=2)
    t0 = time.time_ns()
    r.radar.play(_throws(1)).result()
    assert r.setpoints(TYPE_MASK_ACCELERATION, t0), "no evasion after the radar came back"


def test_a_lost_vehicle_link_stops_evasive_output_until_it_returns(rig) -> None:
    r = rig(px4={"heartbeat_timeout_s": 0.8})
    r.vehicle.heartbeat_enabled = False
    r.daemon.wait_for("vehicle_link_lost", EVENT_WAIT_S)
    t0 = time.time_ns()
    r.radar.play(_throws(1)).result()
    assert not r.setpoints(TYPE_MASK_ACCELERATION, t0), "evasive output on a lost link"
    r.vehicle.heartbeat_enabled = True
    r.daemon.wait_for("vehicle_link_up", EVENT_WAIT_S, count=2)
    t1 = time.time_ns()
    r.radar.play(_throws(1)).result()
    assert r.setpoints(TYPE_MASK_ACCELERATION, t1)


def test_sigterm_mid_manoeuvre_leaves_a_position_hold_not_an_acceleration(rig) -> None:
    r = rig()
    playback = r.radar.play(_throws(1))
    deadline = time.monotonic() + 10
    while not r.setpoints(TYPE_MASK_ACCELERATION) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert r.setpoints(TYPE_MASK_ACCELERATION), "no manoeuvre to interrupt"
    assert r.daemon.stop() == 0                    # SIGTERM while evading
    playback.result()
    time.sleep(0.1)
    last = r.vehicle.messages("SET_POSITION_TARGET_LOCAL_NED")[-1].msg
    assert last.type_mask == TYPE_MASK_POSITION
    assert r.daemon.events("stopped")


def test_ready_after_warm_up_then_a_watchdog_fed_by_the_frame_path(rig, tmp_path) -> None:
    import socket

    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(0.1)
    r = rig(env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
    r.radar.play(_throws(1, duration_s=1.0)).result()
    messages = []
    while True:
        try:
            messages.append(server.recv(200).decode())
        except TimeoutError:
            break
    server.close()
    status = [m for m in messages if "READY=1" in m or "STATUS=" in m]
    assert messages.index(next(m for m in messages if "READY=1" in m)) > 0
    assert "STATUS=warming up" in messages[0]            # READY only after the warm-up
    assert any("READY=1" in m for m in status)
    pings = [m for m in messages if m == "WATCHDOG=1"]
    # fed while frames flow (every interval/4 = 0.1 s on an idle machine: a busy one
    # delays them, so only that they come is checked here)
    assert len(pings) >= 2


PAPER_CFG = os.path.join(os.path.dirname(__file__), "..", "configs", "awr2944_paper.cfg")


def test_the_daemon_configures_the_radar_before_it_reports_ready(rig) -> None:
    cli = FakeRadarCli()
    try:
        r = rig(radar={"configure_on_start": True, "profile_cfg": PAPER_CFG,
                       "cli_port": cli.path, "command_timeout_s": 1.0})
        assert r.daemon.events("radar_configured")
        assert cli.received[0] == "sensorStop" and cli.received[-1] == "sensorStart"
        assert not r.daemon.events("radar_profile_mismatch")  # defaults = the cfg
    finally:
        cli.close()


def test_a_radar_that_refuses_its_cfg_stops_the_start_with_the_line_named(tmp_path) -> None:
    def refuse_frame(line: str):
        if line.startswith("frameCfg"):
            return line.encode() + b"\r\nError: Invalid usage of the CLI command\r\n"
        return cli_done(line)

    cli = FakeRadarCli(refuse_frame)
    radar = RadarPty(str(tmp_path / "radar-data"), 3_125_000)
    radar.plug()
    try:
        daemon = DaemonProcess(str(tmp_path), radar.link, overrides={"radar": {
            "configure_on_start": True, "profile_cfg": PAPER_CFG, "cli_port": cli.path,
            "command_timeout_s": 1.0}})
        code = daemon.proc.wait(READY_TIMEOUT_S)
        daemon.stop()
        out = "".join(daemon.raw_lines)
        assert code == 2, out
        assert "awr2944_paper.cfg:" in out and "frameCfg" in out and "refused" in out
        assert "Traceback" not in out
    finally:
        cli.close()
        radar.unplug()
