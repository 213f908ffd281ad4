"""How Numba compiles our kernels (``_numba_policy``): less work, the same results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon import _numba_policy


def _in_package(func):
    func.__module__ = "doa_daemon.tests_policy"
    return func


def test_the_policies_come_with_numba_whichever_is_imported_first() -> None:
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    probe = ("from numba.core.types.functions import Dispatcher; "
             "from numba.core import codegen, dispatcher, targetconfig; "
             "print(Dispatcher.get_call_type.__qualname__, "
             "codegen.CPUCodeLibrary._optimize_final_module.__qualname__, "
             "dispatcher._FunctionCompiler._customize_flags.__qualname__, "
             "targetconfig.TargetConfig.__eq__.__qualname__)")
    for first in ("import doa_daemon, sys; assert 'numba' not in sys.modules; import numba",
                  "import numba, doa_daemon"):
        out = subprocess.run([sys.executable, "-c", f"{first}; {probe}"], env=env,
                             capture_output=True, text=True, check=True).stdout.split()
        assert [name.split(".")[0] for name in out] == [
            "install_call_policy", "_install_callee_optimisation",
            "_install_wrapper_policy", "_install_fast_flag_equality"], (first, out)


def test_a_literal_argument_does_not_make_a_specialisation_per_value() -> None:
    import numba

    assert _numba_policy.install()

    def offset(x, k):
        return x + k

    def other_offset(x, k):
        return x + k

    ours = numba.njit(_in_package(offset))
    theirs = numba.njit(other_offset)         # not one of ours: Numba's default

    @numba.njit
    def caller(x):
        return ours(x, 3) + ours(x, 4) + theirs(x, 3) + theirs(x, 4)

    assert caller(1.0) == 4.0 + 5.0 + 4.0 + 5.0
    assert len(ours.signatures) == 1          # (float64, int64), once
    assert len(theirs.signatures) == 2        # Numba's default: one per literal


def test_a_callee_that_needs_the_literal_still_gets_it() -> None:
    import numba

    assert _numba_policy.install()

    def pick(t, k):
        return t[k]                           # a heterogeneous tuple: k must be known

    pick_j = numba.njit(_in_package(pick))

    @numba.njit
    def caller():
        return pick_j((1, 2.5), 1)

    assert caller() == 2.5


def _library(dispatcher):
    (cres,) = dispatcher.overloads.values()
    return cres.library


def test_a_callee_is_optimised_cheaply_and_the_kernel_python_calls_in_full() -> None:
    import numba

    assert _numba_policy.install()

    def norm2(v):
        s = 0.0
        for x in v:
            s += x * x
        return s

    def unit(v, out):
        n = np.sqrt(norm2_j(v))
        for i in range(v.shape[0]):
            out[i] = v[i] / n
        return n

    norm2_j = numba.njit(_in_package(norm2))
    unit_j = numba.njit(_in_package(unit))
    v = np.array([3.0, 4.0, 12.0])
    out = np.empty(3)
    assert unit_j(v, out) == 13.0
    np.testing.assert_allclose(out, v / 13.0, rtol=0, atol=0)
    # the callee's own library had the cheap pipeline, the caller's the full one ...
    assert getattr(_library(norm2_j), "doa_cheap_optimisation", False)
    assert not getattr(_library(unit_j), "doa_cheap_optimisation", False)
    # ... and the callee's own entry point (less optimised) computes the same
    assert norm2_j(v) == 169.0


def _wrappers(dispatcher, prefix):
    return [f.name for f in _library(dispatcher).get_defined_functions()
            if f.name.startswith(prefix)]


def test_our_functions_have_no_cfunc_wrapper_and_numbas_keep_theirs() -> None:
    import numba

    assert _numba_policy.install()

    def twice(x):
        return 2.0 * x

    def thrice(x):
        return 3.0 * x

    ours = numba.njit(_in_package(twice))
    theirs = numba.njit(thrice)
    assert ours(2.0) == 4.0 and theirs(2.0) == 6.0      # both still callable from Python
    assert _wrappers(ours, "cfunc.") == []
    assert len(_wrappers(theirs, "cfunc.")) == 1
    assert len(_wrappers(ours, "_ZN7cpython")) == 1      # called from Python: wrapped


def test_a_nested_compile_is_internal_until_python_calls_it() -> None:
    import numba

    assert _numba_policy.install()

    def halve(x):
        return 0.5 * x

    def quarter(x):
        return halve_j(halve_j(x))

    halve_j = numba.njit(_in_package(halve))
    quarter_j = numba.njit(_in_package(quarter))
    assert quarter_j(8.0) == 2.0
    # the callee was compiled for machine code only: no CPython wrapper, out of the
    # table Python calls go through, still there for jitted callers
    assert _wrappers(halve_j, "_ZN7cpython") == []
    (args,) = halve_j.overloads
    assert _numba_policy._is_internal(halve_j.overloads[args])
    # a Python call compiles it in full first (before the policy's guard, this call
    # jumped to a null wrapper: the interpreter died)
    assert halve_j(3.0) == 1.5
    assert len(_wrappers(halve_j, "_ZN7cpython")) == 1
    assert not _numba_policy._is_internal(halve_j.overloads[args])
    assert quarter_j(8.0) == 2.0                          # the caller is untouched


def test_a_group_compiled_cold_loads_whole_from_the_cache(tmp_path) -> None:
    """The parser's callees are internal (not cached): its kernels' cache files hold
    them, so a second process compiles nothing."""
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "DOA_NUMBA_CACHE_BASE": "",
           "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    code = ("import json; from doa_daemon.config import Config; "
            "from doa_daemon.compile import compile_events, _WARMERS\n"
            "with compile_events() as r: _WARMERS['parser'](Config())\n"
            "print(json.dumps([r.functions, r.kernels]))")
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr
    (cold_functions, cold_kernels), (warm_functions, warm_kernels) = (
        json.loads(run.stdout) for run in runs)
    assert cold_functions > len(cold_kernels) >= 2          # the kernels and their callees
    assert (warm_functions, warm_kernels) == (0, [])
    # one cache index per kernel Python called, none for the callees
    assert len(list(tmp_path.rglob("*.nbi"))) == len(set(cold_kernels))


_OPTIONS = {"boundscheck": st.booleans(), "fastmath": st.booleans(),
            "no_cfunc_wrapper": st.booleans(), "nrt": st.booleans(),
            "error_model": st.sampled_from(["python", "numpy"])}


@st.composite
def _flags(draw):
    from numba.core.compiler import Flags

    flags = Flags()
    for name in draw(st.lists(st.sampled_from(sorted(_OPTIONS)), unique=True)):
        setattr(flags, name, draw(_OPTIONS[name]))
    return flags


@settings(max_examples=300, deadline=None)
@given(_flags(), _flags())
def test_compile_options_compare_as_numba_compares_them(a, b) -> None:
    """Equal when every option's value (set or default) is equal; equal hashes then."""
    assert _numba_policy.install()
    assert (a == b) == (a.values() == b.values())
    if a == b:
        assert hash(a) == hash(b)
    assert hash(a) == hash(tuple(sorted(a.options)))     # Numba's own hash
