"""Evaluations and cross-play tables: submit, list, read."""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Response

from services.control.routes.common import (
    FORBIDDEN,
    LOCATION,
    NOT_FOUND,
    UNPARSABLE,
    Auth,
    Manager,
)
from services.control.schemas import (
    CrossplayPublic,
    CrossplaysPublic,
    EvaluationPublic,
    EvaluationsPublic,
)
from services.jobs.crossplay import CrossplayCreate
from services.jobs.policies import EvaluationCreate

router = APIRouter()


@router.post(
    "/evaluations",
    status_code=202,
    response_model=EvaluationPublic,
    dependencies=Auth,
    responses={202: {"description": "Started", "headers": LOCATION}, 403: FORBIDDEN, **UNPARSABLE},
)
def submit_evaluation(body: EvaluationCreate, response: Response, m: Manager) -> EvaluationPublic:
    """Start an evaluation of two policies; 202 with its Location."""
    row = m.jobs.submit_evaluation(body)
    response.headers["Location"] = f"/evaluations/{row.id}"
    return EvaluationPublic(**row.as_dict())


@router.get("/evaluations", response_model=EvaluationsPublic)
def list_evaluations(
    m: Manager,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> EvaluationsPublic:
    """One page of evaluations, newest first."""
    rows, count = m.jobs.page("evaluations", limit, offset)
    return EvaluationsPublic(data=[EvaluationPublic(**r.as_dict()) for r in rows], count=count)


@router.get("/evaluations/{eval_id}", response_model=EvaluationPublic, responses=NOT_FOUND)
def get_evaluation(
    eval_id: Annotated[str, Path(min_length=1, max_length=64)], m: Manager
) -> EvaluationPublic:
    """One evaluation: its request, state and, when done, its result."""
    return EvaluationPublic(**m.jobs.evaluation(eval_id).as_dict())


@router.post(
    "/crossplay",
    status_code=202,
    response_model=CrossplayPublic,
    dependencies=Auth,
    responses={202: {"description": "Started", "headers": LOCATION}, 403: FORBIDDEN, **UNPARSABLE},
)
def submit_crossplay(body: CrossplayCreate, response: Response, m: Manager) -> CrossplayPublic:
    """Play every pair of the policies (Ray tasks); poll the returned id for the table."""
    row = m.jobs.submit_crossplay(body)
    response.headers["Location"] = f"/crossplay/{row.id}"
    return CrossplayPublic(**row.as_dict())


@router.get("/crossplay", response_model=CrossplaysPublic)
def list_crossplays(
    m: Manager,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    summary: Annotated[
        bool, Query(description="Results without the tables: only the pairs done")
    ] = False,
) -> CrossplaysPublic:
    """One page of cross-play tables, newest first (``summary``: without the tables)."""
    rows, count = m.jobs.page("crossplays", limit, offset)
    if summary:
        rows = [replace(r, result=_progress_only(r.result)) for r in rows]
    return CrossplaysPublic(data=[CrossplayPublic(**r.as_dict()) for r in rows], count=count)


def _progress_only(result: dict[str, Any] | None) -> dict[str, Any]:
    return {k: v for k, v in (result or {}).items() if k in ("pairs_done", "pairs_total")}


@router.get("/crossplay/{job_id}", response_model=CrossplayPublic, responses=NOT_FOUND)
def get_crossplay(
    job_id: Annotated[str, Path(min_length=1, max_length=64)], m: Manager
) -> CrossplayPublic:
    """One cross-play table: its request, progress and, when done, its result."""
    return CrossplayPublic(**m.jobs.crossplay(job_id).as_dict())
