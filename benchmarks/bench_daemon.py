"""The daemon's added latency and its 200 Hz stream, measured outside the process.

Command: ``python -m benchmarks.bench_daemon [--quick]``

The real service (``python -m doa_daemon``) runs against a pseudo-terminal radar
paced at 3.125 Mbaud (written by a forked process) and a fake PX4 on UDP loopback
(``doa_daemon.sim.hil``). Throws at the vehicle make every frame produce a new
acceleration setpoint. Measured:

- latency: from a frame's last byte written into the pty (CLOCK_REALTIME, read just
  before the final write) to the kernel receive time (SO_TIMESTAMPNS) of the first
  setpoint that carries that frame's stamp; this is the daemon's whole added
  latency: wake-up, read, parse, the seven stages, MAVLink encode, send;
- period: between consecutive nominal setpoints while no ball is in the air.

Both with ``daemon.busy_poll`` on (the default) and off, in the same run: the
ratio shows what polling buys on this machine. The letter's command latency t_cm
(Table III: 10 ms mean, laptop) is printed for scale: a published figure.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import time

import numpy as np

from benchmarks._harness import write_result
from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.px4.messages import TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION
from doa_daemon.sim.hil import DaemonProcess, RadarPty
from doa_daemon.sim.sitl import FakeVehicle
from doa_daemon.sim.scene import ThrowScene, scene_frames

PAPER_T_CM_MS = 10.0  # letter Table III, t_cm mean (light, laptop)
_FRAME_NUMBER_AT = 20  # frameNumber's offset in the SDK 3 header (radar_tlv)


def schedule(throws: int, ball: bool) -> list[tuple[float, bytes]]:
    """``throws`` scenes of 2 s back to back, their frames numbered on from one scene
    to the next as one radar numbers them (a scene alone starts at 0: back to back,
    that reads as a radar restart, and the parser drops the frame before a restart
    when both come in one read: radar_tlv rule 3)."""
    out = []
    for j in range(throws):
        for t, data in scene_frames(ThrowScene(seed=j + 1, ball=ball)):
            frame = bytearray(data)
            struct.pack_into("<I", frame, _FRAME_NUMBER_AT, len(out))  # (sdk3: no checksum)
            out.append((2.0 * j + t, bytes(frame)))
    return out


def stream_figures(setpoints, written: np.ndarray, t_quiet: int,
                   t_ball: int) -> tuple[np.ndarray, np.ndarray]:
    """(|period - 5 ms| [ms] of the nominal setpoints received in [t_quiet, t_ball),
    latency [ns] from each frame's last byte written to the first setpoint carrying
    its stamp, received from t_ball on)."""
    nominal = np.array([m.t_realtime_ns for m in setpoints
                        if m.msg.type_mask == TYPE_MASK_POSITION
                        and t_quiet <= m.t_realtime_ns < t_ball], dtype=np.int64)
    first_of_stamp: dict[int, int] = {}
    for m in setpoints:
        if m.msg.type_mask == TYPE_MASK_ACCELERATION and m.t_realtime_ns >= t_ball:
            first_of_stamp.setdefault(m.msg.time_boot_ms, m.t_realtime_ns)
    latency = np.array([t - written[np.searchsorted(written, t) - 1]
                        for t in first_of_stamp.values()], dtype=np.float64)
    return np.abs(np.diff(nominal) / 1e6 - 5.0), latency


def measure(busy_poll: bool, throws: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        radar = RadarPty(f"{tmp}/radar", 3_125_000)
        radar.plug()
        daemon = DaemonProcess(tmp, radar.link, overrides={"daemon": {"busy_poll": busy_poll}})
        vehicle = FakeVehicle(daemon.port).start()
        try:
            daemon.wait_for("ready", 300)
            daemon.wait_for("vehicle_link_up", 10)
            t_quiet = time.time_ns()
            radar.play(schedule(max(1, throws // 2), ball=False)).result()
            t_ball = time.time_ns()
            written = np.array(radar.play(schedule(throws, ball=True)).result())
        finally:
            daemon.stop()
            vehicle.stop()
            radar.unplug()
    dev, lat_ns = stream_figures(vehicle.messages("SET_POSITION_TARGET_LOCAL_NED"), written,
                                 t_quiet, t_ball)
    lat = lat_ns / 1e3
    return {"busy_poll": busy_poll, "samples": int(len(lat)),
            "latency_p50_us": float(np.percentile(lat, 50)),
            "latency_p99_us": float(np.percentile(lat, 99)),
            "latency_max_us": float(lat.max()),
            "periods": int(len(dev)),
            "period_dev_p99_ms": float(np.percentile(dev, 99)),
            "period_within_0p5ms": float(np.mean(dev <= 0.5)),
            "period_dev_max_ms": float(dev.max())}


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_daemon",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 throws per configuration")
    args = ap.parse_args(argv)
    throws = 2 if args.quick else 10
    Core(Config()).warm_up()  # fill the shared Numba cache before timing anything
    runs = [measure(True, throws), measure(False, throws)]
    table = ["| busy_poll | samples | latency p50 (us) | p99 (us) | max (us) | "
             "period dev p99 (ms) | periods within 0.5 ms | max dev (ms) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        table.append(f"| {r['busy_poll']} | {r['samples']} | {r['latency_p50_us']:.0f} | "
                     f"{r['latency_p99_us']:.0f} | {r['latency_max_us']:.0f} | "
                     f"{r['period_dev_p99_ms']:.3f} | {100 * r['period_within_0p5ms']:.1f} % | "
                     f"{r['period_dev_max_ms']:.2f} |")
    on, off = runs
    table += ["", f"busy polling cuts the p99 latency {off['latency_p99_us'] / on['latency_p99_us']:.1f}x "
              f"(same run). Against the letter's t_cm of {PAPER_T_CM_MS:.0f} ms (published, "
              f"laptop): {PAPER_T_CM_MS * 1e3 / on['latency_p99_us']:.0f}x lower at our p99."]
    write_result("bench_daemon", {"runs": runs, "throws": throws}, "\n".join(table))


if __name__ == "__main__":
    main(sys.argv[1:])
