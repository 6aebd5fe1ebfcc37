"""The rule for a file that holds a secret (a password, a token, a CURVE secret key): only
its owner may read or write it, as ssh asks of a private key.

It lives here because it is the one place that all who read such a file may import:
robot_adapters imports nothing of gazed, and gazed imports robot_adapters. Each reader
raises the error of its own kind with the line :func:`loose_mode` gives.
"""

from __future__ import annotations

import shlex
import stat

ALLOWED = "0600 or 0400"


def loose_mode(setting: str, path: str, mode: int) -> str | None:
    """The one line that refuses the secret file ``path`` of ``setting`` (a configuration key
    or an option) when its ``mode`` (an ``st_mode``) lets group or others read, write or
    execute it; None when only its owner may."""
    access = []
    for who, shift in (("group", 3), ("others", 0)):
        rights = ((4, "read"), (2, "write"), (1, "execute"))
        verbs = [verb for bit, verb in rights if mode >> shift & bit]
        if verbs:
            last = verbs.pop()
            access.append((who, f"{', '.join(verbs)} and {last}" if verbs else last))
    if not access:
        return None
    if len(access) == 2 and access[0][1] == access[1][1]:
        lets = f"group and others {access[0][1]} it"
    else:
        lets = " and ".join(f"{who} {verbs} it" for who, verbs in access)
    return (
        f"{setting} = {path!r}: mode {stat.S_IMODE(mode):04o} lets {lets}; allowed: {ALLOWED} "
        f"(chmod 600 {shlex.quote(path)})"
    )
