"""``doa-daemon compile``: compile every Numba kernel into the cache, in parallel, visibly.

Numba compiles a kernel the first time it is called and, with ``cache=True``,
stores the machine code on disk (in the directory keyed by the kernel sources,
:mod:`doa_daemon._numba_cache`). Later processes load it in well under a second.
The first start after an install or an upgrade must compile everything: about
33 s of CPU on this project's 2-core VM (48 s before :mod:`doa_daemon._numba_policy`
cut Numba's per-function work), several times that on a Pi 4B. So that first start
is made fast and visible:

- the kernels are warmed in independent **groups** (:data:`SERVICE_GROUPS`): the
  radar parser, detection, tracking, avoidance and the latency histograms. A
  group's kernels share no compiled callee with another group's, so the groups
  compile at once, one share per usable core (``--jobs``), the groups shared out
  evenly (:func:`partition`): the longest share in the calling process itself,
  each other share in a worker process;
- every step is reported on stderr as it happens (which group, how many kernels
  and functions, how long), so nobody stares at a silent terminal;
- a group that compiled completely leaves a marker in the cache directory
  (:func:`cached_groups`), so a warm start knows at once there is nothing to do.
  A marker never replaces Numba's own check: a kernel missing from the cache is
  still compiled, in process, when it is first called.

The service (``doa-daemon``), ``--replay`` and ``demo`` call :func:`compile_kernels`
before they warm up; the systemd unit runs ``doa-daemon compile`` as its
``ExecStartPre``, outside the start-up watchdog of the service itself. A worker
is ``python -m doa_daemon.compile GROUP...`` with the configuration's TOML on
stdin; it prints one JSON line (a :class:`GroupResult`) per group as it is done.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TextIO

from doa_daemon.config import Config, config_from_mapping, to_toml

__all__ = ["SERVICE_GROUPS", "SIM_GROUPS", "CompileReport", "GroupResult", "cached_groups",
           "compile_events", "compile_kernels", "partition", "run_compile", "warm_group"]

#: Groups the service needs, longest compile first (the order workers start in).
SERVICE_GROUPS = ("tracking", "parser", "detection", "avoidance", "statistics")
#: The simulated vehicle of ``demo`` (not part of the service).
SIM_GROUPS = ("vehicle",)
_MARKER_DIR = "doa-compiled"


def _warm_parser(cfg: Config) -> None:
    from doa_daemon.radar_tlv import StreamParser

    StreamParser.from_config(cfg.radar).warm_up()


def _warm_detection(cfg: Config) -> None:
    from doa_daemon.pipeline.detection import Detector
    from doa_daemon.pipeline.detection.obstacle_map import ObstacleMap

    Detector.from_config(cfg).warm_up()
    ObstacleMap.from_config(cfg).warm_up()


def _warm_tracking(cfg: Config) -> None:
    from doa_daemon.pipeline.tracking import Tracker

    Tracker.from_config(cfg).warm_up()


def _warm_avoidance(cfg: Config) -> None:
    from doa_daemon.pipeline.avoidance import Avoider

    Avoider.from_config(cfg).warm_up()


def _warm_statistics(cfg: Config) -> None:
    from doa_daemon.telemetry import LatencyStats

    LatencyStats().warm_up()


def _warm_vehicle(cfg: Config) -> None:
    from doa_daemon.sim.vehicle import PX4_SITL, Vehicle

    Vehicle(PX4_SITL).advance(PX4_SITL.step_s)


_WARMERS: dict[str, Callable[[Config], None]] = {
    "parser": _warm_parser, "detection": _warm_detection, "tracking": _warm_tracking,
    "avoidance": _warm_avoidance, "statistics": _warm_statistics, "vehicle": _warm_vehicle,
}


@dataclass
class GroupResult:
    """One group's warm-up: what Numba had to compile (nothing when all was cached)."""

    group: str
    seconds: float
    kernels: list[str] = field(default_factory=list)   # top-level kernels compiled
    functions: int = 0                                   # every function compiled
    error: str = ""

    @property
    def compiled(self) -> bool:
        return self.functions > 0


@dataclass
class CompileReport:
    cache_dir: str
    jobs: int
    seconds: float = 0.0
    results: list[GroupResult] = field(default_factory=list)
    already_cached: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(r.error for r in self.results)

    @property
    def kernels(self) -> int:
        return sum(len(r.kernels) for r in self.results)


@contextlib.contextmanager
def compile_events(on_start: Callable[[str], None] | None = None) -> Iterator[GroupResult]:
    """Count Numba's compilations inside the block (top-level kernels by name).

    ``on_start(name)`` is called when a top-level kernel starts compiling (a
    compilation that no other compilation in progress asked for).
    """
    from numba.core import event

    result = GroupResult("", 0.0)
    depth = [0]

    class _Listener(event.Listener):
        def on_start(self, ev) -> None:
            if depth[0] == 0:
                name = _kernel_name(ev.data)
                result.kernels.append(name)
                if on_start is not None:
                    on_start(name)
            depth[0] += 1

        def on_end(self, ev) -> None:
            depth[0] -= 1
            result.functions += 1

    listener = _Listener()
    event.register("numba:compile", listener)
    t0 = time.perf_counter()
    try:
        yield result
    finally:
        result.seconds = time.perf_counter() - t0
        event.unregister("numba:compile", listener)


def _kernel_name(data) -> str:
    func = getattr((data or {}).get("dispatcher"), "py_func", None)
    if func is None:
        return "?"
    module = (func.__module__ or "").removeprefix("doa_daemon.")
    return f"{module}.{func.__qualname__}"


def _host_tag() -> str:
    """What a cached kernel depends on beyond its source (Numba checks the same)."""
    import llvmlite.binding as ll
    import numba

    return json.dumps({"numba": numba.__version__, "python": platform.python_version(),
                       "cpu": ll.get_host_cpu_name()}, sort_keys=True)


def _marker(cache_dir: str, group: str) -> Path:
    return Path(cache_dir) / _MARKER_DIR / group


def cached_groups(groups: Sequence[str], cache_dir: str | None = None) -> list[str]:
    """The groups a previous run compiled completely into ``cache_dir`` on this host."""
    cache_dir = cache_dir or os.environ["NUMBA_CACHE_DIR"]
    tag = _host_tag()
    done = []
    for group in groups:
        try:
            if _marker(cache_dir, group).read_text() == tag:
                done.append(group)
        except OSError:
            pass
    return done


def warm_group(group: str, cfg: Config) -> GroupResult:
    """Warm ``group``'s kernels in this process; mark the group cached when it worked."""
    if group not in _WARMERS:
        raise ValueError(_unknown(group))
    with compile_events() as result:
        _WARMERS[group](cfg)
    result.group = group
    marker = _marker(os.environ["NUMBA_CACHE_DIR"], group)
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(_host_tag())
    except OSError:
        pass  # an unwritable cache only costs the next start its compile
    return result


def _unknown(group: str) -> str:
    return f"unknown kernel group {group!r} (known: {', '.join(_WARMERS)})"


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # not Linux
        return os.cpu_count() or 1


class _Progress:
    """Progress lines on a stream: ``doa-daemon: ...`` (stderr by default)."""

    def __init__(self, stream: TextIO | None) -> None:
        self.stream = stream

    def __call__(self, text: str) -> None:
        if self.stream is not None:
            print(f"doa-daemon: {text}", file=self.stream, flush=True)


def _describe(r: GroupResult) -> str:
    if r.error:
        return f"{r.group}: FAILED ({r.error})"
    if not r.compiled:
        return f"{r.group}: loaded from the cache in {r.seconds:.1f} s"
    names = ", ".join(r.kernels[:3]) + (", ..." if len(r.kernels) > 3 else "")
    return (f"{r.group}: {len(r.kernels)} kernel{'s' * (len(r.kernels) != 1)} "
            f"({names}), {r.functions} functions, {r.seconds:.1f} s")


def compile_kernels(cfg: Config, *, jobs: int | None = None,
                    groups: Sequence[str] = SERVICE_GROUPS, stream: TextIO | None = sys.stderr,
                    force: bool = False, status: Callable[[str], None] | None = None,
                    ) -> CompileReport:
    """Compile the ``groups`` not yet cached, ``jobs`` processes at a time.

    Quiet when everything is cached (a warm start). ``force`` recompiles groups
    marked cached too (the kernels Numba finds in its cache are only loaded).
    ``status(text)`` receives a one-line summary while compiling (systemd STATUS=).
    """
    cache_dir = os.environ["NUMBA_CACHE_DIR"]
    jobs = max(1, jobs or _usable_cpus())
    report = CompileReport(cache_dir, jobs)
    say = _Progress(stream)
    report.already_cached = [] if force else cached_groups(groups, cache_dir)
    todo = [g for g in groups if g not in report.already_cached]
    if not todo:
        return report
    t0 = time.perf_counter()
    workers = min(jobs, len(todo))
    say(f"compiling the Numba kernels ({len(todo)} group{'s' * (len(todo) != 1)}: "
        f"{', '.join(todo)}; {workers} process{'es' * (workers != 1)}) into {cache_dir}. "
        "This happens once after an install or upgrade; later starts load them in "
        "about a second.")
    if status is not None:
        status(f"compiling kernels: {', '.join(todo)}")
    if workers == 1:
        for group in todo:
            say(f"{group}: compiling ...")
            result = _warm_reporting_errors(group, cfg)
            report.results.append(result)
            say(_describe(result))
    else:
        report.results = _run_workers(cfg, todo, workers, say)
    report.seconds = time.perf_counter() - t0
    state = "done" if report.ok else "INCOMPLETE"
    say(f"compiling {state}: {report.kernels} kernels in {report.seconds:.1f} s")
    return report


#: Seconds each group took to compile from nothing on the 2-core Xeon VM of the
#: benchmarks (numba 0.68, ``doa-daemon compile --jobs 1 --with-sim``, which prints
#: them): only used to share the groups out evenly.
_COST_S = {"tracking": 14.7, "parser": 4.9, "avoidance": 6.9, "detection": 5.1,
           "statistics": 0.1, "vehicle": 0.3}


def partition(groups: Sequence[str], workers: int) -> list[list[str]]:
    """Share ``groups`` among ``workers`` processes: longest first, each to the least
    loaded (LPT). One process per share: a process's start and Numba's own helpers
    are paid once per share, not once per group."""
    shares: list[list[str]] = [[] for _ in range(min(workers, len(groups)))]
    load = [0.0] * len(shares)
    for group in sorted(groups, key=lambda g: -_COST_S.get(g, 1.0)):
        k = load.index(min(load))
        shares[k].append(group)
        load[k] += _COST_S.get(group, 1.0)
    return shares


def _run_workers(cfg: Config, todo: list[str], workers: int, say) -> list[GroupResult]:
    """Warm ``todo``'s groups ``workers`` shares at a time (:func:`partition`): the
    longest share in this process, each other one in a subprocess that prints a
    JSON line per group as it finishes it.

    This process compiling a share itself saves a process start and, afterwards,
    loading that share's kernels from the cache: both on the longest path. A
    printer thread reports every group as it is done, from whichever process.
    """
    import queue
    import threading

    config_toml = to_toml(cfg).encode()
    done: queue.Queue = queue.Queue()
    shares = partition(todo, workers)
    own = max(shares, key=lambda share: sum(_COST_S.get(g, 1.0) for g in share))
    procs = []
    for share in shares:
        if share is own:
            continue
        proc = subprocess.Popen([sys.executable, "-m", "doa_daemon.compile", *share],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        proc.stdin.write(config_toml)
        proc.stdin.close()
        threading.Thread(target=_collect, args=(proc, share, done), daemon=True).start()
        procs.append(proc)
        say(f"compiling {', '.join(share)} (process {proc.pid}) ...")
    results: dict[str, GroupResult] = {}
    printer = threading.Thread(target=_report, args=(todo, done, results, say), daemon=True)
    printer.start()
    say(f"compiling {', '.join(own)} (this process) ...")
    try:
        for group in own:
            done.put(_warm_reporting_errors(group, cfg))
        printer.join()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    return [results[g] for g in todo]


def _warm_reporting_errors(group: str, cfg: Config) -> GroupResult:
    try:
        return warm_group(group, cfg)
    except Exception as exc:  # noqa: BLE001 - reported; the caller's warm-up retries
        return GroupResult(group, 0.0, error=f"{type(exc).__name__}: {exc}")


def _report(todo: list[str], done, results: dict[str, GroupResult], say) -> None:
    """Say each group's result as it arrives, and every 15 s what is still compiling."""
    import queue

    last_note = time.monotonic()
    while len(results) < len(todo):
        try:
            result = done.get(timeout=0.5)
        except queue.Empty:
            if time.monotonic() - last_note >= 15.0:
                last_note = time.monotonic()
                say(f"still compiling: {', '.join(g for g in todo if g not in results)}")
            continue
        results[result.group] = result
        say(_describe(result))


def _collect(proc: subprocess.Popen, share: list[str], done) -> None:
    """Forward a worker's results; whatever it did not report failed, with its stderr."""
    t0 = time.monotonic()
    reported = set()
    for line in proc.stdout:
        try:
            result = GroupResult(**json.loads(line))
        except (ValueError, TypeError):
            continue
        reported.add(result.group)
        done.put(result)
    err = proc.stderr.read().decode(errors="replace").strip().splitlines()
    proc.wait()
    reason = err[-1] if err else f"exit status {proc.returncode}"
    for group in share:
        if group not in reported:
            done.put(GroupResult(group, time.monotonic() - t0, error=reason))


def _worker_main(groups: list[str]) -> int:
    import tomllib

    unknown = [g for g in groups if g not in _WARMERS]
    if unknown:
        print(_unknown(unknown[0]), file=sys.stderr)
        return 2
    cfg = config_from_mapping(tomllib.loads(sys.stdin.read()), "<compile worker stdin>")
    for group in groups:
        print(json.dumps(asdict(warm_group(group, cfg))), flush=True)
    return 0


def run_compile(cfg: Config, *, jobs: int | None = None, force: bool = False,
                with_sim: bool = False) -> int:
    """``doa-daemon compile``: every group into the cache, then load the kernels as the
    service will and say how long that took; 1 when a group failed."""
    groups = SERVICE_GROUPS + (SIM_GROUPS if with_sim else ())
    report = compile_kernels(cfg, jobs=jobs, groups=groups, force=force)
    # Load everything as the service will: this is the warm start it will see.
    from doa_daemon.core import Core

    t0 = time.perf_counter()
    with compile_events() as late:
        Core(cfg).warm_up()
    load_s = time.perf_counter() - t0
    say = _Progress(sys.stderr)
    if late.compiled:
        say(f"warning: {len(late.kernels)} kernels were not in the cache and compiled now "
            f"({', '.join(late.kernels[:4])})")
    cached = (f"{len(report.already_cached)} groups already cached"
              if report.already_cached else "")
    say(f"kernels ready in {report.cache_dir}"
        + (f" ({cached})" if cached and not report.results else "")
        + f"; the service loads them in {load_s:.1f} s")
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(_worker_main(sys.argv[1:]) if len(sys.argv) > 1 else 2)
