"""What a pip user gets: the wheel carries the radar profile, the unit and the licence;
the sdist carries every file its tests, benchmarks and docs refer to."""

from __future__ import annotations

import subprocess
import tarfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# `dist` (conftest): the sdist, and the wheel built from it


def _tracked(*dirs: str) -> set[str]:
    out = subprocess.run(["git", "ls-files", "--", *dirs], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    return {p for p in out if (ROOT / p).is_file()}


def test_the_wheel_carries_the_profile_the_unit_and_the_licence(dist) -> None:
    (wheel,) = dist.glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    data = "doa_daemon-0.1.0.data/data/share/doa-daemon/"
    for path in ("configs/awr2944_paper.cfg", "systemd/doa-daemon.service",
                 "systemd/doa-daemon.sysusers.conf"):
        assert data + path in names, path
    assert "doa_daemon-0.1.0.dist-info/licenses/LICENSE" in names
    assert "doa_daemon/data/sample-throw.tlv" in names
    meta = zipfile.ZipFile(wheel).read("doa_daemon-0.1.0.dist-info/METADATA").decode()
    assert "License-Expression: BSD-3-Clause" in meta
    licence = zipfile.ZipFile(wheel).read("doa_daemon-0.1.0.dist-info/licenses/LICENSE")
    assert b"BSD 3-Clause" in licence and b"doa-daemon developers" in licence


def test_the_sdist_has_every_file_its_tests_can_refer_to(dist) -> None:
    (sdist,) = dist.glob("*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    wanted = _tracked("tests", "configs", "systemd", "benchmarks", "docs", "src") | {
        "LICENSE", "README.md", "Makefile", "pyproject.toml", ".ci/run"}
    missing = sorted(wanted - names)
    assert not missing, missing
