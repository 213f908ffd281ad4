"""The relay end to end: a pymavlink planner flies the simulated PX4 through the daemon.

The real service (``python -m doa_daemon``, ``px4.nominal = "relay"``) between
:class:`~doa_daemon.sim.sitl.SimPx4` (UDP) and a planner written as a user would with
pymavlink's ``mavutil`` (``udpout`` to the relay port), the simulated radar on a pty;
a ball is thrown at the vehicle mid-path.
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.px4.link import mavlink
from doa_daemon.sim.hil import DaemonProcess, free_udp_port
from doa_daemon.sim.px4 import MODE_OFFBOARD, MODE_POSCTL
from doa_daemon.sim.sitl import LiveRadar, SimPx4, closest_approach
from doa_daemon.sim.throw import throw_at

READY_TIMEOUT_S = 300.0
EVENT_WAIT_S = 30.0
#: position + velocity + yaw (acceleration and yaw rate ignored), as MAVSDK's
#: set_position_velocity_ned sends
TYPE_MASK_POSITION_VELOCITY = 64 | 128 | 256 | 2048
PLANNER_SYSTEM, PLANNER_COMPONENT = 255, 190
SPEED_MPS = 0.4         # along East, the radar looking North
PATH_S = 9.0


class Planner:
    """A user's offboard script in pymavlink: HEARTBEAT at 1 Hz; once it hears the
    vehicle's position, position + velocity setpoints at 20 Hz (a hold for 1 s, then
    OFFBOARD requested, then a straight path East at SPEED_MPS, then a hold at its
    end). Keeps every frame it sent and every message it received."""

    def __init__(self, port: int, monkeypatch) -> None:
        monkeypatch.setenv("MAVLINK20", "1")
        from pymavlink import mavutil

        mavutil.set_dialect("common")
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}",
                                               source_system=PLANNER_SYSTEM,
                                               source_component=PLANNER_COMPONENT)
        self.sent: list[tuple[float, str, bytes]] = []     # (monotonic s, type, frame)
        self.received: list[tuple[float, mavlink.MAVLink_message]] = []
        self.start_ned_m: np.ndarray | None = None
        self.path_t0: float | None = None        # monotonic s the path starts
        self.acks: list[tuple[int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Planner:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()

    def setpoint_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The planner's path at monotonic time t: (position, velocity) in NED."""
        p0 = self.start_ned_m
        if self.path_t0 is None or t < self.path_t0:
            return p0.copy(), np.zeros(3)
        s = min(t - self.path_t0, PATH_S)
        moving = t - self.path_t0 < PATH_S
        return (p0 + np.array([0.0, SPEED_MPS * s, 0.0]),
                np.array([0.0, SPEED_MPS if moving else 0.0, 0.0]))

    def _send(self, msg) -> None:
        self.conn.mav.send(msg)
        self.sent.append((time.monotonic(), msg.get_type(), bytes(msg.get_msgbuf())))

    def _run(self) -> None:
        t_boot = time.monotonic()
        next_hb = next_sp = t_boot
        streaming_since = None
        mode_asked = False
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb += 1.0
                self._send(mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                    0, 0, mavlink.MAV_STATE_ACTIVE, 3))
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                self.received.append((now, msg))
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED" and self.start_ned_m is None:
                    self.start_ned_m = np.array([msg.x, msg.y, msg.z])
                elif kind == "COMMAND_ACK":
                    self.acks.append((msg.command, msg.result))
                    if (msg.command == mavlink.MAV_CMD_DO_SET_MODE
                            and msg.result == mavlink.MAV_RESULT_ACCEPTED
                            and self.path_t0 is None):
                        self.path_t0 = now + 0.5
            if self.start_ned_m is not None and now >= next_sp:
                next_sp += 0.05
                streaming_since = streaming_since or now
                pos, vel = self.setpoint_at(now)
                self._send(mavlink.MAVLink_set_position_target_local_ned_message(
                    int((now - t_boot) * 1000), 1, 1, mavlink.MAV_FRAME_LOCAL_NED,
                    TYPE_MASK_POSITION_VELOCITY, *map(float, pos), *map(float, vel),
                    0.0, 0.0, 0.0, 0.0, 0.0))
                if not mode_asked and now - streaming_since > 1.0:
                    mode_asked = True
                    self._send(mavlink.MAVLink_command_long_message(
                        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0,
                        0, 0, 0, 0, 0))
            time.sleep(0.002)


@pytest.fixture(scope="module", autouse=True)
def _warm_cache() -> None:
    Core(Config()).warm_up()


def test_a_pymavlink_planner_flies_through_the_relay_dodges_a_ball_and_resumes(
        monkeypatch) -> None:
    workdir = tempfile.mkdtemp(prefix="doa-relay-")
    link = os.path.join(workdir, "radar-data")
    relay_port = free_udp_port()
    daemon = px4 = radar = planner = None
    try:
        daemon = DaemonProcess(workdir, link, overrides={
            "px4": {"nominal": "relay", "relay_connection": f"udpin:127.0.0.1:{relay_port}"},
            "daemon": {"busy_poll": False, "log_format": "json"}})
        px4 = SimPx4(daemon.port, custom_mode=MODE_POSCTL).start()
        radar = LiveRadar(link, px4).start()
        daemon.wait_for("ready", READY_TIMEOUT_S)
        daemon.wait_for("vehicle_link_up", EVENT_WAIT_S)
        planner = Planner(relay_port, monkeypatch).start()
        daemon.wait_for("relay_application_streaming", EVENT_WAIT_S)
        deadline = time.monotonic() + EVENT_WAIT_S
        while planner.path_t0 is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert planner.path_t0 is not None, planner.acks       # OFFBOARD granted through it
        assert px4.custom_mode == MODE_OFFBOARD
        # mid-path: a ball at 5 m/s from 4.5 m ahead, aimed where the vehicle will be
        time.sleep(max(0.0, planner.path_t0 + 3.0 - time.monotonic()))
        _, pos, _, _ = px4.snapshot()
        in_s, distance_m, speed_mps = 0.3, 4.5, 5.0
        aim = pos + np.array([0.0, SPEED_MPS * (in_s + distance_m / speed_mps), 0.0])
        throw = radar.throw(throw_at(aim, aim + np.array([distance_m, 0.0, 0.0]), speed_mps,
                                     miss_m=0.1, t0_s=px4.now_s() + in_s))
        daemon.wait_for("manoeuvre_ended", EVENT_WAIT_S)
        # the rest of the path and its end hold
        time.sleep(max(0.0, planner.path_t0 + PATH_S + 2.0 - time.monotonic()))
        t_end = time.monotonic()
        planner.stop()
        assert daemon.stop() == 0
        daemon_stopped = daemon
        daemon = None
    finally:
        for thing in (planner, daemon, radar, px4):
            if thing is not None:
                thing.stop()
    truth = px4.truth()
    mono_offset = time.monotonic() - px4.now_s()      # sim time = monotonic - this
    approach = closest_approach(throw, truth)
    contact_m = Config().avoidance.r_ego_m + radar.ball_radius_m
    assert approach is not None
    # 1. it dodged: d_s beyond contact, though the ball was aimed at it
    assert throw.closest_approach(aim)[1] < contact_m
    assert approach.distance_m > contact_m, approach

    # 2. the planner's frames reached PX4 byte for byte; none during the manoeuvre
    sent = {frame for _, _, frame in planner.sent}
    from_planner = [(t, m) for t, m in px4.messages() if m.get_srcSystem() == PLANNER_SYSTEM]
    assert from_planner and all(bytes(m.get_msgbuf()) in sent for _, m in from_planner)
    planner_setpoints = [t for t, m in from_planner
                         if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    evasive = [t for t, m in px4.messages("SET_POSITION_TARGET_LOCAL_NED")
               if m.get_srcSystem() == 1 and m.type_mask == 3135]
    assert evasive, "no evasive acceleration reached PX4"
    assert not [t for t in planner_setpoints if evasive[0] < t < evasive[-1]]
    counters = daemon_stopped.events("relay_stopped")[-1]
    assert counters["setpoints_withheld"] > 0 and counters["handbacks"] == 1
    assert counters["setpoints_forwarded"] == len(planner_setpoints)
    assert not counters.get("setpoints_refused") and not counters.get("commands_refused")
    n_sent = sum(kind == "SET_POSITION_TARGET_LOCAL_NED" for _, kind, _ in planner.sent)
    # every setpoint sent was forwarded or withheld (the last few may be in flight)
    assert n_sent - 3 <= counters["setpoints_forwarded"] + counters["setpoints_withheld"] \
        - counters["handbacks"] <= n_sent

    # 3. the planner never saw the daemon: every message it got is PX4's own
    sources = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in planner.received}
    assert sources == {(1, 1)}, sources
    assert {m.get_type() for _, m in planner.received} >= {"HEARTBEAT", "LOCAL_POSITION_NED",
                                                          "COMMAND_ACK"}

    # 4. the path resumed: the vehicle is back on the planner's path and at its end
    t = truth[:, 0]
    ended = daemon_stopped.events("relay_control_returned")
    assert ended
    after = (t > approach.t_s + 4.0) & (t < t_end - mono_offset)
    errors = [np.linalg.norm(truth[k, 1:4] - planner.setpoint_at(t[k] + mono_offset)[0])
              for k in np.flatnonzero(after)[::50]]
    assert errors and max(errors) < 0.3, max(errors)
    # the excursion off the path (North and Down; the path runs East)
    flown = (t > planner.path_t0 - mono_offset) & (t < t_end - mono_offset)
    off = truth[flown][:, [1, 3]] - planner.start_ned_m[[0, 2]]
    excursion_m = float(np.max(np.linalg.norm(off, axis=1)))
    assert 0.1 < excursion_m < 2.5
    print(f"\nrelay e2e: d_s {approach.distance_m:.3f} m (contact {contact_m:.2f} m), "
          f"excursion {excursion_m:.3f} m, back on the path within "
          f"{max(errors):.3f} m; planner setpoints sent {n_sent}, forwarded unchanged "
          f"{counters['setpoints_forwarded']}, withheld {counters['setpoints_withheld']}; "
          f"planner frames at PX4 {len(from_planner)}, all byte-identical")


def test_mavsdk_as_the_application_discovers_px4_and_flies_offboard_through_the_relay(
        ) -> None:
    """MAVSDK-Python (optional: skipped where it is not installed) connects to the relay
    port as it would to PX4, finds the autopilot, reads its position and starts
    OFFBOARD with a position setpoint 1 m east, which the vehicle flies."""
    pytest.importorskip("mavsdk.asyncio")
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    workdir = tempfile.mkdtemp(prefix="doa-relay-mavsdk-")
    relay_port = free_udp_port()
    daemon = px4 = radar = None

    async def fly() -> tuple[float, float]:
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpout://127.0.0.1:{relay_port}")
            system = await mavsdk.first_autopilot(timeout_s=EVENT_WAIT_S)
            assert system is not None, "MAVSDK found no autopilot through the relay"
            telemetry = TelemetryAsync(system)

            async def position():
                async for pv in telemetry.subscribe_position_velocity_ned():
                    if math.isfinite(pv.position.east_m):
                        return pv.position

            start = await asyncio.wait_for(position(), EVENT_WAIT_S)
            offboard = OffboardAsync(system)
            target = PositionNedYaw(start.north_m, start.east_m + 1.0, start.down_m, 0.0)
            await offboard.set_position_ned(target)
            await offboard.start()
            await asyncio.sleep(6.0)
            return start.east_m, (await asyncio.wait_for(position(), EVENT_WAIT_S)).east_m

    try:
        daemon = DaemonProcess(workdir, os.path.join(workdir, "radar-data"), overrides={
            "px4": {"nominal": "relay", "relay_connection": f"udpin:127.0.0.1:{relay_port}"},
            "daemon": {"busy_poll": False, "log_format": "json"}})
        px4 = SimPx4(daemon.port, custom_mode=MODE_POSCTL).start()
        radar = LiveRadar(os.path.join(workdir, "radar-data"), px4).start()
        daemon.wait_for("ready", READY_TIMEOUT_S)
        daemon.wait_for("vehicle_link_up", EVENT_WAIT_S)
        east0, east1 = asyncio.run(fly())
        assert px4.custom_mode == MODE_OFFBOARD
        assert east1 - east0 == pytest.approx(1.0, abs=0.1)
        assert daemon.stop() == 0
        counters = daemon.events("relay_stopped")[-1]
        assert counters["setpoints_forwarded"] > 0 and not counters.get("setpoints_refused")
        daemon = None
    finally:
        for thing in (daemon, radar, px4):
            if thing is not None:
                thing.stop()
