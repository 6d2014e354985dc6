"""How the sim's per-joint arithmetic is compiled: numba, ahead of the first step, cached.

The firmware tick (services/sim/firmware.py), the SEA torque loop, the encoder
measurement, the finite-state checks and the joint effort (services/sim/physics.py) are
loops over the 7 joints written as plain Python functions on float64 arrays and
scalars. :func:`kernel` compiles such a function with numba for the one signature the
sim calls it with. Compiled, a firmware tick is one call of ~1 µs instead of ~20 numpy
calls of 0.5–1.5 µs each on 7-element arrays (docs/performance.md, issue 13).

* **The same arithmetic.** No ``fastmath``: every operation is the IEEE double
  operation numpy performs, in the same order, so results are bit-identical to the
  numpy code these kernels replaced (docs/performance.md shows the hashes).
  ``error_model="numpy"``: a division by zero gives inf/nan as in numpy, not an
  exception (the callers check finiteness where it matters).
* **Compiled once, at import, cached on disk.** An explicit signature makes numba compile
  when the module is imported (not in the middle of the first control tick), and
  ``cache=True`` stores the machine code: in ``__pycache__`` beside the source when that
  is writable, else in ``$NUMBA_CACHE_DIR`` if set, else in ``~/.cache/numba``. A cold
  import compiles for a few seconds (CPU) once; afterwards it loads in milliseconds. The
  Docker image compiles at build time into ``NUMBA_CACHE_DIR=/opt/of2/numba-cache``
  (Dockerfile), so a container starts warm whatever its user.
* **One implementation.** There is no numpy copy beside a kernel. With
  ``NUMBA_DISABLE_JIT=1`` (mutation testing, debugging) numba leaves each function as the
  Python it is written in, and the same code runs interpreted, ~50× slower.
"""

from __future__ import annotations

from collections.abc import Callable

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


def kernel(signature) -> Callable[[Callable], Callable]:
    """Decorator: compile a per-joint function for ``signature`` (a numba signature), cached.

    Applied as ``name = kernel(sig)(function)`` rather than as ``@kernel(sig)`` where the
    plain function should stay visible to tools that skip decorated functions (mutmut).
    """
    return numba.njit(signature, cache=True, error_model="numpy", nogil=True)
