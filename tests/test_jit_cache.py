"""The first run on a fresh machine: the numba kernels (of2/jit.py) are compiled once, with
one line saying so, never inside a trial's timing; an unusable cache folder is named.

Each case is a fresh Python process with its own NUMBA_CACHE_DIR, so what it sees is what a
first run after install sees.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]

# A 0.05 s in-process trial; prints what of2.jit compiled and the trial's own wall time.
TRIAL = """
import json
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec
from of2 import jit
r = run_inprocess(TrialSpec(duration=0.05))
print(json.dumps({"compiled": jit.compiled, "trial_wall_s": r.wall_s}))
"""


def _run(code: str, cache: str) -> tuple[dict, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_a_cold_cache_is_compiled_once_said_once_and_kept_out_of_the_trials_timing(tmp_path):
    cache = tmp_path / "numba-cache"  # empty: it does not even exist yet
    first, err = _run(TRIAL, str(cache))
    assert err.count("compiling the numerical kernels for this machine") == 1, err
    assert str(cache) in err  # says where the cache is
    assert first["compiled"]["kernels"] > 0
    # compiled at import, before the trial's clock started: the 50-step trial took far less
    assert first["trial_wall_s"] < first["compiled"]["seconds"], first
    second, err2 = _run(TRIAL, str(cache))
    assert second["compiled"]["kernels"] == 0, second  # loaded from the cache
    assert "compiling the numerical kernels" not in err2
    print(f"\nFIGURE cold numba compile in a fresh process: {first['compiled']['kernels']} kernels, "
          f"{first['compiled']['seconds']:.1f} s of wall time; the trial itself {first['trial_wall_s'] * 1e3:.0f} ms")


def test_an_unwritable_numba_cache_folder_is_named(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    code = ("import json, services.controller.of2_equations; from of2 import jit; "
            "print(json.dumps({'compiled': jit.compiled}))")
    _, err = _run(code, str(blocker / "cache"))  # a folder inside a file: it cannot be made
    assert f"NUMBA_CACHE_DIR={blocker / 'cache'} cannot be written" in err, err
