"""How the per-joint arithmetic of the 1 kHz path is compiled: numba, at import, cached.

The sim's firmware tick (services/sim/firmware.py: limiter, PID, velocity filter and
guard, effort clips, the nominal gravity model), the SEA torque loop, the encoder
measurement, the finite-state checks and the joint effort (services/sim/physics.py), and
the OF² law's step (services/controller/of2_equations.py) are loops over the 7 joints written as
plain Python functions on float64 arrays and scalars. :func:`kernel` compiles such a
function with numba for the one signature it is called with. Compiled, a firmware tick is
one call of ~1 µs instead of ~20 numpy calls of 0.5–1.5 µs each on 7-element arrays
(docs/performance.md).

* **The same arithmetic.** No ``fastmath``: every operation is the IEEE double operation
  of the numpy code it replaced, in the same order, so the sim's results are bit-identical
  to it (docs/performance.md gives the state hashes). The one exception is the OF² law,
  whose matrix products numpy handed to BLAS (fused multiply-adds, its own order): the
  compiled sums differ from those in the last bits. ``error_model="numpy"``: a division by
  zero gives inf/nan as in numpy, not an exception (the callers check finiteness).
* **Compiled once, at import, cached on disk.** An explicit signature makes numba compile
  when the module is imported (never in the middle of a control tick), and ``cache=True``
  stores the machine code: in ``$NUMBA_CACHE_DIR`` if set, else in ``__pycache__`` beside
  the source when that is writable, else in ``~/.cache/numba``. A cold import compiles for
  ~3.5 s of CPU, once per source version and machine; afterwards the kernels load in
  milliseconds (importing numba itself still costs ~0.6 s of CPU, so the CLI imports the
  kernels only in the commands that run them: ``of2 --help``, ``status`` or ``estop`` do
  not). The first compile in a process says so in one line (:data:`FIRST_COMPILE_NOTICE`,
  a logging warning: on stderr for the CLI, in the log of a service); ``of2`` commands
  that start their own services compile in the CLI first (of2tools/deploy/local.py), so
  the services then load the kernels from the cache. Compiling happens at import, before
  any trial starts its clock, so it never counts in a trial's timing. The Docker image
  compiles at build time into ``NUMBA_CACHE_DIR=/opt/of2/numba-cache`` (Dockerfile). A
  ``NUMBA_CACHE_DIR`` that cannot be written is named in a warning (numba then caches
  beside the source or in ``~/.cache/numba``); with no writable cache location at all, the
  kernels are compiled without a cache (a warning says so) rather than the import failing.
* **Exact argument types.** A call takes numba's fast dispatch only when every argument's
  type matches the signature exactly; a read-only array (or another dtype or layout) would
  make numba search for a conversion on every call (~0.3 µs per argument, measured), so
  the signatures take writable float64 arrays and the callers copy anything else.
* **One implementation.** There is no numpy copy beside a kernel. With
  ``NUMBA_DISABLE_JIT=1`` (mutation testing, debugging) numba leaves each function as the
  Python it is written in, and the same code runs interpreted, ~50× slower.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

import numba
from numba import types

# Argument types of the kernels' signatures: writable float64 arrays. A call only takes the
# dispatcher's fast path when every argument's type matches the signature exactly; a
# read-only array (or another layout) makes numba search for a conversion on every call
# (~0.3 µs per argument, measured), so callers pass writable arrays (they copy read-only input).
F64, I64, BOOL = types.float64, types.int64, types.boolean
VEC = types.Array(types.float64, 1, "C")  # (7,) float64
MAT = types.Array(types.float64, 2, "C")  # (rows, 7) float64
VOID = types.void


_log = logging.getLogger(__name__)
_OPTIONS = {"error_model": "numpy"}

# Said once per process, at the first kernel that is not in the cache. The figure: all
# kernels of the sim and the controller compiled cold in one process on the shared 2-vCPU
# VM took 7.0 s of CPU (17.7 s of wall time at a load average of 12; docs/performance.md).
FIRST_COMPILE_NOTICE = ("compiling the numerical kernels for this machine (numba, once after install or an "
                        "upgrade: about 7 s of CPU, longer on a busy machine); later runs load them from the "
                        "cache in {cache}")
# What this process compiled (not loaded from the cache): count and wall seconds.
compiled = {"kernels": 0, "seconds": 0.0}
_said: set[str] = set()


def _say_once(key: str, text: str) -> None:
    if key not in _said:
        _said.add(key)
        _log.warning(text)


def _check_cache(dispatcher, seconds: float) -> None:
    """Count a compile, say so the first time; name an unusable NUMBA_CACHE_DIR."""
    stats = dispatcher.stats
    wanted = os.environ.get("NUMBA_CACHE_DIR")
    if wanted and not Path(stats.cache_path).is_relative_to(Path(wanted).absolute()):
        _say_once("dir", f"NUMBA_CACHE_DIR={wanted} cannot be written: numba caches the kernels in "
                  f"{stats.cache_path} instead (make the folder writable, or unset the variable)")
    if stats.cache_misses:
        compiled["kernels"] += 1
        compiled["seconds"] += seconds
        _say_once("compile", FIRST_COMPILE_NOTICE.format(cache=stats.cache_path))


def kernel(signature) -> Callable[[Callable], Callable]:
    """Decorator: compile a per-joint function for ``signature`` (a numba signature), cached.

    Applied as ``name = kernel(sig)(function)`` rather than as ``@kernel(sig)`` so that the
    plain function stays visible to tools that skip decorated functions (mutmut).
    """

    def compile_(function: Callable) -> Callable:
        t0 = time.perf_counter()
        try:
            d = numba.njit(signature, cache=True, **_OPTIONS)(function)
        except RuntimeError as exc:  # numba: "cannot cache function …: no locator available"
            if "cannot cache" not in str(exc):
                raise
            _log.warning("no writable numba cache location for %s (%s): compiling without a cache, "
                         "~3.5 s of CPU at every start; set NUMBA_CACHE_DIR to a writable folder",
                         function.__qualname__, exc)
            d = numba.njit(signature, cache=False, **_OPTIONS)(function)
            compiled["kernels"] += 1
            compiled["seconds"] += time.perf_counter() - t0
            return d
        if not isinstance(d, Callable) or not hasattr(d, "stats"):  # NUMBA_DISABLE_JIT: the plain function
            return d
        _check_cache(d, time.perf_counter() - t0)
        return d

    return compile_
