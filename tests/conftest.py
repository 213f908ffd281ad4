"""Shared test fixtures: where the real radar captures live; Hypothesis's profiles.

Only two places are looked at: ``$DOA_CAPTURES_DIR``, else ``../shared/captures``
beside the project root (the team's layout). Nothing else up the tree counts: a
``shared/captures`` that happens to exist higher up is somebody else's.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]

# `make test` draws the same examples every run: a failure reproduces, and CI does not
# pass or fail by the draw. HYPOTHESIS_PROFILE=explore draws new ones every run (`make
# soak` does: a counterexample it finds becomes a test).
settings.register_profile("repeatable", derandomize=True, print_blob=True)
settings.register_profile("explore", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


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


@pytest.fixture(scope="session")
def dist(tmp_path_factory) -> Path:
    """The sdist, and the wheel built from that sdist (what pip does), of this checkout."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout (an unpacked sdist): nothing to compare with")
    out = tmp_path_factory.mktemp("dist")
    result = subprocess.run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return out
