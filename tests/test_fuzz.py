"""A bounded fuzzing campaign per parser (the long one: ``make fuzz``).

Each target of ``tests/fuzz_targets.py`` runs under atheris (coverage-guided,
libFuzzer) as a subprocess for a few thousand inputs from its seeds (real radar
captures among them); any crash or failed oracle fails the test with the
fuzzer's report. The radar parser also runs interpreted (its kernels as Python,
so coverage guides the mutations through their branches).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris", reason="atheris is a test dependency on x86_64 "
                    "(pip install -e '.[test]')")

MAIN = Path(__file__).with_name("fuzz_main.py")
RUNS = {"radar_tlv": 5000, "mavlink": 5000, "recording": 5000, "config": 2000}


def _fuzz(target: str, *flags: str, timeout_s: float = 280) -> int:
    result = subprocess.run([sys.executable, str(MAIN), target, *flags,
                             "-seed=1", f"-max_total_time={int(timeout_s - 40)}"],
                            capture_output=True, text=True, timeout=timeout_s,
                            env={**os.environ})
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-4000:]
    assert "Uncaught Python exception" not in out, out[-4000:]
    executed = re.search(r"stat::number_of_executed_units: (\d+)", out)
    assert executed, out[-2000:]
    return int(executed.group(1))


@pytest.mark.parametrize("target", sorted(RUNS))
def test_bounded_fuzzing_finds_no_defect(target) -> None:
    # at least the runs: libFuzzer also counts the seeds and any corpus it replays first
    assert _fuzz(target, f"-runs={RUNS[target]}") >= RUNS[target]


def test_bounded_fuzzing_of_the_interpreted_radar_parser_finds_no_defect() -> None:
    assert _fuzz("radar_tlv", "--interpreted", "-runs=500") >= 500


def test_every_seed_passes_its_oracle() -> None:
    sys.path.insert(0, str(MAIN.parent))
    import fuzz_targets

    for name, target in fuzz_targets.TARGETS.items():
        seeds = fuzz_targets.SEEDS[name]()
        assert seeds, name
        for seed in seeds:
            target(seed)
