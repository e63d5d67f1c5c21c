"""``swarm serve``: the control plane (FastAPI on uvicorn) with its dashboard.

    swarm serve                                   # 127.0.0.1:8000, embedded Ray, runs/swarm.db
    swarm serve --host 0.0.0.0 --token s3cret     # beyond loopback: a token is required
    swarm serve --demo                            # and submit a short MASAC-vs-MADDPG run
    swarm serve --demo --exit-after-demo          # what `make run` does

Options override the ``SWARM_*`` environment (``services.control.settings.ServiceSettings``).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from services.cli.registry import UsageError, _error_text, _int_between, command

DEMO_EPISODES = 200

logger = logging.getLogger(__name__)


def _serve_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", metavar="ADDR", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=_int_between(0, 65535), metavar="N", help="port (default 8000)")
    p.add_argument("--ray-address", metavar="ADDR", help="Ray cluster (default: embedded Ray)")
    p.add_argument("--data-dir", type=Path, metavar="DIR", help="runs folder (default runs)")
    p.add_argument(
        "--database-url",
        metavar="URL",
        help="sqlite:///PATH or postgresql://USER:PASSWORD@HOST/DB (default DIR/swarm.db)",
    )
    p.add_argument("--token", metavar="TOKEN", help="bearer token for changes (or SWARM_TOKEN)")
    p.add_argument(
        "--accounts",
        action="store_true",
        default=None,
        help="accounts with roles (swarm admin): every route needs a token (or SWARM_ACCOUNTS)",
    )
    p.add_argument(
        "--demo",
        action="store_true",
        help=f"submit a {DEMO_EPISODES}-episode 5v5 run (MASAC red vs MADDPG blue) once up",
    )
    p.add_argument(
        "--exit-after-demo", action="store_true", help="with --demo: stop when the demo run ends"
    )


def settings_from(args: argparse.Namespace) -> Any:
    """The control plane's settings: the given flags over the environment's ``SWARM_*``."""
    from services.control.settings import ServiceSettings

    given = {
        k: getattr(args, k)
        for k in ("host", "port", "ray_address", "data_dir", "database_url", "token", "accounts")
        if getattr(args, k) is not None
    }
    try:
        return ServiceSettings(**given)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        flag = "--" + str(err["loc"][0]).replace("_", "-") if err["loc"] else "--host"
        raise UsageError(flag, _error_text(err)) from None


@command("serve", help="run the HTTP control plane and dashboard", add_arguments=_serve_arguments)
def serve(args: argparse.Namespace) -> int:
    """Serve the control plane until interrupted (Ctrl-C suspends embedded runs cleanly)."""
    import uvicorn

    from services.control.app import create_app
    from services.control.manager import RunManager
    from services.control.store import DatabaseError, Store

    settings = settings_from(args)
    try:
        settings.check_exposure()
    except ValueError as exc:
        raise UsageError("--host", str(exc)) from None
    try:  # before the server starts: a database it cannot use is an exit, not a 500
        store = Store(settings.database)
    except DatabaseError as exc:
        logger.error("cannot start: %s", exc)
        print(f"swarm serve: {exc}", file=sys.stderr)
        return 1
    app = create_app(settings, RunManager(settings, store))
    # log_config=None: uvicorn's loggers go through the handler `swarm` installed (services.logs).
    config = uvicorn.Config(
        app, host=settings.host, port=settings.port, log_config=None, access_log=False
    )
    server = uvicorn.Server(config)
    if args.demo:
        threading.Thread(
            target=_demo, args=(server, settings, args.exit_after_demo), daemon=True
        ).start()
    else:
        threading.Thread(target=_announce, args=(server, settings), daemon=True).start()
    server.run()
    return 0


def _address(server: Any, settings: Any) -> str | None:
    deadline = time.monotonic() + 300
    while not server.started and time.monotonic() < deadline:
        if server.should_exit:
            return None
        time.sleep(0.1)
    if not server.started:
        return None
    port = settings.port
    for s in getattr(server, "servers", []) or []:
        for sock in s.sockets:
            port = sock.getsockname()[1]
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    return f"http://{host}:{port}"


def _announce(server: Any, settings: Any) -> None:
    url = _address(server, settings)
    if url is not None:
        print(f"control plane up: dashboard at {url}/  (API docs at {url}/docs)", flush=True)


def _demo(server: Any, settings: Any, exit_after: bool) -> None:
    """Submit the demo run through the HTTP API, print where to watch it, optionally exit."""
    import httpx

    from agents.run_config import preset

    url = _address(server, settings)
    if url is None:
        return
    run = preset("masac-vs-maddpg").model_copy(update={"episodes": DEMO_EPISODES})
    headers = {"Authorization": f"Bearer {settings.token}"} if settings.token else {}
    body = {"config": run.model_dump(mode="json"), "submission_id": f"demo-{os.getpid()}"}
    reply = httpx.post(f"{url}/runs", json=body, headers=headers, timeout=60)
    if reply.status_code >= 400:
        print(f"demo run refused: {reply.status_code} {reply.text}", flush=True)
        server.should_exit = exit_after
        return
    run_id = reply.json()["id"]
    print(f"control plane up: dashboard at {url}/#run={run_id}", flush=True)
    print(f"demo run {run_id}: {DEMO_EPISODES} episodes, MASAC red vs MADDPG blue", flush=True)
    last = -1
    while True:
        time.sleep(2.0)
        try:
            r = httpx.get(f"{url}/runs/{run_id}", timeout=30).json()
        except httpx.HTTPError:
            continue
        p = r["progress"]
        if p.get("episodes", 0) != last:
            last = p.get("episodes", 0)
            rates = p.get("win_rates") or {}
            print(
                f"  episode {last}/{p.get('target_episodes')}: red wins "
                f"{rates.get('red', 0):.0%}, blue wins {rates.get('blue', 0):.0%}, "
                f"draws {rates.get('draw', 0):.0%}",
                flush=True,
            )
        if r["state"] in ("succeeded", "failed", "stopped"):
            print(f"demo run {run_id} {r['state']}" + (f": {r['reason']}" if r["reason"] else ""))
            print(f"its folder: {settings.data_dir / run_id}", flush=True)
            if exit_after:
                server.should_exit = True
            return
