"""Shared benchmark plumbing: timing, machine description, result files.

Every benchmark prints a table and writes ``benchmarks/results/<name>.json`` and
``<name>.md`` holding the figures, the machine and the exact command, so a
performance claim in the README always points at a reproducible run.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    """CPU model, cores, Python and library versions of this run."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "load_avg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    for mod in ("numpy", "numba", "sklearn", "filterpy", "osqp", "pymavlink"):
        try:
            info[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - an absent peer is reported, not fatal
            info[mod] = None
    return info


def time_call(fn: Callable[[], Any], *, repeats: int, warmup: int = 3,
              inner: int = 1) -> dict[str, float]:
    """Run ``fn`` ``warmup`` times, then time ``repeats`` samples of ``inner`` calls.

    Returns median, p10, p90, p99 and mean of one call, in microseconds.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter_ns() - t0) / inner / 1e3)
    samples.sort()

    def q(p: float) -> float:
        return samples[min(len(samples) - 1, int(p * len(samples)))]

    return {"median_us": statistics.median(samples), "p10_us": q(0.10),
            "p90_us": q(0.90), "p99_us": q(0.99), "mean_us": statistics.fmean(samples),
            "samples": len(samples)}


def write_result(name: str, result: dict[str, Any], table: str) -> None:
    """Print ``table`` and store the result with the machine and the command."""
    RESULTS.mkdir(exist_ok=True)
    command = "python -m benchmarks." + name + " " + " ".join(sys.argv[1:])
    payload = {"benchmark": name, "command": command.strip(), "machine": machine(),
               "when": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "result": result}
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")
    m = payload["machine"]
    header = (f"# {name}\n\nCommand: `{payload['command']}`  \n"
              f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
              f"numpy {m['numpy']}, numba {m['numba']}, load {m['load_avg_1m']}  \n"
              f"When: {payload['when']}\n\n")
    (RESULTS / f"{name}.md").write_text(header + table + "\n")
    print(header + table)
