"""Installs are pinned: every way in (the README's commands, .ci/run, the Docker image) uses
constraints.txt, which pins every dependency exactly, and the suite runs on those pins.

What the pins promise, and how to upgrade them: docs/reproducibility.md.
"""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = "pip install -c constraints.txt -e '.[test]'"
# The packages that compute a trial's numbers: a different release changes them (docs/reproducibility.md).
PHYSICS = ("mujoco", "mujoco-core", "numpy", "numba", "llvmlite")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _pins() -> dict[str, str]:
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, ver = line.partition("==")
            assert sep and ver.strip(), f"constraints.txt: {line!r} is not pinned exactly (name==version)"
            out[_norm(name)] = ver.strip()
    return out


def _readme_setup_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up on a fresh machine", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)\n```", section, re.S)


def test_the_readmes_two_setup_commands_install_with_the_constraints():
    cmds = _readme_setup_commands()
    assert len(cmds) == 2, cmds
    for cmd in cmds:
        assert "\n" not in cmd.strip(), f"a set-up command is one line: {cmd!r}"
        assert cmd.startswith("python3 -m venv .venv && .venv/bin/" + INSTALL + " && "), cmd


def test_ci_runs_the_readmes_test_command_verbatim_and_installs_pinned():
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmd = _readme_setup_commands()[1]
    assert test_cmd in ci.splitlines()
    installs = [line for line in ci.splitlines() if "pip install" in line and not line.lstrip().startswith("#")]
    assert installs and all("-c constraints.txt" in line for line in installs), installs


def test_the_docker_image_installs_with_the_constraints():
    docker = (ROOT / "Dockerfile").read_text()
    copy = next(line for line in docker.splitlines() if line.startswith("COPY pyproject.toml"))
    assert "constraints.txt" in copy.split()
    assert "pip install -c /tmp/pip-build/constraints.txt -r /tmp/requirements.txt" in docker
    assert "constraints.txt" not in (ROOT / ".dockerignore").read_text().split("\n", 2)[-1]


def test_constraints_pin_every_dependency_of_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = project["dependencies"] + project["optional-dependencies"]["test"]
    names = {_norm(re.match(r"[A-Za-z0-9_.\-]+", req).group(0)) for req in wanted}
    missing = sorted(names - _pins().keys())
    assert not missing, f"constraints.txt does not pin {missing}: run scripts/update-constraints.sh"


@pytest.mark.parametrize("dist", PHYSICS)
def test_the_suite_runs_on_the_pinned_physics(dist):
    pinned = _pins().get(_norm(dist))
    try:
        installed = version(dist)
    except PackageNotFoundError:
        pytest.fail(f"{dist} is not installed")
    assert installed == pinned, (
        f"{dist} {installed} is installed, constraints.txt pins {pinned}: the suite's known answers are measured "
        "on the pins. Install with the README's command (-c constraints.txt), or upgrade the pins as "
        "docs/reproducibility.md says (scripts/try-newest.sh, scripts/update-constraints.sh)")
