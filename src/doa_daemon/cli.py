"""The one entry point: ``doa-daemon [--config FILE] [COMMAND] ...``.

Without a command it runs the service (or, with ``--replay FILE``, the same
pipeline on a capture). Commands import their modules lazily so that quick ones
(``config``, ``radar-profile``) do not pay for Numba.

``--config FILE`` may stand before the command or after it (after it wins);
either way the command uses that file, or fails naming it. The service's own
options (``--replay``, ``--record``, ...) are refused with a command, and the
replay-only ones without ``--replay``: an option is never silently ignored.

Every user-facing failure is a :class:`~doa_daemon.errors.DoaError`: it is printed
as one line naming the file, key or offset at fault, and the exit status is 2.
Ctrl-C prints ``interrupted`` and exits 130.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from doa_daemon import __version__
from doa_daemon.argtypes import non_negative_float, output_dir, positive_float
from doa_daemon.errors import DoaError, InputError

Handler = Callable[[argparse.Namespace], int]

#: The service's options: (attribute, option) with the value that means "not given".
_SERVICE_OPTIONS = (("replay", "--replay", None), ("record", "--record", None),
                    ("speed", "--speed", None), ("frame_period", "--frame-period", None),
                    ("mavlink", "--mavlink", None), ("quiet", "--quiet", False),
                    ("radar_profile", "--radar-profile", None),
                    ("log_format", "--log-format", None))
_REPLAY_ONLY = ("speed", "frame_period", "mavlink", "quiet", "radar_profile")
#: Commands that run Numba kernels (a cache problem is worth a warning there).
_KERNEL_COMMANDS = (None, "compile", "demo", "bench", "inspect")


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
    record = args.record
    # An explicit --record that cannot be written is the user's to fix before a flight:
    # a clear error now. daemon.record_dir (the service's configured recording) is not
    # checked here: recording is optional and must never keep the service from flying,
    # the daemon logs `recording_unavailable` and runs without it.
    if record is not None:
        from doa_daemon.mcap_recorder import is_mcap_target

        if is_mcap_target(record):
            check_mcap_target(record)
        else:
            check_writable_dir(record, "--record")
    if args.replay is not None:            # a missing file is named before any compile
        from doa_daemon.replay import check_source

        check_source(args.replay)
    if args.radar_profile is not None:     # a bad .cfg is named before any compile
        from doa_daemon.radar_cli import load_profile

        load_profile(args.radar_profile)
    ensure_compiled(cfg)
    if args.replay is None:
        from doa_daemon.daemon import run_service

        return run_service(cfg, record_dir=record, log_format=args.log_format)
    from doa_daemon.daemon import configure_logging
    from doa_daemon.replay import replay

    configure_logging("warning", fmt=args.log_format or "console", stream=sys.stderr)
    result = replay(cfg, args.replay, speed=args.speed or 0.0,
                    frame_period_s=args.frame_period, record_dir=record, quiet=args.quiet,
                    use_recorded_config=args.config is None, mavlink=args.mavlink,
                    radar_profile=args.radar_profile)
    return 1 if result.mismatches else 0


def ensure_compiled(cfg, groups: Sequence[str] | None = None) -> None:
    """Compile what the cache lacks, in parallel, with progress on stderr."""
    from doa_daemon.compile import SERVICE_GROUPS, compile_kernels

    compile_kernels(cfg, groups=groups or SERVICE_GROUPS)


def check_writable_dir(path: str, what: str) -> None:
    """``path`` is (or becomes) a directory this process can create files in."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(path, f"{what}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise InputError(path, f"{what}: cannot write there ({exc.strerror or exc})") from None


def check_mcap_target(path: str) -> None:
    """``--record FILE.mcap``: the extra ``foxglove`` is installed, and FILE.mcap and
    the msgpack recording beside it (FILE.rec) can be created and do not exist (a
    flight is never written over another)."""
    from doa_daemon.extras import require
    from doa_daemon.mcap_recorder import recording_paths

    require("foxglove", "--record FILE.mcap")
    for p in recording_paths(path, ""):
        if p.exists():
            raise InputError(str(p), "--record: exists (a recording is never overwritten: "
                             "name another FILE.mcap)")
    check_writable_dir(str(Path(path).parent), "--record")


def _with_config(args: argparse.Namespace) -> int:
    """Run a module's ``handler(args, config)`` with the loaded configuration."""
    from doa_daemon.config import load_config

    return args.handler(args, load_config(args.config))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="doa-daemon",
        description="mmWave radar dynamic obstacle avoidance for PX4 quadrotors. "
                    "Without a command: run the service (or replay a file).")
    parser.add_argument("--version", action="version", version=f"doa-daemon {__version__}")
    _config_option(parser)
    parser.add_argument("--replay", metavar="FILE", default=None,
                        help="run the pipeline on a raw TLV capture or a recording")
    parser.add_argument("--speed", type=non_negative_float, default=None, metavar="X",
                        help="replay pacing: 1 = recorded timing, 0 = as fast as possible "
                             "(default)")
    parser.add_argument("--frame-period", type=positive_float, default=None, metavar="S",
                        help="frame period assumed for a raw capture (default: "
                             "radar.frame_period_s)")
    parser.add_argument("--record", metavar="DIR|FILE.mcap", default=None,
                        help="write a msgpack recording of the run into DIR; or FILE.mcap: "
                             "the export's channels live, for Foxglove (the extra "
                             "foxglove), and the msgpack recording beside it as FILE.rec")
    parser.add_argument("--mavlink", metavar="CONNECTION", default=None,
                        help="replay: send each frame's setpoint there (e.g. "
                             "udpout:127.0.0.1:14580 for PX4 SITL)")
    parser.add_argument("--quiet", action="store_true",
                        help="replay: print only the summary and the latency table")
    parser.add_argument("--radar-profile", metavar="FILE.cfg", default=None,
                        help="replay of a raw capture: the .cfg of the radar that made it; "
                             "its resolutions and limits are used, and checked against the "
                             "avoidance")
    parser.add_argument("--log-format", choices=("auto", "console", "json", "journal"),
                        default=None,
                        help="the service's log lines: journal entries, JSON, readable text, "
                             "or auto (the journal under systemd, text on a terminal; "
                             "default: daemon.log_format)")
    parser.set_defaults(func=_cmd_run)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("config", help="print the effective configuration as TOML")
    _config_option(p)
    p.set_defaults(func=_cmd_config)
    from doa_daemon.commands import (
        bench,
        bounds,
        compile,
        demo,
        evaluate,
        identify,
        inspect,
        radar,
        signing,
        sim,
    )

    # commands with a handler(args): they read --config themselves, if at all
    for module in (signing, inspect, evaluate, bounds, sim, identify):
        module.add_parser(sub)
    # commands with a handler(args, config): the configuration is loaded for them
    p = bench.add_parser(sub)
    p.set_defaults(func=_with_config)
    for p in radar.add_parser(sub):
        _config_option(p)
        p.set_defaults(func=_with_config)
    for module in (compile, demo):
        p = module.add_parser(sub)
        _config_option(p)
        p.set_defaults(func=_with_config)
    _main_options_reach_commands(parser, sub)
    _record_dirs_checked(sub)
    return parser


def _record_dirs_checked(sub: argparse._SubParsersAction) -> None:
    """A command's ``--record DIR`` (``sim``'s) is checked when parsed, as every output
    is (:func:`doa_daemon.argtypes.output_dir`): not after the throws are flown."""
    for command in sub.choices.values():
        for action in command._actions:
            if action.dest == "record" and action.type is None:
                action.type = output_dir


def _main_options_reach_commands(parser: argparse.ArgumentParser,
                                 sub: argparse._SubParsersAction) -> None:
    """An option a command shares with the main parser must not reset the main one.

    argparse copies a command's defaults over the main parser's values, so a
    command's ``--config`` defaulting to None silently dropped ``doa-daemon --config
    FILE COMMAND``'s FILE (and ``bench``'s ``--frame-period`` the main one). With the
    command's default suppressed, the value given before the command stays unless
    the command's own option is given.
    """
    shared = {a.dest for a in parser._actions} - {"help", "version", "func"}
    for command in sub.choices.values():
        for action in command._actions:
            if action.dest in shared:
                action.default = argparse.SUPPRESS


def _own_dests(parser: argparse.ArgumentParser, command: str) -> set[str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest for a in sub.choices[command]._actions}


def _check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.command is not None:
        own = _own_dests(parser, args.command)
        given = [opt for attr, opt, unset in _SERVICE_OPTIONS
                 if attr not in own and getattr(args, attr) != unset]
        if given:
            parser.error(f"{', '.join(given)}: an option of the service, not of "
                         f"`{args.command}` (put it without a command)")
    elif args.replay is None:
        replay_only = [opt for attr, opt, unset in _SERVICE_OPTIONS
                       if attr in _REPLAY_ONLY and getattr(args, attr) != unset]
        if replay_only:
            parser.error(f"{', '.join(replay_only)}: only with --replay FILE (the service "
                         "takes its settings from the configuration)")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_options(parser, args)
    func: Handler = args.func
    if args.command in _KERNEL_COMMANDS:
        import os

        from doa_daemon import _numba_cache

        if _numba_cache.PROBLEM:
            print(f"doa-daemon: warning: cannot use the Numba cache {_numba_cache.PROBLEM}; "
                  f"this run compiles into {os.environ['NUMBA_CACHE_DIR']} (deleted at "
                  "exit): every start compiles again until $NUMBA_CACHE_DIR is writable",
                  file=sys.stderr)
    try:
        return func(args)
    except DoaError as exc:
        print(f"doa-daemon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("doa-daemon: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
