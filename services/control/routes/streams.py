"""A run's history as metric columns, and its items as Server-Sent Events."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import WithJsonSchema
from starlette.concurrency import run_in_threadpool

from services.control.routes.common import NOT_FOUND, Manager, RunId
from services.control.run_views import METRICS

router = APIRouter()

SSE_PING_S = 15.0  # a comment line this often keeps proxies from closing a quiet stream
SSE_POLL_S = 0.05  # how often a stream looks for new items


@router.get(
    "/runs/{run_id}/metrics",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}}, **NOT_FOUND},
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
    # Built here when the run's view is in memory and free at once (a few milliseconds of
    # work); a first read from the store, or a view another thread holds, goes to a thread,
    # so the event loop never waits.
    body = m.views.metrics_now(run_id, names, start, end)
    if body is None:
        body = await run_in_threadpool(m.views.metrics, run_id, names, start, end)
    return Response(body, media_type="application/json")


@router.get(
    "/runs/{run_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}, **NOT_FOUND},
)
async def run_events(
    run_id: RunId,
    request: Request,
    m: Manager,
    last_event_id: Annotated[
        int | None,
        Header(ge=0, le=2**62, description="Resume after this event id"),
        # a header is a string or absent, never null: the schema says integer, not anyOf null
        WithJsonSchema({"type": "integer", "minimum": 0, "maximum": 2**62}),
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
        """The run's items past the cursor as SSE, then new ones as they come, until it ends."""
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
