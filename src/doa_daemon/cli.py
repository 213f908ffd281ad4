"""The one entry point: ``doa-daemon [COMMAND] ...``.

Without a command it runs the service (or, with ``--replay FILE``, the same
pipeline on a capture). Commands import their modules lazily so that quick ones
(``config``, ``radar-profile``) do not pay for Numba.

Every user-facing failure is a :class:`~doa_daemon.errors.DoaError`: it is printed
as one line naming the file, key or offset at fault, and the exit status is 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from doa_daemon import __version__
from doa_daemon.errors import DoaError

Handler = Callable[[argparse.Namespace], int]


def _config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="TOML configuration (default: the paper's values)")


def _cmd_config(args: argparse.Namespace) -> int:
    from doa_daemon.config import load_config, to_toml

    sys.stdout.write(to_toml(load_config(args.config)))
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from doa_daemon.config import load_config

    cfg = load_config(args.config)
    if args.replay is None:
        from doa_daemon.daemon import run_service

        return run_service(cfg, record_dir=args.record)
    from doa_daemon.daemon import configure_logging
    from doa_daemon.replay import replay

    configure_logging("warning", json=False, stream=sys.stderr)
    result = replay(cfg, args.replay, speed=args.speed, frame_period_s=args.frame_period,
                    record_dir=args.record, quiet=args.quiet,
                    use_recorded_config=args.config is None, mavlink=args.mavlink)
    return 1 if result.mismatches else 0


def _with_config(args: argparse.Namespace) -> int:
    """Run a module's ``handler(args, config)`` with the loaded configuration."""
    from doa_daemon.config import load_config

    return args.handler(args, load_config(args.config))


def _positive_or_zero(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text} is not >= 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="doa-daemon",
        description="mmWave radar dynamic obstacle avoidance for PX4 quadrotors. "
                    "Without a command: run the service (or replay a file).")
    parser.add_argument("--version", action="version", version=f"doa-daemon {__version__}")
    _config_option(parser)
    parser.add_argument("--replay", metavar="FILE", default=None,
                        help="run the pipeline on a raw TLV capture or a recording")
    parser.add_argument("--speed", type=_positive_or_zero, default=0.0, metavar="X",
                        help="replay pacing: 1 = recorded timing, 0 = as fast as possible "
                             "(default)")
    parser.add_argument("--frame-period", type=float, default=None, metavar="S",
                        help="frame period assumed for a raw capture (default: "
                             "radar.frame_period_s)")
    parser.add_argument("--record", metavar="DIR", default=None,
                        help="write a msgpack recording of the run into DIR")
    parser.add_argument("--mavlink", metavar="CONNECTION", default=None,
                        help="replay: send each frame's setpoint there (e.g. "
                             "udpout:127.0.0.1:14580 for PX4 SITL)")
    parser.add_argument("--quiet", action="store_true",
                        help="replay: print only the summary and the latency table")
    parser.set_defaults(func=_cmd_run)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("config", help="print the effective configuration as TOML")
    _config_option(p)
    p.set_defaults(func=_cmd_config)

    from doa_daemon import capture, radar_cli
    from doa_daemon.bench import add_parser as bench_add_parser
    from doa_daemon.pipeline import bounds
    from doa_daemon import identify
    from doa_daemon.sim import campaign

    capture.add_parser(sub)
    from doa_daemon.evaluation import command as evaluation_command

    evaluation_command.add_parser(sub)
    bounds.add_parser(sub)
    campaign.add_parser(sub)
    identify.add_parser(sub)
    p = bench_add_parser(sub)
    p.set_defaults(func=_with_config)
    for p in radar_cli.add_parser(sub):
        _config_option(p)
        p.set_defaults(func=_with_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except DoaError as exc:
        print(f"doa-daemon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
