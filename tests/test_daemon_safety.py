"""The service's safety logic, in process: what reaches PX4 in each vehicle state.

A :class:`Daemon` is built without its event loop; its MAVLink endpoint is a
recorder of what would be encoded (after the setpoint guard, as the real
endpoint does), and the vehicle's messages are real MAVLink frames decoded by
our codec. The 200 Hz tick is called with explicit times.
"""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
import structlog

from doa_daemon.config import config_from_mapping
from doa_daemon.daemon import Daemon, configure_logging
from doa_daemon.px4 import messages
from doa_daemon.px4.link import MavlinkCodec, mavlink

OFFBOARD, POSCTL, ALTCTL = 6 << 16, 3 << 16, 2 << 16
HOLD, AUTO_LAND = 50593792, 100925440          # PX4 custom modes (px4-offboard.md)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MS = 1_000_000


class FakeEndpoint:
    """What the real endpoint would send: every message after the setpoint guard."""

    def __init__(self, guard) -> None:
        self.guard = guard
        self.sent: list = []

    def send(self, msg) -> bool:
        self.sent.append(self.guard.filter(msg) if self.guard is not None else msg)
        return True

    def close(self) -> None:
        pass

    def setpoints(self) -> list:
        return [m for m in self.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

    def commands(self) -> list:
        return [m for m in self.sent if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink.MAV_CMD_DO_SET_MODE]


class Events:
    """A structlog logger that keeps the events it is given."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def _log(self, level):
        def log(event, **kw):
            self.events.append({"event": event, "level": level, **kw})
        return log

    def __getattr__(self, level):
        return self._log(level)

    def named(self, name: str) -> list[dict]:
        return [e for e in self.events if e["event"] == name]


_VEHICLE = MavlinkCodec(1, 1)
_DECODER = MavlinkCodec(1, 191)


def _rx(msg):
    (out,) = _DECODER.decode(_VEHICLE.encode(msg))
    return out


def heartbeat(custom_mode: int, armed: bool = True):
    return _rx(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
        ARMED if armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode,
        mavlink.MAV_STATE_ACTIVE, 3))


class _Clock:
    """The daemon module's ``time``, with monotonic_ns at the harness's time."""

    def __init__(self, harness) -> None:
        import time

        self._time = time
        self._h = harness

    def monotonic_ns(self) -> int:
        return self._h.t

    def __getattr__(self, name):
        return getattr(self._time, name)


class Harness:
    def __init__(self, **sections) -> None:
        from doa_daemon.clock import PeriodicTimer

        sections.setdefault("px4", {}).setdefault("telemetry_period_s", 1000.0)
        self.log = Events()
        self.d = Daemon(config_from_mapping(sections), log=self.log)
        self.d.timer = PeriodicTimer(5 * MS, lambda deadline: None)   # never started
        # The frame path is played by evade(); the chain's coasting steps (a real
        # chain with no tracks would end the manoeuvre at once) are left out, so the
        # decisions stop when the test stops calling evade() (tests/test_faults.py
        # runs the real chain through radar silence).
        self.d.core.coast = lambda t_ns: None
        self.ep = FakeEndpoint(getattr(self.d, "setpoint_guard", None))  # (main's: none)
        self.d.endpoint = self.ep
        self.t = 10_000 * MS
        self.pos = [0.0, 0.0, -1.5]
        self.d.boot_ns = self.t
        self.mode: int | None = None
        self.armed = True
        self.ticks = 0

    def vehicle(self, mode: int | None = None, armed: bool = True, pos=None,
                x=None) -> None:
        """One round of the vehicle's messages (heartbeat when mode is given)."""
        if pos is not None:
            self.pos = list(pos)
        if mode is not None:
            self.mode, self.armed = mode, armed
            self.d._handle_mavlink(heartbeat(mode, armed), self.t)
        p = self.pos if x is None else x
        self.d._handle_mavlink(_rx(mavlink.MAVLink_local_position_ned_message(
            0, *p, 0.0, 0.0, 0.0)), self.t)
        self.d._handle_mavlink(_rx(mavlink.MAVLink_attitude_quaternion_message(
            0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), self.t)

    def tick(self, n: int = 1, vehicle: bool = True) -> None:
        """n periods of 5 ms; the vehicle's states each period, its heartbeat at 1 Hz."""
        for _ in range(n):
            self.t += 5 * MS
            self.ticks += 1
            if vehicle:
                self.vehicle(self.mode if self.mode is not None and self.ticks % 200 == 0
                             else None, self.armed)
            self.d._tick(self.t)

    def evade(self, accel=(0.0, 8.0, 0.0)) -> bool:
        """The frame path decides an evasive acceleration now (as Core._step does)."""
        core = self.d.core
        core.evasive_active = True
        core.evasive_accel[:] = accel
        core.evasive_stamp_ns = core.last_step_ns = self.t
        return self.d.evasive(core.evasive_accel, self.t)

    def last(self):
        return self.ep.setpoints()[-1]

    def start_manoeuvre(self) -> None:
        """PX4 in OFFBOARD, 50 ms of the hold stream, then one evasive decision: the
        next setpoint is its acceleration."""
        self.vehicle(OFFBOARD)
        self.tick(10)
        assert self.evade()
        self.tick(1)
        assert self.last().type_mask == messages.TYPE_MASK_ACCELERATION


@pytest.fixture(autouse=True)
def _harness_clock(monkeypatch):
    """Harness(...) objects run on their own clock (``Harness.t``)."""
    from doa_daemon.daemon import faults, radar_port, reporting, service, vehicle_link

    made = []
    original = Harness.__init__

    def init(self, **sections):
        original(self, **sections)
        made.append(self)
        for module in (service, radar_port, vehicle_link, reporting, faults):
            monkeypatch.setattr(module, "time", _Clock(self))

    monkeypatch.setattr(Harness, "__init__", init)
    yield


def _is_hold_at(msg, pos) -> bool:
    return (msg.type_mask == messages.TYPE_MASK_POSITION
            and np.allclose([msg.x, msg.y, msg.z], pos, atol=1e-6))


# -- issue 9 item 4: mode safety -------------------------------------------------------
@pytest.mark.parametrize("mode", [HOLD, ALTCTL, AUTO_LAND, POSCTL],
                         ids=["pilot_hold", "failsafe_altctl", "failsafe_land", "pilot_posctl"])
def test_offboard_is_never_requested_again_after_the_pilot_or_a_failsafe_left_it(mode) -> None:
    h = Harness(px4={"allow_mode_switch": True})
    h.vehicle(POSCTL)                  # armed in POSCTL: the feature may ask once
    h.tick(250)
    assert len(h.ep.commands()) == 1   # after 1 s of streaming
    h.vehicle(OFFBOARD)
    h.tick(100)
    h.vehicle(mode)                    # the pilot or a failsafe takes over
    h.tick(2000)                       # 10 s: the old code asked again within 2 s
    assert len(h.ep.commands()) == 1
    assert h.log.named("offboard_requests_ended")
    h.d.rearm_mode_requests()          # an explicit re-arm (SIGUSR1) allows it again
    h.tick(300)
    assert len(h.ep.commands()) == 2


def test_offboard_is_never_requested_while_disarmed() -> None:
    h = Harness(px4={"allow_mode_switch": True})
    h.vehicle(POSCTL, armed=False)
    h.tick(1000)
    assert not h.ep.commands()
    assert not any(m.type_mask == messages.TYPE_MASK_ACCELERATION for m in h.ep.setpoints())


def test_no_evasion_outside_offboard_and_a_hold_at_the_vehicle_s_position_instead() -> None:
    h = Harness()
    h.start_manoeuvre()
    h.vehicle(POSCTL)                  # the pilot takes over mid-manoeuvre
    h.tick(1)
    assert _is_hold_at(h.last(), h.pos)
    assert not h.evade()               # the frame path's new commands are held back
    for k in range(100):               # the pilot flies the vehicle 7.6 m north
        h.pos[0] = 7.6 * (k + 1) / 100
        h.tick(1)
        assert _is_hold_at(h.last(), h.pos)   # always where the vehicle is
    assert not any(m.type_mask == messages.TYPE_MASK_ACCELERATION
                   for m in h.ep.setpoints()[-101:])
    assert h.log.named("vehicle_control_lost")


def test_back_in_offboard_the_hold_is_where_the_pilot_left_the_vehicle() -> None:
    h = Harness()
    h.vehicle(OFFBOARD)
    h.tick(10)
    assert _is_hold_at(h.last(), (0.0, 0.0, -1.5))
    h.vehicle(POSCTL)
    h.tick(5)
    h.pos = [7.6, 0.0, -1.5]           # moved by the pilot meanwhile
    h.tick(5)
    h.vehicle(OFFBOARD)
    h.tick(20)
    assert _is_hold_at(h.last(), (7.6, 0.0, -1.5)), "commanded back to the old anchor"
    assert h.log.named("vehicle_control_gained")


def test_disarmed_in_offboard_gets_no_acceleration() -> None:
    h = Harness()
    h.vehicle(OFFBOARD, armed=False)
    h.tick(5)
    assert not h.evade()
    h.tick(5)
    assert all(m.type_mask == messages.TYPE_MASK_POSITION for m in h.ep.setpoints())


# -- issue 10 item 4: stale commands ---------------------------------------------------
def test_a_stale_evasive_command_is_not_repeated_but_replaced_by_a_hold_in_place() -> None:
    """Radar silence mid-manoeuvre: the old code re-sent the last acceleration for
    radar_silence_s (250 ms); now for at most px4.evasive_timeout_s."""
    h = Harness()
    h.vehicle(OFFBOARD)
    h.tick(10)
    h.evade()
    h.tick(5)                           # 25 ms: the command is fresh
    assert h.last().type_mask == messages.TYPE_MASK_ACCELERATION
    h.pos = [0.0, 0.3, -1.5]            # the manoeuvre moved the vehicle
    h.tick(50)                          # no new decision for 275 ms
    accel = [m for m in h.ep.setpoints() if m.type_mask == messages.TYPE_MASK_ACCELERATION]
    timeout_ticks = int(getattr(h.d.cfg.px4, "evasive_timeout_s", 0.05) / 0.005)
    assert len(accel) <= timeout_ticks + 1
    assert _is_hold_at(h.last(), (0.0, 0.3, -1.5)), "the hold pulls back to the old anchor"
    assert len(h.log.named("evasive_command_stale")) == 1


def test_stale_ego_during_a_manoeuvre_stops_the_acceleration() -> None:
    h = Harness()
    h.start_manoeuvre()
    for _ in range(60):                # 300 ms without ego samples, decisions continue
        h.t += 5 * MS
        h.evade()
        h.d._tick(h.t)
    assert h.last().type_mask == messages.TYPE_MASK_POSITION


# -- issue 10 item 3: non-finite values ------------------------------------------------
def test_a_nan_first_ego_sample_never_anchors_the_hold_at_nan() -> None:
    h = Harness()
    h.d._handle_mavlink(heartbeat(OFFBOARD), h.t)
    h.vehicle(x=[math.nan, 0.0, -1.5])  # the first sample is NaN
    h.tick(5, vehicle=False)
    h.tick(20)                          # valid samples follow
    sps = h.ep.setpoints()
    assert sps and all(math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.z)
                       for m in sps)
    assert _is_hold_at(sps[-1], (0.0, 0.0, -1.5))
    assert h.d.vehicle.rejected_samples == 1 and h.log.named("ego_sample_rejected")


def test_the_guard_clips_or_replaces_anything_unsafe_and_says_so_once() -> None:
    h = Harness()
    h.vehicle(OFFBOARD)
    h.tick(10)
    for accel in ((math.nan, 0.0, 0.0), (math.inf, 1.0, 0.0), (40.0, -40.0, 0.0)):
        h.evade(accel)
        h.tick(3)
    for m in h.ep.setpoints():
        fields = (m.x, m.y, m.z, m.afx, m.afy, m.afz, m.yaw)
        assert all(math.isfinite(v) for v in fields)
        assert max(abs(m.afx), abs(m.afy), abs(m.afz)) <= 15.0
    counts = h.d.setpoint_guard.counts
    assert counts["acceleration_not_finite"] == 8 and counts["acceleration_clipped"] == 4
    assert len(h.log.named("setpoint_guard")) == 2   # once per reason


def test_the_guard_replaces_a_position_beyond_the_limit() -> None:
    from doa_daemon.px4.guard import SetpointGuard

    guard = SetpointGuard(15.0, 100.0)
    first = guard.filter(messages.position_setpoint(1, 1, 1, (math.nan, 0, 0), 0.0))
    assert first.type_mask == messages.TYPE_MASK_VELOCITY   # nothing to hold yet: stop
    assert (first.vx, first.vy, first.vz) == (0.0, 0.0, 0.0)
    guard.filter(messages.position_setpoint(2, 1, 1, (1.0, 2.0, -3.0), 0.5))
    far = guard.filter(messages.position_setpoint(3, 1, 1, (1e5, 0, 0), 0.0))
    assert (far.x, far.y, far.z, far.yaw, far.time_boot_ms) == (1.0, 2.0, -3.0, 0.5, 3)
    assert guard.counts == {"position_not_finite": 1, "position_out_of_limits": 1}


# -- issue 10 items 1, 2, 8: recording, exits, diagnosis -------------------------------
def test_a_record_dir_that_cannot_be_created_disables_recording_with_a_log_line(
        tmp_path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    log = Events()
    d = Daemon(config_from_mapping({}), record_dir=str(blocker / "rec"), log=log)
    assert d.recorder is None
    (e,) = log.named("recording_unavailable")
    assert "not-a-dir" in e["path"] and e["recording"] == "disabled"


def test_a_failing_tick_still_sends_a_hold() -> None:
    h = Harness()
    h.vehicle(OFFBOARD)
    h.tick(10)
    h.evade()
    n = len(h.ep.setpoints())

    def broken(now_ns):
        raise RuntimeError("a defect in one tick")

    h.d._send_stream = broken
    h.t += 5 * MS
    h.d._guarded_tick(h.t)
    assert len(h.ep.setpoints()) == n + 1 and _is_hold_at(h.last(), h.pos)
    assert h.d.guard.errors == {"tick": 1}


def test_shutdown_sends_a_hold_where_the_vehicle_is_last() -> None:
    h = Harness()
    h.vehicle(OFFBOARD)
    h.tick(10)
    h.evade()
    h.pos = [0.0, 0.4, -1.5]
    h.tick(2)
    assert h.last().type_mask == messages.TYPE_MASK_ACCELERATION
    h.d.shutdown()
    assert _is_hold_at(h.ep.sent[-1], (0.0, 0.4, -1.5))


def test_internal_error_is_logged_with_its_traceback() -> None:
    out = io.StringIO()
    configure_logging("info", stream=out)
    try:
        try:
            raise ZeroDivisionError("in a stage")
        except ZeroDivisionError:
            structlog.get_logger("t").exception("internal_error", site="frame_path")
    finally:
        structlog.reset_defaults()
    record = json.loads(out.getvalue().splitlines()[-1])
    assert record["event"] == "internal_error"
    assert "Traceback" in record["exception"] and "ZeroDivisionError" in record["exception"]


def test_an_internal_error_ends_the_run_in_order_with_a_hold_last() -> None:
    import asyncio

    h = Harness()
    h.start_manoeuvre()

    async def broken_start() -> None:
        raise RuntimeError("a defect at start")

    h.d.start = broken_start
    with pytest.raises(RuntimeError):
        asyncio.run(h.d.run())
    assert _is_hold_at(h.ep.sent[-1], h.pos)
    assert h.log.named("stopped")


def test_the_service_logs_an_internal_error_with_its_traceback_and_exits_1(
        monkeypatch, capsys) -> None:
    import doa_daemon.daemon as daemon_module

    async def broken_run(self) -> None:
        raise ZeroDivisionError("a defect")

    monkeypatch.setattr(daemon_module.Daemon, "run", broken_run)
    try:
        assert daemon_module.run_service(config_from_mapping({})) == 1
    finally:
        structlog.reset_defaults()
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    (e,) = [x for x in lines if x["event"] == "internal_error"]
    assert e["site"] == "service" and "ZeroDivisionError" in e["exception"]


def test_mid_manoeuvre_a_frame_overdue_by_half_a_period_is_a_coast_step() -> None:
    h = Harness()
    coasts: list[int] = []

    def coast(t_ns: int) -> None:
        coasts.append(t_ns)
        h.d.core.last_step_ns = t_ns

    h.d.core.coast = coast
    h.vehicle(OFFBOARD)
    h.tick(10)
    assert not coasts                      # no manoeuvre: waits for radar_silence_s
    h.evade()
    h.tick(2)                              # 10 ms: one frame period
    assert not coasts
    stamp = h.d.core.evasive_stamp_ns
    h.tick(2)                              # 20 ms > 1.5 periods
    assert coasts == [stamp + 15 * MS]


# -- issue 19 item 5: the flight path's priority -----------------------------------------
def test_a_refused_real_time_policy_is_logged_once_and_the_service_runs_on(monkeypatch) -> None:
    import os

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    h = Harness(daemon={"realtime_priority": 50, "lock_memory": False})
    assert h.d._apply_scheduling() is True                  # busy polling as configured
    (refused,) = h.log.named("realtime_unavailable")
    assert refused["level"] == "warning" and refused["action"] == "running on without it"
    (line,) = h.log.named("scheduling")
    assert line["policy"] == "other" and line["busy_poll"] is True


def test_under_a_real_time_policy_the_loop_never_busy_polls(monkeypatch) -> None:
    from doa_daemon import scheduling

    monkeypatch.setattr(scheduling, "apply",
                        lambda cfg: scheduling.Scheduling(policy="fifo", priority=50))
    h = Harness()
    assert h.d.cfg.daemon.busy_poll and h.d._apply_scheduling() is False
    (line,) = h.log.named("scheduling")
    assert line["policy"] == "fifo" and line["busy_poll_off"]
