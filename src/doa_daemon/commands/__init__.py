"""The command lines of ``doa-daemon``'s commands, apart from the work they run.

Each module registers its command's options (``add_parser``) and holds a thin handler
that turns the parsed options into a call of the domain code it names, imported when
the command runs. So building the command line imports no numpy and no Numba (a test
holds it to that), and no domain module imports a command. :mod:`doa_daemon.cli`
assembles them with the service's own options.
"""

from __future__ import annotations

import argparse

from doa_daemon.argtypes import positive_float

__all__ = ["add_corridor_option"]


def add_corridor_option(parser: argparse.ArgumentParser, shows: str) -> None:
    """``--corridor W`` (``sim``, ``demo``): a flight volume W m wide across the heading;
    ``shows`` says what the command makes of it."""
    parser.add_argument("--corridor", type=positive_float, default=None, metavar="W",
                        help="fly inside a flight volume: a corridor W m wide across the "
                             "vehicle's heading, centred on it, open along and up/down "
                             f"(avoidance.volume_*); {shows}")
