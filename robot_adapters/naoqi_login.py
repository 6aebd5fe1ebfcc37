"""How gazed logs in to NAOqi 2.9 (``tcps://``): the password, from the settings, the
environment or an owner-only file, and qi's authenticator factory (docs/pepper.md)."""

from __future__ import annotations

import os
from typing import Any

from robot_adapters.base import AdapterError
from robot_adapters.secret_file import loose_mode

# bandit B105: the variable's name, not a password.
PASSWORD_VARIABLE = "GAZED_ROBOT_PASSWORD"  # nosec B105
"""The environment variable that may hold the robot's password (not in any file)."""


def read_password(given: str, password_file: str) -> str:
    """The password: ``given``, else :data:`PASSWORD_VARIABLE`, else the first line of
    ``password_file``, which only its owner may read (:func:`loose_mode`)."""
    given = given or os.environ.get(PASSWORD_VARIABLE, "")
    if given or not password_file:
        return given
    try:
        with open(password_file, encoding="utf-8") as file:
            mode = os.fstat(file.fileno()).st_mode  # of the file read, not of a name
            loose = loose_mode("robot.password_file", password_file, mode)
            if loose is not None:
                raise AdapterError(loose)
            return file.readline().rstrip("\r\n")
    except OSError as why:
        raise AdapterError(
            f"robot.password_file {password_file!r}: cannot read it ({why.strerror})"
        ) from None


class Authenticators:
    """qi's client authenticator factory for NAOqi 2.9 (user and password)."""

    def __init__(self, user: str, password: str) -> None:
        self._user, self._password = user, password

    def newAuthenticator(self) -> Any:
        """One authenticator, as qi asks for each connection."""
        user, password = self._user, self._password

        class Authenticator:
            def initialAuthData(self) -> dict[str, str]:
                return {"user": user, "token": password}

        return Authenticator()
