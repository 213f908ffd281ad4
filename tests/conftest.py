"""Shared test fixtures: where the real radar captures live."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _find_captures() -> Path | None:
    env = os.environ.get("DOA_CAPTURES_DIR")
    if env:
        return Path(env)
    for parent in [ROOT, *ROOT.parents]:
        candidate = parent / "shared" / "captures"
        if candidate.is_dir():
            return candidate
    return None


CAPTURES = _find_captures()


@pytest.fixture
def captures() -> Path:
    """The real TI captures in ../shared/captures (never copied into the repo)."""
    if CAPTURES is None or not CAPTURES.is_dir():
        pytest.skip("real captures not found: set DOA_CAPTURES_DIR or place ../shared/captures")
    return CAPTURES
