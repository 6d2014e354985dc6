"""Shared fixtures. The one service stack: ``stack``, the three services as OS processes
over real Zenoh on loopback (tests/kit.py :func:`service_stack`), one per test module.

A module that needs another stack parametrises it indirectly::

    @pytest.mark.parametrize("stack", [{"services": ("recorder",)}], indirect=True)

with the keyword arguments of :func:`tests.kit.service_stack` (``services``,
``extra_env``, ``prefix``). Service tests that need no process boundary construct the
service in-process on a :class:`of2.bus.Bus` instead (tests/test_controller_service.py).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from .kit import service_stack


def shared_dir() -> Path | None:
    """../shared beside the checkout (CI lays it there), or $OF2_SHARED."""
    env = os.environ.get("OF2_SHARED")
    cand = Path(env) if env else Path(__file__).resolve().parents[2] / "shared"
    return cand if cand.is_dir() else None


@pytest.fixture(scope="module")
def stack(request, tmp_path_factory):
    """``(local, bus, events, out)``: sim, controller and recorder as processes, a client
    Bus, an EventLog, the recorder's output folder."""
    kw = dict(getattr(request, "param", None) or {})
    kw.setdefault("prefix", request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_")[:16] or "stack")
    with service_stack(tmp_path_factory.mktemp(kw["prefix"]), **kw) as rig:
        yield rig


@pytest.fixture(autouse=True)
def _fresh_fast_checkers():
    """Under mutation testing only (mutmut sets MUTANT_UNDER_TEST): compile of2.fastcheck's
    checkers afresh for every test. of2.codec caches them, so without this the checker
    built by the first test would serve all others: mutmut would credit only that test
    with reaching the compiling code, run only it against a mutant of of2/fastcheck.py,
    and report hundreds of survivors that other tests kill (docs/testing.md)."""
    if os.environ.get("MUTANT_UNDER_TEST"):
        from of2 import codec

        codec._fast_checker.cache_clear()
    yield
