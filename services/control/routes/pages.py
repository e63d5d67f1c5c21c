"""The dashboard page, the health check and the Prometheus exposition."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter, Request, Response
from fastapi.responses import HTMLResponse

from services.control.routes.common import Manager, may_see
from services.control.schemas import (
    Health,
)

router = APIRouter()
# Open even on a server with accounts: the page (it asks for a token) and the health check.
open_router = APIRouter()


@open_router.get("/", response_class=HTMLResponse, include_in_schema=False)
def dashboard() -> HTMLResponse:
    """The dashboard page (static HTML; it reads the API for its plots)."""
    page = resources.files("services.control").joinpath("static/dashboard.html").read_text("utf-8")
    return HTMLResponse(page)


@open_router.get("/healthz", response_model=Health)
def healthz(request: Request, m: Manager) -> Health:
    """Whether Ray and the database answer now, and how many runs are in each state (on a
    server with accounts, the counts only for a request with an account's token)."""
    import ray

    ok = ray.is_initialized()
    return Health(
        status="ok" if ok and not m.poll_errors else "degraded",
        ray=ok,
        database=m.views.database_mode(),
        polls=m.lease.held,
        runs=m.views.counts() if may_see(request) else {},
    )


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}})
def prometheus(m: Manager) -> Response:
    """Every run's latest progress in the Prometheus text format."""
    from services.control.prometheus import exposition

    body, content_type = exposition(m)
    return Response(body, media_type=content_type)
