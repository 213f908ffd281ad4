"""Real-time policy, CPU cores and locked memory: done where allowed, refused cleanly.

Each case runs :func:`doa_daemon.scheduling.apply` in a fresh interpreter (it changes
the calling process: a locked, real-time pytest would be a poor neighbour), as this
user where the system allows it, and as ``nobody`` (``setpriv``, needs root) where it
does not: the refusals are real, not simulated.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import pytest

from doa_daemon.config import DaemonConfig
from doa_daemon.scheduling import apply

_PROBE = """
import dataclasses, json, sys
from doa_daemon.config import DaemonConfig
from doa_daemon.scheduling import apply
cfg = dataclasses.replace(DaemonConfig(), **json.loads(sys.argv[1]))
got = apply(cfg)
print(json.dumps({"policy": got.policy, "priority": got.priority, "cpus": list(got.cpus),
                  "locked": got.memory_locked, "refused": got.refused}))
"""


def _probe(prefix: tuple[str, ...] = (), **settings) -> dict:
    out = subprocess.run([*prefix, sys.executable, "-c", _PROBE, json.dumps(settings)],
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _allowed() -> bool:
    """May this user take SCHED_FIFO (tried in a child, which then exits)?"""
    return subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                           "os.SCHED_FIFO, os.sched_param(1))"], capture_output=True).returncode == 0


def test_the_defaults_change_nothing_but_the_memory_lock() -> None:
    got = _probe(lock_memory=False)
    assert got["policy"] == "other" and got["refused"] == []
    assert got["cpus"] == sorted(os.sched_getaffinity(0))


@pytest.mark.skipif(not _allowed(), reason="this user may not use SCHED_FIFO here")
def test_where_allowed_the_daemon_takes_fifo_its_cores_and_locks_its_memory() -> None:
    core = max(os.sched_getaffinity(0))
    got = _probe(realtime_priority=20, cpu_affinity=[core], lock_memory=True)
    assert (got["policy"], got["priority"], got["cpus"]) == ("fifo", 20, [core])
    assert got["locked"] and got["refused"] == []


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"),
                    reason="dropping to nobody needs root and setpriv")
def test_where_refused_each_refusal_is_reported_and_nothing_stops() -> None:
    """As nobody: no CAP_SYS_NICE and an rtprio limit of 0 (SCHED_FIFO refused), a
    finite RLIMIT_MEMLOCK and no CAP_IPC_LOCK (the lock is not even tried), a core
    that does not exist (refused by the kernel)."""
    nobody = ("setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
              "--inh-caps=-all", "--bounding-set=-all")
    got = _probe(nobody, realtime_priority=20, cpu_affinity=[1023], lock_memory=True)
    events = {event: fields for event, fields in got["refused"]}
    assert set(events) == {"realtime_unavailable", "cpu_affinity_unavailable",
                           "memory_lock_unavailable"}
    assert "errno 1" in events["realtime_unavailable"]["reason"]          # EPERM
    assert "errno 22" in events["cpu_affinity_unavailable"]["reason"]      # EINVAL
    assert "RLIMIT_MEMLOCK" in events["memory_lock_unavailable"]["reason"]
    assert got["policy"] == "other" and not got["locked"]                   # and it ran on


def test_a_refused_policy_is_reported_not_raised(monkeypatch) -> None:
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    got = apply(dataclasses.replace(DaemonConfig(), realtime_priority=50, lock_memory=False))
    ((event, fields),) = got.refused
    assert event == "realtime_unavailable" and fields["priority"] == 50
    assert "CPUSchedulingPolicy=fifo" in fields["hint"] and not got.realtime
