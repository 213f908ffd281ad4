"""``doa-daemon export RECORDING --mcap OUT.mcap``: a flight for Foxglove.

The recording is replayed through the pipeline (:func:`~.flight.replay_flight`) and
every step is written, on the recording's clock (shifted to wall time by the header's
start time), as the channels of :mod:`doa_daemon.mcap_channels` (its table lists them)
with the foxglove-sdk (the optional extra ``foxglove``). ``--record FILE.mcap`` writes
the same channels live, from the same conversion (:mod:`doa_daemon.mcap_recorder`).
"""

from __future__ import annotations

import math
from pathlib import Path

from doa_daemon.errors import InputError
from doa_daemon.mcap_channels import TOPICS, McapChannels, Step, snapshot

__all__ = ["TOPICS", "export_mcap"]


def export_mcap(recording: str | Path, out: str | Path) -> dict[str, int]:
    """Write ``recording`` as MCAP to ``out``; returns the messages per topic."""
    from doa_daemon.evaluation.flight import replay_flight
    from doa_daemon.recording import RecordingInfo, is_recording, read_recording
    from doa_daemon.replay import recorded_config

    path = Path(recording)
    if not path.is_file():
        raise InputError(str(path), "no such file" if not path.exists() else "not a file")
    started = 0.0
    info = RecordingInfo()
    if is_recording(path):
        next(read_recording(path, info), None)  # the header: checked, and its start time
        started = float(info.started_unix_s) if math.isfinite(info.started_unix_s) else 0.0
    from doa_daemon.config import Config

    cfg = recorded_config(str(path), info.config_toml) if info.config_toml else Config()
    try:
        writer = McapChannels(out, started, cfg.radar.frame_period_s,
                              cfg.detection.dynamic_threshold_mps, what="an MCAP export")
    except OSError as exc:
        raise InputError(str(out), f"cannot write: {exc.strerror or exc}") from None
    try:
        flight = replay_flight(path, lambda core, frame, cmd, t_ns: writer.step(
            Step.from_snapshot(snapshot(core, frame, cmd, t_ns))))
        for t_s, name, detail in flight.events:
            writer.event(writer.wall_ns(int(round(t_s * 1e9))), writer.msg.LogLevel.Info,
                         f"{name}: {detail}" if detail else name)
    finally:
        writer.close()
    if writer.failed is not None:
        raise InputError(str(out), f"cannot write: {writer.failed}")
    return writer.counts
