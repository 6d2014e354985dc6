"""The real services behind the secure profile (deploy/secure/): a legitimate trial runs
clean; a guest cannot move the arm; a session with the controller's credentials that
sends commands the sim does not expect is counted and reported; no credentials, no
session. Run with user/password (router.json5) and, when openssl is there, with mTLS
(tls/router-mtls.json5).

The router is a zenoh-python session in router mode loaded from the profile's file, with
its listen endpoint moved to a free port and its dictionary path made absolute (the
profile's path is relative to the working directory, docs/security.md). The services are
``of2 serve <name> --mode client --connect <router> --config deploy/secure/client-<name>.json5``
processes: --connect overrides the file's endpoint, the rest of the file (credentials,
timeouts) applies.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from of2 import wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2.errors import ServiceUnavailable
from of2tools.run.trial import TrialSpec, run_trial

from .kit import ROOT, ClientServices, EventLog, FakeController, read_recording, wait_for

pytestmark = pytest.mark.integration

SECURE = ROOT / "deploy" / "secure"
TLS = SECURE / "tls"
NS = "of2"  # the profile's ACL names the default namespace
GUEST_TORQUE = 7.77  # N·m on every joint: easy to spot if it ever got through
SERVICES_USERS = ("sim", "controller", "recorder")


def _set(config: zenoh.Config, key: str, value) -> None:
    config.insert_json5(key, json.dumps(value))


class Profile:
    """A running router of one flavour and the client config file of each user."""

    def __init__(self, kind: str, tmp: Path):
        self.kind, self.tmp = kind, tmp
        self.configs: dict[str, Path] = {}
        self.router = None

    def start(self) -> "Profile":
        for _ in range(5):  # the port may be taken between probe and bind
            port = free_tcp_port()
            try:
                self.router = zenoh.open(self._router_config(port))
                break
            except zenoh.ZError:
                continue
        assert self.router is not None, "the secure router did not start"
        proto = "tls" if self.kind == "mtls" else "tcp"
        self.endpoint = f"{proto}/127.0.0.1:{port}"
        return self

    def _router_config(self, port: int) -> zenoh.Config:
        if self.kind == "usrpwd":
            config = zenoh.Config.from_file(str(SECURE / "router.json5"))
            _set(config, "listen/endpoints", [f"tcp/127.0.0.1:{port}"])
            _set(config, "transport/auth/usrpwd/dictionary_file", str(SECURE / "credentials.txt"))
            for user in (*SERVICES_USERS, "operator", "guest"):
                self.configs[user] = SECURE / f"client-{user}.json5"
            return config
        pki = self.tmp / "pki"
        subprocess.run(["bash", str(TLS / "make-certs.sh"), str(pki), *SERVICES_USERS, "operator", "guest"],
                       check=True, capture_output=True, timeout=120)
        config = zenoh.Config.from_file(str(TLS / "router-mtls.json5"))
        _set(config, "listen/endpoints", [f"tls/127.0.0.1:{port}"])
        _set(config, "transport/link/tls/root_ca_certificate", str(pki / "ca.pem"))
        _set(config, "transport/link/tls/listen_private_key", str(pki / "router-key.pem"))
        _set(config, "transport/link/tls/listen_certificate", str(pki / "router.pem"))
        for user in (*SERVICES_USERS, "operator", "guest"):
            self.configs[user] = pki / f"client-{user}-mtls.json5"  # absolute paths to the certificates
        return config

    def bus(self, user: str) -> BusConfig:
        return BusConfig(mode="client", connect=(self.endpoint,), config_file=self.configs[user], namespace=NS)

    def close(self) -> None:
        if self.router is not None:
            self.router.close()


def _kinds():
    kinds = ["usrpwd"]
    kinds.append(pytest.param("mtls", marks=pytest.mark.skipif(shutil.which("openssl") is None,
                                                               reason="openssl is not installed")))
    return kinds


@pytest.fixture(scope="module", params=_kinds())
def secure(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"secure-{request.param}")
    profile = Profile(request.param, tmp).start()
    try:
        services = ClientServices(profile.endpoint, NS, tmp, names=SERVICES_USERS,
                                  configs={n: profile.configs[n] for n in SERVICES_USERS})
        with services:
            with Bus(profile.bus("operator")) as operator:
                missing = operator.wait_alive(wire.SERVICES, timeout=60.0)
                assert not missing, {m: services.log(m)[-3000:] for m in missing}
                yield profile, services, operator, tmp
    finally:
        profile.close()


def test_a_legitimate_trial_runs_clean_while_a_guest_tries_to_drive_the_arm(secure):
    profile, services, operator, out = secure
    events = EventLog(operator)
    with Bus(profile.bus("guest")) as guest:
        # The guest answers every state it sees with a torque, on the command key, with the
        # right seq and trial id: the most convincing forgery there is. The router drops it.
        intruder = FakeController(guest, lambda st: (wire.TORQUE_MODE, [GUEST_TORQUE] * 7))
        # ... and the guest's session does work: its event reaches the operator.
        assert wait_for(lambda: (guest.event("info", "guest here", code="guest_probe"),
                                 events.with_code("guest_probe"))[1], 10.0, 0.2)
        result = run_trial(TrialSpec(duration=1.0, label=f"secure-{profile.kind}"), operator, out_dir=out)
        intruder.close()
    events.close()
    assert result.problems == []
    n = 1000
    assert len([s for s in intruder.snapshot() if s["trial_id"] == result.trial_id]) >= n * 0.9, \
        "the guest saw the trial's states (it may watch) ..."
    assert intruder.sent >= n * 0.9, "... and sent a command for each"
    assert result.sim_summary["commands_applied"] == n  # exactly the controller's
    assert result.sim_summary["rejected"] == {} and result.sim_summary["stale"] == 0
    msgs, meta = read_recording(result.path, NS)
    cmds = msgs[wire.JOINT_COMMAND]
    assert len(cmds) == n and sorted(c["seq"] for c in cmds) == list(range(n))
    assert not any(np.allclose(c["command"], GUEST_TORQUE) for c in cmds), "a guest command was recorded"
    assert meta["of2.summary"]["channels"][wire.JOINT_COMMAND]["duplicates"] == 0


def test_commands_from_an_allowed_but_unexpected_source_are_counted(secure):
    """Denied puts vanish silently, so the sim's own checks are the second line: a session
    holding the controller's credentials that sends commands the sim did not ask for
    (ahead of its state, behind it, for another trial) gets them counted and reported."""
    profile, services, operator, out = secure
    events = EventLog(operator)
    sent = []
    with Bus(profile.bus("controller")) as rogue:
        pub = rogue.publisher(wire.JOINT_COMMAND)

        def answer(st):
            if st["seq"] % 50 == 25:
                for cmd in ({"seq": st["seq"] + 1000, "trial_id": st["trial_id"]},
                            {"seq": max(0, st["seq"] - 10), "trial_id": st["trial_id"]},
                            {"seq": st["seq"], "trial_id": "not-this-trial"}):
                    pub.put({**cmd, "t": st["t"], "mode": wire.TORQUE_MODE, "names": list(_names()),
                             "command": [GUEST_TORQUE] * 7})
                    sent.append(cmd)
            return None  # never the expected answer

        watcher = FakeController(rogue, answer)
        result = run_trial(TrialSpec(duration=1.0, label=f"rogue-{profile.kind}"), operator, out_dir=out)
        watcher.close()
    assert len(sent) >= 30
    rejected = result.sim_summary["rejected"].get(wire.JOINT_COMMAND, 0)
    assert rejected >= len(sent) - 3  # a last burst may land after the trial's end
    assert result.sim_summary["commands_applied"] == 1000  # none of them applied
    assert any(f"sim rejected {rejected} message(s) on {wire.JOINT_COMMAND}" in p for p in result.problems)
    ev = wait_for(lambda: [e for e in events.with_code("rejected_message", "sim")
                           if e.get("data", {}).get("key") == wire.JOINT_COMMAND], 5.0)
    events.close()
    assert ev and any("ahead of state" in e["text"] for e in ev) and any("not this one" in e["text"] for e in ev)


def _names():
    from of2 import robot

    return robot.JOINT_NAMES


def test_no_credentials_no_session(secure):
    profile, services, operator, out = secure
    # a service started without its credentials must stop with a message, not run deaf
    proc = subprocess.Popen([sys.executable, "-m", "of2tools.cli", "serve", "sim", "--mode", "client", "--connect",
                             profile.endpoint, "--namespace", NS], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    with pytest.raises(ServiceUnavailable):
        Bus(BusConfig(mode="client", connect=(profile.endpoint,), namespace=NS)).close()
    assert time.monotonic() - t0 < 15.0
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "could not open a Zenoh session" in output
    # and the real services, still there, never saw a second sim
    assert operator.alive(timeout=1.0) == set(wire.SERVICES)
    assert services.dead() == {}
