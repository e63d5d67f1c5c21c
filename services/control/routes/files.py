"""A run's checkpoints (download) and replays (made on first request, then kept)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query
from fastapi.responses import FileResponse

from services.control.routes.common import NOT_FOUND, Manager, RunId
from services.control.run_files import REPLAY_FORMATS
from services.control.schemas import (
    CheckpointPublic,
    CheckpointsPublic,
    ReplayFormat,
    ReplaysPublic,
)

router = APIRouter()


@router.get("/runs/{run_id}/checkpoints", response_model=CheckpointsPublic, responses=NOT_FOUND)
def list_checkpoints(run_id: RunId, m: Manager) -> CheckpointsPublic:
    """The run's checkpoints with their episode, size and download URL."""
    data = [
        CheckpointPublic(**c, url=f"/runs/{run_id}/checkpoints/{c['name']}")
        for c in m.files.checkpoints(run_id)
    ]
    return CheckpointsPublic(data=data, count=len(data))


@router.get(
    "/runs/{run_id}/checkpoints/{name}",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, **NOT_FOUND},
)
def download_checkpoint(
    run_id: RunId, name: Annotated[str, Path(max_length=64)], m: Manager
) -> FileResponse:
    """One checkpoint file of the run."""
    path = m.files.checkpoint_path(run_id, name)
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@router.get("/runs/{run_id}/replays", response_model=ReplaysPublic, responses=NOT_FOUND)
def list_replays(run_id: RunId, m: Manager) -> ReplaysPublic:
    """The episodes a replay can be flown at (the checkpoints') and the formats."""
    return ReplaysPublic(
        episodes=[c["episode"] for c in m.files.checkpoints(run_id)],
        formats=list(REPLAY_FORMATS),
    )


@router.get(
    "/runs/{run_id}/replays/{n}",
    response_class=FileResponse,
    responses={
        200: {"content": {t: {} for t in REPLAY_FORMATS.values()}},
        **NOT_FOUND,
    },
)
def get_replay(
    run_id: RunId,
    n: Annotated[int, Path(ge=0, le=10**8, description="A checkpoint's episode")],
    m: Manager,
    format: Annotated[ReplayFormat, Query(description="acmi (Tacview), gif or json")] = "acmi",
) -> FileResponse:
    """One battle flown by the run's teams as they were at the checkpoint of episode ``n``
    (generated on first request, then kept in the run's folder)."""
    path = m.files.replay(run_id, n, format)
    return FileResponse(path, media_type=REPLAY_FORMATS[format], filename=path.name)
