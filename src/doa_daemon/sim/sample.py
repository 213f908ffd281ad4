"""Write the bundled sample capture: ``python -m doa_daemon.sim.sample [PATH]``.

``src/doa_daemon/data/sample-throw.tlv`` is the raw data-port byte stream of the
default :class:`~doa_daemon.sim.scene.ThrowScene` (2 s at 100 Hz, AWR2944 SDK 3.x
header, points + side info), written by the project's own radar model and
encoder. It is what ``make run`` replays. The test suite regenerates it and
checks it is identical byte for byte.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from doa_daemon.sim.scene import ThrowScene, scene_frames

__all__ = ["SAMPLE_PATH", "main", "sample_bytes"]

SAMPLE_PATH = Path(__file__).resolve().parents[1] / "data" / "sample-throw.tlv"


def sample_bytes() -> bytes:
    return b"".join(frame for _, frame in scene_frames(ThrowScene()))


def main(argv: list[str]) -> int:
    from doa_daemon.argtypes import output_file

    parser = argparse.ArgumentParser(
        prog="python -m doa_daemon.sim.sample",
        description="Write the bundled sample capture (the default simulated throw, "
                    "2 s of TLV frames) to PATH, bit for bit.")
    parser.add_argument("path", metavar="PATH", nargs="?", type=output_file,
                        default=str(SAMPLE_PATH), help=f"where to write (default: "
                        f"{SAMPLE_PATH})")
    path = Path(parser.parse_args(argv).path)
    data = sample_bytes()
    path.write_bytes(data)
    print(f"{path}: {len(data)} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
