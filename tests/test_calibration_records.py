"""The committed calibration records: each plan's lock is the plan file as committed, the
result names that lock, and the plan was committed before the run declared it."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from datetime import datetime
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORDS = [("damping-priors", "examples/calibrate-damping.toml")]


@pytest.mark.parametrize("name, plan", RECORDS)
def test_the_lock_is_the_committed_plan_and_the_result_names_it(name, plan):
    lock = json.loads((ROOT / "docs" / "data" / f"calibration-{name}.plan.lock.json").read_text())
    cal = json.loads((ROOT / "docs" / "data" / f"calibration-{name}.json").read_text())
    text = (ROOT / plan).read_text()
    assert lock["text"] == text and lock["sha256"] == hashlib.sha256(text.encode()).hexdigest()
    assert cal["plan_sha256"] == lock["sha256"] and cal["plan"] == lock["plan"] == name


@pytest.mark.parametrize("name, plan", RECORDS)
def test_the_plan_was_committed_before_it_ran(name, plan):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the commit order cannot be read")
    lock = json.loads((ROOT / "docs" / "data" / f"calibration-{name}.plan.lock.json").read_text())
    declared = datetime.strptime(lock["declared_at"], "%Y-%m-%dT%H:%M:%S%z")
    # the commit that gave the plan file its current text
    out = subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%cI", "--", plan],
                         capture_output=True, text=True, check=True).stdout.strip()
    committed = datetime.fromisoformat(out)
    assert committed <= declared, f"{plan} committed at {committed}, its run declared at {declared}"
