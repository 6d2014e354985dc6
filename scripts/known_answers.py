"""The project's known-answer trials and the held-arm check, as JSON on stdout.

Run by scripts/try-newest.sh with each venv's python (the pinned one and the newest):
the default OF² and factory-PID tracking trials (20 s, ω = 1, seed 0, lockstep) through
the in-process engine, which is bit-identical to the services' lockstep path
(docs/sweeps.md), and the held arm of tests/test_sim_physics.py's hold test, per actuator.
Every float is printed with repr(), so "identical" means to the last bit.

    python scripts/known_answers.py [--duration S]            # measure, JSON on stdout
    python scripts/known_answers.py report --constraints constraints.txt --newest FREEZE \
        --pinned-json A.json --newest-json B.json [--junit tests.xml] [--out FILE]

``report`` (scripts/try-newest.sh) compares two measurements and two sets of versions and
prints what changed as Markdown; it exits 1 when a number or a test changed.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from importlib.metadata import version
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the project's tree: tests/ holds the hold check


def trials(duration: float) -> dict:
    from of2tools.run.inprocess import run_inprocess
    from of2tools.run.trial import TrialSpec

    out = {}
    for controller in ("of2", "pid"):
        res = run_inprocess(TrialSpec(controller=controller, duration=duration))
        m = res.metrics
        out[f"tracking {controller} {duration:g} s"] = {
            "error_norm": repr(m["error_norm"]), "torque_controller": repr(m["torque_controller"]),
            "torque_total": repr(m["torque_total"]), "samples": int(m["samples"])}
    return out


def held_arm() -> dict:
    """The hold test's two measured quantities after 1.5 s of hold (tests/test_sim_physics.py)."""
    from tests.test_sim_physics import hold_measurement

    out = {}
    for actuator in ("sea", "rigid"):
        drift, speed = hold_measurement(actuator)
        out[actuator] = {"max_abs_drift_rad": [float(x) for x in drift], "max_abs_velocity_rad_s": [float(x) for x in speed]}
    return out


def _pins(path: Path) -> dict[str, str]:
    """{normalised name: version} of a requirements/freeze file's ``name==version`` lines."""
    out = {}
    for line in Path(path).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, ver = line.split("==", 1)
            out[name.strip().lower().replace("_", "-")] = ver.strip()
    return out


def _failed_tests(junit: Path | None) -> tuple[list[str], int]:
    """(ids of the failed or erroring tests, tests run) of a pytest --junitxml file."""
    import xml.etree.ElementTree as ET

    if junit is None or not Path(junit).is_file():
        return ["(no test report: the test run did not start)"], 0
    root = ET.parse(junit).getroot()
    failed, n = [], 0
    for case in root.iter("testcase"):
        n += 1
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}")
    return failed, n


def report(a: argparse.Namespace) -> int:
    old, new = json.loads(Path(a.pinned_json).read_text()), json.loads(Path(a.newest_json).read_text())
    pins, newest = _pins(a.constraints), _pins(a.newest)
    moved = sorted((n, pins[n], newest[n]) for n in pins.keys() & newest.keys() if pins[n] != newest[n])
    added, gone = sorted(newest.keys() - pins.keys()), sorted(pins.keys() - newest.keys())
    failed, n_tests = _failed_tests(a.junit)
    L = [f"# Newest releases against constraints.txt ({old['machine']}, {old['cpu']})", "",
         "## Versions that moved", ""]
    L += [f"- {n}: {o} → {v}" for n, o, v in moved] or ["- none"]
    if added:
        L.append("- new in the newest install: " + ", ".join(f"{n}=={newest[n]}" for n in added))
    if gone:
        L.append("- no longer installed: " + ", ".join(gone))
    L += ["", "## Known-answer trials (in-process, lockstep, seed 0)", "",
          "| trial | metric | pinned | newest | |", "|---|---|---|---|---|"]
    changed = False
    for name, m in old["trials"].items():
        for k, v in m.items():
            w = new["trials"].get(name, {}).get(k)
            same = v == w
            changed |= not same
            L.append(f"| {name} | {k} | {v} | {w} | {'identical' if same else 'CHANGED'} |")
    L += ["", "## Held arm (tests/test_sim_physics.py hold test: peaks over the last 0.5 s of 1.5 s)", "",
          "| actuator | max abs(q - held) rad pinned / newest | max abs(qdot) rad/s pinned / newest |",
          "|---|---|---|"]
    for act, m in old["hold"].items():
        n2 = new["hold"][act]
        L.append(f"| {act} | {max(m['max_abs_drift_rad']):.3e} / {max(n2['max_abs_drift_rad']):.3e} | "
                 f"{max(m['max_abs_velocity_rad_s']):.3e} / {max(n2['max_abs_velocity_rad_s']):.3e} |")
    L += ["", f"## Fast test subset in the newest venv ({n_tests} tests)", ""]
    L += [f"- FAILED {t}" for t in failed] or ["- all passed"]
    text = "\n".join(L) + "\n"
    print(text, end="")
    if a.out:
        Path(a.out).write_text(text)
    return 1 if changed or failed else 0


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "report":
        rp = argparse.ArgumentParser(prog="known_answers.py report", description="compare two measurements")
        for flag in ("--constraints", "--newest", "--pinned-json", "--newest-json"):
            rp.add_argument(flag, type=Path, required=True)
        rp.add_argument("--junit", type=Path)
        rp.add_argument("--out", type=Path)
        raise SystemExit(report(rp.parse_args(sys.argv[2:])))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="trial length (s); 20 = the README's first trial")
    a = ap.parse_args()
    versions = {d: version(d) for d in ("mujoco", "numpy", "numba", "llvmlite", "scipy", "eclipse-zenoh")}
    print(json.dumps({"machine": platform.machine(), "cpu": _cpu(), "versions": versions,
                      "trials": trials(a.duration), "hold": held_arm()}, indent=1))


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


if __name__ == "__main__":
    main()
