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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="doa-daemon",
        description="mmWave radar dynamic obstacle avoidance for PX4 quadrotors.")
    parser.add_argument("--version", action="version", version=f"doa-daemon {__version__}")
    _config_option(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("config", help="print the effective configuration as TOML")
    _config_option(p)
    p.set_defaults(func=_cmd_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Handler | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    try:
        return func(args)
    except DoaError as exc:
        print(f"doa-daemon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
