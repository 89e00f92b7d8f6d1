"""What a process reads of its own identity to open its Zenoh session.

``A3CQP_IDENTITY`` names the process's identity folder (a path, not a secret); the secret in it
(the TLS private key, or the password) is read only after checking that no one else can read it.
Credentials never come from the environment or the command line.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from services.common.private_files import check_private, read_private

ENV_IDENTITY = "A3CQP_IDENTITY"
MANIFEST = "identity.json"
CA, CERT, KEY, PASSWORD = "ca.pem", "cert.pem", "key.pem", "password"


class IdentityError(RuntimeError):
    """The identity folder is missing, incomplete or readable by others."""


def load_manifest(folder: Path) -> dict:
    folder = Path(folder)
    try:
        check_private(folder, directory=True)
        return json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        raise IdentityError(f"identity {folder}: {exc}") from None


def transport_config(folder: Path) -> dict:
    """The ``transport`` section of a client's Zenoh config for the identity in ``folder``."""
    folder = Path(folder)
    manifest = load_manifest(folder)
    try:
        if manifest["auth"] == "tls":
            check_private(folder / KEY)
            return {"link": {"tls": {"root_ca_certificate": str(folder / CA),
                                     "connect_certificate": str(folder / CERT),
                                     "connect_private_key": str(folder / KEY),
                                     "enable_mtls": True}}}
        password = read_private(folder / PASSWORD).decode().strip()
        return {"auth": {"usrpwd": {"user": manifest["name"], "password": password}}}
    except (OSError, KeyError) as exc:
        raise IdentityError(f"identity {folder}: {exc}") from None


def identity_from_env() -> Path | None:
    value = os.environ.get(ENV_IDENTITY)
    return Path(value) if value else None
