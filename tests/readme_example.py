"""The README's example output of ``make replay``, taken from the command itself.

    python tests/readme_example.py           # exit 1 with a diff when the README is stale
    python tests/readme_example.py --write   # rewrite the README's block (`make readme`)

The block sits between :data:`BEGIN` and :data:`END` in README.md: the replay's header,
every event line, the summary and the latency table's first and last rows, as
``doa-daemon --replay src/doa_daemon/data/sample-throw.tlv`` prints them (run as
``make replay`` runs it). ``tests/test_readme.py`` keeps the README equal to it, the
figures that are wall-clock measurements (the wall time, the latency table) aside.
"""

from __future__ import annotations

import difflib
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SAMPLE = "src/doa_daemon/data/sample-throw.tlv"
BEGIN = "<!-- the output of `make replay`: `make readme` rewrites this block -->"
END = "<!-- end of the output of `make replay` -->"
_STAGE_ROW = re.compile(r"^(\s*)([a-z_]+)(\s+)(\d+)((?:\s+\d+\.\d+)+)$")


def replay_output() -> str:
    """What ``make replay`` prints (stdout), run here."""
    result = subprocess.run([sys.executable, "-m", "doa_daemon", "--replay", SAMPLE],
                            cwd=ROOT, capture_output=True, text=True, timeout=600,
                            env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    if result.returncode != 0:
        raise RuntimeError(f"make replay failed ({result.returncode}): {result.stderr}")
    return result.stdout


def block(output: str) -> str:
    """The README block of ``output``: header, events, summary, the table's first and
    last rows; indented as a Markdown code block, between the markers."""
    lines = output.rstrip("\n").split("\n")
    end = next(i for i, ln in enumerate(lines) if ln.startswith("end of "))
    table = next(i for i, ln in enumerate(lines) if ln.startswith("stage "))
    rows = [ln for ln in lines[table + 1:] if _STAGE_ROW.match(ln)]
    kept = lines[:end] + [lines[end], ""] + [lines[table], rows[0], "...", rows[-1]]
    body = "\n".join(("    " + ln) if ln else "" for ln in kept)
    return f"{BEGIN}\n\n{body}\n\n{END}"


def readme_block(text: str) -> str:
    start, stop = text.index(BEGIN), text.index(END) + len(END)
    return text[start:stop]


def without_measurements(text: str) -> str:
    """``text`` with the wall-clock figures masked: they differ from run to run. d_crit
    is one of them: it takes the frame's measured t_end when that exceeds the assumed
    15 ms (`Avoider.step`), which a busy machine's preemption does (2.47 m became 2.48)."""
    text = re.sub(r"wall \d+\.\d+ s", "wall X s", text)
    text = re.sub(r"d_crit \d+\.\d+ m", "d_crit X m", text)
    return "\n".join(_STAGE_ROW.sub(lambda m: m.group(1) + m.group(2) + m.group(3)
                                    + m.group(4) + " X", ln) for ln in text.split("\n"))


def main(argv: list[str]) -> int:
    text = README.read_text()
    fresh = block(replay_output())
    old = readme_block(text)
    if "--write" in argv:
        README.write_text(text.replace(old, fresh))
        print(f"{README}: the `make replay` block rewritten")
        return 0
    if without_measurements(old) == without_measurements(fresh):
        return 0
    sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), fresh.splitlines(True),
                                               "README.md", "make replay"))
    print("\nstale: run `make readme`")
    return 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
