"""Runs: submit (a config or a preset), list, read, stop, scale; a league run's pool."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from agents.run_config import PRESETS, RunConfig
from services.control.routes.common import (
    FORBIDDEN,
    LOCATION,
    NOT_FOUND,
    UNPARSABLE,
    Change,
    Manager,
    RunId,
    Submitter,
    public,
    refusal,
)
from services.control.schemas import (
    LeaguePublic,
    RunCreate,
    RunPublic,
    RunsPublic,
    RunState,
    ScaleRequest,
)

router = APIRouter()


@router.post(
    "/runs",
    status_code=201,
    response_model=RunPublic,
    responses={
        200: {
            "model": RunPublic,
            "description": "Made before for this submission_id",
            "headers": LOCATION,
        },
        201: {"description": "Admitted", "headers": LOCATION},
        403: FORBIDDEN,
        **UNPARSABLE,
        **refusal(409, "The submission_id was used for another config"),
    },
)
def submit_run(body: RunCreate, response: Response, m: Manager, who: Submitter) -> RunPublic:
    """Admit a run (201), or return the one already made for this submission id (200)."""
    owner = who.name if who is not None else None
    row, created = m.submit(body.run_config(), body.submission_id, owner=owner)
    response.headers["Location"] = f"/runs/{row.id}"
    if not created:
        response.status_code = 200
    return public(m, row)


@router.get("/presets", response_model=dict[str, RunConfig])
def list_presets() -> dict[str, RunConfig]:
    """The named run configurations ``POST /runs`` takes as ``preset``."""
    return {name: make() for name, make in sorted(PRESETS.items())}


@router.get("/runs", response_model=RunsPublic)
def list_runs(
    m: Manager,
    state: Annotated[list[RunState] | None, Query(description="Only runs in these states")] = None,
    limit: Annotated[int, Query(ge=1, le=1000, description="Runs per page")] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9, description="Runs to skip")] = 0,
) -> RunsPublic:
    """One page of runs, newest first, optionally only some states."""
    rows, count = m.views.runs(state, limit, offset)
    return RunsPublic(data=[public(m, r) for r in rows], count=count)


@router.get("/runs/{run_id}", response_model=RunPublic, responses=NOT_FOUND)
def get_run(run_id: RunId, m: Manager) -> RunPublic:
    """One run: its config, state, progress and, for a failed one, its traceback."""
    return public(m, m.get(run_id))


@router.post(
    "/runs/{run_id}/stop",
    status_code=202,
    response_model=RunPublic,
    dependencies=Change,
    responses={**NOT_FOUND, 403: FORBIDDEN, **refusal(409, "The run has already ended")},
)
def stop_run(run_id: RunId, m: Manager) -> RunPublic:
    """Stop a run; 409 when it has already ended."""
    return public(m, m.stop(run_id))


@router.post(
    "/runs/{run_id}/scale",
    status_code=202,
    response_model=RunPublic,
    dependencies=Change,
    responses={
        **NOT_FOUND,
        403: FORBIDDEN,
        **UNPARSABLE,
        **refusal(409, "The run is not running"),
    },
)
def scale_run(run_id: RunId, body: ScaleRequest, m: Manager) -> RunPublic:
    """Set a running run's number of rollout workers."""
    return public(m, m.scale(run_id, body.workers))


@router.get("/runs/{run_id}/league", response_model=LeaguePublic, responses=NOT_FOUND)
def get_league(run_id: RunId, m: Manager) -> LeaguePublic:
    """A league run's opponent pool: each member's sampling weight, games and the
    learning team's wins, draws and losses against it; joins and leaves so far."""
    return LeaguePublic.model_validate(m.views.league(run_id))
