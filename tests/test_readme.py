"""The README's example output is the current output (issue 21 item 6)."""

from __future__ import annotations

from readme_example import (README, block, readme_block, replay_output,
                            without_measurements)


def test_the_readme_shows_what_make_replay_prints_now() -> None:
    """When the pipeline's decisions change, `make readme` rewrites the block."""
    fresh = block(replay_output())
    shown = readme_block(README.read_text())
    assert without_measurements(shown) == without_measurements(fresh), (
        "README.md's `make replay` output is stale: run `make readme`\n" + fresh)


def test_only_measurements_are_masked() -> None:
    text = ("    end of capture: 200 frames, wall 0.03 s\n"
            "    clustering       200    0.0067    0.0063    0.0200    0.0227")
    masked = without_measurements(text)
    assert masked == "    end of capture: 200 frames, wall X s\n    clustering       200 X"
    assert without_measurements("    0.320 s  frame     31   25 pts  d_t 4.88 m") == \
        "    0.320 s  frame     31   25 pts  d_t 4.88 m"
    assert without_measurements("TRIGGER obstacle #1 d_t 4.88 m d_crit 2.48 m") == \
        "TRIGGER obstacle #1 d_t 4.88 m d_crit X m"
