"""Accounts: who may read, submit, stop and scale, and how their API tokens are checked.

    user, token = create_user(store, "ana", "member")   # the token is shown once, never stored
    who = authenticate(store, token)                    # a Principal, or AuthError (401)
    allowed(who, "stop", owner="bob")                   # False: a member stops only own runs

Roles (``ROLES``): ``viewer`` reads everything (runs, metrics, events, downloads, jobs);
``member`` also submits runs, evaluations and cross-play tables, and stops or scales the runs
it submitted; ``admin`` does everything, to every run.

A token is ``swarm_<user id>_<secret>``: the id finds the account, and only the SHA-256 of
the 256-bit random secret is stored (a secret that long needs no slow hash: nothing can be
guessed from its digest).  The stored and the presented digests are compared with
``hmac.compare_digest``, in time that does not depend on where they differ, and compared even
for an unknown id; an unknown id, a deleted account and a wrong secret are the same 401 ("not
valid"), and only the holder of a right secret learns that it was revoked.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from dataclasses import dataclass
from typing import Literal

from services.control.store import Store, UserRecord

Role = Literal["viewer", "member", "admin"]
ROLES: tuple[Role, ...] = ("viewer", "member", "admin")
PREFIX = "swarm_"
# What each role may do: read anything; submit; stop or scale a run (own, or any).
ACTIONS = {
    "viewer": {"read"},
    "member": {"read", "submit", "change_own"},
    "admin": {"read", "submit", "change_own", "change_any"},
}


class AuthError(Exception):
    """A request without a valid token (401)."""


@dataclass(frozen=True)
class Principal:
    """Who sent a request: an account's name and role (``admin`` for the shared token)."""

    name: str
    role: Role


def check_role(role: str) -> Role:
    """``role`` if it is one of ``ROLES``; a ValueError naming the allowed ones otherwise."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    return role  # type: ignore[return-value]


def digest(secret: str) -> str:
    """The stored form of a token's secret."""
    return hashlib.sha256(secret.encode()).hexdigest()


def new_token(user_id: str) -> tuple[str, str]:
    """A fresh token for the account ``user_id`` and the digest to store."""
    secret = secrets.token_urlsafe(32)
    return f"{PREFIX}{user_id}_{secret}", digest(secret)


def create_user(store: Store, name: str, role: str) -> tuple[UserRecord, str]:
    """Make an account; its record and its token (shown once: only its digest is kept)."""
    role = check_role(role)
    if not name or len(name) > 64 or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"name must be 1-64 letters, digits, - or _, got {name!r}")
    if store.user_named(name) is not None:
        raise ValueError(f"name {name!r} is taken")
    user_id = secrets.token_hex(6)
    token, hashed = new_token(user_id)
    record = UserRecord(id=user_id, name=name, role=role, token_hash=hashed, created_at=time.time())
    store.insert_user(record)
    return record, token


def rotate_token(store: Store, user: UserRecord) -> str:
    """A new token for ``user`` (the old one stops working; a revoked account is restored)."""
    token, hashed = new_token(user.id)
    store.update_user(user.id, token_hash=hashed, revoked_at=None)
    return token


def authenticate(store: Store, token: str) -> Principal:
    """The account a token belongs to; AuthError for any token that is not a live one."""
    user_id, secret = _parts(token)
    user = store.user(user_id) if user_id else None
    # Compared even without an account, so that a missing one takes the same time.
    stored = user.token_hash if user is not None else digest("")
    matches = hmac.compare_digest(stored.encode(), digest(secret).encode())
    if user is None or not matches:
        raise AuthError("the token is not valid")
    if user.revoked_at is not None:
        raise AuthError("the token was revoked")
    if user.role not in ROLES:  # a row edited by hand: refuse rather than guess
        raise AuthError(f"the account's role {user.role!r} is not one of {', '.join(ROLES)}")
    return Principal(name=user.name, role=check_role(user.role))


def _parts(token: str) -> tuple[str, str]:
    if not token.startswith(PREFIX):
        return "", token
    user_id, _, secret = token[len(PREFIX) :].partition("_")
    return user_id, secret


def allowed(who: Principal, action: Literal["read", "submit", "change"], owner: str | None) -> bool:
    """Whether ``who`` may ``action`` (``change``: stop or scale the run ``owner`` submitted)."""
    can = ACTIONS[who.role]
    if action != "change":
        return action in can
    return "change_any" in can or ("change_own" in can and owner == who.name)
