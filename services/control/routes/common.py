"""What every route uses: the manager, the token check, the run id, a run's public shape,
and the refusals a route documents (``NOT_FOUND``, ``UNPARSABLE``, ``refusal``)."""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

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

RunId = Annotated[str, Path(min_length=1, max_length=64, description="The run's id")]
_bearer = HTTPBearer(auto_error=False)


def _manager(request: Request) -> RunManager:
    return request.app.state.manager  # type: ignore[no-any-return]


Manager = Annotated[RunManager, Depends(_manager)]


def authorized(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Where the server has a token, a request that changes something must carry it."""
    token = request.app.state.settings.token
    if token is None:
        return
    if creds is None or not secrets.compare_digest(creds.credentials.encode(), token.encode()):
        raise HTTPException(
            401,
            "this request changes something: send Authorization: Bearer <token>",
            headers={"WWW-Authenticate": "Bearer"},
        )


Auth = [Depends(authorized)]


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
