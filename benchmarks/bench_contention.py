"""The setpoint stream and the frame path beside processes that keep every core busy.

Command: ``python -m benchmarks.bench_contention [--quick] [--spinners-per-core N]``

A companion computer runs other things (video, logging, mapping); we measured,
on a machine whose cores other processes kept busy, 81 % of the 200 Hz ticks more
than 0.5 ms late and 31 % of the frames lost to a full serial buffer. Here the real
service (``python -m doa_daemon``) runs against a pty radar paced at 3.125 Mbaud and
a fake PX4 on UDP loopback (``doa_daemon.sim.hil``, as ``bench_daemon``) while
``N`` processes per core (2 by default) spin at normal priority, and is run three
ways, in the same run:

- ``default``: the daemon's default scheduling (SCHED_OTHER, nice 0, busy polling);
- ``nice -20``: the same at the highest normal priority (what is left where
  real-time scheduling is refused);
- ``unit``: as the unit runs it: SCHED_FIFO priority 50 (``chrt -f 50``, what
  ``CPUSchedulingPolicy=fifo`` / ``CPUSchedulingPriority=50`` do), memory locked
  (``daemon.lock_memory``; the unit's ``LimitMEMLOCK=infinity``), hence no busy
  polling.

The radar writer and the fake PX4 stand for hardware outside the computer: they run
at SCHED_FIFO 60 so that the spinners delay only the daemon. Measured from outside
the process: the 200 Hz period (kernel receive times of the nominal setpoints while
no ball flies: deviation from 5 ms), t_cm (a frame's last byte written into the pty
to the kernel receive time of the first setpoint carrying its stamp), and frames lost
(written minus processed by the daemon, from its ``stopped`` line; pty overruns and
parser drops apart). The targets for ``unit``: period deviation p99 <= 2 ms,
t_cm p99 <= 2 ms, no frame lost. The machine's background load (other sessions share
it) is measured before the run, idle, from ``/proc/stat`` (busy and steal share) and
the load average, and again during each configuration.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks._harness import write_result
from benchmarks.bench_daemon import schedule, stream_figures
from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.sim.hil import DaemonProcess, RadarPty
from doa_daemon.sim.sitl import FakeVehicle

HARNESS_PRIORITY = 60         # the hardware stand-ins: above the daemon's 50
UNIT_PRIORITY = 50            # systemd/doa-daemon.service, CPUSchedulingPriority
PERIOD_P99_LIMIT_MS = 2.0     # the targets
T_CM_P99_LIMIT_MS = 2.0
BACKGROUND_NOTE_SHARE = 0.3   # background busier than this gets a note in the results
CONFIGS = {
    "default": ("chrt", "--other", "0"),
    "nice -20": ("chrt", "--other", "0", "nice", "-n", "-20"),
    "unit": ("chrt", "--fifo", str(UNIT_PRIORITY)),
}
_SPIN = "while True:\n    pass\n"


def _cpu_times() -> tuple[int, int, int]:
    """(total, busy, steal) jiffies of the whole machine (/proc/stat)."""
    fields = [int(v) for v in open("/proc/stat").readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    busy = user + nice + system + irq + softirq
    return busy + idle + iowait + steal, busy, steal


def machine_load(seconds: float) -> dict:
    """What the machine did over ``seconds``: busy and steal share of all cores."""
    t0 = _cpu_times()
    time.sleep(seconds)
    t1 = _cpu_times()
    total = max(1, t1[0] - t0[0])
    return {"busy_share": round((t1[1] - t0[1]) / total, 3),
            "steal_share": round((t1[2] - t0[2]) / total, 3),
            "load_avg": [round(v, 2) for v in os.getloadavg()], "seconds": seconds}


@contextlib.contextmanager
def spinners(n: int):
    procs = [subprocess.Popen(["chrt", "--other", "0", sys.executable, "-c", _SPIN])
             for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(10)


def measure(name: str, prefix: tuple[str, ...], spinner_count: int, throws: int) -> dict:
    quiet = schedule(max(1, throws // 2), ball=False)
    balls = schedule(throws, ball=True)
    with tempfile.TemporaryDirectory() as tmp:
        radar = RadarPty(f"{tmp}/radar", 3_125_000)
        radar.plug()
        daemon = DaemonProcess(tmp, radar.link, prefix=prefix)
        vehicle = FakeVehicle(daemon.port).start()
        try:
            daemon.wait_for("ready", 300)
            daemon.wait_for("vehicle_link_up", 10)
            (sched,) = daemon.wait_for("scheduling", 5)
            with spinners(spinner_count):
                time.sleep(1.0)                       # the load settles
                t_load = _cpu_times()
                t_quiet = time.time_ns()
                radar.play(quiet).result()
                t_ball = time.time_ns()
                written = np.array(radar.play(balls).result())
                time.sleep(0.3)
                t_end = _cpu_times()
                load_avg = [round(v, 2) for v in os.getloadavg()]
        finally:
            daemon.stop()
            vehicle.stop()
            radar.unplug()
    (stopped,) = daemon.events("stopped")
    latency = daemon.events("latency")
    dev, t_cm_ns = stream_figures(vehicle.messages("SET_POSITION_TARGET_LOCAL_NED"), written,
                                  t_quiet, t_ball)
    t_cm = t_cm_ns / 1e6
    total = max(1, t_end[0] - t_load[0])
    frames_written = len(quiet) + len(balls)
    last = latency[-1] if latency else {}
    return {
        "config": name, "command_prefix": " ".join(prefix),
        "scheduling": {k: sched.get(k) for k in ("policy", "priority", "nice", "cpus",
                                                 "memory_locked", "busy_poll")},
        "periods": int(len(dev)),
        "period_dev_p50_ms": float(np.percentile(dev, 50)),
        "period_dev_p99_ms": float(np.percentile(dev, 99)),
        "period_dev_max_ms": float(dev.max()),
        "periods_late_over_0p5ms": float(np.mean(dev > 0.5)),
        "t_cm_samples": int(len(t_cm)),
        "t_cm_p50_ms": float(np.percentile(t_cm, 50)) if len(t_cm) else None,
        "t_cm_p99_ms": float(np.percentile(t_cm, 99)) if len(t_cm) else None,
        "t_cm_max_ms": float(t_cm.max()) if len(t_cm) else None,
        "frames_written": frames_written,
        "frames_processed": int(stopped["frames"]),
        "frames_lost": frames_written - int(stopped["frames"]),
        "pty_bytes_dropped": radar.bytes_dropped,
        "parser_dropped": last.get("parser_dropped", {}),
        "frames_stale": max((e.get("frames_stale", 0) for e in latency), default=0),
        "daemon_tick_late_max_ms": max((e.get("tick_late_max_ms", 0.0) for e in latency),
                                       default=None),
        # the daemon's own view (its latency lines: [p50, p99, max] per second): t_cm from
        # the read of a frame to its setpoint, frame_age from the read to processing
        "daemon_t_cm_max_ms": max((e["t_cm_ms"][2] for e in latency if "t_cm_ms" in e),
                                  default=None),
        "daemon_frame_age_max_ms": max((e["frame_age_ms"][2] for e in latency
                                        if "frame_age_ms" in e), default=None),
        "machine_busy_share": round((t_end[1] - t_load[1]) / total, 3),
        "machine_steal_share": round((t_end[2] - t_load[2]) / total, 3),
        "load_avg_during": load_avg,
    }


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_contention",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 throws per configuration")
    ap.add_argument("--spinners-per-core", type=int, default=2, metavar="N")
    args = ap.parse_args(argv)
    throws = 2 if args.quick else 10
    cores = len(os.sched_getaffinity(0))
    count = args.spinners_per_core * cores
    Core(Config()).warm_up()               # fill the Numba cache before timing anything
    before = machine_load(5.0)             # nothing of ours runs yet: the background
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(HARNESS_PRIORITY))
    except OSError as exc:
        raise SystemExit(f"bench_contention: the harness needs SCHED_FIFO (to stand for "
                         f"hardware outside the computer): {exc.strerror}") from None
    runs = [measure(name, prefix, count, throws) for name, prefix in CONFIGS.items()]
    after = machine_load(5.0)
    unit = next(r for r in runs if r["config"] == "unit")
    verdicts = {
        "period_dev_p99": unit["period_dev_p99_ms"] <= PERIOD_P99_LIMIT_MS,
        "t_cm_p99": unit["t_cm_p99_ms"] is not None and unit["t_cm_p99_ms"] <= T_CM_P99_LIMIT_MS,
        "no_frame_lost": unit["frames_lost"] == 0,
    }
    table = [f"Load added: {count} processes spinning at SCHED_OTHER nice 0 ({args.spinners_per_core}"
             f" per core, {cores} cores). Background, idle, before the run: busy "
             f"{100 * before['busy_share']:.0f} %, steal {100 * before['steal_share']:.0f} % "
             f"of the machine over {before['seconds']:.0f} s, load average "
             f"{before['load_avg']}; after it: busy {100 * after['busy_share']:.0f} %, "
             f"load average {after['load_avg']}.", "",
             "| run | scheduling | period dev p50 / p99 / max (ms) | late > 0.5 ms | "
             "t_cm p50 / p99 / max (ms) | frames lost (of) | stale | machine busy / steal |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        s = r["scheduling"]
        t_cm = (f"{r['t_cm_p50_ms']:.2f} / {r['t_cm_p99_ms']:.2f} / {r['t_cm_max_ms']:.2f}"
                if r["t_cm_samples"] else "no evasion")
        table.append(
            f"| {r['config']} | {s['policy']} {s['priority']}, nice {s['nice']}, busy_poll "
            f"{s['busy_poll']}, memory locked {s['memory_locked']} | "
            f"{r['period_dev_p50_ms']:.3f} / {r['period_dev_p99_ms']:.2f} / "
            f"{r['period_dev_max_ms']:.1f} | {100 * r['periods_late_over_0p5ms']:.1f} % | "
            f"{t_cm} | {r['frames_lost']} ({r['frames_written']}) | {r['frames_stale']} | "
            f"{100 * r['machine_busy_share']:.0f} % / {100 * r['machine_steal_share']:.0f} % |")
    if before["busy_share"] > BACKGROUND_NOTE_SHARE:
        table += ["", f"Note: before the run, with nothing of this benchmark running, the "
                  f"machine was already {100 * before['busy_share']:.0f} % busy (other "
                  f"work: load average {before['load_avg'][0]}): the spinners came on top "
                  f"of that, so the contention here was heavier than the {count} "
                  f"spinners alone, and the figures are this machine's at that moment."]
    table += ["", "The targets, for the unit's way: " + ", ".join(
        f"{k} {'met' if v else 'NOT met'}" for k, v in verdicts.items())
        + f" (period deviation p99 <= {PERIOD_P99_LIMIT_MS} ms, t_cm p99 <= "
          f"{T_CM_P99_LIMIT_MS} ms, no frame lost)."]
    write_result("bench_contention", {"runs": runs, "throws": throws, "spinners": count,
                                      "background_before": before, "background_after": after,
                                      "verdicts": verdicts}, "\n".join(table))


if __name__ == "__main__":
    main(sys.argv[1:])
