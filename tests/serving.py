"""A real control plane for tests: ``swarm serve`` in a subprocess on a loopback port."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from tests import helpers

# The suite's small run (tests.helpers) as the JSON body of POST /runs: 400 episodes of 4
# battles, a checkpoint every 40, half a CPU per worker.
SMALL_RUN: dict[str, Any] = helpers.small_run(
    name="small",
    episodes=400,
    n_battles=4,
    checkpoint_every=40,
    metrics_window=20,
    seed=0,
    distributed={"worker_cpus": 0.5},
).model_dump(mode="json")


def small_run(**changes: Any) -> dict[str, Any]:
    """``SMALL_RUN`` with fields replaced as given, unchecked (bad input is sent as it is);
    ``workers`` sets the rollout workers."""
    run = json.loads(json.dumps(SMALL_RUN))
    for key, value in changes.items():
        if key == "workers":
            run["distributed"]["workers"] = value
        else:
            run[key] = value
    return run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """``swarm serve`` with its own data folder; ``restart()`` keeps folder and database."""

    def __init__(
        self,
        data_dir: Path,
        *,
        token: str | None = None,
        ray_address: str | None = None,
        env: dict[str, str] | None = None,
        database_url: str | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.database_url = database_url  # None: SQLite in the data folder
        self.read_token: str | None = None  # sent by get() (a server with accounts)
        self.token = token
        self.ray_address = ray_address
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.extra_env = env or {}
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = data_dir.parent / f"serve-{self.port}.log"

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def start(self, timeout: float = 120.0) -> Server:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SWARM_")}
        env.pop("RAY_ADDRESS", None)
        env.update({"RAY_USAGE_STATS_ENABLED": "0", **self.extra_env})
        cmd = [
            sys.executable,
            "-m",
            "services.cli",
            "serve",
            "--port",
            str(self.port),
            "--data-dir",
            str(self.data_dir),
        ]
        if self.token:
            cmd += ["--token", self.token]
        if self.ray_address:
            cmd += ["--ray-address", self.ray_address]
        if self.database_url:
            cmd += ["--database-url", self.database_url]
        self.proc = subprocess.Popen(
            cmd, stdout=self.log.open("ab"), stderr=subprocess.STDOUT, env=env
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        raise RuntimeError(f"server did not come up: {self.log.read_text()[-3000:]}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 180.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=30)

    def restart(self) -> Server:
        self.stop()
        return self.start()

    # -- HTTP --------------------------------------------------------------------------------
    def get(self, path: str, **kw: Any) -> httpx.Response:
        if self.read_token:
            kw["headers"] = {"Authorization": f"Bearer {self.read_token}", **kw.get("headers", {})}
        return httpx.get(self.url + path, timeout=60, **kw)

    def post(self, path: str, *, auth: bool = True, **kw: Any) -> httpx.Response:
        headers = {**(self.headers if auth else {}), **kw.pop("headers", {})}
        return httpx.post(self.url + path, timeout=60, headers=headers, **kw)

    def submit(self, config: dict[str, Any], **body: Any) -> dict[str, Any]:
        r = self.post("/runs", json={"config": config, **body})
        assert r.status_code in (200, 201), r.text
        return dict(r.json())

    def run(self, run_id: str) -> dict[str, Any]:
        r = self.get(f"/runs/{run_id}")
        assert r.status_code == 200, r.text
        return dict(r.json())

    def wait_for(self, run_id: str, check: Any, timeout: float = 180.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            run = self.run(run_id)
            if check(run):
                return run
            time.sleep(0.3)
        raise AssertionError(f"timed out waiting on run {run_id}: {self.run(run_id)}")


def sse_events(
    url: str, *, headers: dict[str, str] | None = None, until: Any = None, timeout: float = 120.0
) -> list[tuple[int | None, str, Any]]:
    """Read (id, event, data) from an SSE stream until ``until(events)`` is true or it ends."""
    out: list[tuple[int | None, str, Any]] = []
    deadline = time.monotonic() + timeout
    with httpx.stream("GET", url, headers=headers or {}, timeout=timeout) as reply:
        assert reply.status_code == 200, reply.read()
        assert reply.headers["content-type"].startswith("text/event-stream")
        eid: int | None = None
        kind = "message"
        data: list[str] = []
        for line in reply.iter_lines():
            if line == "":
                if data:
                    out.append((eid, kind, json.loads("\n".join(data))))
                    if until is not None and until(out):
                        return out
                eid, kind, data = None, "message", []
            elif line.startswith("id:"):
                eid = int(line[3:].strip())
            elif line.startswith("event:"):
                kind = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
            if time.monotonic() > deadline:
                break
    return out


def log_texts(server: Server, run_id: str) -> list[str]:
    """The texts of a finished run's log items, read from its event stream."""
    events = sse_events(f"{server.url}/runs/{run_id}/events")
    return [d["text"] for _, kind, d in events if kind == "log"]


def sigkill(server: Server) -> None:
    assert server.proc is not None
    server.proc.send_signal(signal.SIGKILL)
    server.proc.wait(timeout=30)


BIN = Path(sys.executable).parent


def ray_cli(*args: str, env: dict[str, str]) -> None:
    subprocess.run([str(BIN / "ray"), *args], check=True, env=env, capture_output=True, timeout=180)


def ray_env() -> dict[str, str]:
    """The environment of a test's own ``ray start`` cluster: no inherited address, and a
    private ``RAY_TMPDIR`` for its sessions and its ``ray_current_cluster`` file, which a
    plain ``ray.init()`` elsewhere on this machine (another xdist lane) would otherwise join.
    A short path: Ray's sockets live under it.  ``stop_ray`` removes it."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env["RAY_TMPDIR"] = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    env.pop("RAY_ADDRESS", None)
    return env


def start_head(num_cpus: int, env: dict[str, str], resources: str | None = None) -> str:
    """``ray start --head`` on loopback; returns the cluster's address."""
    port = free_port()
    extra = ["--resources", resources] if resources else []
    ray_cli(
        "start",
        "--head",
        "--port",
        str(port),
        "--num-cpus",
        str(num_cpus),
        "--include-dashboard",
        "false",
        "--node-ip-address",
        "127.0.0.1",
        "--disable-usage-stats",
        *extra,
        env=env,
    )
    return f"127.0.0.1:{port}"


def _processes() -> dict[int, tuple[int, list[str]]]:
    """Every process on this machine: pid -> (parent pid, arguments), read from /proc."""
    table = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            args = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
            stat = (d / "stat").read_text()
        except OSError:  # gone meanwhile
            continue
        table[int(d.name)] = (int(stat.rsplit(")", 1)[1].split()[1]), args)
    return table


def cluster_pids(address: str) -> set[int]:
    """The processes of the Ray cluster at ``address`` (``host:port`` of its GCS), every node.

    Its GCS server, raylets and monitors name the GCS port in their arguments; workers and
    agents are the raylets' children.
    """
    port = address.rsplit(":", 1)[1]
    # By port: the raylets may name the node's own IP in place of the one given at start.
    names_it = re.compile(rf"(address=[^\s]*:{port}|^--gcs_server_port={port})(\s|$)")
    table = _processes()
    found = {pid for pid, (_, args) in table.items() if any(names_it.search(a) for a in args)}
    frontier = set(found)
    while frontier:
        frontier = {pid for pid, (ppid, _) in table.items() if ppid in frontier} - found
        found |= frontier
    return found - {os.getpid()}


def stop_ray(address: str, env: dict[str, str]) -> None:
    """Kill the cluster at ``address`` and nothing else (``ray stop`` would kill every Ray on
    the machine: a run someone left going beside the tests, another lane's cluster), then
    remove the private ``RAY_TMPDIR`` that ``ray_env`` gave it."""
    for _ in range(3):  # a raylet may start a worker while its siblings die
        pids = cluster_pids(address)
        if not pids:
            break
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
    shutil.rmtree(env["RAY_TMPDIR"], ignore_errors=True)  # its sessions and address file
