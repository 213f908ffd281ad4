"""Shared test fixtures: where the real radar captures live.

Only two places are looked at: ``$DOA_CAPTURES_DIR``, else ``../shared/captures``
beside the project root (the team's layout). Nothing else up the tree counts: a
``shared/captures`` that happens to exist higher up is somebody else's.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def find_captures(root: Path = ROOT, environ=os.environ) -> Path | None:
    env = environ.get("DOA_CAPTURES_DIR")
    if env:
        return Path(env)
    candidate = root.parent / "shared" / "captures"
    return candidate if candidate.is_dir() else None


CAPTURES = find_captures()


def find_recordings(root: Path = ROOT, environ=os.environ) -> Path | None:
    """Recordings of the daemon flown against real PX4: ``$DOA_RECORDINGS_DIR``, else
    ``../shared/recordings`` beside the project root."""
    env = environ.get("DOA_RECORDINGS_DIR")
    if env:
        return Path(env)
    candidate = root.parent / "shared" / "recordings"
    return candidate if candidate.is_dir() else None


RECORDINGS = find_recordings()


@pytest.fixture
def recordings() -> Path:
    """The recordings against real PX4 in ../shared/recordings (never copied here)."""
    if RECORDINGS is None or not RECORDINGS.is_dir():
        pytest.skip("recordings not found: set DOA_RECORDINGS_DIR or place "
                    "../shared/recordings")
    return RECORDINGS


@pytest.fixture
def captures() -> Path:
    """The real TI captures in ../shared/captures (never copied into the repo)."""
    if CAPTURES is None or not CAPTURES.is_dir():
        pytest.skip("real captures not found: set DOA_CAPTURES_DIR or place ../shared/captures")
    return CAPTURES


def hover_truth(pos_ned_m, duration_s: float = 3.0, step_s: float = 0.002) -> np.ndarray:
    """SimPx4.truth() of a vehicle holding still at ``pos_ned_m``."""
    t = np.arange(0.0, duration_s, step_s)
    truth = np.zeros((len(t), 10))
    truth[:, 0] = t
    truth[:, 1:4] = pos_ned_m
    return truth
