"""What the control plane refuses, as exceptions the HTTP layer maps to status codes."""

from __future__ import annotations


class NotFound(Exception):
    """An unknown run, evaluation, checkpoint or replay (HTTP 404)."""


class Conflict(Exception):
    """A request the object's state does not allow (HTTP 409)."""


class InvalidInput(Exception):
    """A value out of its allowed range (HTTP 422); ``loc`` names the field."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message
