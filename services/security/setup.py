"""``a3cqp secure init``: the CA, one identity per process and robot, the router's config.

Writes, in a new 0700 folder (``security.dir``, default ``runs/secure``; never committed)::

    ca/ca.pem, ca/ca.key          the project CA (its key signs nothing after init: keep it offline)
    router/                       the router's certificate and key, access.json for
                                  `a3cqp router --access`, credentials.txt (password mode)
    <robot>/<service>/            one folder per identity: identity.json (its name, robot, auth),
                                  ca.pem + cert.pem + key.pem (tls) or password (password mode);
                                  the dashboard's also holds dashboard-token (its web login)

Every file is created with mode 0600 and every folder with 0700 (:mod:`.files`).  A process is
given the path of its own folder only (``A3CQP_IDENTITY``, see ``deploy/compose.secure.yaml``).
``a3cqp secure rights`` prints the table of rights.
"""

from __future__ import annotations

import argparse
import json
import secrets
import shutil
from pathlib import Path

from services.common.identity import CA, CERT, KEY, MANIFEST, PASSWORD
from services.common.private_files import make_private_dir, write_private
from services.security import acl, pki
from services.security.identities import RIGHTS, check_robot, identities

ROUTER_NAME = "router.a3cqp"
DASHBOARD_TOKEN = "dashboard-token"


def router_config(router_dir: Path, idents, auth: str) -> dict:
    """The extra config of ``a3cqp router --access`` (merged into the router's Zenoh config)."""
    router_dir = Path(router_dir).resolve()
    if auth == "tls":
        transport = {"link": {"tls": {"root_ca_certificate": str(router_dir / CA),
                                      "listen_certificate": str(router_dir / CERT),
                                      "listen_private_key": str(router_dir / KEY),
                                      "enable_mtls": True, "close_link_on_expiration": True}}}
    else:
        transport = {"auth": {"usrpwd": {"dictionary_file": str(router_dir / "credentials.txt")}}}
    return {"transport": transport, "access_control": acl.access_control(idents, auth)}


def write_profile(out: Path, robots: list[str], auth: str = "tls",
                  router_hosts: tuple[str, ...] = ("localhost", "127.0.0.1", "::1"),
                  days: int = 365, force: bool = False) -> dict[str, Path]:
    """Write the whole profile in ``out``; returns ``<robot>/<service>`` -> identity folder."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not force:
            raise FileExistsError(f"{out} exists and is not empty (--force replaces it)")
        shutil.rmtree(out)
    make_private_dir(out)
    idents = [i for robot in robots for i in identities(check_robot(robot))]
    ca = pki.make_ca(days) if auth == "tls" else None
    if ca is not None:
        make_private_dir(out / "ca")
        write_private(out / "ca" / "ca.pem", ca.cert_pem)
        write_private(out / "ca" / "ca.key", ca.key_pem)
    router_dir = make_private_dir(out / "router")
    folders, passwords = {}, {}
    for ident in idents:
        make_private_dir(out / ident.robot)
        folder = make_private_dir(out / ident.robot / ident.service)
        manifest = {"name": ident.name, "robot": ident.robot, "service": ident.service, "auth": auth}
        write_private(folder / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        if ca is not None:
            issued = pki.issue(ca, ident.name, days)
            write_private(folder / CA, ca.cert_pem)
            write_private(folder / CERT, issued.cert_pem)
            write_private(folder / KEY, issued.key_pem)
        else:
            passwords[ident.name] = secrets.token_urlsafe(24)
            write_private(folder / PASSWORD, passwords[ident.name] + "\n")
        if ident.service == "dashboard":
            write_private(folder / DASHBOARD_TOKEN, secrets.token_urlsafe(24) + "\n")
        folders[f"{ident.robot}/{ident.service}"] = folder
    if ca is not None:
        issued = pki.issue(ca, ROUTER_NAME, days, hosts=tuple(router_hosts))
        write_private(router_dir / CA, ca.cert_pem)
        write_private(router_dir / CERT, issued.cert_pem)
        write_private(router_dir / KEY, issued.key_pem)
    else:
        write_private(router_dir / "credentials.txt",
                      "".join(f"{name}:{pw}\n" for name, pw in passwords.items()))
    write_private(router_dir / "access.json",
                  json.dumps(router_config(router_dir, idents, auth), indent=2) + "\n")
    return folders


def rights_table(robot: str = "<robot>") -> str:
    """The table of rights as Markdown (keys under a3cqp/<robot>/)."""
    lines = ["| identity | publishes | subscribes to | liveliness it watches |", "|---|---|---|---|"]
    for service, rights in RIGHTS.items():
        pub = [*rights.publish, *([f"health/{service}"] if rights.health else [])]
        sub = list(rights.subscribe)
        if rights.receive is not None:
            sub = [f"{', '.join(sub)} (receives {', '.join(rights.receive)})"]
        watch = [*rights.watch, *([service] if rights.health and "*" not in rights.watch else [])]
        lines.append(f"| `{service}.{robot}.a3cqp` | {', '.join(pub) or '-'} | {', '.join(sub) or '-'} "
                     f"| {', '.join(watch) or '-'} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = sub.add_parser("init", help="generate the CA, the identities and the router's config")
    init.add_argument("--out", type=Path, help="folder to write (default: security.dir)")
    init.add_argument("--auth", choices=("tls", "password"), help="default: security.auth")
    init.add_argument("--robot", action="append", help="robot name (repeatable; default: "
                                                       "security.robots)")
    init.add_argument("--router-host", action="append",
                      help="name or address in the router's certificate (repeatable; default: "
                           "security.router_hosts)")
    init.add_argument("--force", action="store_true", help="replace an existing folder")
    sub.add_parser("rights", help="print the table of rights (Markdown)")


def main(args) -> int:
    from services.common.config import load_config

    if args.action == "rights":
        print(rights_table())
        return 0
    scfg = load_config(args.config).security
    out = args.out or Path(scfg.dir)
    auth = args.auth or scfg.auth
    robots = args.robot or list(scfg.robots)
    try:
        folders = write_profile(out, robots, auth, tuple(args.router_host or scfg.router_hosts),
                                scfg.cert_days, args.force)
    except (FileExistsError, ValueError) as exc:
        print(f"a3cqp secure init: {exc}")
        return 2
    print(f"a3cqp secure init: {auth} profile for {', '.join(robots)} in {out}: "
          f"{len(folders)} identities, router config {out / 'router' / 'access.json'}")
    return 0
