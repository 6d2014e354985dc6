"""``of2 secure init``: the secure profile's files for any namespace.

The shipped profile (``deploy/secure/``, docs/security.md) names the default namespace
``of2`` in every access-control rule. :func:`generate` writes the same profile for
another namespace: the router's configuration with every ACL key expression moved under
that namespace, a credentials dictionary with fresh random passwords, one client file
per account, and (optionally) the mTLS variant with a new demo PKI made by the existing
``deploy/secure/tls/make-certs.sh``. The rules themselves are read from the shipped
files, so there is one statement of the policy; only the prefix changes.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from of2 import wire
from of2.bus import BusConfig
from of2.errors import OF2Error

PROFILE_DIR = Path(__file__).resolve().parents[2] / "deploy" / "secure"
USERS = ("sim", "controller", "recorder", "operator", "guest")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7448"


class ProfileError(OF2Error):
    """The profile cannot be generated (templates missing, files exist, openssl failed)."""


@dataclass
class GeneratedProfile:
    """What :func:`generate` wrote: paths by role, and the namespace they are for."""

    namespace: str
    out: Path
    router: Path
    credentials: Path
    clients: dict[str, Path]
    mtls_router: Path | None = None
    mtls_clients: dict[str, Path] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"namespace": self.namespace, "out": str(self.out), "router": str(self.router),
                "credentials": str(self.credentials), "clients": {k: str(v) for k, v in self.clients.items()},
                "mtls_router": str(self.mtls_router) if self.mtls_router else None,
                "mtls_clients": {k: str(v) for k, v in self.mtls_clients.items()}}


def _get(config: zenoh.Config, key: str):
    """A section of a loaded configuration, without the unset (null) entries Zenoh fills in."""
    return _clean(json.loads(config.get_json(key)))


def _clean(value):
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def retarget_acl(acl: dict, namespace: str) -> dict:
    """The access-control section with every rule's key expressions moved from the
    default namespace to ``namespace`` (``of2/events`` → ``<namespace>/events``).

    Raises:
        ProfileError: a rule names a key outside the default namespace (the template
            would then mean something this rewrite cannot keep).
    """
    prefix = wire.DEFAULT_NAMESPACE + "/"
    out = json.loads(json.dumps(acl))
    for rule in out.get("rules", []):
        moved = []
        for key in rule.get("key_exprs", []):
            if not key.startswith(prefix):
                raise ProfileError(f"ACL rule {rule.get('id')!r} names {key!r}, outside {prefix!r}")
            moved.append(namespace + "/" + key[len(prefix):])
        rule["key_exprs"] = moved
    return out


def _header(text: str) -> str:
    return "".join(f"// {line}\n" if line else "//\n" for line in text.splitlines())


def _write(path: Path, header: str, doc: dict, mode: int = 0o644) -> Path:
    path.write_text(_header(header) + json.dumps(doc, indent=2) + "\n")
    path.chmod(mode)
    return path


def generate(namespace: str, out: Path, *, endpoint: str = DEFAULT_ENDPOINT, tls_endpoint: str = DEFAULT_TLS_ENDPOINT,
             certificates: bool = True, force: bool = False, profile_dir: Path = PROFILE_DIR) -> GeneratedProfile:
    """Write the secure profile for ``namespace`` into ``out``.

    Args:
        namespace: the key prefix the services run under (``--namespace``), e.g. ``lab/robot7``.
        out: the folder to write (created; files in it are replaced only with ``force``).
        endpoint: where the usrpwd router listens and clients connect (``tcp/host:port``).
        tls_endpoint: the same for the mTLS router (``tls/host:port``).
        certificates: also write the mTLS variant with a fresh demo PKI (needs openssl).
        profile_dir: the shipped profile to take the rules and client settings from.

    Raises:
        ValueError: a namespace or endpoint that is not usable.
        ProfileError: templates missing, files in the way, or make-certs.sh failed.
    """
    BusConfig(namespace=namespace, connect=(endpoint, tls_endpoint))  # the bus's own checks, one set of rules
    router_tpl, mtls_tpl = profile_dir / "router.json5", profile_dir / "tls" / "router-mtls.json5"
    for tpl in (router_tpl, mtls_tpl, *(profile_dir / f"client-{u}.json5" for u in USERS)):
        if not tpl.is_file():
            raise ProfileError(f"the shipped profile file {tpl} is missing: run `of2 secure init` from a checkout "
                               "of the project (the templates live in deploy/secure/)")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    names = ["router.json5", "credentials.txt", *(f"client-{u}.json5" for u in USERS)]
    if certificates:
        names += ["router-mtls.json5", "tls"]
    clash = [n for n in names if (out / n).exists()]
    if clash and not force:
        raise ProfileError(f"{out} already holds {', '.join(clash)}; pass --force to replace them")
    note = (f"Generated by `of2 secure init --namespace {namespace}`: the OF² secure profile for namespace\n"
            f"{namespace!r}. Run every service and CLI command with --namespace {namespace} (or\n"
            f"OF2_NAMESPACE={namespace}). The rules are those of deploy/secure/router.json5 (see its comments).")

    # usrpwd: fresh passwords, an ACL under the namespace.
    passwords = {u: secrets.token_urlsafe(18) for u in USERS}
    credentials = out / "credentials.txt"
    credentials.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    credentials.chmod(0o600)
    tpl = zenoh.Config.from_file(str(router_tpl))
    router_doc = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": _get(tpl, "scouting"),
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(credentials)}}},
        "access_control": retarget_acl(_get(tpl, "access_control"), namespace),
    }
    router = _write(out / "router.json5", note, router_doc)
    clients = {}
    for user in USERS:
        ctpl = zenoh.Config.from_file(str(profile_dir / f"client-{user}.json5"))
        connect = {**_get(ctpl, "connect"), "endpoints": [endpoint]}
        doc = {"mode": "client", "connect": {k: v for k, v in connect.items() if v is not None},
               "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
               "transport": {"auth": {"usrpwd": {"user": user, "password": passwords[user]}}}}
        clients[user] = _write(out / f"client-{user}.json5", f"{note}\nClient session for user {user!r}.", doc,
                               mode=0o600)
    result = GeneratedProfile(namespace, out, router, credentials, clients)
    if not certificates:
        return result

    # mTLS: a demo PKI from the existing script, the same ACL keyed on certificate names.
    tls_dir = out / "tls"
    try:
        proc = subprocess.run(["bash", str(profile_dir / "tls" / "make-certs.sh"), str(tls_dir), *USERS],
                              capture_output=True, text=True, timeout=300,
                              env={**os.environ, "ROUTER_ENDPOINT": tls_endpoint})
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ProfileError(f"make-certs.sh could not run: {exc}") from None
    if proc.returncode != 0:
        raise ProfileError(f"make-certs.sh failed (exit {proc.returncode}): {proc.stderr.strip()[-500:]} "
                           "(pass --no-certs to skip the mTLS variant)")
    mtpl = zenoh.Config.from_file(str(mtls_tpl))
    tls = _get(mtpl, "transport/link/tls")
    tls.update(root_ca_certificate=str(tls_dir / "ca.pem"), listen_private_key=str(tls_dir / "router-key.pem"),
               listen_certificate=str(tls_dir / "router.pem"))
    mtls_doc = {
        "mode": "router",
        "listen": {"endpoints": [tls_endpoint]},
        "scouting": _get(mtpl, "scouting"),
        "transport": {"link": {"protocols": _get(mtpl, "transport/link/protocols"),
                               "tls": {k: v for k, v in tls.items() if v is not None}}},
        "access_control": retarget_acl(_get(mtpl, "access_control"), namespace),
    }
    result.mtls_router = _write(out / "router-mtls.json5", f"{note}\nThe mTLS variant (tls/router-mtls.json5).",
                                mtls_doc)
    result.mtls_clients = {u: tls_dir / f"client-{u}-mtls.json5" for u in USERS}
    return result
