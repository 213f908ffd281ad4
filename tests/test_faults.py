"""Faults against the real daemon process: the stream goes on, nothing unsafe goes out.

Each test starts ``python -m doa_daemon`` against a pty radar and a fake PX4 on
UDP (``doa_daemon.sim.hil``), injects one fault, and checks, over the whole run,
from the vehicle's side (kernel receive times):

- the setpoint stream never pauses: no gap between two setpoints longer than the
  tier's limit. The default tier checks behaviour on a busy machine: no gap near
  PX4's 1 s offboard-loss failsafe (0.5 s). The ``timing`` tier (an idle
  machine, ``make test-timing``) holds the same runs to 20 ms;
- every setpoint is finite and within the configured limits (acceleration
  within +-avoidance.a_max_mps2 per axis, position within px4.position_limit_m);
- every orderly exit (TERM, INT, HUP) leaves a position hold as the last setpoint.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.px4 import messages
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.sim.hil import DaemonProcess, RadarPty
from doa_daemon.sim.sitl import FakeVehicle
from test_daemon import _throws

READY_TIMEOUT_S = 240
#: How long a test waits for one of the daemon's events: a bound against hanging, not
#: a speed requirement (beside two busy loops per core an event came 2+ s late).
EVENT_WAIT_S = 30.0
ACCEL, POSITION = messages.TYPE_MASK_ACCELERATION, messages.TYPE_MASK_POSITION
OFFBOARD, POSCTL = 6 << 16, 3 << 16
KEY = bytes(range(50, 82))
TIERS = [pytest.param(0.5, id="behaviour"),
         pytest.param(0.020, id="idle", marks=pytest.mark.timing)]


@pytest.fixture(scope="module", autouse=True)
def _warm_cache() -> None:
    Core(Config()).warm_up()


class Vehicle(FakeVehicle):
    """The fake PX4, able to fall silent and to sign (with ``key``)."""

    def __init__(self, port: int, key: bytes | None = None, **kw) -> None:
        super().__init__(port, **kw)
        self.silent = False
        if key is not None:
            from doa_daemon.px4.signing import SigningClock

            self.codec = MavlinkCodec(1, 1, secret=key, clock=SigningClock(None))

    def _send(self, msg) -> None:
        if not self.silent:
            super()._send(msg)


class FaultRig:
    def __init__(self, tmp_path, overrides=None, key=None, prefix=(), heartbeat_hz=20.0,
                 baud=3_125_000, env=None, args=()):
        self.tmp_path = tmp_path
        self.radar = RadarPty(str(tmp_path / "radar-data"), baud)
        self.radar.plug()
        self._affinity = os.sched_getaffinity(0)
        cores = sorted(self._affinity)
        self.daemon_core = cores[-1]
        if len(cores) >= 2 and shutil.which("taskset"):
            prefix = ("taskset", "-c", str(cores[-1]), *prefix)
            os.sched_setaffinity(0, set(cores[:-1]))
        self.daemon = DaemonProcess(str(tmp_path), self.radar.link, baud=baud,
                                    overrides=overrides or {}, prefix=prefix, env=env,
                                    args=args)
        self.vehicle = Vehicle(self.daemon.port, key, heartbeat_hz=heartbeat_hz).start()
        self.closed = False
        self.daemon.wait_for("ready", READY_TIMEOUT_S)
        self.daemon.wait_for("vehicle_link_up", EVENT_WAIT_S)

    @property
    def cfg(self) -> Config:
        return self.daemon.config

    def setpoints(self, mask: int | None = None, since_ns: int = 0):
        return [r for r in self.vehicle.messages("SET_POSITION_TARGET_LOCAL_NED")
                if (mask is None or r.msg.type_mask == mask) and r.t_realtime_ns >= since_ns]

    def wait_for_setpoint(self, mask: int, timeout_s: float = 10.0, since_ns: int = 0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = self.setpoints(mask, since_ns)
            if found:
                return found[0]
            time.sleep(0.005)
        raise AssertionError(f"no setpoint with type_mask {mask} within {timeout_s} s")

    def wait_frames(self, n: int, timeout_s: float = EVENT_WAIT_S) -> None:
        """Until the daemon's once-a-second latency line counts ``n`` frames processed: the
        writer having written the last byte is not the daemon having read it (on a
        loaded machine it may be a frame behind)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            lines = self.daemon.events("latency")
            if lines and lines[-1].get("frames", 0) >= n:
                return
            time.sleep(0.05)
        raise AssertionError(f"the daemon did not count {n} frames within {timeout_s} s")

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.daemon.proc.poll() is None:
            self.daemon.proc.send_signal(sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.daemon.proc.wait(10)
        code = self.daemon.stop()
        time.sleep(0.1)    # the last datagrams reach the vehicle's thread
        self.closed = True
        return code

    def close(self) -> None:
        if not self.closed:
            self.stop()
        self.vehicle.stop()
        self.radar.unplug()
        os.sched_setaffinity(0, self._affinity)

    # -- the checks every fault test ends with ------------------------------------------
    def check(self, gap_limit_s: float, code: int | None = None) -> dict:
        if code is None:
            code = self.stop()
        log = "".join(self.daemon.raw_lines[-30:])
        assert code == 0, log
        assert not self.daemon.events("internal_error"), self.daemon.events("internal_error")
        assert "Traceback" not in "".join(self.daemon.raw_lines), log
        sps = self.setpoints()
        assert len(sps) > 50, log
        times_s = np.array([r.t_realtime_ns for r in sps]) / 1e9
        gap = float(np.diff(times_s).max())
        assert gap <= gap_limit_s, f"the setpoint stream paused {gap * 1e3:.1f} ms"
        a_max = self.cfg.avoidance.a_max_mps2 * (1 + 1e-6)
        lim = getattr(self.cfg.px4, "position_limit_m", 1000.0)  # (getattr: main's config)
        for r in sps:
            m = r.msg
            values = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw)
            assert all(math.isfinite(v) for v in values), values
            if m.type_mask == ACCEL:
                assert max(abs(m.afx), abs(m.afy), abs(m.afz)) <= a_max, values
            else:
                assert m.type_mask == POSITION, m.type_mask
                assert max(abs(m.x), abs(m.y), abs(m.z)) <= lim and abs(m.yaw) <= math.pi
        assert sps[-1].msg.type_mask == POSITION, "an orderly exit must leave a hold last"
        (stopped,) = self.daemon.events("stopped")
        return stopped


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(**kw):
        made.append(FaultRig(tmp_path, **kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def _evading(r: FaultRig, frames) -> object:
    """Start a throw playing; return the playback once the evasion is under way."""
    playback = r.radar.play(frames)
    r.wait_for_setpoint(ACCEL)
    return playback


# -- the radar --------------------------------------------------------------------------
@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_radar_port_lost_and_replugged(rig, gap_limit_s) -> None:
    r = rig(overrides={"daemon": {"reopen_backoff_min_s": 0.05}})
    frames = _throws(1, duration_s=0.3)
    for _, data in frames[:10]:
        r.radar.write_paced(data)
    r.radar.write_paced(frames[10][1][:100])
    r.radar.unplug()
    r.daemon.wait_for("radar_port_lost", EVENT_WAIT_S)
    time.sleep(1.0)
    r.radar.plug()
    r.daemon.wait_for("radar_port_open", EVENT_WAIT_S, count=2)
    t0 = time.time_ns()
    r.radar.play(_throws(1)).result()
    # the last byte written is not the daemon having read it (a loaded machine: frames
    # behind): wait for the evasion rather than look for it at once
    r.wait_for_setpoint(ACCEL, since_ns=t0)
    r.check(gap_limit_s)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_byte_loss_costs_only_the_damaged_frames(rig, gap_limit_s, tmp_path) -> None:
    """Bytes lost at rates 1e-4, 1e-3 and 1e-2 (a UART overrun): every intact frame
    followed by an intact one is processed, exactly once (the daemon's recording names
    each frame it processed). An intact frame followed by a damaged one is processed
    when its read ends with it, as it does while the daemon keeps up; on a loaded
    machine the two may come in one read, and then the damaged bytes after it cannot
    confirm it (radar_tlv rule 3: the price of never accepting a frame with changed
    values, in the README)."""
    from doa_daemon.recording import read_recording

    r = rig(overrides={"daemon": {"record_dir": str(tmp_path / "rec")}})
    rng = np.random.default_rng(10)
    schedule, frames = [], []            # frames: (segment, index in it, intact)
    for k, rate in enumerate((1e-4, 1e-3, 1e-2)):
        for t, data in _throws(1, start_s=2.2 * k, ball=False):
            keep = rng.random(len(data)) >= rate
            frames.append((k, len([s for s in schedule if s[0] >= 2.2 * k]),
                           bool(keep.all())))
            schedule.append((t, bytes(np.frombuffer(data, np.uint8)[keep])))
    intact = {(k, i) for k, i, ok in frames if ok}
    # confirmed by the next frame's header whatever the reads: intact, then intact
    confirmable = {(k, i) for (k, i, ok), (_, _, ok_next) in zip(frames, frames[1:])
                   if ok and ok_next} | ({frames[-1][:2]} if frames[-1][2] else set())
    assert 0 < len(confirmable) < len(intact) < len(schedule)
    r.radar.play(schedule).result()
    time.sleep(0.3)
    stopped = r.check(gap_limit_s)
    (path,) = (tmp_path / "rec").iterdir()
    seen, segment, last = [], 0, -1
    for record in read_recording(path):
        if record[0] == "decision" and record[2] >= 0:      # a frame (not a coast step)
            segment += record[2] < last
            last = record[2]
            seen.append((segment, record[2]))
    lost = sorted(confirmable - set(seen))
    assert not lost, f"intact frames lost: {lost[:10]}"
    assert len(seen) == len(set(seen)) == stopped["frames"] <= len(schedule)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_a_radar_flood_never_starves_the_setpoint_stream(rig, gap_limit_s) -> None:
    """Frames faster than the frame path can take them (here 12 Mbaud back to back,
    ~2,000 frames/s, throws included): the backlog must overflow as UART overruns,
    never as a pause of the stream (the one-hour soak at 500 frames/s paused it for
    829 ms when one read took a 64 kB backlog)."""
    r = rig(baud=12_000_000)
    pool = [data for _, data in _throws(4)]
    r.radar.play([(0.0, data) for data in pool * 2]).result()
    time.sleep(0.3)
    r.check(gap_limit_s)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_radar_restart_and_silence(rig, gap_limit_s) -> None:
    """The sensor restarts (frame numbers from 0 again) after a silence."""
    r = rig(overrides={"daemon": {"radar_silence_s": 0.2}})
    # (a silence before the first frame, counted from READY, is warned about only if
    # the playback starts late: count from what the log holds once frames flowed)
    r.radar.play(_throws(1, duration_s=1.0)).result()
    silent0 = len(r.daemon.events("radar_silent"))
    resumed0 = len(r.daemon.events("radar_frames_resumed"))
    r.daemon.wait_for("radar_silent", EVENT_WAIT_S, count=silent0 + 1)
    time.sleep(1.0)
    r.radar.play(_throws(1, duration_s=1.0)).result()    # frame numbers restart at 0
    r.daemon.wait_for("radar_frames_resumed", EVENT_WAIT_S, count=resumed0 + 1)
    r.daemon.wait_for("radar_silent", EVENT_WAIT_S, count=silent0 + 2)
    time.sleep(0.5)
    # once per transition, never a flood
    assert len(r.daemon.events("radar_silent")) == silent0 + 2
    assert len(r.daemon.events("radar_frames_resumed")) == resumed0 + 1
    stopped = r.check(gap_limit_s)
    assert stopped["frames"] == 200


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_radar_silence_mid_manoeuvre_stops_the_acceleration_at_once(rig, gap_limit_s) -> None:
    """Issue 10 item 4: the last evasive acceleration was re-sent for radar_silence_s
    (250 ms) after the frames stopped; now for px4.evasive_timeout_s (50 ms), then a
    position hold where the vehicle is."""
    r = rig()
    frames = _throws(1)
    playback = _evading(r, frames[:60])        # frames stop in mid-manoeuvre
    last_write_ns = playback.result()[-1]
    time.sleep(1.5)
    # Each acceleration setpoint carries its decision's time (time_boot_ms): no
    # decision may be repeated for longer than px4.evasive_timeout_s (+ slack for a
    # busy machine). The old code repeated the last one for radar_silence_s.
    by_decision: dict[int, list[int]] = {}
    for m in r.setpoints(ACCEL):
        by_decision.setdefault(m.msg.time_boot_ms, []).append(m.t_realtime_ns)
    longest_s = max(max(ts) - min(ts) for ts in by_decision.values()) / 1e9
    assert longest_s <= getattr(r.cfg.px4, "evasive_timeout_s", 0.05) + 0.1, (
        f"one evasive decision was repeated for {longest_s * 1e3:.0f} ms")
    # The dodge in progress is completed on the threat's prediction (fresh decisions at
    # every coast step, not a stale command), until it has passed, for at most
    # avoidance.max_prediction_s: never open-ended without a radar
    limit_s = r.cfg.avoidance.max_prediction_s + 0.3
    assert not r.setpoints(ACCEL, last_write_ns + int(limit_s * 1e9)), "evasion without a radar"
    hold = r.setpoints(POSITION, last_write_ns)[-1].msg
    assert np.allclose([hold.x, hold.y, hold.z], r.vehicle.pos)
    stopped = r.check(gap_limit_s)
    assert stopped["frames"] == 60


# -- the vehicle ------------------------------------------------------------------------
@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_px4_silent_then_back(rig, gap_limit_s) -> None:
    r = rig(overrides={"px4": {"heartbeat_timeout_s": 1.0}})
    time.sleep(0.5)
    r.vehicle.silent = True
    r.daemon.wait_for("vehicle_link_lost", EVENT_WAIT_S)
    t0 = time.time_ns()
    r.radar.play(_throws(1)).result()
    assert not r.setpoints(ACCEL, t0), "evasive output with the vehicle silent"
    r.vehicle.silent = False
    r.daemon.wait_for("vehicle_link_up", EVENT_WAIT_S, count=2)
    t1 = time.time_ns()
    r.radar.play(_throws(1)).result()
    r.wait_for_setpoint(ACCEL, since_ns=t1)
    r.check(gap_limit_s)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_px4_leaving_offboard_is_never_overridden(rig, gap_limit_s) -> None:
    """Issue 9 item 4: with allow_mode_switch the daemon re-requested OFFBOARD
    0.4-2.5 ms after the pilot's HOLD; the evasion went on outside OFFBOARD; back in
    OFFBOARD it commanded a return to the old anchor."""
    r = rig(overrides={"px4": {"allow_mode_switch": True}})
    playback = _evading(r, _throws(1))
    r.vehicle.custom_mode = POSCTL              # the pilot takes over mid-manoeuvre
    r.daemon.wait_for("vehicle_mode", EVENT_WAIT_S)
    t_left = time.time_ns()
    playback.result()
    for k in range(40):                         # and flies 7.6 m north
        r.vehicle.pos[0] = 7.6 * (k + 1) / 40
        time.sleep(0.025)
    time.sleep(2.5)                             # longer than the old 2 s request period
    commands = [m for m in r.vehicle.messages("COMMAND_LONG")
                if m.msg.command == mavlink.MAV_CMD_DO_SET_MODE and m.t_realtime_ns > t_left]
    assert not commands, "OFFBOARD requested after the pilot left it"
    settle_ns = t_left + int(0.3e9)             # the heartbeat and one frame in flight
    assert not r.setpoints(ACCEL, settle_ns), "evasion went on outside OFFBOARD"
    hold = r.setpoints(POSITION)[-1].msg
    assert np.allclose([hold.x, hold.y, hold.z], (7.6, 0.0, -1.5)), (hold.x, hold.y)
    r.vehicle.custom_mode = OFFBOARD            # the pilot hands back
    r.daemon.wait_for("vehicle_control_gained", EVENT_WAIT_S, count=2)
    time.sleep(0.3)
    hold = r.setpoints(POSITION)[-1].msg
    assert np.allclose([hold.x, hold.y, hold.z], (7.6, 0.0, -1.5)), "back to the old anchor"
    assert r.daemon.events("offboard_requests_ended")
    r.check(gap_limit_s)


@pytest.mark.parametrize("signing", ["off", "require"])
@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_forged_mavlink_from_another_local_process_changes_nothing(
        rig, tmp_path, gap_limit_s, signing) -> None:
    overrides = {"px4": {}}
    key = None
    if signing == "require":
        key_file = tmp_path / "signing.key"
        key_file.write_text(KEY.hex())
        key_file.chmod(0o600)
        overrides["px4"] = {"signing": "require", "signing_key_file": str(key_file),
                            "signing_state_dir": str(tmp_path / "state")}
        key = KEY
    r = rig(overrides=overrides, key=key)
    time.sleep(0.5)
    forger = subprocess.Popen([sys.executable, "-c", _FORGER, str(r.daemon.port)],
                              stdout=subprocess.PIPE, text=True)
    t0 = time.time_ns()
    try:
        received = forger.communicate(timeout=20)[0]
    finally:
        if forger.poll() is None:
            forger.kill()
    t1 = time.time_ns()
    assert forger.returncode == 0
    # not redirected: the forger got nothing back, the vehicle the stream throughout
    # (r.check: no gap beyond the tier's limit); the rate only on an idle machine
    assert int(received.split()[0]) == 0, f"the forger redirected the stream ({received})"
    during = r.setpoints(None, t0)
    during = [m for m in during if m.t_realtime_ns <= t1]
    assert during, "no setpoint reached the vehicle while the forger sent"
    if gap_limit_s < 0.5:
        assert len(during) >= 0.5 * 200 * (t1 - t0) / 1e9, "the stream slowed down"
    assert all(np.allclose([m.msg.x, m.msg.y, m.msg.z], (0.0, 0.0, -1.5)) for m in during
               if m.msg.type_mask == POSITION), "a forged position moved the hold"
    assert not r.daemon.events("vehicle_control_lost"), "a forged HEARTBEAT changed the mode"
    assert not r.daemon.events("vehicle_mode")
    if key is not None:
        # the vehicle checked every one of our signatures (its codec has the key)
        c = r.vehicle.codec.counters
        assert c.bad_signature == 0 and c.messages_in >= len(during) > 0
    time.sleep(1.2)
    latency = r.daemon.events("latency")[-1]
    sent = int(received.split()[1])
    # every forged datagram is counted as foreign (UDP may drop some on a busy machine)
    assert 0 < latency["mavlink_foreign_datagrams"] <= sent, (latency, sent)
    if gap_limit_s < 0.5:
        assert latency["mavlink_foreign_datagrams"] > 1000
    r.check(gap_limit_s)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_a_second_local_sender_never_gets_the_stream_whatever_the_vehicle_s_silences(
        rig, gap_limit_s) -> None:
    """Issue 19 item 1, with the defaults (no signing, no px4.peer_address): the vehicle
    falls silent for longer than the heartbeat timeout while another local socket
    sends valid, unsigned HEARTBEATs of system 1 all along. The other socket never
    gets a datagram; the vehicle gets the stream throughout and is heard again when it
    speaks again; the other source is logged once, with its address."""
    r = rig()
    assert not r.cfg.px4.peer_address and r.cfg.px4.signing == "off"
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.settimeout(0.005)
    hb = MavlinkCodec(1, 1)
    got: list[bytes] = []
    timeout_s = r.cfg.px4.heartbeat_timeout_s

    def talk(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            intruder.sendto(hb.encode(messages.heartbeat()), ("127.0.0.1", r.daemon.port))
            with contextlib.suppress(TimeoutError):
                got.append(intruder.recv(4096))

    try:
        talk(0.5)
        r.vehicle.silent = True
        talk(timeout_s + 1.5)
        assert r.daemon.events("vehicle_link_lost"), "the vehicle's silence went unnoticed"
        r.vehicle.silent = False
        t_back = time.time_ns()
        talk(1.5)
        assert len(r.daemon.events("vehicle_link_up")) == 2, "the vehicle was not heard again"
    finally:
        intruder.close()
    assert got == [], f"the other sender got {len(got)} datagrams"
    assert len(r.setpoints(None, t_back)) > 100, "the stream did not go on to the vehicle"
    (foreign,) = r.daemon.events("mavlink_foreign_source")
    assert foreign["source"].startswith("127.0.0.1:") and foreign["peer"]
    r.check(gap_limit_s)


# The forger: another local process, another port; one garbage byte per ms, forged
# HEARTBEATs (POSCTL), forged LOCAL_POSITION_NED (50 m away), wrongly signed ones.
_FORGER = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as mavlink
class Sink:
    def write(self, b):
        self.last = bytes(b)
def link(secret):
    mav = mavlink.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    if secret is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = secret, True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav
def encode(mav, msg):
    mav.send(msg)
    return mav.file.last
port = int(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
plain, wrong = link(None), link(bytes(32))
hb = mavlink.MAVLink_heartbeat_message(2, 12, 129, 3 << 16, 4, 3)
pos = mavlink.MAVLink_local_position_ned_message(0, 50.0, 0, -1.5, 0, 0, 0)
s.setblocking(False)
def drain():
    n = 0
    try:
        while True:
            s.recv(4096)
            n += 1
    except BlockingIOError:
        return n
received = sent = 0
end = time.monotonic() + 2.0
while time.monotonic() < end:
    for data in (b"\x01", encode(plain, hb), encode(plain, pos), encode(wrong, hb),
                 encode(wrong, pos)):
        s.sendto(data, ("127.0.0.1", port))
        sent += 1
    received += drain()
    time.sleep(0.001)
time.sleep(0.1)
print(received + drain(), sent)
"""


# -- the systemd watchdog ---------------------------------------------------------------
# Started by the interpreter before the daemon (PYTHONPATH): SIGUSR2 makes the main
# thread spin where it is, as a callback stuck in an endless loop would.
_HANG_ON_SIGUSR2 = """
import signal


def _hang(signum, frame):
    while True:
        pass


signal.signal(signal.SIGUSR2, _hang)
"""


def test_a_hung_event_loop_stops_the_watchdog_notifications(rig, tmp_path) -> None:
    """Issue 19 item 6. Under systemd (NOTIFY_SOCKET, WATCHDOG_USEC as the unit's
    WatchdogSec=2s sets them) the daemon sends WATCHDOG=1 every 0.5 s; once its event
    loop hangs they stop, for good, while the process lives on. systemd then kills it
    with the watchdog signal (SIGABRT) and, Restart=always, starts it again: here the
    test sends that signal and sees the process end by it."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_HANG_ON_SIGUSR2)
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(0.1)
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
    r = rig(env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "2000000",
                 "PYTHONPATH": path})

    def received(seconds: float) -> list[tuple[float, bytes]]:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                out.append((time.monotonic(), notify.recv(256)))
        return out

    try:
        before = [t for t, m in received(3.0) if m == b"WATCHDOG=1"]
        assert len(before) >= 4, f"{len(before)} watchdog notifications in 3 s"
        assert max(np.diff(before)) < 1.0           # every WatchdogSec / 4, give or take
        r.daemon.proc.send_signal(signal.SIGUSR2)   # the loop hangs
        time.sleep(0.2)
        after = [m for _, m in received(3.0)]       # longer than WatchdogSec=2s
        assert b"WATCHDOG=1" not in after, after
        assert r.daemon.proc.poll() is None, "the hung daemon should still be running"
        r.daemon.proc.send_signal(signal.SIGABRT)   # what systemd's watchdog does
        assert r.daemon.proc.wait(10) == -signal.SIGABRT
    finally:
        notify.close()
        r.closed = True
        r.daemon.stop()


# -- the machine ------------------------------------------------------------------------
@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_a_cpu_hog_on_the_daemon_s_core(rig, gap_limit_s) -> None:
    r = rig()
    hog = subprocess.Popen(["taskset", "-c", str(r.daemon_core), sys.executable, "-c",
                            "import time\nend = time.monotonic() + 4\n"
                            "while time.monotonic() < end: pass"])
    try:
        t0 = time.time_ns()
        r.radar.play(_throws(2)).result()
        r.wait_for_setpoint(ACCEL, since_ns=t0)   # evasion despite the busy core
    finally:
        hog.wait(10)
    r.check(gap_limit_s)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP],
                         ids=["TERM", "INT", "HUP"])
@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_every_signal_mid_manoeuvre_leaves_a_hold_last(rig, gap_limit_s, sig) -> None:
    """Issue 10 item 2: SIGHUP killed the daemon mid-manoeuvre, leaving a 15 m/s^2
    acceleration as PX4's last setpoint."""
    r = rig()
    playback = _evading(r, _throws(1))
    code = r.stop(sig)
    playback.result()
    stopped = r.check(gap_limit_s, code)
    assert stopped["reason"] == sig.name


@contextlib.contextmanager
def _full_filesystem(path, size_kib: int = 192):
    """A tiny tmpfs at ``path`` (root), else None: the caller falls back to a file
    size limit (RLIMIT_FSIZE gives EFBIG the way a full disk gives ENOSPC)."""
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs",
                              str(path)], capture_output=True).returncode == 0
    try:
        yield mounted
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.mark.parametrize("gap_limit_s", TIERS)
def test_a_full_recording_disk_never_stops_the_stream(rig, tmp_path, gap_limit_s) -> None:
    """Issue 10 item 1: 0 setpoints for 18 s once the recording disk was full, then
    exit 1 with an ENOSPC traceback."""
    with _full_filesystem(tmp_path / "rec") as mounted:
        prefix = () if mounted else ("prlimit", f"--fsize={192 * 1024}")
        r = rig(overrides={"daemon": {"record_dir": str(tmp_path / "rec")}}, prefix=prefix)
        t0 = time.time_ns()
        r.radar.play(_throws(3)).result()     # ~0.5 MB of records: the disk fills
        r.daemon.wait_for("recording_failed", EVENT_WAIT_S)   # the daemon may be behind
        (failed,) = r.daemon.events("recording_failed")
        assert ("No space left" if mounted else "File too large") in failed["reason"]
        r.wait_for_setpoint(ACCEL, since_ns=t0)   # evasion despite the full disk
        r.wait_frames(600)
        stopped = r.check(gap_limit_s)
    assert stopped["frames"] == 600


def test_a_read_only_record_dir_at_start_is_a_log_line_not_a_traceback(rig, tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = rig(overrides={"daemon": {"record_dir": str(blocker / "rec")}})
    (e,) = r.daemon.events("recording_unavailable")
    assert e["recording"] == "disabled"
    r.radar.play(_throws(1)).result()
    r.check(0.5)


def test_a_recording_of_a_faulty_flight_replays_bit_for_bit(rig, tmp_path) -> None:
    """The new decisions (re-anchoring when the pilot hands back, coast steps for
    overdue frames mid-manoeuvre) are inputs of the recording: replay reproduces
    every command of a run with both."""
    import io

    from doa_daemon.replay import replay

    r = rig(overrides={"daemon": {"record_dir": str(tmp_path / "rec")}})
    playback = _evading(r, _throws(1)[:70])     # frames stop in mid-manoeuvre
    playback.result()
    time.sleep(0.4)
    r.vehicle.custom_mode = POSCTL
    r.daemon.wait_for("vehicle_control_lost", EVENT_WAIT_S)
    r.vehicle.pos[1] = 2.0
    time.sleep(0.3)
    r.vehicle.custom_mode = OFFBOARD
    r.daemon.wait_for("vehicle_control_gained", EVENT_WAIT_S, count=2)
    r.radar.play(_throws(1)).result()
    r.check(0.5)
    (path,) = (tmp_path / "rec").iterdir()
    result = replay(r.cfg, path, quiet=True, out=io.StringIO())
    assert result.compared > 200 and result.coasts > 0
    assert result.mismatches == 0, f"first mismatch at decision {result.first_mismatch}"
