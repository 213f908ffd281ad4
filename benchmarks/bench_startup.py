"""Cold and warm start: to the first output line, to the end of a replay, to READY.

``python -m benchmarks.bench_startup [--repeats N] [--peer-rev REV] [--no-cold]``

Cold means an empty Numba cache (a fresh ``NUMBA_CACHE_DIR``): everything compiles.
Measured in the same run, each from the moment the process is spawned:

- **this version** (the default: the kernel groups compile in parallel worker
  processes, progress on stderr), ``doa-daemon --replay SAMPLE --quiet``;
- **this version, serial** (``doa-daemon compile --jobs 1`` first, then the
  replay): what the parallel compile buys on this machine;
- **the peer**, the version a user had before (``--peer-rev``, default the
  merge-base with ``main``; its ``src/`` is exported with ``git archive`` and run
  with the same interpreter and libraries): one process compiling everything,
  silently, then replaying;
- the service (``doa-daemon --config FILE``, no radar and no PX4 attached: it
  starts anyway) from spawn to its ``ready`` line, cold and warm.

Cold figures are medians over ``--rounds`` rounds, the variants' order rotated
from one round to the next (other jobs on the machine come and go); each run
records the load average. Warm figures are medians over ``--repeats`` runs with
the cache filled. CPU is the user + system time of every process involved. The
first output line is any line on stdout or stderr. The targets: first
line <= 3 s and replay <= 20 s cold, READY <= 2 s warm.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks._harness import write_result

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = "src/doa_daemon/data/sample-throw.tlv"
TARGETS = {"cold_first_line_s": 3.0, "cold_replay_s": 20.0, "warm_ready_s": 2.0}


def _env(cache: Path, src: Path | None = None) -> dict[str, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "DOA_NUMBA_CACHE_BASE": "",
           "PYTHONUNBUFFERED": "1"}
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    return env


_CPU = {"s": 0.0}     # CPU seconds of every process measured (children, grandchildren)


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(argv: list[str], env: dict[str, str], until: str | None = None,
           t0: float | None = None) -> tuple[float, float]:
    """(seconds to the first output line, seconds to the end or to a line with
    ``until``), from ``t0`` (default: now)."""
    t0 = time.perf_counter() if t0 is None else t0
    cpu0 = _cpu_s()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=ROOT)
    first = None
    end = None
    for line in proc.stdout:
        now = time.perf_counter() - t0
        if first is None:
            first = now
        if until is not None and until in line:
            end = now
            proc.send_signal(signal.SIGTERM)
            break
    proc.stdout.close()
    code = proc.wait(60)
    _CPU["s"] += _cpu_s() - cpu0
    if until is None:
        end = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"{argv} exited {code}")
    if end is None:
        raise RuntimeError(f"{argv}: no line with {until!r} (exit {code})")
    return first if first is not None else end, end


def _replay(python: str, env, t0=None) -> tuple[float, float]:
    return _timed([python, "-m", "doa_daemon", "--replay", SAMPLE, "--quiet"], env, t0=t0)


def _service_config(workdir: Path) -> Path:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = workdir / "doa.toml"
    path.write_text(f'[radar]\ndata_port = "{workdir / "no-radar"}"\n'
                    f'[px4]\nconnection = "udpin:127.0.0.1:{port}"\n'
                    '[daemon]\nbusy_poll = false\nlog_format = "json"\n')
    return path


def _ready(python: str, env, workdir: Path) -> float:
    cfg = _service_config(workdir)
    return _timed([python, "-m", "doa_daemon", "--config", str(cfg)], env,
                  until='"event": "ready"')[1]


def _cold(py: str, variant: str, cache: Path, peer_src: Path | None) -> dict:
    """One cold replay: this version in parallel, serially, or the peer."""
    _CPU["s"] = 0.0
    if variant == "serial":
        t0 = time.perf_counter()
        env = _env(cache)
        first, _ = _timed([py, "-m", "doa_daemon", "compile", "--jobs", "1"], env, t0=t0)
        _, end = _replay(py, env, t0=t0)
    else:
        first, end = _replay(py, _env(cache, peer_src if variant == "peer" else None))
    return {"first_line_s": first, "replay_s": end, "cpu_s": _CPU["s"],
            "load_avg_1m": os.getloadavg()[0]}


def _peer_src(rev: str, into: Path) -> Path:
    archive = subprocess.run(["git", "archive", rev, "src"], cwd=ROOT, capture_output=True,
                             check=True).stdout
    into.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into / "src"


def _default_peer() -> str | None:
    out = subprocess.run(["git", "merge-base", "HEAD", "main"], cwd=ROOT, capture_output=True,
                         text=True)
    return out.stdout.strip() or None


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="bench_startup", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="warm runs")
    parser.add_argument("--rounds", type=int, default=2,
                        help="cold runs of each variant, in rotating order")
    parser.add_argument("--peer-rev", default=None, help="git revision of the peer")
    parser.add_argument("--no-cold", action="store_true", help="warm figures only")
    parser.add_argument("--quick", action="store_true", help="(python -m benchmarks) warm only")
    args = parser.parse_args(argv)
    py = sys.executable
    work = Path(tempfile.mkdtemp(prefix="bench-startup-"))
    result: dict = {"cold": {}, "warm": {}}
    try:
        if not (args.no_cold or args.quick):
            rev = args.peer_rev or _default_peer()
            peer_src = _peer_src(rev, work / "peer") if rev else None
            variants = ["parallel", "serial"] + (["peer"] if peer_src else [])
            runs: dict[str, list[dict]] = {v: [] for v in variants}
            for r in range(args.rounds):
                # rotate the order: a machine whose load drifts favours no variant
                for variant in variants[r % len(variants):] + variants[:r % len(variants)]:
                    run = _cold(py, variant, work / f"cold-{variant}-{r}", peer_src)
                    runs[variant].append(run)
                    print(f"cold, {variant}:", run, file=sys.stderr, flush=True)
            for variant, rows in runs.items():
                result["cold"][variant] = {
                    key: statistics.median(row[key] for row in rows)
                    for key in ("first_line_s", "replay_s", "cpu_s")}
                result["cold"][variant]["runs"] = rows
            if peer_src:
                result["cold"]["peer"]["rev"] = rev
            result["cold"]["service_ready_s"] = _ready(py, _env(work / "cold-service"), work)
        env = _env(work / "cold-parallel")
        if args.no_cold or args.quick:
            _timed([py, "-m", "doa_daemon", "compile"], env)
        firsts, ends, readies = [], [], []
        for _ in range(args.repeats):
            first, end = _replay(py, env)
            firsts.append(first)
            ends.append(end)
            readies.append(_ready(py, env, work))
        result["warm"] = {"first_line_s": statistics.median(firsts),
                          "replay_s": statistics.median(ends),
                          "service_ready_s": statistics.median(readies),
                          "service_ready_max_s": max(readies), "repeats": args.repeats}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    write_result("bench_startup", result, _table(result))


def _table(r: dict) -> str:
    rows = ["| start | first output line (s) | replay of the sample done (s) | CPU (s) | "
            "service READY (s) |", "|---|---:|---:|---:|---:|"]
    n = len(r["cold"].get("parallel", {}).get("runs", []))
    cold = r["cold"]
    for key, label in (("parallel", f"cold, this version (parallel compile), median of {n}"),
                       ("serial", "cold, this version, `compile --jobs 1`"),
                       ("peer", f"cold, peer {cold.get('peer', {}).get('rev', '')[:10]}")):
        if key in cold:
            ready = f"{cold['service_ready_s']:.1f}" if key == "parallel" else ""
            rows.append(f"| {label} | {cold[key]['first_line_s']:.1f} | "
                        f"{cold[key]['replay_s']:.1f} | {cold[key]['cpu_s']:.1f} | {ready} |")
    w = r["warm"]
    rows.append(f"| warm (median of {w['repeats']}) | {w['first_line_s']:.2f} | "
                f"{w['replay_s']:.2f} | | {w['service_ready_s']:.2f} "
                f"(max {w['service_ready_max_s']:.2f}) |")
    notes = [""]
    if "parallel" in cold:
        p = cold["parallel"]
        checks = [("first line cold", p["first_line_s"], TARGETS["cold_first_line_s"]),
                  ("replay cold", p["replay_s"], TARGETS["cold_replay_s"])]
        if "peer" in cold:
            peer = cold["peer"]
            notes.append(f"against the peer, same run: first line "
                         f"{peer['first_line_s'] / p['first_line_s']:.0f}x sooner, replay "
                         f"{peer['replay_s'] / p['replay_s']:.2f}x faster, "
                         f"{peer['cpu_s'] / p['cpu_s']:.2f}x less CPU; parallel against "
                         f"serial: {cold['serial']['replay_s'] / p['replay_s']:.2f}x")
    else:
        checks = []
    checks.append(("READY warm", w["service_ready_s"], TARGETS["warm_ready_s"]))
    notes.append("targets: " + "; ".join(
        f"{name} {value:.2f} s <= {limit:g} s: {'yes' if value <= limit else 'NO'}"
        for name, value, limit in checks))
    return "\n".join(rows + notes)


if __name__ == "__main__":
    main(sys.argv[1:])
