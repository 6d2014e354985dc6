"""``of2 secure init``: the secure profile (ACL, credentials, client files, certificates)
for the namespace in use. See docs/security.md."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from of2 import wire
from of2.errors import OF2Error

from of2tools.deploy import secure
from of2tools.commands.options import Json, Namespace, console, fail, print_json

secure_app = typer.Typer(help="The secure deployment profile (authentication, access control, mTLS).",
                         no_args_is_help=True)


@secure_app.command("init")
def init_cmd(
    out: Annotated[Path, typer.Option("--out", file_okay=False, help="Folder to write the profile into.")],
    namespace: Namespace = wire.DEFAULT_NAMESPACE,
    endpoint: Annotated[str, typer.Option(help="Where the router listens and clients connect (usrpwd profile).")]
    = secure.DEFAULT_ENDPOINT,
    tls_endpoint: Annotated[str, typer.Option(help="The same for the mTLS router.")] = secure.DEFAULT_TLS_ENDPOINT,
    certs: Annotated[bool, typer.Option("--certs/--no-certs",
                                        help="Also write the mTLS variant with a new demo PKI (needs openssl).")]
    = True,
    force: Annotated[bool, typer.Option("--force", help="Replace the profile files already in --out.")] = False,
    json_out: Json = False,
) -> None:
    """Write the secure profile for a namespace: router ACL, fresh passwords, client files, certificates.

    The access-control rules are the shipped ones (deploy/secure/router.json5) with every key
    expression moved under NAMESPACE. Run the router with `of2 router --config OUT/router.json5`,
    each service with `--config OUT/client-<service>.json5 --namespace NAMESPACE`.
    """
    try:
        prof = secure.generate(namespace, out, endpoint=endpoint, tls_endpoint=tls_endpoint, certificates=certs,
                               force=force)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    except OF2Error as exc:
        raise fail(str(exc))
    if json_out:
        print_json(prof.as_dict())
        return
    console.print(f"[green]secure profile for namespace {namespace!r}[/] in {prof.out}")
    console.print(f"  router: {prof.router} (passwords: {prof.credentials}, readable by you only)")
    for user, path in prof.clients.items():
        console.print(f"  {user:>10}: {path}")
    if prof.mtls_router:
        console.print(f"  mTLS router: {prof.mtls_router}; client files and keys in {prof.out / 'tls'}")
    console.print(f"Run every service and command with --namespace {namespace}.")


def register(app: typer.Typer) -> None:
    """Add ``secure`` to the ``of2`` app."""
    app.add_typer(secure_app, name="secure")
