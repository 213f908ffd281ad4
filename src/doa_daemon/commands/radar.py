"""``doa-daemon radar-profile`` and ``configure-radar``; the work is
:mod:`doa_daemon.radar_cli`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from typing import Any

from doa_daemon.argtypes import positive_float, positive_int
from doa_daemon.config import Config

__all__ = ["add_parser", "configure_radar_command", "radar_profile_command"]


def add_parser(subparsers: Any) -> list[argparse.ArgumentParser]:
    """Register ``radar-profile`` and ``configure-radar``; return their parsers.

    Each parser's default ``handler`` is a function ``(args, config) -> exit status``
    taking the loaded :class:`~doa_daemon.config.Config` for its defaults.
    """
    prof = subparsers.add_parser(
        "radar-profile", help="what a radar .cfg means: resolutions, limits, UART budget",
        description="Derive from a TI mmWave .cfg the range resolution, maximum range, "
        "velocity resolution, maximum radial velocity and frame period (letter IV-A), "
        "check its physical sanity, and price one frame on the data UART. Exit status 1 "
        "when the profile has physical problems.")
    prof.add_argument("file", metavar="FILE", help="the radar's .cfg")
    prof.add_argument("--points", type=positive_int, metavar="N",
                      help="points per frame to price (default: radar.max_points)")
    prof.add_argument("--baud", type=positive_int, metavar="B",
                      help="data port baud rate (default: radar.data_baud)")
    prof.add_argument("--json", action="store_true", help="print the figures as JSON")
    prof.set_defaults(handler=radar_profile_command)

    conf = subparsers.add_parser(
        "configure-radar", help="send a .cfg to the radar's CLI port",
        description="Send a TI mmWave .cfg to the radar's configuration UART line by line, "
        "waiting for each line's Done; stop at the first refusal or silence.")
    conf.add_argument("file", metavar="FILE", help="the radar's .cfg")
    conf.add_argument("--port", metavar="P", help="CLI UART device (default: radar.cli_port)")
    conf.add_argument("--baud", type=positive_int, metavar="B",
                      help="CLI baud rate (default: radar.cli_baud)")
    conf.add_argument("--timeout", type=positive_float, metavar="S",
                      help="longest wait for a line's answer (default: "
                      "radar.command_timeout_s)")
    conf.set_defaults(handler=configure_radar_command)
    return [prof, conf]


def radar_profile_command(args: argparse.Namespace, config: Config) -> int:
    """``doa-daemon radar-profile FILE [--points N] [--baud B] [--json]``."""
    from doa_daemon.radar_cli import (
        avoidance_limits,
        data_baud_note,
        limits_text,
        load_profile,
        profile_text,
        uart_budget,
    )

    profile = load_profile(args.file)
    points = args.points if args.points is not None else config.radar.max_points
    baud, baud_note = data_baud_note(profile, args.baud if args.baud is not None
                                     else config.radar.data_baud, args.baud is not None)
    budget = uart_budget(profile, points, baud)
    limits = avoidance_limits(config, profile.frame_period_s,
                              profile.max_radial_velocity_mps, profile.if_max_range_m)
    if args.json:
        payload = {"profile": dataclasses.asdict(profile), "uart": dataclasses.asdict(budget),
                   "baud_note": baud_note, "avoidance": dataclasses.asdict(limits)}
        sys.stdout.write(json.dumps(payload, indent=2) + "\n")
    else:
        text = profile_text(profile, budget)
        if baud_note:
            text += f"  note: {baud_note}\n"
        sys.stdout.write(text + "\n".join(limits_text(limits)) + "\n")
    return 1 if profile.problems else 0


def configure_radar_command(args: argparse.Namespace, config: Config) -> int:
    """``doa-daemon configure-radar FILE [--port P] [--baud B] [--timeout S]``."""
    from doa_daemon.radar_cli import configure_radar

    port = args.port or config.radar.cli_port
    baud = args.baud or config.radar.cli_baud
    timeout_s = args.timeout or config.radar.command_timeout_s

    def show(cmd, answer: Sequence[str]) -> None:
        sys.stdout.write(f"{cmd.line:4d}  {cmd.text}\n")
        sys.stdout.flush()

    count = configure_radar(port, args.file, timeout_s, baud=baud, progress=show)
    sys.stdout.write(f"radar configured: {count} commands acknowledged on {port}\n")
    return 0
