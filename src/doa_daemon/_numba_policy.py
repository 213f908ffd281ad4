"""How Numba compiles our kernels: the same machine code's meaning, in far less time.

A cold start compiles every kernel (:mod:`doa_daemon.compile`): some 130 functions,
which Numba 0.68 took 48 s of CPU to compile on the benchmarks' 2-core VM. Most of
that is not our code's fault but Numba's per-function routine, and four changes
to that routine, installed here the moment Numba is imported
(:func:`doa_daemon._numba_cache.configure`), bring it to 32 s
(``doa-daemon compile --jobs 1``: 47.7 s before, 32.2 s after). None changes what
a kernel computes; items 1 and 3 touch only functions of ours, item 2 every
nested compile (Numba's own overloads' too), item 4 Numba itself; each is tested in
``tests/test_numba_policy.py``. The hot path got faster, not slower
(``doa-daemon bench --throws 20``, t_end mean: 22.9-23.7 us before, 21.6-22.0 us
after: the callees are optimised once, inside their callers).

1. **Calls are typed by the arguments' types, not their values**
   (:func:`install_call_policy`): a constant argument no longer makes one
   specialisation of the callee per value.
2. **A callee's own library gets the cheap optimisation only**
   (:func:`_install_callee_optimisation`). Numba compiles a callee as a library of
   its own, links a copy of it into every caller and optimises the caller's whole
   module (every callee inlined or linked in) with the full ``-O3`` pipeline. A
   callee's *own* module, though, was also given that full pipeline, so a kernel
   four calls deep was optimised in full five times. Here a library compiled
   because another kernel called it (a nested compile) gets Numba's cheap module
   pipeline, the one Numba itself runs before its full one; the kernel that Python
   calls gets the full pipeline over everything, once. The callee's own entry
   point, used only if Python calls it directly, is then less optimised, never
   different. The tracker's group alone: 23 s to 18 s.
3. **No wrappers nobody calls** (:func:`_install_wrapper_policy`). Numba builds,
   optimises and machine-codes two wrappers beside every function: a ``cfunc``
   one, for passing the function as a first-class value (no kernel of ours does),
   and a CPython one, for calls from Python. Our functions get no ``cfunc``
   wrapper; and a function compiled because another kernel called it (a nested
   compile) gets no CPython wrapper either and no cache file of its own: it is
   entered only from machine code, and its code is linked into its caller's
   library, which is cached whole (a warm start loads the caller alone). Such an
   *internal* overload stays where jitted callers find it
   (``Dispatcher.overloads``) but out of the table Python calls are dispatched
   through, so a Python call never reaches it: if Python does call that function
   (tests do), the dispatcher first drops the internal overload and compiles the
   function in full, as Numba would have from the start.
4. **Numba's compile options compare without being rebuilt**
   (:func:`_install_fast_flag_equality`):
   every resolution of an overloaded function (``np.sqrt``, ``min``, ...) looks
   up a cache keyed by the compile options, whose ``__hash__`` and ``__eq__``
   rebuilt a dict of all ~30 options each time: some 50,000 times per group.
   Equality is now decided from the explicitly set options when they match (the
   common case) and as before otherwise; the hash is Numba's own (that of the
   sorted option *names*, so one value per class), computed once per class.

Everything here targets Numba's internals as of 0.68; each step checks that the
hook it needs exists and, if not, leaves Numba as it is (slower, still correct).
"""

from __future__ import annotations

__all__ = ["install", "install_call_policy", "is_ours"]

_PACKAGE_PREFIX = "doa_daemon."
_installed: set[str] = set()


def is_ours(py_func) -> bool:
    """Whether a Python function is one of this package's kernels."""
    module = getattr(py_func, "__module__", None) or ""
    return module.startswith(_PACKAGE_PREFIX)


def install() -> bool:
    """Install every policy (idempotent); True when all are in place."""
    steps = (install_call_policy, _install_depth_counter, _install_callee_optimisation,
             _install_wrapper_policy, _install_fast_flag_equality)
    return all([step() for step in steps])


def install_call_policy() -> bool:
    """Type a kernel's calls to our other kernels by the arguments' types, not values.

    Numba types a constant argument as a literal (``Literal[int](3)``) and, by
    default, compiles the callee once per distinct constant: the parser's header
    helpers were compiled four times each, its point decoder twice (24 instead
    of 44 functions for the parser). Here a call from one of our kernels to
    another is first typed with the literals widened to their types
    (``types.unliteral``); only a callee that cannot compile that way (it needs
    the constant, e.g. as a tuple index) gets the literal, as before. The machine
    code computes the same values either way. Numba's own functions are not
    affected. Returns False, and changes nothing, on a Numba without the hook.
    """
    if "call" in _installed:
        return True
    try:
        from numba.core import errors, types
        from numba.core.types.functions import Dispatcher
    except ImportError:
        return False
    original = getattr(Dispatcher, "get_call_type", None)
    if original is None:
        return False

    def get_call_type(self, context, args, kws):
        if is_ours(self.dispatcher.py_func):
            plain = tuple(types.unliteral(a) for a in args)
            plain_kws = {k: types.unliteral(v) for k, v in kws.items()}
            if plain != tuple(args) or plain_kws != kws:
                try:
                    return original(self, context, plain, plain_kws)
                except errors.TypingError:
                    pass
        return original(self, context, args, kws)

    Dispatcher.get_call_type = get_call_type
    _installed.add("call")
    return True


class _CompileDepth:
    """How many dispatcher compilations are in progress (Numba compiles under one
    global lock, so one counter serves every thread)."""

    depth = 0


def _install_depth_counter() -> bool:
    """Keep :class:`_CompileDepth` from Numba's compile events (items 2 and 3 need it)."""
    if "depth" in _installed:
        return True
    try:
        from numba.core import event
    except ImportError:
        return False

    class _Depth(event.Listener):
        def on_start(self, ev) -> None:
            _CompileDepth.depth += 1

        def on_end(self, ev) -> None:
            _CompileDepth.depth -= 1

    event.register("numba:compile", _Depth())
    _installed.add("depth")
    return True


def _install_callee_optimisation() -> bool:
    """Libraries of nested compiles get Numba's cheap module pipeline (item 2 above)."""
    if "callee" in _installed:
        return True
    try:
        from numba.core import codegen
    except ImportError:
        return False
    library_class = getattr(codegen, "CPUCodeLibrary", None)
    full = getattr(library_class, "_optimize_final_module", None)
    if (full is None or not hasattr(codegen.CPUCodegen, "_module_pass_manager")
            or "depth" not in _installed):
        return False

    def optimize_final_module(self) -> None:
        if _CompileDepth.depth <= 1:      # what Python calls: the full pipeline, as ever
            full(self)
            return
        codegen_ = self._codegen
        cheap, builder = codegen_._module_pass_manager(
            loop_vectorize=codegen_._loopvect, slp_vectorize=False,
            opt=codegen_._opt_level, cost="cheap")
        cheap.run(self._final_module, builder)
        self.doa_cheap_optimisation = True

    library_class._optimize_final_module = optimize_final_module
    _installed.add("callee")
    return True


def _is_internal(cres) -> bool:
    """Whether a compile result has no CPython wrapper (a nested compile of ours)."""
    fndesc = getattr(cres, "fndesc", None)
    if fndesc is None or getattr(cres, "objectmode", False):
        return False
    return cres.library.get_pointer_to_function(fndesc.llvm_cpython_wrapper_name) == 0


def _install_wrapper_policy() -> bool:
    """No ``cfunc`` wrapper for ours; no CPython wrapper nor cache file for a nested
    compile of ours, kept out of Python's reach (item 3)."""
    if "wrappers" in _installed:
        return True
    try:
        from numba.core import caching, dispatcher, sigutils
        from numba.core.compiler_lock import global_compiler_lock
    except ImportError:
        return False
    compiler_class = getattr(dispatcher, "_FunctionCompiler", None)
    customise = getattr(compiler_class, "_customize_flags", None)
    dispatcher_class = dispatcher.Dispatcher
    add_overload = getattr(dispatcher_class, "add_overload", None)
    compile_ = getattr(dispatcher_class, "compile", None)
    save_overload = getattr(caching.Cache, "save_overload", None)
    if None in (customise, add_overload, compile_, save_overload) or "depth" not in _installed:
        return False

    def customize_flags(self, flags):
        flags = customise(self, flags)
        if is_ours(self.py_func):
            flags.no_cfunc_wrapper = True
            if _CompileDepth.depth > 1:        # a jitted caller asked for it
                flags.no_cpython_wrapper = True
        return flags

    def add_internal_overload(self, cres):
        if _is_internal(cres):
            self.overloads[tuple(cres.signature.args)] = cres   # for jitted callers only
        else:
            add_overload(self, cres)

    def compile_for_python(self, sig):
        # The lock first: another thread's compile then is over, and depth 0 means
        # the request comes from Python, which will call the result.
        with global_compiler_lock:
            if _CompileDepth.depth == 0:
                args, _ = sigutils.normalize_signature(sig)
                existing = self.overloads.get(tuple(args))
                if existing is not None and _is_internal(existing):
                    del self.overloads[tuple(args)]
            return compile_(self, sig)

    def save_unless_internal(self, sig, data):
        if not _is_internal(data):
            save_overload(self, sig, data)

    compiler_class._customize_flags = customize_flags
    dispatcher_class.add_overload = add_internal_overload
    dispatcher_class.compile = compile_for_python
    caching.Cache.save_overload = save_unless_internal
    _installed.add("wrappers")
    return True


def _install_fast_flag_equality() -> bool:
    """Compile options compare by their set values first (item 4)."""
    if "flags" in _installed:
        return True
    try:
        from numba.core import targetconfig
    except ImportError:
        return False
    config_class = getattr(targetconfig, "TargetConfig", None)
    if config_class is None or "_values" not in getattr(config_class, "__slots__", ()):
        return False
    slow_eq = config_class.__eq__

    def __eq__(self, other):
        if isinstance(other, config_class) and type(self) is type(other) \
                and self._values == other._values:
            return True
        return slow_eq(self, other)

    hashes: dict[type, int] = {}

    def __hash__(self):
        # Numba's hash was that of the sorted option names, one value per class.
        cls = type(self)
        if cls not in hashes:
            hashes[cls] = hash(tuple(sorted(self.options)))
        return hashes[cls]

    config_class.__eq__ = __eq__
    config_class.__hash__ = __hash__
    _installed.add("flags")
    return True
