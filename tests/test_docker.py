"""The compose deployment, for real: image, router, services, a trial from the host.

Builds the of2 image on a local Debian base (no registry is reachable from here), brings
up docker-compose.yml under a random project name with the router published on a free
127.0.0.1 port and the recorder's /data bind-mounted from a temporary folder
(OF2_RECORDINGS), runs ``of2 trial tracking`` from the host through that router with that
folder as --out, checks that the recorder's MCAP landed there, finished, with every
channel, and tears the stack down, asserting that no container, network or volume of the
project is left. The same again with docker-compose.secure.yml on top (authentication and
the ACL in the router container; the trial uses the operator's account), while a guest
container on the compose network forges a command for every state: none reaches the sim.
The image is built once for both (module fixture ``of2_image``).

Select with ``pytest -m docker``. Skips (saying why) only when no Docker engine can be
started; everything else it needs, it arranges itself:

- scripts/docker-engine.sh installs Debian's docker.io and docker-compose and starts dockerd;
- scripts/docker-base-image.sh debootstraps the base image of2-base:bookworm-python;
- package downloads in the build go through this machine's pip configuration: the index
  settings and CA bundle that host pip uses are written to .pip-build/ of a staged build
  context (used by the Dockerfile's deps stage only), and proxy variables are passed as
  Docker's predefined proxy build args, which stay out of the image history.

OF2_COMPOSE selects the compose command ("docker compose" or "docker-compose"); the
default is compose v2 where the docker CLI has it, else Debian's docker-compose.
"""

from __future__ import annotations

import calendar
import contextlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from urllib.parse import urlparse

import pytest

from of2.bus import free_tcp_port

from . import kit

pytestmark = [pytest.mark.docker, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
COMPOSE_FILE = ROOT / "docker-compose.yml"
BASE_IMAGE = "of2-base:bookworm-python"
IMAGE = "of2:docker-test"
SERVICES = ("router", "sim", "controller", "recorder")
NAMESPACE = "of2"
# One MCAP channel per key expression (DESIGN.md, "Bus" and "Recording").
CHANNELS = tuple(
    f"{NAMESPACE}/{key}"
    for key in (
        "baxter/right/joint_states",
        "baxter/right/joint_command",
        "baxter/right/reference",
        "controller/right/telemetry",
        "events",
    )
)
# Files and directories of the project that the Dockerfile copies.
CONTEXT_ITEMS = ("pyproject.toml", "constraints.txt", "README.md", "of2", "of2tools", "services", "schemas", "Dockerfile", ".dockerignore")
PROXY_VARS = ("HTTP_PROXY", "HTTPS_PROXY", "NO_PROXY", "http_proxy", "https_proxy", "no_proxy")

HEALTHY_TIMEOUT_S = 240.0


def _log(msg: str) -> None:
    print(f"[test_docker] {msg}", flush=True)


def _run(
    cmd: list[str],
    *,
    timeout: float,
    check: bool = True,
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``; on failure (when ``check``) raise with its output in the message."""
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd, stdin=subprocess.DEVNULL
        )
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(
            f"timed out after {timeout:.0f}s: {shlex.join(cmd)}\n"
            f"stdout:\n{exc.stdout or ''}\nstderr:\n{exc.stderr or ''}"
        ) from None
    if check and proc.returncode != 0:
        raise AssertionError(
            f"exit {proc.returncode}: {shlex.join(cmd)}\nstdout:\n{proc.stdout[-6000:]}\nstderr:\n{proc.stderr[-6000:]}"
        )
    return proc


# --------------------------------------------------------------------------- pip settings


def _host_pip_settings() -> dict[str, str]:
    """The effective settings of host pip (``pip config list``), environment winning."""
    proc = _run([sys.executable, "-m", "pip", "config", "list"], timeout=60, check=False)
    from_files: dict[str, str] = {}
    from_env: dict[str, str] = {}
    for line in proc.stdout.splitlines():
        key, sep, value = line.partition("=")
        if not sep or "." not in key:
            continue
        section, name = key.split(".", 1)
        value = value.strip().strip("'\"")
        (from_env if section == ":env:" else from_files)[name] = value
    return {**from_files, **from_env}


def _reachable_urls(value: str) -> list[str]:
    """The http(s) URLs in a whitespace-separated list; file:// and paths stay on the host."""
    return [u for u in value.split() if urlparse(u).scheme in ("http", "https")]


def _host_ca_bundle(settings: dict[str, str]) -> Path | None:
    for candidate in (
        settings.get("cert"),
        os.environ.get("PIP_CERT"),
        os.environ.get("REQUESTS_CA_BUNDLE"),
        os.environ.get("SSL_CERT_FILE"),
        "/etc/ssl/certs/ca-certificates.crt",
    ):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    return None


def _write_pip_build(dest: Path) -> str:
    """Write .pip-build/pip.conf (+ ca.pem) for the Dockerfile's build stage.

    Keeps what a build container can use of host pip's configuration (index URLs over
    http(s), trusted hosts, proxy, timeout, retries, the CA bundle) and leaves out what
    names host paths (find-links, constraints, file:// indexes). Returns a summary.
    """
    settings = _host_pip_settings()
    lines = ["[global]"]
    index = _reachable_urls(settings.get("index-url", ""))
    if index:
        lines.append(f"index-url = {index[0]}")
    extra = _reachable_urls(settings.get("extra-index-url", ""))
    if extra:
        lines.append("extra-index-url = " + " ".join(extra))
    for name in ("trusted-host", "proxy", "timeout", "default-timeout", "retries"):
        if settings.get(name):
            lines.append(f"{name} = {settings[name]}")
    dest.mkdir(parents=True, exist_ok=True)
    ca = _host_ca_bundle(settings)
    if ca is not None:
        shutil.copyfile(ca, dest / "ca.pem")
        lines.append("cert = /tmp/pip-build/ca.pem")
    (dest / "pip.conf").write_text("\n".join(lines) + "\n")
    return f"index={index[0] if index else 'pip default'} extra={extra} ca={ca}"


def _stage_context(ctx: Path) -> str:
    """A build context with the project's files and .pip-build/; the work tree stays as it is."""
    ctx.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in CONTEXT_ITEMS:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, ctx / name, ignore=ignore)
        elif src.is_file():
            shutil.copy2(src, ctx / name)
    (ctx / "schemas").mkdir(exist_ok=True)
    return _write_pip_build(ctx / ".pip-build")


# --------------------------------------------------------------------------- compose


def _compose_command() -> list[str]:
    chosen = os.environ.get("OF2_COMPOSE")
    if chosen:
        return shlex.split(chosen)
    if _run(["docker", "compose", "version"], timeout=30, check=False).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.fail("neither `docker compose` nor `docker-compose` is installed (scripts/docker-engine.sh installs the latter)")


def _project_objects(project: str) -> dict[str, list[str]]:
    """Containers, networks and volumes that carry the compose project label."""
    label = f"label=com.docker.compose.project={project}"
    found = {}
    for kind, cmd in (
        ("containers", ["docker", "ps", "-aq", "--filter", label]),
        ("networks", ["docker", "network", "ls", "-q", "--filter", label]),
        ("volumes", ["docker", "volume", "ls", "-q", "--filter", label]),
    ):
        found[kind] = _run(cmd, timeout=60).stdout.split()
    return found


def _remove_project(project: str) -> dict[str, list[str]]:
    """Force-remove the project's containers (with their anonymous volumes), networks, volumes."""
    left = _project_objects(project)
    for cid in left["containers"]:
        _run(["docker", "rm", "-f", "-v", cid], timeout=120, check=False)
    for net in left["networks"]:
        _run(["docker", "network", "rm", net], timeout=120, check=False)
    for vol in left["volumes"]:
        _run(["docker", "volume", "rm", "-f", vol], timeout=120, check=False)
    return left


def _remove_stale_projects(max_age_s: float = 1800.0) -> None:
    """Remove stacks that an interrupted earlier run left (restart: unless-stopped brings
    them back with the engine). Only projects of this test, and only old ones, so that
    a run going on beside this one keeps its stack."""
    out = _run(["docker", "ps", "-aq", "--filter", "label=com.docker.compose.project"], timeout=60).stdout.split()
    if not out:
        return
    fmt = '{{index .Config.Labels "com.docker.compose.project"}} {{.Created}}'
    stale = set()
    for line in _run(["docker", "inspect", "--format", fmt, *out], timeout=60).stdout.splitlines():
        project, _, created = line.partition(" ")
        if not project.startswith("of2test"):
            continue
        # e.g. 2026-12-13T22:13:01.123456789Z (UTC): seconds are precise enough
        age = time.time() - calendar.timegm(time.strptime(created[:19], "%Y-%m-%dT%H:%M:%S"))
        if age > max_age_s:
            stale.add(project)
    for project in sorted(stale):
        _log(f"removing stale stack {project} left by an earlier run: {_remove_project(project)}")


def _volumes() -> set[str]:
    return set(_run(["docker", "volume", "ls", "-q"], timeout=60).stdout.split())


def _service_containers(project: str) -> dict[str, str]:
    """service name -> container id, for the project's containers (running or not)."""
    out = _run(
        [
            "docker", "ps", "-a",
            "--filter", f"label=com.docker.compose.project={project}",
            "--format", '{{.ID}} {{.Label "com.docker.compose.service"}}',
        ],
        timeout=60,
    ).stdout
    return {svc: cid for cid, svc in (line.split() for line in out.splitlines() if line.strip())}


def _state(cid: str) -> tuple[str, int]:
    """("<status> <health>", restart count) of a container, e.g. ("running healthy", 0)."""
    proc = _run(
        ["docker", "inspect", "--format",
         "{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}} {{.RestartCount}}", cid],
        timeout=60,
        check=False,
    )
    words = proc.stdout.split()
    if len(words) != 3:
        return f"inspect failed: {proc.stderr.strip()}", 0
    return f"{words[0]} {words[1]}", int(words[2])


def _wait_healthy(project: str, compose: list[str]) -> None:
    """Wait until every service is running and healthy; fail early on a crash loop."""
    deadline = time.monotonic() + HEALTHY_TIMEOUT_S
    states: dict[str, tuple[str, int]] = {}
    why = f"not healthy within {HEALTHY_TIMEOUT_S:.0f}s"
    while time.monotonic() < deadline:
        containers = _service_containers(project)
        states = {svc: _state(containers[svc]) if svc in containers else ("missing", 0) for svc in SERVICES}
        if all(state == "running healthy" for state, _ in states.values()):
            return
        looping = [svc for svc, (_, restarts) in states.items() if restarts >= 3]
        if looping:
            why = f"crash loop (restarted 3 times or more): {looping}"
            break
        time.sleep(2.0)
    logs = _run(compose + ["logs", "--no-color", "--tail", "60"], timeout=120, check=False)
    raise AssertionError(
        f"stack {why}: {states}\nlogs:\n{logs.stdout[-12000:]}{logs.stderr[-2000:]}"
    )


# --------------------------------------------------------------------------- MCAP


def _check_mcap(path: Path) -> dict[str, int]:
    """Message count per required channel; raises AssertionError naming what is missing.

    Reads with the non-seeking reader (every complete chunk, no index needed), so a
    file whose summary is not written yet is still read for what it holds.
    """
    from mcap.reader import NonSeekingReader

    counts = dict.fromkeys(CHANNELS, 0)
    encodings: dict[str, str] = {}
    error = None
    with path.open("rb") as f:
        try:
            for _schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic in counts:
                    counts[channel.topic] += 1
                    encodings[channel.topic] = channel.message_encoding
                    if counts[channel.topic] == 1:
                        json.loads(message.data)  # DESIGN.md: message encoding json
        except Exception as exc:  # a truncated tail: report it with what was read
            error = exc
    missing = [t for t, n in counts.items() if n == 0]
    assert not missing, f"{path.name}: no messages on {missing}; counts {counts}; read error: {error!r}"
    wrong = {t: e for t, e in encodings.items() if e != "json"}
    assert not wrong, f"{path.name}: message encoding is not json on {wrong}"
    return counts


def _is_finished(path: Path) -> bool:
    """True once the file ends with the MCAP footer and magic (the writer closed it)."""
    from mcap.reader import SeekingReader

    try:
        with path.open("rb") as f:
            SeekingReader(f).get_summary()
        return True
    except Exception:  # not finished: a truncated file has no footer to seek to
        return False


# --------------------------------------------------------------------------- the test


@pytest.fixture(scope="module")
def docker_engine() -> None:
    t0 = time.monotonic()
    try:
        proc = subprocess.run(
            ["bash", str(ROOT / "scripts" / "docker-engine.sh")],
            capture_output=True, text=True, timeout=900, stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        reason = f"no Docker engine could be started: {exc}"
        print(reason, flush=True)
        pytest.skip(reason)
    sys.stderr.write(proc.stderr)
    if proc.returncode != 0:
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
        last = last.removeprefix("docker-engine: ERROR: ")
        reason = f"no Docker engine could be started: {last}"
        print(reason, flush=True)
        pytest.skip(reason)
    _log(f"engine ready in {time.monotonic() - t0:.1f}s")


@pytest.fixture(scope="module")
def of2_image(docker_engine: None, tmp_path_factory) -> str:
    """The of2 image, built once for the module's compose tests on the local base image."""
    t0 = time.monotonic()
    _run(["bash", str(ROOT / "scripts" / "docker-base-image.sh")], timeout=1200)
    _log(f"base image {BASE_IMAGE} ready in {time.monotonic() - t0:.1f}s")

    t0 = time.monotonic()
    ctx = tmp_path_factory.mktemp("docker") / "context"
    pip_summary = _stage_context(ctx)
    _log(f"build context staged; pip for the build: {pip_summary}")
    proxy_args = [a for v in PROXY_VARS if os.environ.get(v) for a in ("--build-arg", f"{v}={os.environ[v]}")]
    # --network host: the build reaches whatever host pip reaches, a proxy on loopback too.
    _run(
        ["docker", "build", "--network", "host", "--build-arg", f"BASE_IMAGE={BASE_IMAGE}", *proxy_args,
         "-t", IMAGE, str(ctx)],
        timeout=1800,
    )
    _log(f"image {IMAGE} built in {time.monotonic() - t0:.1f}s")
    # Earlier builds of this image, now untagged, hold nothing the layer cache needs.
    _run(["docker", "image", "prune", "-f", "--filter", "label=org.opencontainers.image.title=of2"],
         timeout=300, check=False)
    # The build-time pip settings stay in the build stage: not in the final image's files or env.
    image_env = _run(["docker", "image", "inspect", "--format", "{{json .Config.Env}}", IMAGE], timeout=60).stdout
    assert "pip-build" not in image_env and "PIP_CONFIG_FILE" not in image_env, image_env
    probe = _run(["docker", "run", "--rm", "--pull", "never", "--entrypoint", "sh", IMAGE, "-c",
                  "ls /tmp/pip-build 2>/dev/null; id -u"], timeout=120).stdout.split()
    assert probe == ["10001"], f"final image holds build-time pip settings or does not run as uid 10001: {probe}"
    return IMAGE


@contextlib.contextmanager
def compose_stack(tmp_path: Path, *files: Path):
    """Bring up the compose files under a random project name, the router on a free
    127.0.0.1 port and /data bind-mounted from ``tmp_path/recordings``; yields
    ``(compose command, project, port, recordings folder, env)``; tears the stack down and
    fails if any container, network or volume of the project is left."""
    _remove_stale_projects()
    project = f"of2test{uuid.uuid4().hex[:10]}"
    port = free_tcp_port()
    compose = [*_compose_command(), "-p", project, *(a for f in files for a in ("-f", str(f)))]
    # The recorder's /data is a host folder (bind mount): `of2 trial` reads the recording
    # back from its --out, so that must be the folder the recorder writes to.
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    recordings.chmod(0o777)  # writable by the image's uid 10001
    env = {**os.environ, "OF2_IMAGE": IMAGE, "OF2_ROUTER_PORT": str(port), "OF2_RECORDINGS": str(recordings)}
    volumes_before = _volumes()
    ok = False
    try:
        t0 = time.monotonic()
        _log(f"{shlex.join(compose)} up -d (router on 127.0.0.1:{port})")
        _run(compose + ["up", "-d", "--no-build"], timeout=600, env=env)
        _wait_healthy(project, compose)
        _log(f"stack healthy in {time.monotonic() - t0:.1f}s")
        yield compose, project, port, recordings, env
        ok = True
    finally:
        down = _run(compose + ["down", "-v", "--remove-orphans", "-t", "30"], timeout=300, env=env, check=False)
        # Whatever `down` left, remove it anyway, then fail on it (unless already failing).
        left = _remove_project(project)
        new_volumes = sorted(_volumes() - volumes_before)
        for vol in new_volumes:  # anonymous volumes carry no project label
            _run(["docker", "volume", "rm", "-f", vol], timeout=120, check=False)
        leftovers = {**left, "new volumes": new_volumes}
        if ok:
            assert down.returncode == 0, f"compose down failed:\n{down.stdout}\n{down.stderr}"
            assert not any(leftovers.values()), f"left behind after compose down: {leftovers}"
        elif any(leftovers.values()):
            _log(f"left behind after compose down (removed): {leftovers}")


def _host_trial(port: int, recordings: Path, *extra: str) -> dict:
    """``of2 trial tracking`` from the host through the stack's router; its JSON result."""
    t0 = time.monotonic()
    trial = _run(
        [sys.executable, "-m", "of2tools.cli", "trial", "tracking", "--connect", f"tcp/127.0.0.1:{port}",
         "--duration", "2", "--out", str(recordings), "--json", *extra],
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))},
    )
    _log(f"trial through the router took {time.monotonic() - t0:.1f}s")
    text = trial.stdout.strip()
    try:
        result = json.loads(text)
    except json.JSONDecodeError:
        result = json.loads(text.splitlines()[-1])  # the JSON document is the last line
    _log(f"trial result: {json.dumps(result)[:400]}")
    return result


def _check_recording(recordings: Path, result: dict) -> Path:
    files = sorted(recordings.rglob("*.mcap"))
    assert len(files) == 1, f"expected one MCAP in the recorder's volume, found {[p.name for p in files]}"
    mcap_path = files[0]
    if isinstance(result, dict) and result.get("path"):
        assert Path(result["path"]).name == mcap_path.name, (result["path"], mcap_path)
    assert _is_finished(mcap_path), f"{mcap_path.name} is not a finished MCAP file (no footer)"
    counts = _check_mcap(mcap_path)
    _log(f"{mcap_path.name} ({mcap_path.stat().st_size} bytes): {counts}")
    return mcap_path


def test_compose_stack_records_a_trial(of2_image: str, tmp_path: Path) -> None:
    with compose_stack(tmp_path, COMPOSE_FILE) as (_compose, _project, port, recordings, _env):
        result = _host_trial(port, recordings)
        _check_recording(recordings, result)


# The guest's attack, run inside a container on the stack's network: it answers every
# JointState it sees with a forged JointCommand (right seq and trial id, 7.77 N·m on every
# joint) until the states stop, then prints how many it saw and sent.
GUEST_TORQUE = 7.77
GUEST_SCRIPT = r"""
import json, os, sys, time
from of2 import robot, wire
from of2.bus import Bus, BusConfig
from of2 import codec
bus = Bus(BusConfig(mode="client", connect=("tcp/router:7447",), config_file="/guest.json5", namespace="of2"))
pub = bus.publisher(wire.JOINT_COMMAND)
n = {"seen": 0, "sent": 0, "last": time.monotonic()}
def on_state(key, payload):
    st = codec.decode("JointState", payload)
    n["seen"] += 1
    n["last"] = time.monotonic()
    pub.put({"seq": st["seq"], "t": st["t"], "trial_id": st["trial_id"], "mode": wire.TORQUE_MODE,
             "names": list(robot.JOINT_NAMES), "command": [%(torque)r] * 7})
    n["sent"] += 1
sub = bus.subscribe(wire.JOINT_STATES, on_state)
print("ready", flush=True)
t0 = time.monotonic()
while time.monotonic() - t0 < 240 and not (n["seen"] and time.monotonic() - n["last"] > 3.0):
    time.sleep(0.1)
print(json.dumps({"seen": n["seen"], "sent": n["sent"]}), flush=True)
sub.undeclare()
bus.close()
os._exit(0)  # do not wait on the Zenoh runtime's threads at interpreter exit
""" % {"torque": GUEST_TORQUE}


def test_secure_compose_stack_records_a_trial_and_a_guest_inside_cannot_drive_the_arm(
        of2_image: str, tmp_path: Path) -> None:
    """docker-compose.secure.yml on top of docker-compose.yml: authenticated sessions and the
    ACL in the router container. The host's trial uses the operator's account; a guest
    container on the compose network forges commands for every state; none reach the sim."""
    secure = ROOT / "deploy" / "secure"
    with compose_stack(tmp_path, COMPOSE_FILE, ROOT / "docker-compose.secure.yml") as (
            _compose, project, port, recordings, _env):
        guest = subprocess.Popen(
            ["docker", "run", "--rm", "--pull", "never", "--network", f"{project}_default",
             "-v", f"{secure / 'client-guest.json5'}:/guest.json5:ro", "--entrypoint", "python", IMAGE,
             "-c", GUEST_SCRIPT],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
        try:
            first = guest.stdout.readline().strip()
            assert first == "ready", f"the guest container did not start: {first}{guest.stdout.read()[-3000:]}"
            result = _host_trial(port, recordings, "--config", str(secure / "client-operator.json5"))
            out, _ = guest.communicate(timeout=120)
        finally:
            if guest.poll() is None:
                guest.kill()
                guest.wait()
        forged = json.loads(out.strip().splitlines()[-1])
        _log(f"guest inside the compose network: {forged}")
        mcap_path = _check_recording(recordings, result)
        n = 2000  # 2 s at 1 kHz
        assert result["problems"] == [], result["problems"]
        assert forged["seen"] >= n * 0.9 and forged["sent"] >= n * 0.9, forged  # it watched and answered each state
        assert result["sim"]["commands_applied"] == n and result["sim"]["rejected"] == {}  # exactly the controller's
        cmds = kit.read_json(mcap_path, f"{NAMESPACE}/baxter/right/joint_command")
        assert len(cmds) == n and not any(c["command"] == [GUEST_TORQUE] * 7 for c in cmds)
