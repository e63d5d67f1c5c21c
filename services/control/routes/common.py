"""What every route uses: the manager, who may do what (the shared token, or accounts), the
run id, a run's public shape, and the refusals a route documents (``NOT_FOUND``,
``UNPARSABLE``, ``refusal``).

Three modes, from the settings: no token (everything open, loopback only); one shared
token (``token``: it guards every request that changes something, reads stay open); and
accounts (``accounts``: every route but ``/healthz`` and the dashboard page needs an
account's token, and its role decides what it may change; ``services.control.accounts``).
"""

from __future__ import annotations

import logging
import secrets
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.control.accounts import AuthError, Principal, allowed, authenticate
from services.control.manager import RunManager
from services.control.schemas import Problem, Progress, RunPublic
from services.control.store import RunRecord


def refusal(status: int, description: str) -> dict[int | str, dict[str, Any]]:
    """One documented refusal: its status, why it happens, and its ``Problem`` body."""
    return {status: {"model": Problem, "description": description}}


NOT_FOUND = refusal(404, "No such run (or evaluation, cross-play, checkpoint, replay)")
UNPARSABLE = refusal(400, "The body is not a JSON document")
LOCATION = {
    "Location": {"description": "Where to read what was made", "schema": {"type": "string"}}
}
UNAUTHORIZED = {"model": Problem, "description": "Without the server's bearer token"}
FORBIDDEN = {"model": Problem, "description": "The account's role does not allow it"}

logger = logging.getLogger(__name__)

RunId = Annotated[str, Path(min_length=1, max_length=64, description="The run's id")]
_bearer = HTTPBearer(auto_error=False)


def _manager(request: Request) -> RunManager:
    return request.app.state.manager  # type: ignore[no-any-return]


Manager = Annotated[RunManager, Depends(_manager)]


def _refuse(message: str) -> HTTPException:
    return HTTPException(401, message, headers={"WWW-Authenticate": "Bearer"})


def _account(request: Request, creds: HTTPAuthorizationCredentials | None) -> Principal:
    """The account whose token the request carries (401 without a live one)."""
    if creds is None:
        raise _refuse("this server has accounts: send Authorization: Bearer <your token>")
    try:
        return authenticate(_manager(request).store, creds.credentials)
    except AuthError as exc:
        logger.info("refused a token on %s %s: %s", request.method, request.url.path, exc)
        raise _refuse(f"{exc}: send Authorization: Bearer <your token>") from None


Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def may_read(request: Request, creds: Credentials) -> None:
    """With accounts, any account may read; otherwise reads are open."""
    if request.app.state.settings.accounts:
        _account(request, creds)


def may_see(request: Request) -> bool:
    """Whether an open route may show what reads guard (the runs' counts): always without
    accounts; with them, for a request that carries a live token."""
    if not request.app.state.settings.accounts:
        return True
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not token:
        return False
    try:
        authenticate(_manager(request).store, token.strip())
    except AuthError:
        return False
    return True


def may_submit(request: Request, creds: Credentials) -> Principal | None:
    """Who submits (a member or an admin with accounts; None without accounts), after the
    shared token's check where the server has one."""
    settings = request.app.state.settings
    if settings.accounts:
        who = _account(request, creds)
        if not allowed(who, "submit", owner=None):
            raise HTTPException(403, f"a {who.role} may only read: this needs a member or an admin")
        return who
    token = settings.token
    if token is not None and (
        creds is None or not secrets.compare_digest(creds.credentials.encode(), token.encode())
    ):
        raise _refuse("this request changes something: send Authorization: Bearer <token>")
    return None


def may_change(run_id: RunId, request: Request, creds: Credentials) -> None:
    """Stop or scale ``run_id``: a member its own runs, an admin any (404 when unknown)."""
    who = may_submit(request, creds)
    if who is None:
        return
    row = _manager(request).get(run_id)
    if not allowed(who, "change", owner=row.owner):
        raise HTTPException(
            403, f"run {run_id} was submitted by {row.owner or 'nobody'}: only they or an admin"
        )


Auth = [Depends(may_submit)]
Change = [Depends(may_change)]
Submitter = Annotated[Principal | None, Depends(may_submit)]
Reader = [Depends(may_read)]


def public(m: RunManager, row: RunRecord) -> RunPublic:
    """A stored run as the API shows it: progress with its fraction, latest records, links."""
    p = dict(row.progress)
    target = int(p.get("target_episodes") or row.config.get("episodes", 0))
    p["target_episodes"] = target
    p["fraction"] = min(1.0, p.get("episodes", 0) / target) if target else 0.0
    base = f"/runs/{row.id}"
    return RunPublic(
        id=row.id,
        name=row.name,
        state=row.state,
        reason=row.reason,
        detail=row.detail,
        submission_id=row.submission_id,
        owner=row.owner,
        config=row.config,
        progress=Progress.model_validate(
            {k: v for k, v in p.items() if k in Progress.model_fields}
        ),
        latest=m.views.latest(row.id),
        created_at=row.created_at,
        started_at=row.started_at,
        ended_at=row.ended_at,
        links={
            "self": base,
            "metrics": f"{base}/metrics",
            "events": f"{base}/events",
            "checkpoints": f"{base}/checkpoints",
            "replays": f"{base}/replays",
            "stop": f"{base}/stop",
            "scale": f"{base}/scale",
            **({"league": f"{base}/league"} if row.config["blue"].get("kind") == "league" else {}),
        },
    )
