"""One error base with a machine-readable code, and one reading of a pydantic error.

Every refusal the service, the rig, the host link or a client reports is a
`CodedError`: `code` (a stable word a program can branch on, listed in
docs/protocol.md for the host link) and `message` (what was wrong, for a person). The
code is chosen where the error is raised, never parsed back out of the text.
"""

from __future__ import annotations

from pydantic import ValidationError


class CodedError(Exception):
    """An error with a `code` (machine-readable) and a `message` (what was wrong)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class ServiceError(CodedError):
    """A refused service call; a refused request changes nothing on the rig."""


def first_error(exc: ValidationError, prefix: str = "") -> tuple[str, str]:
    """(dotted key, message) of a validation error's first entry; the key starts with
    `prefix` (e.g. ``rig.options``), and is `prefix` alone when the error has no
    location."""
    err = exc.errors(include_url=False)[0]
    key = ".".join(str(p) for p in err["loc"])
    if prefix:
        key = f"{prefix}.{key}" if key else prefix
    return key, str(err["msg"])


__all__ = ["CodedError", "ServiceError", "first_error"]
