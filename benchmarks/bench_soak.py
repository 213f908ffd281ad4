"""Soak: one hour of radar frames through the real daemon, accelerated; memory and stream.

Command: ``python -m benchmarks.bench_soak [--minutes 60] [--speedup 10] [--quick]``

The real service (``python -m doa_daemon``) runs against a pty radar and a fake PX4
on UDP (``doa_daemon.sim.hil``), on a core of its own where there are two. It gets
``--minutes`` of 100 Hz frames (360,000 for an hour: throws at the vehicle and
empty scenes, 20 distinct scenes in turn) written ``--speedup`` times faster than
real time: the pty and ``radar.data_baud`` run at 12 Mbaud so that a frame's
wire time fits its accelerated period, and ``radar.frame_period_s`` is the
accelerated period, so the daemon's own timing (coasting, silence) matches what it
sees. Measured:

- the daemon's resident memory (VmRSS, /proc) every 5 s: growth from the end of the
  first tenth of the run (allocator warm-up) to the end, and its slope per hour of
  frames;
- the setpoint stream at the vehicle (kernel receive times): the longest gap, the
  gaps over 20 ms and over 100 ms;
- frames written vs frames the daemon processed, triggers, internal errors.

There is no peer to compare against here: the figures are absolute, on this machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

from benchmarks._harness import write_result
from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.sim.hil import DaemonProcess, RadarPty
from doa_daemon.sim.sitl import FakeVehicle
from doa_daemon.sim.scene import ThrowScene, scene_frames

FRAME_PERIOD_S = 0.010
SOAK_BAUD = 12_000_000
SCENES = 20
CHUNK_S = 10.0            # accelerated seconds of frames per pty writer process
SAMPLE_S = 5.0


def _pool() -> list[bytes]:
    frames: list[bytes] = []
    for j in range(SCENES):
        frames += [data for _, data in scene_frames(ThrowScene(seed=j + 1, ball=j % 4 != 3))]
    return frames


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


class _Gaps:
    """The stream's gaps, folded in as the vehicle's messages are drained."""

    def __init__(self) -> None:
        self.last_ns = 0
        self.count = 0
        self.max_ns = 0
        self.over_20ms = 0
        self.over_100ms = 0

    def add(self, times_ns: list[int]) -> None:
        for t in times_ns:
            if self.last_ns:
                gap = t - self.last_ns
                self.max_ns = max(self.max_ns, gap)
                self.over_20ms += gap > 20_000_000
                self.over_100ms += gap > 100_000_000
                self.count += 1
            self.last_ns = t


def _drain(vehicle: FakeVehicle, gaps: _Gaps) -> None:
    with vehicle._lock:
        batch, vehicle.received = vehicle.received, []
    gaps.add([r.t_realtime_ns for r in batch
              if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"])


def soak(minutes: float, speedup: float) -> dict:
    pool = _pool()
    period_s = FRAME_PERIOD_S / speedup
    total = int(round(minutes * 60 / FRAME_PERIOD_S))
    per_chunk = int(CHUNK_S / period_s)
    affinity = os.sched_getaffinity(0)
    cores = sorted(affinity)
    prefix: tuple[str, ...] = ()
    if len(cores) >= 2 and shutil.which("taskset"):
        prefix = ("taskset", "-c", str(cores[-1]))
        os.sched_setaffinity(0, set(cores[:-1]))
    rss: list[tuple[float, int]] = []
    gaps = _Gaps()
    with tempfile.TemporaryDirectory() as tmp:
        radar = RadarPty(f"{tmp}/radar", SOAK_BAUD)
        radar.plug()
        daemon = DaemonProcess(tmp, radar.link, baud=SOAK_BAUD, prefix=prefix, overrides={
            "radar": {"frame_period_s": period_s}})
        vehicle = FakeVehicle(daemon.port).start()
        try:
            daemon.wait_for("ready", 300)
            daemon.wait_for("vehicle_link_up", 10)
            t0 = time.monotonic()
            written = 0
            next_sample = t0
            while written < total:
                n = min(per_chunk, total - written)
                schedule = [(k * period_s, pool[(written + k) % len(pool)]) for k in range(n)]
                playback = radar.play(schedule)
                chunk_end = time.monotonic() + n * period_s
                while time.monotonic() < chunk_end:
                    if time.monotonic() >= next_sample:
                        rss.append((time.monotonic() - t0, _rss_kib(daemon.proc.pid)))
                        next_sample += SAMPLE_S
                    _drain(vehicle, gaps)
                    time.sleep(0.2)
                playback.result()
                written += n
            time.sleep(0.5)
            rss.append((time.monotonic() - t0, _rss_kib(daemon.proc.pid)))
            wall_s = time.monotonic() - t0
        finally:
            code = daemon.stop()
            time.sleep(0.2)
            _drain(vehicle, gaps)
            vehicle.stop()
            radar.unplug()
            os.sched_setaffinity(0, affinity)
    stopped = daemon.events("stopped")
    latency = daemon.events("latency")
    errors = daemon.events("internal_error")
    t = np.array([s for s, _ in rss])
    kib = np.array([k for _, k in rss], dtype=float)
    steady = t >= 0.1 * t[-1]
    slope_kib_per_s = float(np.polyfit(t[steady], kib[steady], 1)[0]) if steady.sum() > 2 else 0.0
    hours_of_frames = total * FRAME_PERIOD_S / 3600
    return {
        "frames_written": total, "frames_processed": stopped[-1]["frames"] if stopped else None,
        "triggers": stopped[-1]["triggers"] if stopped else None,
        "internal_errors": len(errors), "exit_code": code, "speedup": speedup,
        "wall_s": round(wall_s, 1), "minutes_of_frames": minutes,
        "rss_start_mib": round(kib[steady][0] / 1024, 1),
        "rss_end_mib": round(kib[-1] / 1024, 1), "rss_max_mib": round(kib.max() / 1024, 1),
        "rss_growth_mib": round((kib[-1] - kib[steady][0]) / 1024, 2),
        "rss_slope_mib_per_hour_of_frames": round(
            slope_kib_per_s * wall_s / hours_of_frames / 1024, 2),
        "setpoints": gaps.count + 1, "gap_max_ms": round(gaps.max_ns / 1e6, 2),
        "gaps_over_20ms": gaps.over_20ms, "gaps_over_100ms": gaps.over_100ms,
        "pty_bytes_dropped": radar.bytes_dropped,
        "parser_dropped": latency[-1].get("parser_dropped") if latency else None,
        "tick_overruns": latency[-1].get("tick_overruns") if latency else None,
        "rss_samples_mib": [[round(s, 1), round(k / 1024, 1)] for s, k in rss],
    }


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_soak",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="minutes of 100 Hz frames")
    ap.add_argument("--speedup", type=float, default=10.0, help="frames this much faster "
                    "than real time")
    ap.add_argument("--quick", action="store_true", help="2 minutes of frames")
    args = ap.parse_args(argv)
    minutes = 2.0 if args.quick else args.minutes
    Core(Config()).warm_up()   # fill the shared Numba cache before the daemon starts
    r = soak(minutes, args.speedup)
    table = ["| frames written | processed | wall (s) | RSS start → end (MiB) | growth (MiB) | "
             "slope (MiB / h of frames) | setpoints | longest gap (ms) | gaps > 20 ms | "
             "> 100 ms |",
             "|---|---|---|---|---|---|---|---|---|---|",
             f"| {r['frames_written']:,} | {r['frames_processed']:,} | {r['wall_s']} | "
             f"{r['rss_start_mib']} → {r['rss_end_mib']} | {r['rss_growth_mib']} | "
             f"{r['rss_slope_mib_per_hour_of_frames']} | {r['setpoints']:,} | {r['gap_max_ms']} | "
             f"{r['gaps_over_20ms']} | {r['gaps_over_100ms']} |",
             "", f"{r['minutes_of_frames']:g} minutes of 100 Hz frames at {r['speedup']:g}x; "
             f"{r['triggers']} triggers; {r['internal_errors']} internal errors; exit "
             f"{r['exit_code']}. RSS from the end of the first tenth of the run. Frames not "
             f"processed: {r['pty_bytes_dropped']:,} bytes the pty could not take (the "
             f"daemon was not reading: a UART overrun), parser drops "
             f"{r['parser_dropped']}. Setpoints include the evasive ones sent at once "
             "per frame besides the 200 Hz stream."]
    write_result("bench_soak", r, "\n".join(table))


if __name__ == "__main__":
    main(sys.argv[1:])
