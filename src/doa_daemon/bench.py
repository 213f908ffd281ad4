"""``doa-daemon bench``: the sensing-to-command compute, t_det and t_avoid, per stage.

What it runs and reports is the command's description (:mod:`doa_daemon.commands.bench`):
the chain exactly as the service runs it, on simulated throws or a capture, every
stage of the letter's Table IV beside the letter's own published figures."""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

from doa_daemon.config import Config
from doa_daemon.errors import InputError

# The pipeline (numpy, Numba) is imported inside the functions: registering the
# command must not slow down `doa-daemon config`.

__all__ = ["PAPER_TABLE_IV_MS", "chain_frames", "run_chain_bench"]

#: The letter's Table IV: mean latency per stage [ms], laptop (N = 390) and Pi 4B (N = 20).
PAPER_TABLE_IV_MS = {
    "laptop": {"clustering": 5.97, "candidates": 0.38, "boxes": 0.08, "tracker": 0.58,
               "trigger": 0.26, "acbf": 0.30, "projection": 0.06, "t_end": 7.63},
    "pi4b": {"clustering": 6.00, "candidates": 2.50, "boxes": 0.71, "tracker": 3.13,
             "trigger": 0.51, "acbf": 0.76, "projection": 0.04, "t_end": 13.65},
}


def chain_frames(throws: int, capture: str | None = None,
                 frame_period_s: float = 0.01) -> list[tuple[float, bytes]]:
    """(t_s, frame bytes): ``throws`` simulated throws of 2 s each, or a raw capture."""
    from doa_daemon.sim.scene import ThrowScene, scene_frames

    if capture is not None:
        from doa_daemon.replay import iter_frame_chunks

        path = Path(capture)
        if not path.is_file():
            raise InputError(str(path), "no such file" if not path.exists() else "not a file")
        return [((k + 1) * frame_period_s, c) for k, c in enumerate(iter_frame_chunks(path))]
    frames = []
    for j in range(throws):
        scene = ThrowScene(seed=j + 1)
        for t, data in scene_frames(scene):
            frames.append((j * scene.duration_s + t, data))
    return frames


def run_chain_bench(cfg: Config, frames: list[tuple[float, bytes]], repeats: int = 3,
                    on_frame=None) -> dict[str, Any]:
    """Run the chain ``repeats`` times over ``frames``; return the stage statistics.

    ``on_frame(chain, frame, t_s)``, if given, is called after each frame of the
    last repetition (the same-run peer comparison hooks in there).
    """
    import numpy as np

    from doa_daemon.pipeline.chain import Chain
    from doa_daemon.pipeline.ego import EgoState
    from doa_daemon.radar_tlv import StreamParser
    from doa_daemon.telemetry import LatencyStats

    stats = LatencyStats()
    t0 = time.perf_counter()
    warm = Chain(cfg)
    warm.warm_up()
    warm_up_s = time.perf_counter() - t0
    triggers = frames_run = points_run = 0
    parser = None
    for rep in range(repeats):
        parser = StreamParser.from_config(cfg.radar)
        chain = Chain(cfg)
        ego = EgoState()
        ego.assign((0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 1)
        a_nom = np.zeros(3)
        for t_s, data in frames:
            for frame in parser.feed(data, int(t_s * 1e9)):
                snr = frame.snr_db if frame.has_side_info else None
                cmd = chain.run_frame(frame.points, snr, ego, a_nom, t_s,
                                      n_points=frame.n_points)
                stats.record_frame(chain.stage_times, -1)
                if rep == repeats - 1:
                    frames_run += 1
                    points_run += frame.n_points
                    triggers += bool(cmd.triggered)
                    if on_frame is not None:
                        on_frame(chain, frame, t_s)
    summary = stats.summary(window=False) if frames_run else {}
    c = parser.counters if parser is not None else None
    return {"frames": frames_run, "points": points_run, "repeats": repeats,
            "triggers": triggers, "warm_up_s": warm_up_s, "stages": summary,
            "dropped": dict(c.dropped) if c else {},
            "tlvs_seen": dict(c.tlvs_seen) if c else {}}


def format_report(result: dict[str, Any]) -> str:
    from doa_daemon.pipeline.latency import STAGES

    s = result["stages"]
    lines = [f"{'stage':<12}{'mean us':>10}{'p50 us':>10}{'p99 us':>10}{'max us':>10}"
             f"{'letter laptop ms':>18}{'letter Pi ms':>14}"]
    for name in (*STAGES, "t_det", "t_avoid", "t_end"):
        if name not in s:
            continue
        v = s[name]
        lap = PAPER_TABLE_IV_MS["laptop"].get(name)
        pi = PAPER_TABLE_IV_MS["pi4b"].get(name)
        lines.append(f"{name:<12}{v['mean_ms'] * 1e3:>10.1f}{v['p50_ms'] * 1e3:>10.1f}"
                     f"{v['p99_ms'] * 1e3:>10.1f}{v['max_ms'] * 1e3:>10.1f}"
                     f"{'' if lap is None else f'{lap:.2f}':>18}"
                     f"{'' if pi is None else f'{pi:.2f}':>14}")
    t_end = s["t_end"]["mean_ms"]
    lines.append(f"t_end mean {t_end * 1e3:.1f} us: {PAPER_TABLE_IV_MS['laptop']['t_end'] / t_end:.0f}x "
                 f"below the letter's laptop, {PAPER_TABLE_IV_MS['pi4b']['t_end'] / t_end:.0f}x "
                 f"below its Pi 4B (published figures, other machines)")
    if "frame_period_s" in result:
        lines.append(f"capture frame period {result['frame_period_s'] * 1e3:.1f} ms "
                     f"({result['frame_period_source']})")
    lines.append(f"{result['frames']} frames x {result['repeats']} repeats, "
                 f"{result['triggers']} triggers; warm-up {result['warm_up_s']:.2f} s; "
                 f"{platform.machine()}, Python {platform.python_version()}")
    return "\n".join(lines)


def check_capture_result(capture: str, result: dict[str, Any]) -> None:
    """Raise InputError when a capture gave no frame, or only frames without points."""
    if result["frames"] == 0:
        reasons = ", ".join(f"{k} {v}" for k, v in result["dropped"].items()) or "no magic word"
        raise InputError(capture, f"no valid frame to measure ({reasons}); "
                         "`doa-daemon inspect` says more")
    if result["points"] == 0:
        seen = ", ".join(str(t) for t in sorted(result["tlvs_seen"])) or "none"
        raise InputError(capture, f"its {result['frames']} frames carry no points (TLV types "
                         f"{seen}): a latency measured on empty frames would say nothing")


