"""The demo (``doa-daemon demo``): the real service dodging simulated throws, no hardware.

What runs: the service itself (``python -m doa_daemon``, exactly what systemd
starts) against a simulated PX4 (:class:`~doa_daemon.sim.sitl.SimPx4` on UDP
loopback, flying the PX4 SITL vehicle model in real time) and a simulated AWR2944
(:class:`~doa_daemon.sim.sitl.LiveRadar`, TLV frames at 3.125 Mbaud into a pty,
made from the vehicle's pose of the moment). The vehicle hovers; the daemon
streams position setpoints; the "pilot" switches to OFFBOARD; then balls are
thrown at it, one every few seconds.

What it prints, per throw: the release, the daemon's own log lines (a confirmed
track, the trigger with d_t and d_crit, the evasive command, the end of the
manoeuvre), the ball's closest approach from the simulator's ground truth, the
verdict, and a top view of the dodge. ``--plot FILE.png`` draws the same with
matplotlib (the ``plots`` extra); ``--json`` prints the outcomes as JSON.

Verdicts compare d_s, the closest centre-to-centre distance, with two radii
(the README's glossary has the same words):

- **contact**: the vehicle's radius plus the ball's (``avoidance.r_ego_m`` + the
  simulated ball's 0.1 m = 0.6 m); below it the ball touches the vehicle: "HIT";
- **R_sum**: the vehicle's radius plus the obstacle radius the avoider assumes
  (``avoidance.r_ego_m + r_obstacle_m``, 0.5 + 0.3 = 0.8 m, the letter's), the
  distance it tries to keep: at or beyond it "dodged"; between the two, no contact
  but "too close".

Everything runs in real time on the machine's CPUs (the service, the simulated PX4
and the simulated radar are three processes and threads among whatever else runs),
so a loaded machine delays frames and setpoints and the outcome can differ from run
to run; the demo ends by saying what it measured and how loaded the machine was
(:func:`_print_conditions`). ``doa-daemon sim`` flies throws on a virtual clock,
the same on any machine.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from doa_daemon.config import Config, to_toml
from doa_daemon.sim.vehicle import GRAVITY_MPS2

__all__ = ["DEFAULT_THROWS", "DemoThrow", "ThrowOutcome", "run_demo", "top_view", "verdict_text"]

_READY_TIMEOUT_S = 300.0       # a cold cache compiles first
_PILOT_DELAY_S = 1.0           # setpoints stream this long before OFFBOARD
_CONTROL_EVENTS = ("track_confirmed", "track_lost", "trigger", "manoeuvre_started",
                   "manoeuvre_ended")


@dataclass(frozen=True)
class DemoThrow:
    """One ball: its speed, and how far from the vehicle's centre it is aimed."""

    speed_mps: float
    miss_m: float = 0.0             # 0: aimed at the vehicle's centre
    miss_angle_rad: float = 0.0     # 0: passes on the right of the throw line (west)
    distance_m: float = 5.0
    height_m: float = 0.0
    gravity_mps2: float = GRAVITY_MPS2  # 0: a straight path (a ball swung on a rope)


#: a lob from 4 m, the bundled sample's 8 m/s throw from 5 m, a fast one from 6 m
DEFAULT_THROWS = (DemoThrow(6.5, distance_m=4.0), DemoThrow(8.0, distance_m=5.0),
                  DemoThrow(10.0, distance_m=6.0))


@dataclass
class ThrowOutcome:
    number: int
    speed_mps: float
    aimed_miss_m: float            # closest approach to a vehicle that does not move
    release_s: float
    closest_m: float | None = None
    closest_s: float | None = None
    evasion_m: list[float] = field(default_factory=list)   # displacement N, E, D then
    contact_m: float = 0.0
    r_sum_m: float = 0.0
    verdict: str = "no data"
    trigger: dict | None = None    # the daemon's trigger line (d_t_m, d_crit_m, ...)
    manoeuvre_s: float | None = None
    events: list[tuple[float, str]] = field(default_factory=list)


def _demo_config(cfg: Config) -> dict:
    """The daemon's configuration: the user's, with the simulator's ports."""
    data = tomllib.loads(to_toml(cfg))
    data["radar"].pop("data_port")
    data["radar"]["configure_on_start"] = False
    data["px4"].pop("connection")
    # The simulator needs a core of its own on a small machine: no busy polling.
    data["daemon"].update(busy_poll=False, log_format="json")
    return data


def run_demo(cfg: Config, throws=DEFAULT_THROWS, *, spacing_s: float = 3.0,
             seed: int = 1, out: TextIO | None = None,
             plot_path: str | None = None) -> list[ThrowOutcome]:
    """Run the service against the simulators; print the account to ``out``."""
    from doa_daemon.sim.hil import DaemonProcess
    from doa_daemon.sim.px4 import MODE_OFFBOARD, MODE_POSCTL
    from doa_daemon.sim.sitl import LiveRadar, SimPx4

    out = out or sys.stdout
    say = _Printer(out)
    av = cfg.avoidance
    # a flight volume's East faces, drawn in the top view (a corridor along North)
    walls_e_m = ((av.volume_min_ned_m[1], av.volume_max_ned_m[1]) if av.volume else ())
    workdir = tempfile.mkdtemp(prefix="doa-demo-")
    link = os.path.join(workdir, "radar-data")
    px4 = radar = daemon = None
    load_before = _load()
    try:
        daemon = DaemonProcess(workdir, link, baud=cfg.radar.data_baud,
                               overrides=_demo_config(cfg))
        px4 = SimPx4(daemon.port, custom_mode=MODE_POSCTL).start()
        radar = LiveRadar(link, px4, baud=cfg.radar.data_baud,
                          frame_period_s=cfg.radar.frame_period_s,
                          mounting=cfg.mounting, seed=seed).start()
        clock = _Clock(px4)
        say.line(f"doa-daemon demo: the service (pid {daemon.proc.pid}) against a simulated "
                 f"PX4 (UDP port {daemon.port}) and a simulated AWR2944 ({link}, "
                 f"{cfg.radar.data_baud} baud); {len(throws)} throws")
        _wait_ready(daemon, say)
        ready = daemon.events("ready")[-1]
        say.event(clock.of(ready), "daemon: ready (kernels loaded, 200 Hz setpoint stream on)")
        daemon.wait_for("vehicle_link_up", 10)
        hold = _pilot_takes_offboard(px4, daemon, say, clock, MODE_OFFBOARD)
        outcomes = []
        shown = len(daemon.lines)
        for number, spec in enumerate(throws, 1):
            _wait_settled(px4, hold, say)
            shown = _flush_daemon(daemon, shown, say, clock)
            throw = radar.throw_at_vehicle(spec.speed_mps, in_s=0.3, distance_m=spec.distance_m,
                                           height_m=spec.height_m, miss_m=spec.miss_m,
                                           miss_angle_rad=spec.miss_angle_rad,
                                           gravity_mps2=spec.gravity_mps2)
            _, hold, _, _ = px4.snapshot()
            outcome = ThrowOutcome(number, spec.speed_mps,
                                   throw.closest_approach(hold)[1], throw.t0_s,
                                   contact_m=av.r_ego_m + radar.ball_radius_m,
                                   r_sum_m=av.r_sum_m)
            time.sleep(max(0.0, throw.t0_s + spacing_s - px4.now_s()))
            _settle(outcome, throw, px4, daemon, clock, spacing_s)
            outcomes.append(outcome)
            shown = len(daemon.lines)
            _print_throw(say, outcome, throw, px4.truth(), len(throws), spec,
                         walls_e_m=walls_e_m)
        _stop(daemon, px4, say, clock)
        daemon = None
        _print_summary(say, outcomes)
        _print_conditions(say, load_before, _load(), radar.frames_late,
                          radar.frames_written, px4.truth())
        if plot_path:
            _plot(plot_path, radar.throws, px4.truth(), outcomes)
            say.line(f"plot written to {plot_path}")
        return outcomes
    finally:
        if daemon is not None:
            daemon.stop()
        if radar is not None:
            radar.stop()
        if px4 is not None:
            px4.stop()


class _Printer:
    def __init__(self, out: TextIO) -> None:
        self.out = out

    def line(self, text: str = "") -> None:
        print(text, file=self.out, flush=True)

    def event(self, t_s: float, text: str) -> None:
        self.line(f"{t_s:8.2f} s  {text}")


class _Clock:
    """The daemon's log timestamps (UTC ISO) on the simulator's time axis."""

    def __init__(self, px4) -> None:
        self.epoch_at_zero = time.time() - px4.now_s()

    def of(self, record: dict) -> float:
        from datetime import datetime

        stamp = record.get("timestamp")
        if not isinstance(stamp, str):
            return math.nan
        return datetime.fromisoformat(stamp.replace("Z", "+00:00")).timestamp() \
            - self.epoch_at_zero


def _wait_ready(daemon, say: _Printer) -> None:
    deadline = time.monotonic() + _READY_TIMEOUT_S
    seen = 0
    while not daemon.events("ready"):
        for raw in daemon.raw_lines[seen:]:
            if raw.startswith("doa-daemon:"):      # compile progress, errors
                say.line(raw.rstrip())
        seen = len(daemon.raw_lines)
        if daemon.proc.poll() is not None or time.monotonic() > deadline:
            tail = "".join(daemon.raw_lines[-15:])
            raise RuntimeError(f"the daemon did not become ready (exit "
                               f"{daemon.proc.poll()}); its output:\n{tail}")
        time.sleep(0.05)


def _pilot_takes_offboard(px4, daemon, say, clock, offboard_mode: int) -> None:
    from doa_daemon.px4.messages import TYPE_MASK_POSITION

    deadline = time.monotonic() + 10.0
    while px4.setpoints[TYPE_MASK_POSITION] == 0:
        if time.monotonic() > deadline:
            raise RuntimeError("the daemon sent no position setpoint within 10 s")
        time.sleep(0.02)
    _, pos, _, _ = px4.snapshot()
    say.event(px4.now_s(), "PX4: link up; position setpoints arrive (hold at N "
              f"{pos[0]:.2f} E {pos[1]:.2f} D {pos[2]:.2f} m); the vehicle hovers")
    time.sleep(_PILOT_DELAY_S)
    px4.custom_mode = offboard_mode
    say.event(px4.now_s(), "pilot: switches PX4 to OFFBOARD: the daemon is in control")
    # the daemon sees the mode in PX4's next HEARTBEAT (1 Hz)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not any(
            r.get("offboard") for r in daemon.events("vehicle_mode")):
        time.sleep(0.05)
    return pos.copy()


def _wait_settled(px4, hold, say, timeout_s: float = 10.0) -> None:
    """Until the vehicle is back at its hold point and still (or ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _, pos, vel, _ = px4.snapshot()
        if np.linalg.norm(pos - hold) < 0.15 and np.linalg.norm(vel) < 0.2:
            return
        time.sleep(0.05)
    _, pos, _, _ = px4.snapshot()
    say.line(f"(the vehicle is still {np.linalg.norm(pos - hold):.2f} m from its hold "
             "point: the next ball is aimed where it is)")


def _flush_daemon(daemon, shown: int, say, clock) -> int:
    """Print the daemon's lines that came in between throws (warnings, mode changes)."""
    lines = list(daemon.lines)
    for record in lines[shown:]:
        text = _describe(record)
        if text is not None:
            say.event(clock.of(record), text)
    return len(lines)


def _settle(outcome: ThrowOutcome, throw, px4, daemon, clock, spacing_s: float) -> None:
    """Collect the throw's events and its closest approach (ground truth)."""
    from doa_daemon.sim.sitl import closest_approach

    lo, hi = throw.t0_s - 0.3, throw.t0_s + spacing_s
    for record in list(daemon.lines):
        t = clock.of(record)
        if not lo <= t < hi:
            continue
        text = _describe(record)
        if text is not None:
            outcome.events.append((t, text))
        if record.get("event") == "trigger" and outcome.trigger is None:
            outcome.trigger = {k: v for k, v in record.items()
                               if k not in ("event", "level", "timestamp")}
        if record.get("event") == "manoeuvre_ended" and outcome.manoeuvre_s is None:
            outcome.manoeuvre_s = record.get("duration_s")
    p = throw.start_ned_m
    outcome.events.append((throw.t0_s, f"ball released at (N {p[0]:+.2f}, E {p[1]:+.2f}, "
                                        f"D {p[2]:+.2f}) m, {outcome.speed_mps:.1f} m/s"))
    approach = closest_approach(throw, px4.truth(), horizon_s=spacing_s - 0.5)
    if approach is None:
        return
    outcome.closest_m, outcome.closest_s = approach.distance_m, approach.t_s
    outcome.evasion_m = [round(float(x), 3) for x in approach.evasion_ned_m]
    e = approach.evasion_ned_m
    outcome.events.append((approach.t_s, f"ball's closest approach: {approach.distance_m:.2f} m"
                                         f" centre to centre; the vehicle had moved "
                                         f"{np.linalg.norm(e[:2]):.2f} m (N {e[0]:+.2f}, "
                                         f"E {e[1]:+.2f} m)"))
    outcome.events.sort(key=lambda item: item[0])
    if approach.distance_m < outcome.contact_m:
        outcome.verdict = "HIT"
    elif approach.distance_m < outcome.r_sum_m:
        outcome.verdict = "too close"
    else:
        outcome.verdict = "dodged"


def _describe(record: dict) -> str | None:
    """A daemon log line in words (None: not worth showing in the demo)."""
    ev = record.get("event")
    if ev == "track_confirmed":
        return (f"daemon: track #{record['track_id']} confirmed, {record['range_m']:.2f} m "
                f"away, closing at {record['closing_mps']:.1f} m/s")
    if ev == "track_lost":
        return f"daemon: track #{record['track_id']} lost (no more detections)"
    if ev == "trigger":
        a = record["accel_ned_mps2"]
        side = f", side {record['side']}" if "side" in record else ""
        return (f"daemon: TRIGGER on obstacle #{record['obstacle_id']}: d_t "
                f"{record['d_t_m']:.2f} m (its distance now), d_crit {record['d_crit_m']:.2f} m"
                f" (the least distance an evasion needs){side}; command a = (N {a[0]:+.1f}, "
                f"E {a[1]:+.1f}, D {a[2]:+.1f}) m/s^2, {record.get('output', 'sent')}")
    if ev == "manoeuvre_started":
        return "daemon: manoeuvre started: acceleration setpoints at 200 Hz"
    if ev == "manoeuvre_ended":
        return (f"daemon: manoeuvre ended after {record['duration_s']:.2f} s (peak "
                f"{record['peak_accel_mps2']:.1f} m/s^2): back to holding position")
    if ev == "vehicle_mode":
        mode = "OFFBOARD" if record.get("offboard") else f"custom mode {record['custom_mode']}"
        return f"daemon: sees PX4 in {mode} (from its 1 Hz heartbeat)"
    if ev in ("vehicle_link_lost", "vehicle_link_up"):
        return f"daemon: {ev} " + ", ".join(f"{k}={v}" for k, v in record.items()
                                            if k not in ("event", "level", "timestamp"))
    if record.get("level") in ("warning", "error") and ev not in _CONTROL_EVENTS:
        return f"daemon {record['level']}: {ev}: {record.get('hint', '')}".rstrip(": ")
    return None


def _print_throw(say: _Printer, o: ThrowOutcome, throw, truth: np.ndarray, total: int,
                 spec: DemoThrow, walls_e_m: tuple[float, ...] = ()) -> None:
    say.line()
    side = "west" if spec.miss_angle_rad == 0.0 else f"at {spec.miss_angle_rad:.2f} rad"
    aim = ("aimed at the vehicle's centre" if spec.miss_m == 0.0 else
           f"aimed to pass {spec.miss_m:.2f} m from the vehicle's centre ({side})")
    threat = ("a hit if it does not move" if o.aimed_miss_m < o.contact_m else
              "no contact even if it does not move")
    say.line(f"throw {o.number} of {total}: a ball at {o.speed_mps:.1f} m/s from "
             f"{spec.distance_m:.1f} m ahead, {aim}: {threat} (it would pass "
             f"{o.aimed_miss_m:.2f} m from the centre; contact below {o.contact_m:.2f} m, "
             f"R_sum {o.r_sum_m:.2f} m)")
    for t, text in o.events:
        say.event(t, text)
    if o.closest_m is None:
        say.line("  no ground truth over the throw")
        return
    say.line(f"  => {verdict_text(o)}")
    for row in top_view(throw, truth, o.r_sum_m, walls_e_m=walls_e_m):
        say.line("  " + row)


def _beside(value_m: float, threshold_m: float) -> str:
    """``value_m`` to 2 decimals, or as many more (up to 4) as it takes not to print it
    equal to the threshold it is compared with (0.798 is "inside R_sum 0.80", not
    "0.80 inside 0.80")."""
    for digits in (2, 3, 4):
        text = f"{value_m:.{digits}f}"
        if value_m == threshold_m or text != f"{threshold_m:.{digits}f}":
            return text
    return text


def verdict_text(o: ThrowOutcome) -> str:
    """The verdict in the glossary's words (module docstring): d_s against contact
    (vehicle radius + ball radius) and R_sum (vehicle radius + the avoider's obstacle
    radius)."""
    if o.verdict == "HIT":
        return (f"HIT: d_s {_beside(o.closest_m, o.contact_m)} m < contact "
                f"{o.contact_m:.2f} m (the vehicle's radius plus the ball's)")
    if o.verdict == "too close":
        return (f"too close: d_s {_beside(o.closest_m, o.r_sum_m)} m: no contact (>= "
                f"{o.contact_m:.2f} m) but inside R_sum {o.r_sum_m:.2f} m (the vehicle's "
                "radius plus the obstacle radius the avoider assumes)")
    return f"DODGED: d_s {_beside(o.closest_m, o.r_sum_m)} m >= R_sum {o.r_sum_m:.2f} m"


def _load() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:       # not available on this system
        return None


def _print_conditions(say: _Printer, load_before: float | None, load_after: float | None,
                      frames_late: int, frames_written: int, truth: np.ndarray) -> None:
    """What the demo measured, and why another run (another machine, another load)
    can end differently."""
    cores = os.cpu_count() or 1
    loads = [f"{x:.1f}" for x in (load_before, load_after) if x is not None]
    steps = np.diff(truth[:, 0]) if len(truth) > 1 else np.zeros(1)
    say.line()
    say.line("What this measured: d_s from the simulator's ground truth (the vehicle "
             "model, stepped in real time), d_t and d_crit from the daemon's own trigger "
             "lines. All of it ran in real time on this machine, sharing its CPUs: load "
             f"average {' then '.join(loads) or 'unknown'} on {cores} cores; the simulated "
             f"radar wrote {frames_written} frames and fell {frames_late} behind; the "
             f"vehicle's physics steps were {np.median(steps) * 1e3:.0f} ms apart "
             f"(median; p99 {np.percentile(steps, 99) * 1e3:.0f} ms, at most "
             f"{steps.max() * 1e3:.0f} ms). On a loaded machine frames and setpoints come "
             "later, and the same throws can end differently from run to run; "
             "`doa-daemon sim` flies throws on a virtual clock, the same on any machine.")


def _stop(daemon, px4, say, clock) -> None:
    from doa_daemon.px4.messages import TYPE_MASK_POSITION

    latency = daemon.events("latency")
    code = daemon.stop()
    stopped = daemon.events("stopped")
    last = px4.messages("SET_POSITION_TARGET_LOCAL_NED")
    say.line()
    if latency:
        ln = latency[-1]
        figures = ", ".join(f"{k} p50/p99/max {v[0]}/{v[1]}/{v[2]} ms"
                            for k, v in ln.items() if k.endswith("_ms") and isinstance(v, list))
        say.line(f"daemon latency over its last second: {figures}")
    hold = bool(last) and last[-1][1].type_mask == TYPE_MASK_POSITION
    say.line(f"daemon stopped (exit {code}; {stopped[-1]['frames'] if stopped else '?'} "
             f"frames); its last setpoint was "
             + ("a position hold, as it must be" if hold else "NOT a position hold"))


def _print_summary(say: _Printer, outcomes: list[ThrowOutcome]) -> None:
    say.line()
    say.line(f"{'throw':>5} {'speed':>7} {'aimed':>7} {'d_t':>6} {'d_crit':>7} "
             f"{'d_s':>8} {'moved':>6}  verdict")
    for o in outcomes:
        t = o.trigger or {}
        moved = (f"{math.hypot(o.evasion_m[0], o.evasion_m[1]):.2f}" if o.evasion_m else "-")
        say.line(f"{o.number:>5} {o.speed_mps:>5.1f}/s {o.aimed_miss_m:>6.2f}m "
                 f"{_fmt(t.get('d_t_m')):>6} {_fmt(t.get('d_crit_m')):>7} "
                 f"{_fmt(o.closest_m):>7}m {moved:>5}m  {o.verdict}")
    say.line("speed: the ball's [m/s]; aimed: its closest approach to a vehicle that "
             "does not move [m]; d_t, d_crit: from the daemon's trigger line [m]; d_s: "
             "the closest approach that happened [m]; moved: the vehicle's horizontal "
             "evasion by then [m]")


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def top_view(throw, truth: np.ndarray, r_sum_m: float, *, width: int = 64,
             height: int = 13, walls_e_m: tuple[float, ...] = ()) -> list[str]:
    """An ASCII top view of one throw: North to the right, East downwards.

    ``.`` the ball's path, ``o`` the vehicle's (from the release to just after the
    closest approach), ``B``/``V`` both at the closest approach (``X`` when they
    share a cell), ``+`` the circle of radius R_sum around ``V``, ``H`` the vehicle
    at the release, ``#`` the flight volume's walls at the East coordinates
    ``walls_e_m`` (a corridor along North).
    """
    from doa_daemon.sim.sitl import closest_approach

    approach = closest_approach(throw, truth)
    t = truth[:, 0]
    t_end = approach.t_s + 0.4 if approach is not None else throw.t0_s + 1.5
    path = truth[(t >= throw.t0_s) & (t <= t_end)]
    if not len(path):
        return ["(no ground truth over this throw)"]
    n0, e0 = path[0, 1], path[0, 2]
    half = min(3.0, max(1.2, float(np.abs(path[:, 2] - e0).max()) + 0.4,
                        *(abs(w - e0) + 0.3 for w in walls_e_m)))
    n_range = (n0 - 2.0, float(throw.start_ned_m[0]) + 0.5)
    e_range = (e0 - half, e0 + half)
    grid = [[" "] * width for _ in range(height)]
    dn = (n_range[1] - n_range[0]) / (width - 1)
    de = (e_range[1] - e_range[0]) / (height - 1)

    def put(n: float, e: float, ch: str, over: str = "") -> None:
        c = int(round((n - n_range[0]) / dn))
        r = int(round((e - e_range[0]) / de))
        if 0 <= c < width and 0 <= r < height and (grid[r][c] == " " or grid[r][c] in over):
            grid[r][c] = ch

    for wall in walls_e_m:
        r = int(round((wall - e_range[0]) / de))
        if 0 <= r < height:
            grid[r] = ["#"] * width
    if approach is not None:
        v = approach.vehicle_ned_m
        for c in range(width):
            for r in range(height):
                n, e = n_range[0] + c * dn, e_range[0] + r * de
                if abs(math.hypot(n - v[0], e - v[1]) - r_sum_m) < 0.5 * max(dn, de):
                    grid[r][c] = "+"
    for s in np.arange(0.0, 1.5, 0.01):
        p = throw.position(throw.t0_s + s)
        put(p[0], p[1], ".", "+")
    for row in path[::5]:
        put(row[1], row[2], "o", "+.")
    if approach is not None:
        put(approach.ball_ned_m[0], approach.ball_ned_m[1], "B", "+.o")
        put(approach.vehicle_ned_m[0], approach.vehicle_ned_m[1], "V", "+.o")
        put(approach.vehicle_ned_m[0], approach.vehicle_ned_m[1], "X", "B")  # one cell
    put(n0, e0, "H", "o+.")
    rows = ["|" + "".join(r) + "|" for r in grid]
    left, right = f"N {n_range[0]:+.1f} m", f"N {n_range[1]:+.1f} m"
    return ([f"top view, East {e_range[0]:+.1f} m (top) to {e_range[1]:+.1f} m (bottom), "
             f"{de:.2f} m a row:"]
            + rows + [" " + left + " " * (width - len(left) - len(right)) + right,
                      ". ball  o vehicle  H at the release  B, V at the closest approach "
                      f"(X: both)  + R_sum ({r_sum_m:.2f} m) around V"
                      + ("  # the flight volume's walls" if walls_e_m else "")])


def _plot(path: str, throws, truth: np.ndarray, outcomes) -> None:
    from doa_daemon.extras import require

    require("plots", "--plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, dist) = plt.subplots(1, 2, figsize=(11, 4.2))
    t = truth[:, 0]
    for throw, o in zip(throws, outcomes, strict=False):
        window = (t >= throw.t0_s - 0.2) & (t <= throw.t0_s + 3.0)
        s = np.arange(0.0, 1.5, 0.005)
        ball = np.array([throw.position(throw.t0_s + x) for x in s])
        line, = top.plot(truth[window, 2], truth[window, 1], lw=2,
                         label=f"throw {o.number} ({o.speed_mps:.1f} m/s): {o.verdict}")
        top.plot(ball[:, 1], ball[:, 0], ":", color=line.get_color())
        grid = t[window]
        d = [np.linalg.norm(throw.position(x) - truth[window][i, 1:4])
             for i, x in enumerate(grid)]
        dist.plot(grid - throw.t0_s, d, color=line.get_color(), label=f"throw {o.number}")
    r_sum = outcomes[0].r_sum_m if outcomes else 0.8
    dist.axhline(r_sum, color="k", ls="--", lw=1, label="R_sum")
    top.set(xlabel="East [m]", ylabel="North [m]", title="top view (dotted: the ball)",
            xlim=(-1.5, 1.5), ylim=(-1.5, 5.5), aspect="equal")
    dist.set(xlabel="time since release [s]", ylabel="ball to vehicle [m]",
             title="distance", ylim=(0, 5.5), xlim=(0, 1.5))
    top.legend(fontsize=7, loc="lower left")
    dist.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
