"""The control plane's HTTP API: submit, list, scale, stop and watch runs; evaluate policies.

    app = create_app(ServiceSettings())        # nothing connects at import time
    uvicorn.run(app, host="127.0.0.1", port=8000)   # what `swarm serve` does

Routes validate, call the ``RunManager`` and shape the reply; the logic lives in
``services.manager``.  Errors: 404 for an unknown run, evaluation or file, 409 for what the
run's state forbids (scaling a finished run), 422 with FastAPI's ``detail`` list (``loc``
names the field, ``msg`` the allowed range) for bad values, 401 without the token where one
is configured.  See ``docs/control_plane.md``.
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import resources
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Header, HTTPException, Path, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from agents.run_config import PRESETS, RunConfig
from services.crossplay import CrossplayCreate
from services.errors import Conflict, InvalidInput, NotFound
from services.manager import RunManager
from services.policies import EvaluationCreate
from services.run_files import REPLAY_FORMATS
from services.run_views import METRICS
from services.schemas import (
    CheckpointPublic,
    CheckpointsPublic,
    CrossplayPublic,
    CrossplaysPublic,
    EvaluationPublic,
    EvaluationsPublic,
    Health,
    LeaguePublic,
    Progress,
    ReplaysPublic,
    RunCreate,
    RunPublic,
    RunsPublic,
    RunState,
    ScaleRequest,
)
from services.settings import ServiceSettings
from services.store import Store

SSE_PING_S = 15.0
SSE_POLL_S = 0.05
RunId = Annotated[str, Path(min_length=1, max_length=64, description="The run's id")]
_bearer = HTTPBearer(auto_error=False)


def _manager(request: Request) -> RunManager:
    return request.app.state.manager  # type: ignore[no-any-return]


Manager = Annotated[RunManager, Depends(_manager)]


def create_app(  # noqa: C901 - every route a closure; issue 20 splits it into routers
    settings: ServiceSettings, manager: RunManager | None = None
) -> FastAPI:
    """Build the app; the manager (store, Ray connection, poller) starts with the app."""
    settings.check_exposure()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        mgr = manager or RunManager(settings, Store(settings.database))
        app.state.manager = mgr
        if not mgr.started:
            mgr.start()  # in the main thread: Ray installs its signal handlers there
        try:
            yield
        finally:
            await run_in_threadpool(mgr.shutdown)

    app = FastAPI(
        title="UAV swarm training control plane",
        version="0.1.0",
        description="Submit, scale, stop and watch MADDPG/MASAC training runs on Ray.",
        lifespan=lifespan,
    )

    def authorized(
        creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> None:
        if settings.token is None:
            return
        if creds is None or not secrets.compare_digest(
            creds.credentials.encode(), settings.token.encode()
        ):
            raise HTTPException(
                401,
                "this request changes something: send Authorization: Bearer <token>",
                headers={"WWW-Authenticate": "Bearer"},
            )

    Auth = [Depends(authorized)]

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(InvalidInput)
    async def _invalid(_: Request, exc: InvalidInput) -> JSONResponse:
        detail = [{"loc": list(exc.loc), "msg": exc.message, "type": "value_error"}]
        return JSONResponse({"detail": detail}, status_code=422)

    def public(m: RunManager, row: dict[str, Any]) -> RunPublic:
        p = dict(row["progress"])
        target = int(p.get("target_episodes") or row["config"].get("episodes", 0))
        p["target_episodes"] = target
        p["fraction"] = min(1.0, p.get("episodes", 0) / target) if target else 0.0
        base = f"/runs/{row['id']}"
        return RunPublic(
            id=row["id"],
            name=row["name"],
            state=row["state"],
            reason=row["reason"],
            detail=row.get("detail"),
            submission_id=row["submission_id"],
            config=row["config"],
            progress=Progress.model_validate(
                {k: v for k, v in p.items() if k in Progress.model_fields}
            ),
            latest=m.views.latest(row["id"]),
            created_at=row["created_at"],
            started_at=row["started_at"],
            ended_at=row["ended_at"],
            links={
                "self": base,
                "metrics": f"{base}/metrics",
                "events": f"{base}/events",
                "checkpoints": f"{base}/checkpoints",
                "replays": f"{base}/replays",
                "stop": f"{base}/stop",
                "scale": f"{base}/scale",
                **(
                    {"league": f"{base}/league"}
                    if row["config"]["blue"].get("kind") == "league"
                    else {}
                ),
            },
        )

    # -- pages and health ---------------------------------------------------------------------
    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def dashboard() -> HTMLResponse:
        page = resources.files("services").joinpath("static/dashboard.html").read_text("utf-8")
        return HTMLResponse(page)

    @app.get("/healthz", response_model=Health)
    def healthz(m: Manager) -> Health:
        import ray

        ok = ray.is_initialized()
        return Health(
            status="ok" if ok and not m.poll_errors else "degraded",
            ray=ok,
            database=m.database_mode(),
            runs=m.counts(),
        )

    @app.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}})
    def prometheus(m: Manager) -> Response:
        from services.prometheus import exposition

        body, content_type = exposition(m)
        return Response(body, media_type=content_type)

    # -- runs -----------------------------------------------------------------------------------
    @app.post("/runs", status_code=201, response_model=RunPublic, dependencies=Auth)
    def submit_run(body: RunCreate, response: Response, m: Manager) -> RunPublic:
        row, created = m.submit(body.run_config(), body.submission_id)
        response.headers["Location"] = f"/runs/{row['id']}"
        if not created:
            response.status_code = 200
        return public(m, row)

    @app.get("/presets", response_model=dict[str, RunConfig])
    def list_presets() -> dict[str, RunConfig]:
        """The named run configurations ``POST /runs`` takes as ``preset``."""
        return {name: make() for name, make in sorted(PRESETS.items())}

    @app.get("/runs", response_model=RunsPublic)
    def list_runs(
        m: Manager,
        state: Annotated[
            list[RunState] | None, Query(description="Only runs in these states")
        ] = None,
        limit: Annotated[int, Query(ge=1, le=1000, description="Runs per page")] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9, description="Runs to skip")] = 0,
    ) -> RunsPublic:
        rows, count = m.list_runs(state, limit, offset)
        return RunsPublic(data=[public(m, r) for r in rows], count=count)

    @app.get("/runs/{run_id}", response_model=RunPublic)
    def get_run(run_id: RunId, m: Manager) -> RunPublic:
        return public(m, m.get(run_id))

    @app.post("/runs/{run_id}/stop", status_code=202, response_model=RunPublic, dependencies=Auth)
    def stop_run(run_id: RunId, m: Manager) -> RunPublic:
        return public(m, m.stop(run_id))

    @app.post("/runs/{run_id}/scale", status_code=202, response_model=RunPublic, dependencies=Auth)
    def scale_run(run_id: RunId, body: ScaleRequest, m: Manager) -> RunPublic:
        return public(m, m.scale(run_id, body.workers))

    @app.get(
        "/runs/{run_id}/metrics",
        response_class=Response,
        responses={200: {"content": {"application/json": {}}}},
    )
    async def run_metrics(
        run_id: RunId,
        m: Manager,
        name: Annotated[
            list[str] | None,
            Query(description=f"Metrics to return (default all): {', '.join(METRICS)}"),
        ] = None,
        start: Annotated[int | None, Query(ge=0, le=10**9, description="First episode")] = None,
        end: Annotated[int | None, Query(ge=0, le=10**9, description="Last episode")] = None,
    ) -> Response:
        """Episode series (win rates over the window, returns, mean rewards, kills, losses,
        temperatures, noise) and throughput series (steps/s, updates/s, policy lag,
        samples per insert, workers) as columns, each with its ``episode`` column."""
        names = [n for item in name or () for n in item.split(",") if n] or None
        # In a thread: building a reply (or a first read from the store) never holds the loop.
        body = await run_in_threadpool(m.views.metrics, run_id, names, start, end)
        return Response(body, media_type="application/json")

    @app.get(
        "/runs/{run_id}/events",
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}}},
    )
    async def run_events(
        run_id: RunId,
        request: Request,
        m: Manager,
        last_event_id: Annotated[
            int | None, Header(ge=0, le=2**62, description="Resume after this event id")
        ] = None,
        after: Annotated[
            int | None, Query(ge=0, le=2**62, description="Resume after this event id")
        ] = None,
    ) -> StreamingResponse:
        """Server-Sent Events: ``episode``, ``throughput``, ``log``, ``league`` (a member of a
        league's pool joined, left or was refused) and ``state`` items as they arrive, each
        with its id; ``end`` once the run has ended and everything is sent."""
        await run_in_threadpool(m.get, run_id)  # a database read: never on the event loop
        start = last_event_id if last_event_id is not None else (after or 0)

        async def stream() -> AsyncIterator[bytes]:
            cursor = start
            quiet = 0.0
            yield b"retry: 1000\n\n"
            while True:
                items, ended = await run_in_threadpool(m.views.events_after, run_id, cursor)
                for seq, kind, data in items:
                    yield f"id: {seq}\nevent: {kind}\ndata: {data}\n\n".encode()
                    cursor = seq
                if items:
                    quiet = 0.0
                elif ended:  # the state item comes last: everything was sent
                    yield b"event: end\ndata: {}\n\n"
                    return
                if await request.is_disconnected():
                    return
                await asyncio.sleep(SSE_POLL_S)
                quiet += SSE_POLL_S
                if quiet >= SSE_PING_S:
                    quiet = 0.0
                    yield b": ping\n\n"

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.get("/runs/{run_id}/league", response_model=LeaguePublic)
    def get_league(run_id: RunId, m: Manager) -> LeaguePublic:
        """A league run's opponent pool: each member's sampling weight, games and the
        learning team's wins, draws and losses against it; joins and leaves so far."""
        return LeaguePublic.model_validate(m.views.league(run_id))

    @app.get("/runs/{run_id}/checkpoints", response_model=CheckpointsPublic)
    def list_checkpoints(run_id: RunId, m: Manager) -> CheckpointsPublic:
        data = [
            CheckpointPublic(**c, url=f"/runs/{run_id}/checkpoints/{c['name']}")
            for c in m.files.checkpoints(run_id)
        ]
        return CheckpointsPublic(data=data, count=len(data))

    @app.get(
        "/runs/{run_id}/checkpoints/{name}",
        response_class=FileResponse,
        responses={200: {"content": {"application/octet-stream": {}}}},
    )
    def download_checkpoint(
        run_id: RunId, name: Annotated[str, Path(max_length=64)], m: Manager
    ) -> FileResponse:
        path = m.files.checkpoint_path(run_id, name)
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    @app.get("/runs/{run_id}/replays", response_model=ReplaysPublic)
    def list_replays(run_id: RunId, m: Manager) -> ReplaysPublic:
        return ReplaysPublic(
            episodes=[c["episode"] for c in m.files.checkpoints(run_id)],
            formats=list(REPLAY_FORMATS),
        )

    @app.get(
        "/runs/{run_id}/replays/{n}",
        response_class=FileResponse,
        responses={
            200: {"content": {t: {} for t in REPLAY_FORMATS.values()}},
        },
    )
    def get_replay(
        run_id: RunId,
        n: Annotated[int, Path(ge=0, le=10**8, description="A checkpoint's episode")],
        m: Manager,
        format: Annotated[str, Query(description="acmi (Tacview), gif or json")] = "acmi",
    ) -> FileResponse:
        """One battle flown by the run's teams as they were at the checkpoint of episode ``n``
        (generated on first request, then kept in the run's folder)."""
        path = m.files.replay(run_id, n, format)
        return FileResponse(path, media_type=REPLAY_FORMATS[format], filename=path.name)

    # -- evaluations ------------------------------------------------------------------------------
    @app.post("/evaluations", status_code=202, response_model=EvaluationPublic, dependencies=Auth)
    def submit_evaluation(
        body: EvaluationCreate, response: Response, m: Manager
    ) -> EvaluationPublic:
        row = m.jobs.submit_evaluation(body)
        response.headers["Location"] = f"/evaluations/{row['id']}"
        return EvaluationPublic(**row)

    @app.get("/evaluations", response_model=EvaluationsPublic)
    def list_evaluations(
        m: Manager,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> EvaluationsPublic:
        rows, count = m.jobs.page("evaluations", limit, offset)
        return EvaluationsPublic(data=[EvaluationPublic(**r) for r in rows], count=count)

    @app.get("/evaluations/{eval_id}", response_model=EvaluationPublic)
    def get_evaluation(
        eval_id: Annotated[str, Path(min_length=1, max_length=64)], m: Manager
    ) -> EvaluationPublic:
        return EvaluationPublic(**m.jobs.evaluation(eval_id))

    # -- cross-play -------------------------------------------------------------------------------
    @app.post("/crossplay", status_code=202, response_model=CrossplayPublic, dependencies=Auth)
    def submit_crossplay(body: CrossplayCreate, response: Response, m: Manager) -> CrossplayPublic:
        """Play every pair of the policies (Ray tasks); poll the returned id for the table."""
        row = m.jobs.submit_crossplay(body)
        response.headers["Location"] = f"/crossplay/{row['id']}"
        return CrossplayPublic(**row)

    @app.get("/crossplay", response_model=CrossplaysPublic)
    def list_crossplays(
        m: Manager,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
        summary: Annotated[
            bool, Query(description="Results without the tables: only the pairs done")
        ] = False,
    ) -> CrossplaysPublic:
        rows, count = m.jobs.page("crossplays", limit, offset)
        if summary:
            for r in rows:
                res = r["result"] or {}
                r["result"] = {k: res[k] for k in ("pairs_done", "pairs_total") if k in res}
        return CrossplaysPublic(data=[CrossplayPublic(**r) for r in rows], count=count)

    @app.get("/crossplay/{job_id}", response_model=CrossplayPublic)
    def get_crossplay(
        job_id: Annotated[str, Path(min_length=1, max_length=64)], m: Manager
    ) -> CrossplayPublic:
        return CrossplayPublic(**m.jobs.crossplay(job_id))

    return app
