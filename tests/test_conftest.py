"""The tests look for captures only in $DOA_CAPTURES_DIR or ../shared/captures."""

from __future__ import annotations

from conftest import find_captures


def test_only_the_sibling_shared_directory_counts(tmp_path) -> None:
    root = tmp_path / "a" / "b" / "project"
    root.mkdir(parents=True)
    (tmp_path / "shared" / "captures").mkdir(parents=True)     # two levels up: not ours
    assert find_captures(root, {}) is None
    sibling = root.parent / "shared" / "captures"
    sibling.mkdir(parents=True)
    assert find_captures(root, {}) == sibling


def test_the_environment_wins(tmp_path) -> None:
    assert find_captures(tmp_path, {"DOA_CAPTURES_DIR": "/somewhere"}).as_posix() == "/somewhere"
