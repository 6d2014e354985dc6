"""``of2 secure init --namespace NS``: the secure profile for any namespace (issue 15, item 4).

The generated files are used for real: a router (a zenoh-python session in router mode
loaded from the generated file, its listen endpoint moved to a free port), the three
services as client processes with the generated client files and ``--namespace NS``, a
trial by the operator, and a guest who answers every state with a torque on the command
key: the trial runs clean and the sim applies exactly the controller's commands. Done with
user/password and, when openssl is there, with the generated mTLS variant.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import zenoh
from typer.testing import CliRunner

from of2 import wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2tools.cli import app
from of2tools.deploy.secure import USERS
from of2tools.run.trial import TrialSpec, run_trial

from .kit import ROOT, ClientServices, FakeController

pytestmark = pytest.mark.integration

NS = "lab/robot7"
GUEST_TORQUE = 7.77
SERVICE_USERS = ("sim", "controller", "recorder")


def _init(out: Path, *extra: str) -> dict:
    res = CliRunner().invoke(app, ["secure", "init", "--namespace", NS, "--out", str(out), "--json", *extra])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_generated_acl_names_the_namespace_and_has_fresh_passwords(tmp_path):
    prof = _init(tmp_path / "p", "--no-certs")
    acl = json.loads(zenoh.Config.from_file(prof["router"]).get_json("access_control"))
    keys = [k for rule in acl["rules"] for k in rule["key_exprs"]]
    assert keys and all(k.startswith(NS + "/") for k in keys), keys
    shipped = json.loads(zenoh.Config.from_file(str(ROOT / "deploy/secure/router.json5")).get_json("access_control"))
    # the same rules and policies, only the prefix moved
    assert [r["id"] for r in acl["rules"]] == [r["id"] for r in shipped["rules"]]
    assert [k.replace(NS + "/", "of2/", 1) for k in keys] == [k for r in shipped["rules"] for k in r["key_exprs"]]
    assert acl["policies"] == shipped["policies"] and acl["default_permission"] == "deny"
    creds = dict(line.split(":", 1) for line in Path(prof["credentials"]).read_text().split())
    assert set(creds) == set(USERS) and not any("DEMO" in p for p in creds.values())
    assert oct(Path(prof["credentials"]).stat().st_mode & 0o777) == "0o600"
    # files in the way are not replaced without --force
    again = CliRunner().invoke(app, ["secure", "init", "--namespace", NS, "--out", str(tmp_path / "p"), "--no-certs"])
    assert again.exit_code == 1 and "--force" in again.output


def _router(prof: dict, kind: str) -> tuple[zenoh.Session, str]:
    for _ in range(5):
        port = free_tcp_port()
        proto = "tls" if kind == "mtls" else "tcp"
        config = zenoh.Config.from_file(prof["mtls_router" if kind == "mtls" else "router"])
        config.insert_json5("listen/endpoints", json.dumps([f"{proto}/127.0.0.1:{port}"]))
        try:
            return zenoh.open(config), f"{proto}/127.0.0.1:{port}"
        except zenoh.ZError:
            continue
    raise AssertionError("the generated router did not start")


def _kinds():
    return ["usrpwd", pytest.param("mtls", marks=pytest.mark.skipif(shutil.which("openssl") is None,
                                                                    reason="openssl is not installed"))]


@pytest.mark.parametrize("kind", _kinds())
def test_a_trial_on_another_namespace_runs_clean_and_a_guest_cannot_drive_the_arm(kind, tmp_path):
    prof = _init(tmp_path / "profile", *(() if kind == "mtls" else ("--no-certs",)))
    configs = {u: Path(p) for u, p in (prof["mtls_clients"] if kind == "mtls" else prof["clients"]).items()}
    router, endpoint = _router(prof, kind)
    try:
        with ClientServices(endpoint, NS, tmp_path, names=SERVICE_USERS,
                            configs={n: configs[n] for n in SERVICE_USERS}) as services, \
                Bus(BusConfig(mode="client", connect=(endpoint,), config_file=configs["operator"],
                              namespace=NS)) as operator, \
                Bus(BusConfig(mode="client", connect=(endpoint,), config_file=configs["guest"],
                              namespace=NS)) as guest:
            missing = operator.wait_alive(wire.SERVICES, timeout=60.0)
            assert not missing, {m: services.log(m)[-3000:] for m in missing}
            intruder = FakeController(guest, lambda st: (wire.TORQUE_MODE, [GUEST_TORQUE] * 7))
            result = run_trial(TrialSpec(duration=1.0, label=f"ns-{kind}"), operator, out_dir=tmp_path)
            intruder.close()
    finally:
        router.close()
    assert result.problems == []
    n = 1000
    assert intruder.sent >= n * 0.9  # the guest saw the states under NS and answered each
    assert result.sim_summary["commands_applied"] == n and result.sim_summary["rejected"] == {}
