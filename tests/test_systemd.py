"""The systemd unit: systemd-analyze verify accepts it; its promises match the code."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "doa-daemon.service"
EXEC = "/opt/doa-daemon/venv/bin/doa-daemon"


def _service() -> dict[str, list[str]]:
    """The [Service] section's settings; a key may repeat (DeviceAllow, Environment)."""
    settings: dict[str, list[str]] = {}
    section = ""
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line.startswith("["):
            section = line
        elif section == "[Service]" and line and not line.startswith("#"):
            key, _, value = line.partition("=")
            settings.setdefault(key, []).append(value)
    return settings


def _local_unit(tmp_path) -> Path:
    """The unit with one change: ExecStart's binary, which systemd-analyze requires
    to exist, is this environment's doa-daemon instead of the Pi's /opt path."""
    if shutil.which("systemd-analyze") is None:
        if os.environ.get("DOA_REQUIRE_SYSTEMD"):
            pytest.fail("systemd-analyze is required here (DOA_REQUIRE_SYSTEMD) but missing")
        pytest.skip("systemd-analyze not installed (apt install systemd)")
    binary = Path(sys.executable).with_name("doa-daemon")
    if not binary.exists():
        binary = Path("/bin/true")
    text = UNIT.read_text()
    assert text.count(EXEC) == 2          # ExecStartPre (compile) and ExecStart
    unit = tmp_path / "doa-daemon.service"
    unit.write_text(text.replace(EXEC, str(binary)))
    return unit


def test_systemd_analyze_verify_accepts_the_unit(tmp_path) -> None:
    unit = _local_unit(tmp_path)
    result = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    assert "doa-daemon.service" not in result.stderr, result.stderr


def test_unit_promises() -> None:
    s = _service()
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    # the kernels compile (in parallel, with progress) before the service starts; a
    # failed compile ("-") does not stop the start: the service warms up itself
    assert s["ExecStartPre"] == [f"-{EXEC} --config /etc/doa-daemon/doa.toml compile"]
    assert s["WatchdogSec"] and s["Restart"] == ["always"]
    assert s["User"] == ["doa"] and s["SupplementaryGroups"] == ["dialout"]
    assert s["ProtectSystem"] == ["strict"] and s["DevicePolicy"] == ["closed"]
    assert sorted(s["DeviceAllow"]) == ["/dev/ttyACM0 rw", "/dev/ttyACM1 rw",
                                        "/dev/ttyAMA0 rw"]
    assert "NUMBA_CACHE_DIR=/var/cache/doa-daemon/numba" in s["Environment"]
    assert s["CacheDirectory"] == ["doa-daemon"]
    # Numba writes machine code: W^X must not be enforced
    assert s["MemoryDenyWriteExecute"] == ["no"]
    sysusers = (UNIT.parent / "doa-daemon.sysusers.conf").read_text()
    assert "u doa" in sysusers and "m doa dialout" in sysusers


def test_systemd_analyze_security_rates_the_unit_2_0_or_lower(tmp_path) -> None:
    """Issue 10 item 9: the unit was rated 3.3 (no system call filter, no IP allow
    list, real-time scheduling open, AF_INET6 allowed though unused)."""
    import re

    unit = _local_unit(tmp_path)
    result = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)],
                            capture_output=True, text=True)
    found = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout)
    assert found, result.stdout + result.stderr
    assert float(found.group(1)) <= 2.0, result.stdout


def test_the_unit_gives_the_flight_path_real_time_priority_and_locked_memory() -> None:
    """Issue 19 item 5: the unit set RestrictRealtime=yes, no scheduling policy, no
    memory lock; under CPU contention 81 % of the 200 Hz ticks were late."""
    s = _service()
    assert s["CPUSchedulingPolicy"] == ["fifo"] and 1 <= int(s["CPUSchedulingPriority"][0]) <= 99
    assert s["RestrictRealtime"] == ["no"] and s["LimitMEMLOCK"] == ["infinity"]
    # mlockall is allowed by the filter (@memlock is in @system-service, not removed)
    assert "@memlock" not in s["SystemCallFilter"][1]
    # and the daemon does not set the policy itself by default (the unit does)
    from doa_daemon.config import DaemonConfig

    assert DaemonConfig().realtime_priority == 0 and DaemonConfig().lock_memory
    text = UNIT.read_text()
    assert "#CPUAffinity=3" in text and "isolcpus=3" in text     # how to pin it on a Pi 4B


def test_unit_sandbox_promises() -> None:
    s = _service()
    assert s["RestrictAddressFamilies"] == ["AF_UNIX AF_INET"]
    assert s["IPAddressDeny"] == ["any"] and s["IPAddressAllow"] == ["localhost"]
    assert s["SystemCallFilter"][0] == "@system-service"
    assert s["RemoveIPC"] == ["yes"]
    assert s["PrivateMounts"] == ["yes"]
    # the signing timestamp lives in the StateDirectory, where the config expects it
    from doa_daemon.config import Px4Config

    assert s["StateDirectory"] == ["doa-daemon"]
    assert Px4Config().signing_state_dir == "/var/lib/doa-daemon"
