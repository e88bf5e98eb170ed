"""`ehss-host keygen`: CURVE key pairs in zmq.auth's file format.

    keys/server.key, keys/server.key_secret      the service's pair ([channel] curve_server_secret)
    keys/<client>.key, keys/<client>.key_secret  one pair per host PC
    keys/allowed/<client>.key                    the allow-list ([channel] curve_allow_dir)

A client is admitted only if its public key file is in the allow-list directory; remove the
file (and restart the service) to revoke it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import zmq.auth


def keygen(key_dir: str | Path, client: str = "client", server: str = "server",
           force: bool = False) -> dict[str, str]:
    """Create the server pair (unless present), one client pair, and allow the client."""
    d = Path(key_dir)
    d.mkdir(parents=True, exist_ok=True)
    allowed = d / "allowed"
    allowed.mkdir(exist_ok=True)
    out: dict[str, str] = {}
    for name, role in ((server, "server"), (client, "client")):
        pub, sec = d / f"{name}.key", d / f"{name}.key_secret"
        if force or not sec.exists() or role == "client":
            if sec.exists() and not force:
                raise FileExistsError(f"{sec} exists; pass --force to replace it")
            zmq.auth.create_certificates(d, name)
            os.chmod(sec, 0o600)  # a secret key is readable by its owner only
        out[f"{role}_public"], out[f"{role}_secret"] = str(pub), str(sec)
    shutil.copy(d / f"{client}.key", allowed / f"{client}.key")
    out["allowed"] = str(allowed / f"{client}.key")
    return out
