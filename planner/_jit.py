"""Compiled kernels: numba where it is installed and not switched off (issue 11).

The planner's hot loops are small: a few hundred candidate points, a dozen
users, a handful of groups.  At that size numpy spends most of its time in
per-call overhead, so a loop compiled once does the same arithmetic several
times faster.  Every kernel keeps a numpy twin, the *pure path*, which stays
the reference: the tests run both on the same inputs and compare them, and
``SKYCAST_JIT=0`` (or numba missing) makes the planner use the pure path only.

Usage, in a planner module::

    from planner import _jit

    @_jit.kernel
    def _best_within_loop(...): ...      # plain loops over arrays, nopython mode

    def best_within(...):
        if _jit.enabled():
            return _best_within_loop(...)
        ...                              # the numpy twin

Kernels compile lazily on first call and are cached on disk (numba's
``cache=True``: beside the source, or in the user's cache directory where the
package is read-only), so only a machine's first call pays the compilation.
:func:`planner.warmup.warm_up` plans a small problem with every method, which compiles (or
loads) every kernel with the argument types the planner really uses; the
service calls it in every process before it reports ready, so that no request
and no live-flight decision waits for the compiler.

This module is a leaf of the import graph (it imports no other planner
module), so that every kernel module can import it; what exercises the
kernels sits above them, in :mod:`planner.warmup`.

Loading is not solving (issue 22): in a fresh process the first call of each kernel
loads its machine code from the cache (or compiles it), and the first of all sets up
numba's CPU target.  :func:`prepare` does the set-up before a solve's clock starts
(:func:`preload` loads the kernels a plain ``global`` plan calls there too), and
:func:`loading_seconds` counts every second spent in numba's compiler (numba's own
event timer on its compiler lock: cache loads and compilations, in any thread), so
that :func:`planner.plan.plan` reports it apart from ``solve_time_s``.

Kernels are compiled without ``fastmath``: IEEE arithmetic as numpy does it,
so that a kernel differs from its twin only by the order of additions.

The C extension (issue 22): the kernels a plain ``global`` plan calls also exist in
:mod:`planner._native`, built at install from ``planner/_native.pyx`` (the same loops,
the same floats to the bit).  :func:`kernel` returns a :class:`Kernel`, which calls the
C function where there is one and numba's dispatcher otherwise; numba is imported only
when a kernel without a C version is first needed (:func:`_materialise`, which makes
every dispatcher at once), so a plain ``global`` plan never imports it.  Dispatch: the
C extension if it imported (and ``SKYCAST_JIT_NATIVE`` is not ``0``), else numba, else
(``SKYCAST_JIT=0`` or numba missing: :func:`enabled` false) the numpy twins.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

#: Environment variable that switches the compiled kernels off ("0").
ENV = "SKYCAST_JIT"

#: Environment variable that switches the C extension off ("0"): the numba kernels then
#: serve every call (for comparisons and benchmarks; the results are the same).
NATIVE_ENV = "SKYCAST_JIT_NATIVE"

#: Whether numba is installed (found, not imported: importing it costs a fresh process
#: about 0.25 s, which a plan served by the C extension does not pay).
AVAILABLE = importlib.util.find_spec("numba") is not None
_enabled = AVAILABLE and os.environ.get(ENV, "1").strip() != "0"

_native_kernels: dict[str, Callable[..., Any]] = {}
if os.environ.get(NATIVE_ENV, "1").strip() != "0":
    try:  # built at install from planner/_native.pyx where a C compiler was found
        # By name: the module imports only numpy (a leaf below this one), and the import
        # graph's linter, which reads Python sources, would see ``from planner import``.
        _native: Any = importlib.import_module("planner._native")
        _native_kernels = dict(_native.KERNELS)
    except ImportError:  # pragma: no cover - no compiler at install: numba serves them all
        pass
#: Whether the C extension imported (and is not switched off by ``SKYCAST_JIT_NATIVE=0``).
NATIVE = bool(_native_kernels)
_native_on = NATIVE


class _Numba:
    """numba, once a kernel needs it (:func:`_materialise`), and what loading it cost."""

    module: Any = None
    ready = False  # every registered kernel has its dispatcher
    lock = threading.Lock()  # two threads' first kernel calls materialise once
    timer: Any = None  # numba's TimingListener on its compiler lock
    materialise_s = 0.0  # seconds spent importing numba and making its dispatchers


#: Whether cached kernels load without numba's full target set-up (:func:`_load_only_cache`);
#: ``SKYCAST_JIT_FAST_LOAD=0`` loads them numba's own way.
_FAST_LOAD = os.environ.get("SKYCAST_JIT_FAST_LOAD", "1").strip() != "0"
#: "cpu" once numba's CPU target is set up, "native" once a plan served by the C
#: extension had its (smaller) set-up.
_prepared: set[str] = set()
_preloaded: set[str] = set()  # the names :func:`preload` has seen


class Kernel:
    """A kernel as the planner calls it: the C extension's function where there is one,
    else numba's dispatcher, made (with every other kernel's) on the first call.

    Callers hold this object (``from planner._slot_kernels import scorer_parts``), so a
    switch (:func:`set_native`, or numba materialising) changes what it calls for all of
    them.  The numba dispatcher is :func:`compiled`; the plain function ``py_func``.
    """

    def __init__(self, func: Callable[..., Any]) -> None:
        self.py_func = func
        self.name = f"{func.__module__}.{func.__name__}"
        self.native = _native_kernels.get(self.name)
        self.dispatcher: Any = None
        self.impl: Callable[..., Any] = self._first_call
        self.__name__ = func.__name__
        self.__qualname__ = func.__qualname__
        self.__module__ = func.__module__
        self.__doc__ = func.__doc__
        self.__wrapped__ = func
        self._route()

    def __call__(self, *args: Any) -> Any:
        return self.impl(*args)

    def __repr__(self) -> str:
        return f"<planner kernel {self.name} ({self.path})>"

    @property
    def path(self) -> str:
        """``"C extension"``, ``"numba"`` or ``"numba (not loaded yet)"``: what a call runs."""
        if self.native is not None and _native_on:
            return "C extension"
        return "numba" if self.dispatcher is not None else "numba (not loaded yet)"

    def _route(self) -> None:
        if self.native is not None and _native_on:
            self.impl = self.native
        elif self.dispatcher is not None:
            self.impl = self.dispatcher
        else:
            self.impl = self._first_call

    def _first_call(self, *args: Any) -> Any:
        _materialise()
        return self.impl(*args)


#: Every kernel made by :func:`kernel`, by ``module.name`` (for :func:`preload`).
_KERNELS: dict[str, Kernel] = {}


def _materialise() -> None:
    """Import numba and make every registered kernel's dispatcher at once (issue 22).

    Kernels call one another inside nopython code by their module globals, so each
    module's global is rebound to its dispatcher before any of them compiles; the
    kernels the C extension serves keep their :class:`Kernel` there (no numba kernel
    calls them: :func:`_check_callers`), so that module-level callers keep the C path.
    Timed into :func:`loading_seconds`.
    """
    if _Numba.ready:
        return
    if not AVAILABLE:  # pragma: no cover - callers take the numpy twins
        raise RuntimeError("numba is not installed: the compiled kernels are unavailable")
    with _Numba.lock:
        if not _Numba.ready:
            _make_dispatchers()


def _make_dispatchers() -> None:
    """:func:`_materialise`'s work, under its lock."""
    started = time.perf_counter()
    import numba
    from numba.core import event

    _Numba.module = numba
    _check_callers()
    for entry in _KERNELS.values():
        _make_dispatcher(entry)
    # A kernel may call another module's kernel by the name it imported it as.
    for name, module in list(sys.modules.items()):
        if name.startswith("planner.") and module is not None:
            for key, held in list(vars(module).items()):
                if isinstance(held, Kernel) and held.native is None:
                    setattr(module, key, held.dispatcher)
    # numba's documented event API: the compiler lock is held while a kernel is loaded
    # from the cache or compiled (and while the CPU target is first set up for it).
    # Registered last, so that nothing above counts twice.
    _event: Any = event
    _Numba.timer = _event.TimingListener()
    _event.register("numba:compiler_lock", _Numba.timer)
    _Numba.materialise_s += time.perf_counter() - started
    _Numba.ready = True


def _make_dispatcher(entry: Kernel) -> None:
    func = entry.py_func
    try:
        compiled = _Numba.module.njit(cache=True, nogil=True, error_model="numpy")(func)
        if _FAST_LOAD:
            compiled._cache = _load_only_cache(func)
    except RuntimeError:  # pragma: no cover - no writable cache location at all
        # numba refuses cache=True when neither the package's __pycache__ nor the
        # user's cache directory (NUMBA_CACHE_DIR) is writable: compile per process.
        compiled = _Numba.module.njit(cache=False, nogil=True, error_model="numpy")(func)
    entry.dispatcher = compiled
    if entry.native is None:
        setattr(sys.modules[func.__module__], func.__name__, compiled)
    entry._route()


def _check_callers() -> None:
    """Fail loudly where a numba kernel calls one the C extension serves (its module
    global stays the :class:`Kernel`, which nopython code cannot call)."""
    for entry in _KERNELS.values():
        for called in entry.py_func.__code__.co_names:
            held = entry.py_func.__globals__.get(called)
            if isinstance(held, Kernel) and held.native is not None:  # pragma: no cover
                raise RuntimeError(f"{entry.name} calls {held.name}, a C kernel")


def loaded() -> bool:
    """Whether this process has imported numba for its kernels (:func:`_materialise`)."""
    return _Numba.ready


def loading_seconds() -> float:
    """Seconds this process has spent loading or compiling kernels (0.0 while every
    kernel called was the C extension's: loading that is the package's import).

    Importing numba and making its dispatchers counts, then numba's own compiler-lock
    time (cache loads and compilations). Cumulative, in every thread: a caller takes the
    difference over what it times.
    """
    timer = _Numba.timer
    if timer is None or not timer.done:
        return _Numba.materialise_s
    return _Numba.materialise_s + float(timer.duration)


def served_natively(names: Iterable[str]) -> bool:
    """Whether every named kernel (``module.name``) runs the C extension now."""
    return _native_on and all(
        name in _KERNELS and _KERNELS[name].native is not None for name in names
    )


def path(names: Iterable[str] | None = None) -> str:
    """The kernel path the named kernels (all by default) take now: ``"C extension"``,
    ``"numba"``, ``"C extension + numba"`` (some of each) or ``"numpy"`` (switched off)."""
    if not _enabled:
        return "numpy"
    entries = [_KERNELS[n] for n in names if n in _KERNELS] if names else _KERNELS.values()
    paths = {"C extension" if e.path == "C extension" else "numba" for e in entries}
    return " + ".join(sorted(paths)) or "numba"


def compiled(kernel: Any) -> Any:
    """numba's dispatcher of ``kernel`` (materialising numba if needed): for tests that
    compare the C extension with numba."""
    _materialise()
    if isinstance(kernel, Kernel):
        return _KERNELS[kernel.name].dispatcher
    held = [e for e in _KERNELS.values() if e.dispatcher is kernel]  # a module's global
    if not held:
        raise TypeError(f"{kernel!r} is not a planner kernel")
    return kernel


def set_native(on: bool) -> bool:
    """Let the C extension serve its kernels (or numba all of them); returns the previous
    setting.  Switching on where the extension did not import raises ``RuntimeError``."""
    global _native_on
    if on and not NATIVE:
        raise RuntimeError("planner._native (the C kernels) did not import")
    previous, _native_on = _native_on, on
    for entry in _KERNELS.values():
        entry._route()
    return previous


@contextmanager
def native_switched(on: bool) -> Iterator[None]:
    """The C extension on (or off) for the duration of a ``with`` block."""
    previous = set_native(on)
    try:
        yield
    finally:
        set_native(previous)


def prepare(names: Iterable[str] | None = None) -> float:
    """Set up what loading a cached kernel needs, once per process (numba's runtime for
    the arrays kernels allocate, its extension entry points); returns the seconds it
    took (0.0 when done or off).

    Called before a solve's clock starts; what is left (each kernel's own cache load,
    a few milliseconds) is counted by :func:`loading_seconds` as it happens.  With
    ``names`` (the kernels the solve calls) all served by the C extension, numba is left
    unimported: only numpy.ma is imported (which np.unique imports on first use).
    """
    if "cpu" in _prepared or not _enabled:
        return 0.0
    native = names is not None and served_natively(names)
    if native and "native" in _prepared:
        return 0.0
    started = time.perf_counter()
    # numba's typeof of the first array argument asks for np.ma.MaskedArray, and so does
    # np.unique (which the lattice calls): either imports numpy.ma on first use (10-20 ms
    # of module loading): here, off the clock, on either path.
    import numpy.ma  # noqa: F401

    if native:  # nothing else: numba stays unimported
        _prepared.add("native")
        return time.perf_counter() - started
    _materialise()
    from numba.core import entrypoints
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.registry import cpu_target
    from numba.core.runtime import nrt

    with global_compiler_lock:  # as numba's own cache load does it (and timed by it)
        nrt.rtsys.initialize(cpu_target.target_context)
        # A kernel's first call scans every installed distribution for numba extensions
        # (importlib.metadata), before numba takes its lock: done here, off the clock.
        entrypoints.init_all()  # type: ignore[no-untyped-call]
    _prepared.add("cpu")
    return time.perf_counter() - started


@contextmanager
def _quiet_llvm_lock() -> Iterator[None]:
    """llvmlite's lock without numba's callbacks for the duration (issue 22).

    numba registers a pair of callbacks on llvmlite's lock that broadcast a
    ``numba:llvm_lock`` event on every LLVM C-API call: reading a cached library's
    symbols makes about 3000 such calls, and the events cost about a tenth of a first
    plan's kernel loading.  The event only feeds numba's own compile-time statistics;
    the loading is timed anyway, by the compiler lock's event (:func:`loading_seconds`).
    Held under numba's compiler lock, so no other compilation runs meanwhile.
    """
    from llvmlite.binding import ffi  # type: ignore[import-untyped]

    lock: Any = getattr(ffi.lib, "_lock", None)  # llvmlite's _LLVMLock
    callbacks = list(getattr(lock, "_cblist", ()))  # its (acquire, release) pairs
    for pair in callbacks:
        ffi.unregister_lock_callback(*pair)
    try:
        yield
    finally:
        for pair in callbacks:
            ffi.register_lock_callback(*pair)


def preload(names: Iterable[str]) -> None:
    """Load the named kernels' cached machine code now, before a solve's clock (issue 22).

    ``names`` are ``module.name`` of kernels (as :func:`kernel` registers them) that the
    solve about to start calls; each loads every signature its cache holds for this
    machine and this source (numba's own index key), under numba's compiler lock, so
    that the time counts in :func:`loading_seconds`.  A kernel loaded on first call
    instead costs the solve a few milliseconds besides its (subtracted) loading: its
    loading evicts the solve's working set from the CPU caches.  Each name is tried once
    per process; a name with nothing cached (an empty or read-only cache, a kernel not
    compiled yet) is left to load or compile on first call, counted apart as before.
    """
    if not _enabled:
        return
    todo = [name for name in names if name not in _preloaded]
    todo = [name for name in todo if not served_natively([name])]
    if not todo:
        return
    _materialise()
    from numba.core.registry import cpu_target

    codegen = cpu_target.target_context.codegen()
    for name in todo:
        _preloaded.add(name)
        entry = _KERNELS.get(name)
        dispatcher = None if entry is None else entry.dispatcher
        cache = getattr(dispatcher, "_cache", None)
        index_file = getattr(cache, "_cache_file", None)  # absent where nothing caches
        if dispatcher is None or index_file is None or dispatcher.overloads:
            continue
        for key in index_file._load_index():
            if cache._index_key(key[0], codegen) == key:  # type: ignore[union-attr]
                dispatcher.compile(key[0])


def _load_only_cache(func: Callable[..., Any]) -> Any:
    """numba's cache of ``func``, loading without the target's full set-up (issue 22).

    numba's :meth:`~numba.core.caching.Cache.load_overload` first *refreshes* the CPU
    target: it imports and installs every typing and lowering registry numba has (its
    ``np.linalg`` pulls in scipy.linalg, its cffi support pycparser), about 0.3 s of an
    idle fresh process and most of a first plan's kernel loading, though machine code
    loaded from the cache needs none of it: only numba's runtime (NRT, for the arrays a
    kernel allocates), which :func:`prepare` starts.  This cache loads the same files the
    same way and refreshes the target only on a miss, before numba compiles (its
    compiler refreshes again itself).  The loaded code is the cached code: the same
    results to the bit (``tests/planner/test_cold_start.py`` compares).
    """
    from numba.core.caching import FunctionCache
    from numba.core.runtime import nrt

    class LoadOnlyCache(FunctionCache):
        def load_overload(self, sig: Any, target_context: Any) -> Any:
            nrt.rtsys.initialize(target_context)
            with _quiet_llvm_lock():
                data = self._load_overload(sig, target_context)  # type: ignore[no-untyped-call]
            if data is None:  # a miss: numba compiles next, from a refreshed target
                target_context.refresh()
            return data

    return LoadOnlyCache(func)  # type: ignore[no-untyped-call]


def enabled() -> bool:
    """Whether the planner uses its compiled kernels now (see :func:`set_enabled`)."""
    return _enabled


def set_enabled(on: bool) -> bool:
    """Switch the kernels on or off in this process; returns the previous setting.

    For tests and benchmarks that compare the two paths in one process.
    Switching on where numba is missing raises ``RuntimeError``.
    """
    global _enabled
    if on and not AVAILABLE:
        raise RuntimeError("numba is not installed: the compiled kernels are unavailable")
    previous, _enabled = _enabled, on
    return previous


@contextmanager
def switched(on: bool) -> Iterator[None]:
    """The kernels on (or off) for the duration of a ``with`` block (see :func:`set_enabled`)."""
    previous = set_enabled(on)
    try:
        yield
    finally:
        set_enabled(previous)


def kernel(func: F) -> F:
    """Register ``func`` as a kernel: the C extension's function of the same name where
    there is one, else numba's nopython mode (made lazily, cached on disk).

    Without numba the :class:`Kernel` still stands for it (callers take their numpy twin
    instead, see :func:`enabled`).
    """
    entry = Kernel(func)
    _KERNELS[entry.name] = entry
    if _Numba.ready:  # a kernel module imported after numba was materialised
        _make_dispatcher(entry)
        if entry.native is None:
            # The name this returns is the module's global, which the module's other
            # kernels call in nopython code: the dispatcher, as _make_dispatchers binds
            # the globals of the modules imported before (a Kernel there cannot be typed).
            return cast(F, entry.dispatcher)
    return cast(F, entry)
