"""``doa-daemon compile``: the kernels into Numba's cache; the work is
:mod:`doa_daemon.compile`."""

from __future__ import annotations

import argparse

from doa_daemon.argtypes import positive_int
from doa_daemon.config import Config

__all__ = ["add_parser", "run_compile_command"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compile", help="compile every Numba kernel into the cache (run once after install)",
        description="Compile the service's Numba kernels into the on-disk cache "
                    "($NUMBA_CACHE_DIR, keyed by the kernel sources), in parallel, with "
                    "progress on stderr; then load them as the service will and report "
                    "how long that took. Run it after installing or upgrading (the "
                    "systemd unit runs it before the service starts).")
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="processes compiling at once (default: the usable CPUs)")
    p.add_argument("--force", action="store_true",
                   help="warm every group again even if marked cached")
    p.add_argument("--with-sim", action="store_true",
                   help="also compile the simulated vehicle of `doa-daemon demo`")
    p.set_defaults(handler=run_compile_command)
    return p


def run_compile_command(args: argparse.Namespace, cfg: Config) -> int:
    from doa_daemon.compile import run_compile

    return run_compile(cfg, jobs=args.jobs, force=args.force, with_sim=args.with_sim)
