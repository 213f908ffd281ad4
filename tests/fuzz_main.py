"""Coverage-guided fuzzing of the four input parsers with atheris (libFuzzer).

    python tests/fuzz_main.py TARGET [-runs=N] [-max_total_time=S] [libFuzzer flags]
    make fuzz                      # every target, 10^6 inputs each (FUZZ_RUNS)

TARGET is radar_tlv, mavlink, recording or config (tests/fuzz_targets.py). The
corpus starts from the seeds (real captures among them) in
``$TMPDIR/doa-fuzz-corpus-TARGET``, kept between runs so that a run resumes;
a crash prints its traceback, writes the input to ``crash-*`` in the artifact
directory (``-artifact_prefix``) and exits non-zero; reproduce it with
``python tests/fuzz_main.py TARGET FILE``.

The radar parser's kernels are Numba-compiled: they run compiled, with Numba's
bounds checking on (NUMBA_BOUNDSCHECK=1, its own cache directory), so an
out-of-bounds access raises instead of reading past a buffer. Numba compiles a
kernel from its bytecode, which atheris's instrumentation would change, so the
Numba modules are not instrumented: there coverage comes from the Python layer
only. ``--interpreted`` runs the kernels as Python
(NUMBA_DISABLE_JIT=1) so that coverage guides the mutations through the kernels'
own branches.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[1] not in ("radar_tlv", "mavlink", "recording", "config"):
        print(__doc__, file=sys.stderr)
        return 2
    target = argv[1]
    args = [a for a in argv[2:] if a != "--interpreted"]
    if "--interpreted" in argv:
        os.environ["NUMBA_DISABLE_JIT"] = "1"
    else:
        os.environ.setdefault("NUMBA_BOUNDSCHECK", "1")
        if os.environ.get("NUMBA_BOUNDSCHECK") == "1":
            base = os.environ.get("NUMBA_CACHE_DIR", str(HERE.parent / ".numba_cache"))
            os.environ["NUMBA_CACHE_DIR"] = base.rstrip("/") + "-boundscheck"
    sys.path.insert(0, str(HERE))
    import atheris

    interpreted = os.environ.get("NUMBA_DISABLE_JIT") == "1"
    if target == "radar_tlv" and not interpreted:
        # Numba compiles a kernel from its bytecode: instrumented bytecode does not
        # compile, so the parser (and what it imports) is imported uninstrumented.
        import doa_daemon.radar_tlv  # noqa: F401
    with atheris.instrument_imports(include=["doa_daemon", "tomllib", "fuzz_targets"]):
        import fuzz_targets
        import doa_daemon.config
        import doa_daemon.px4.link
        import doa_daemon.radar_tlv
        import doa_daemon.recording  # noqa: F401
    fn = fuzz_targets.TARGETS[target]
    files = [a for a in args if not a.startswith("-")]
    if files and all(Path(f).is_file() for f in files):   # reproduce given inputs
        for f in files:
            fn(Path(f).read_bytes())
        print(f"{len(files)} input(s) ran without a defect")
        return 0
    corpus = Path(tempfile.gettempdir()) / f"doa-fuzz-corpus-{target}"   # kept: runs resume
    corpus.mkdir(exist_ok=True)
    for i, seed in enumerate(fuzz_targets.SEEDS[target]()):
        (corpus / f"seed-{i:03d}").write_bytes(seed)
    flags = [a for a in args if a.startswith("-")]
    if not any(a.startswith("-max_len") for a in flags):
        flags.append("-max_len=16384")
    if not any(a.startswith("-artifact_prefix") for a in flags):
        flags.append(f"-artifact_prefix={tempfile.gettempdir()}/doa-fuzz-{target}-")
    atheris.Setup([argv[0], *flags, "-print_final_stats=1", str(corpus)], fn)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
