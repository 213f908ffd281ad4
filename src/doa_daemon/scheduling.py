"""The flight path's share of the machine: real-time policy, CPU cores, locked memory.

A companion computer runs other things (video, logging, mapping). Against processes
keeping every core busy, under the default policy, 81 % of the 200 Hz ticks came more
than 0.5 ms late and 31 % of the radar frames were lost to a full serial buffer
(measured with `bench_contention`). The unit (``systemd/doa-daemon.service``) starts the daemon under
``SCHED_FIFO`` with ``LimitMEMLOCK=infinity``; outside systemd the daemon can set the
same itself (``daemon.realtime_priority``, ``daemon.cpu_affinity``,
``daemon.lock_memory``). :func:`apply` does what the configuration asks and the
system allows, and reports what it refused; the daemon logs each refusal once and
runs on with what it has: nothing optional may keep the setpoint stream from
flowing.

Memory is locked with ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``: the pages
in use now and every page touched later stay in RAM (``MCL_ONFAULT``: without
faulting in what is mapped but never used). It is attempted only where the lock
cannot run out, that is with an unlimited ``RLIMIT_MEMLOCK`` or ``CAP_IPC_LOCK``:
with ``MCL_FUTURE`` under a finite limit, the allocation that crosses it would fail.
"""

from __future__ import annotations

import ctypes
import errno
import os
import resource
from dataclasses import dataclass, field

from doa_daemon.config import DaemonConfig

__all__ = ["Scheduling", "apply", "current"]

# <sys/mman.h> on Linux (the generic values: x86, arm64)
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
_CAP_IPC_LOCK = 14
_POLICIES = {getattr(os, f"SCHED_{n}"): n.lower() for n in ("OTHER", "FIFO", "RR", "BATCH",
                                                            "IDLE") if hasattr(os, f"SCHED_{n}")}


@dataclass
class Scheduling:
    """What the daemon runs with, and what was refused: (event, fields) to log once."""

    policy: str = "other"
    priority: int = 0
    nice: int = 0
    cpus: tuple[int, ...] = ()
    memory_locked: bool = False
    refused: list[tuple[str, dict]] = field(default_factory=list)

    @property
    def realtime(self) -> bool:
        return self.policy in ("fifo", "rr")


def current(memory_locked: bool = False) -> Scheduling:
    """The calling thread's policy, priority, niceness and allowed cores."""
    policy = os.sched_getscheduler(0)
    return Scheduling(policy=_POLICIES.get(policy, str(policy)),
                      priority=os.sched_getparam(0).sched_priority,
                      nice=os.getpriority(os.PRIO_PROCESS, 0),
                      cpus=tuple(sorted(os.sched_getaffinity(0))),
                      memory_locked=memory_locked)


def apply(cfg: DaemonConfig) -> Scheduling:
    """Set the affinity, real-time priority and memory lock ``cfg`` asks for, as far
    as the system allows; the result says what the daemon runs with."""
    refused: list[tuple[str, dict]] = []
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
        except OSError as exc:
            refused.append(("cpu_affinity_unavailable", {
                "cpus": list(cfg.cpu_affinity), "reason": _reason(exc),
                "allowed": sorted(os.sched_getaffinity(0)),
                "hint": "daemon.cpu_affinity must name cores this machine has and this "
                        "process may use; the unit's CPUAffinity= does the same"}))
    if cfg.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
        except OSError as exc:
            refused.append(("realtime_unavailable", {
                "policy": "fifo", "priority": cfg.realtime_priority, "reason": _reason(exc),
                "hint": "run it from the unit (CPUSchedulingPolicy=fifo, RestrictRealtime=no), "
                        "or grant CAP_SYS_NICE or an rtprio limit (limits.conf)"}))
    locked = False
    if cfg.lock_memory:
        why_not = _memlock_refusal()
        if why_not is None:
            why_not = _mlockall()
        if why_not is None:
            locked = True
        else:
            refused.append(("memory_lock_unavailable", {
                "reason": why_not, "hint": "LimitMEMLOCK=infinity (the unit sets it) or "
                                           "CAP_IPC_LOCK; daemon.lock_memory = false silences "
                                           "this"}))
    out = current(locked)
    out.refused = refused
    return out


def _reason(exc: OSError) -> str:
    return f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)


def _memlock_refusal() -> str | None:
    """Why locking all memory could run out (None: it cannot)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY or _has_capability(_CAP_IPC_LOCK):
        return None
    return (f"RLIMIT_MEMLOCK is {soft} B and CAP_IPC_LOCK is not held: with it every "
            "later allocation past the limit would fail")


def _has_capability(bit: int) -> bool:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return False


def _mlockall() -> str | None:
    """mlockall (with MCL_ONFAULT where the kernel has it); None on success."""
    libc = ctypes.CDLL(None, use_errno=True)
    for flags in (_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT, _MCL_CURRENT | _MCL_FUTURE):
        if libc.mlockall(flags) == 0:
            return None
        err = ctypes.get_errno()
        if err != errno.EINVAL:     # EINVAL: a kernel without MCL_ONFAULT (before 4.4)
            break
    return f"mlockall: {os.strerror(err)} (errno {err})"
