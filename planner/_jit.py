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
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

#: Environment variable that switches the compiled kernels off ("0").
ENV = "SKYCAST_JIT"

_numba: ModuleType | None
try:  # numba is a dependency; the pure path covers a machine where it cannot load
    import numba as _numba
except ImportError:  # pragma: no cover - exercised by SKYCAST_JIT=0 instead
    _numba = None

#: Whether numba imported at all (independent of the switch).
AVAILABLE = _numba is not None
_enabled = AVAILABLE and os.environ.get(ENV, "1").strip() != "0"

_timer: Any = None
if _numba is not None:
    from numba.core import event

    # numba's documented event API: the compiler lock is held while a kernel is loaded
    # from the cache or compiled (and while the CPU target is first set up for it).
    _event: Any = event
    _timer = _event.TimingListener()
    _event.register("numba:compiler_lock", _timer)
#: Whether cached kernels load without numba's full target set-up (:func:`_load_only_cache`);
#: ``SKYCAST_JIT_FAST_LOAD=0`` loads them numba's own way.
_FAST_LOAD = os.environ.get("SKYCAST_JIT_FAST_LOAD", "1").strip() != "0"
_prepared: set[str] = set()  # {"cpu"} once numba's CPU target is set up
#: Every kernel made by :func:`kernel`, by ``module.name`` (for :func:`preload`).
_KERNELS: dict[str, Any] = {}
_preloaded: set[str] = set()  # the names :func:`preload` has seen


def loading_seconds() -> float:
    """Seconds this process has spent loading or compiling kernels (0.0 without numba).

    Cumulative, in every thread: a caller takes the difference over what it times.
    """
    if _timer is None or not _timer.done:
        return 0.0
    return float(_timer.duration)


def prepare() -> float:
    """Set up what loading a cached kernel needs, once per process (numba's runtime for
    the arrays kernels allocate, its extension entry points); returns the seconds it
    took (0.0 when done or off).

    Called before a solve's clock starts; what is left (each kernel's own cache load,
    a few milliseconds) is counted by :func:`loading_seconds` as it happens.
    """
    if _prepared or not _enabled:
        return 0.0
    started = time.perf_counter()
    from numba.core import entrypoints
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.registry import cpu_target
    from numba.core.runtime import nrt

    with global_compiler_lock:  # as numba's own cache load does it (and timed by it)
        nrt.rtsys.initialize(cpu_target.target_context)
        # numba's typeof of the first array argument asks for np.ma.MaskedArray, which
        # imports numpy.ma (10-15 ms, outside numba's lock): here, off the clock.
        import numpy.ma  # noqa: F401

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
    if not todo:
        return
    from numba.core.registry import cpu_target

    codegen = cpu_target.target_context.codegen()
    for name in todo:
        _preloaded.add(name)
        dispatcher = _KERNELS.get(name)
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
    """Compile ``func`` with numba's nopython mode (lazily, cached on disk).

    Without numba the function is returned as it is (it would run as plain,
    slow Python; callers take their numpy twin instead, see :func:`enabled`).
    """
    if _numba is None:  # pragma: no cover
        return func
    try:
        compiled = _numba.njit(cache=True, nogil=True, error_model="numpy")(func)
        if _FAST_LOAD:
            compiled._cache = _load_only_cache(func)
    except RuntimeError:  # pragma: no cover - no writable cache location at all
        # numba refuses cache=True when neither the package's __pycache__ nor the
        # user's cache directory (NUMBA_CACHE_DIR) is writable: compile per process.
        compiled = _numba.njit(cache=False, nogil=True, error_model="numpy")(func)
    _KERNELS[f"{func.__module__}.{func.__name__}"] = compiled
    return cast(F, compiled)
