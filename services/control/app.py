"""The control plane's HTTP API: submit, list, scale, stop and watch runs; evaluate policies.

    app = create_app(ServiceSettings())        # nothing connects at import time
    uvicorn.run(app, host="127.0.0.1", port=8000)   # what `swarm serve` does

The routes live in ``services.control.routes`` (one module per resource) and call the
``RunManager`` and its parts; the logic lives in ``services.control.manager``.  Errors: 404 for an
unknown run, evaluation or file, 409 for what the run's state forbids (scaling a finished
run), 422 with FastAPI's ``detail`` list (``loc`` names the field, ``msg`` the allowed
range) for bad values, 401 without the token where one is configured.  See
``docs/control_plane.md``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Route

from services.control.errors import Conflict, InvalidInput, NotFound
from services.control.manager import RunManager
from services.control.routes import files, jobs, pages, runs, streams
from services.control.routes.common import UNAUTHORIZED, Reader
from services.control.settings import ServiceSettings
from services.control.store import Store


def create_app(settings: ServiceSettings, manager: RunManager | None = None) -> FastAPI:
    """Build the app; the manager (store, Ray connection, poller) starts with the app."""
    settings.check_exposure()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        """Start the run manager with the app (in the main thread) and shut it down after."""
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
    app.state.settings = settings  # the token check reads it (services.control.routes.common)
    add_error_handlers(app)
    # With accounts every route reads only with a token, but the health check (probes) and
    # the dashboard's page (static: it asks for the token itself).
    reading = Reader if settings.accounts else []
    app.include_router(pages.open_router)
    for module in (pages, runs, streams, files, jobs):
        app.include_router(module.router, dependencies=reading)

    def openapi() -> dict[str, Any]:
        """The schema as this server enforces it: bearer security only where a token is set."""
        if app.openapi_schema is None:
            guarded = settings.token is not None or settings.accounts
            app.openapi_schema = guard_schema(FastAPI.openapi(app), guarded)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def guard_schema(schema: dict[str, Any], guarded: bool) -> dict[str, Any]:
    """Declare the guarded routes as bearer-secured, with their 401, when the server has a
    token (the routes that change something) or accounts (every route but the health check
    and the dashboard page); without either nothing is guarded, so nothing is declared."""
    for path in schema.get("paths", {}).values():
        for operation in path.values():
            if "security" not in operation:
                continue
            if guarded:
                operation["responses"]["401"] = {
                    "description": UNAUTHORIZED["description"],
                    "content": {
                        "application/json": {"schema": {"$ref": "#/components/schemas/Problem"}}
                    },
                }
            else:
                del operation["security"]
    if not guarded:
        schema.get("components", {}).pop("securitySchemes", None)
    return schema


def add_error_handlers(app: FastAPI) -> None:
    """404 for what is not there, 409 for what the state forbids, 422 naming the field, and
    a 405 whose ``Allow`` names every method of the path."""

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:
            # Starlette names the methods of the first route that matched the path only;
            # /runs has a GET and a POST route, so both must be named.
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(methods_of(app, request))}
        return await http_exception_handler(request, exc)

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


def methods_of(app: FastAPI, request: Request) -> list[str]:
    """Every method some route of the app answers at the request's path."""
    path = request.scope["path"]
    found: set[str] = set()
    for route in app.router.routes:
        if isinstance(route, Route) and route.methods and route.path_regex.match(path):
            found |= route.methods
    return sorted(found)
