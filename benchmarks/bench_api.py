"""The control plane under load while a run trains: metrics latency and SSE delivery delay,
on SQLite and on PostgreSQL in the same run.

For each database (``--databases``, in turn: the default SQLite file, then a real PostgreSQL
server started by the benchmark, tests.postgres), a real ``swarm serve`` (embedded Ray)
trains a 5v5 MASAC-vs-MADDPG run with two rollout workers on this machine while:

* ``poll_*``: ``clients`` concurrent HTTP clients (keep-alive connections) each fetch
  ``GET /runs/{id}/metrics`` once a second, ``rounds`` times, as open dashboards do: the
  whole history (cached until the next item arrives) or a random episode range (built from
  the in-memory columns for every request);
* ``flood_*``: the same clients back to back with no pause (saturation: the latency is then
  the queue of 100 requests in flight);
* ``sse``: one Server-Sent Events client measures, for each episode, the delay from the
  moment its rollout worker returned it (``reported_at``, wall clock) to the moment the
  client read it.

The naive peer, measured in the same run: building the same metrics reply by reading the
run's items from the database and parsing them for every request (what a handler without the
in-memory view would do), against the view's build, per reply.

And the poller's store rate: the run's own episode items written again into the database as
the poller writes them (one transaction per poll round, with the run's cursor and progress,
a round holding the episodes the run made in one poll interval), in episodes per second,
against the rate the run made them.

    python -m benchmarks.bench_api [--clients 100] [--rounds 10] [--seconds 20]
                                   [--databases sqlite postgresql]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.bench_env import machine


def _percentiles(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=np.float64) * 1000.0
    if a.size == 0:
        return {k: float("nan") for k in ("p50", "p90", "p99", "max")}
    return {
        "p50": float(np.percentile(a, 50)),
        "p90": float(np.percentile(a, 90)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


async def _client(
    host: str,
    port: int,
    paths: Callable[[], str],
    rounds: int,
    interval: float,
    latencies: list[float],
    errors: list[str],
    sizes: list[int],
) -> None:
    """One keep-alive HTTP/1.1 client: a GET every ``interval`` s (0: back to back).

    A bare asyncio client rather than httpx: on 2 cores shared with the server and the run,
    httpx's per-request cost would be measured instead of the server's.
    """
    reader, writer = await asyncio.open_connection(host, port)
    loop = asyncio.get_running_loop()
    if interval:
        await asyncio.sleep(random.uniform(0, interval))  # clients do not poll in lockstep
    next_at = loop.time()
    try:
        for _ in range(rounds):
            t0 = time.perf_counter()
            writer.write(f"GET {paths()} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
            await writer.drain()
            head = await reader.readuntil(b"\r\n\r\n")
            status = int(head.split(b" ", 2)[1])
            length = 0
            for line in head.split(b"\r\n"):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":", 1)[1])
            await reader.readexactly(length)
            if status != 200:
                errors.append(str(status))
            else:
                latencies.append(time.perf_counter() - t0)
                sizes.append(length)
            next_at += interval
            if interval:
                await asyncio.sleep(max(0.0, next_at - loop.time()))
    except (OSError, asyncio.IncompleteReadError) as exc:
        errors.append(type(exc).__name__)
    finally:
        writer.close()


async def _load(
    url: str, clients: int, rounds: int, params: Callable[[], str], interval: float
) -> dict[str, Any]:
    from urllib.parse import urlsplit

    u = urlsplit(url)
    latencies: list[float] = []
    errors: list[str] = []
    sizes: list[int] = []

    def paths() -> str:
        return u.path + params()

    t0 = time.perf_counter()
    await asyncio.gather(
        *(
            _client(
                u.hostname or "127.0.0.1",
                u.port or 80,
                paths,
                rounds,
                interval,
                latencies,
                errors,
                sizes,
            )
            for _ in range(clients)
        )
    )
    wall = time.perf_counter() - t0
    return {
        "clients": clients,
        "interval_s": interval,
        "requests": clients * rounds,
        "errors": len(errors),
        "error_kinds": sorted(set(errors)),
        "latency_ms": _percentiles(latencies),
        "requests_per_s": len(latencies) / wall,
        "reply_bytes": int(np.median(sizes)) if sizes else 0,
    }


def _sse_delays(url: str, seconds: float) -> dict[str, Any]:
    from tests.serving import sse_events

    delays: list[float] = []
    deadline = time.monotonic() + seconds

    def until(events: list[Any]) -> bool:
        _, kind, data = events[-1]
        if kind == "episode" and data.get("reported_at"):
            delays.append(time.time() - float(data["reported_at"]))
        return time.monotonic() > deadline

    # Start after what is stored: only episodes reported while we listen count.
    sse_events(url, until=until, timeout=seconds + 60)
    return {"episodes": len(delays), "delay_ms": _percentiles(delays)}


def _naive_vs_view(url: str, run_id: str, repeats: int) -> dict[str, Any]:
    """Per reply: rebuild from the database (naive) against the in-memory view (ours)."""
    from services.control.run_views import RunView, _columns, dumps
    from services.control.store import Store

    store = Store(url)
    wanted = {"red_win_rate", "blue_win_rate", "draw_rate", "red_mean_reward", "blue_mean_reward"}

    def naive() -> bytes:
        view = RunView(window=100)
        for seq, kind, _, data in store.items(run_id):
            view.add(seq, kind, data)
        body = {"episodes": _columns(view.episodes, wanted, None, None)}
        return dumps(body).encode()

    view = RunView(window=100)
    for seq, kind, _, data in store.items(run_id):
        view.add(seq, kind, data)

    def ours() -> bytes:
        return dumps({"episodes": _columns(view.episodes, wanted, None, None)}).encode()

    out = {}
    for name, fn in (("naive", naive), ("ours", ours)):
        fn()
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        out[f"{name}_ms"] = (time.perf_counter() - t0) / repeats * 1000.0
    out["items"] = len(store.items(run_id))
    out["ratio"] = out["naive_ms"] / out["ours_ms"]
    store.close()
    return out


def _store_rate(url: str, run_id: str, produced_per_s: float, poll_s: float) -> dict[str, Any]:
    """The run's episode items stored again under a new run id as the poller stores them:
    rounds of the episodes made in one poll interval, each with the cursor and progress."""
    import dataclasses

    from services.control.store import Store

    store = Store(url)
    row = store.run(run_id)
    assert row is not None
    episodes = [it for it in store.items(run_id) if it[1] == "episode"]
    copy = f"{run_id}-rate"
    store.insert_run(dataclasses.replace(row, id=copy, submission_id=None))
    per_round = max(1, round(produced_per_s * poll_s))
    t0 = time.perf_counter()
    for start in range(0, len(episodes), per_round):
        batch = episodes[start : start + per_round]
        store.append_items(copy, batch, host_cursor=batch[-1][0], progress=row.progress)
    wall = time.perf_counter() - t0
    store.close()
    stored_per_s = len(episodes) / wall
    return {
        "episodes": len(episodes),
        "per_round": per_round,
        "stored_per_s": stored_per_s,
        "produced_per_s": produced_per_s,
        "ratio": stored_per_s / produced_per_s,
    }


def run(
    seconds: float = 20.0,
    warmup: float = 10.0,
    *,
    clients: int = 100,
    rounds: int = 10,
    min_episodes: int = 32,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
    database_url: str | None = None,
) -> dict[str, Any]:
    """One database's measurements (``database_url`` None: SQLite in the data folder)."""
    from agents.run_config import preset
    from tests.serving import Server

    say = progress or (lambda _m: None)
    tmp = Path(tempfile.mkdtemp(prefix="bench-api-"))
    server = Server(tmp / "runs", database_url=database_url).start()
    url = database_url or f"sqlite:///{server.data_dir / 'swarm.db'}"
    try:
        run_cfg = preset("masac-vs-maddpg").model_dump(mode="json")
        run_cfg.update(episodes=1_000_000, name="bench-api")
        run_id = server.submit(run_cfg)["id"]
        say("waiting for the run to train")
        server.wait_for(run_id, lambda r: r["progress"]["episodes"] >= min_episodes, timeout=600)
        time.sleep(warmup)
        base = f"{server.url}/runs/{run_id}"
        say(f"sse delays for {seconds:g} s")
        holder: dict[str, Any] = {}
        last = server.get(f"/runs/{run_id}/metrics", params={"name": "draw_rate"}).json()
        events_url = f"{base}/events?after={last['last_event_id']}"
        sse = threading.Thread(target=lambda: holder.update(_sse_delays(events_url, seconds)))
        sse.start()
        n = server.run(run_id)["progress"]["episodes"]
        t_start = time.monotonic()

        def some_range() -> str:
            a = random.randint(1, max(1, n))
            return f"?start={a}&end={a + random.randint(0, 200)}"

        loads = {}
        for key, params, interval in (
            ("poll_whole", lambda: "", 1.0),
            ("poll_ranges", some_range, 1.0),
            ("flood_whole", lambda: "", 0.0),
            ("flood_ranges", some_range, 0.0),
        ):
            say(f"{clients} clients x {rounds} requests: {key}")
            loads[key] = asyncio.run(_load(f"{base}/metrics", clients, rounds, params, interval))
        sse.join()
        progress_now = server.run(run_id)["progress"]
        produced = (progress_now["episodes"] - n) / (time.monotonic() - t_start)
        server.post(f"{base[len(server.url) :]}/stop")
        server.wait_for(run_id, lambda r: r["state"] == "stopped", timeout=120)
        peer = _naive_vs_view(url, run_id, repeats=20)
        say("the poller's store rate")
        rate = _store_rate(url, run_id, produced, poll_s=0.2)
    finally:
        server.stop()
    return {
        "machine": machine(),
        "cpus": os.cpu_count(),
        "database": "sqlite" if database_url is None else "postgresql",
        "run": {"preset": "masac-vs-maddpg", "workers": 2, "episodes_at_end": progress_now},
        "loads": loads,
        "sse": holder,
        "reply_build": peer,
        "store_rate": rate,
    }


def run_databases(
    databases: Sequence[str], progress: Callable[[str], None] | None = None, **kw: Any
) -> dict[str, Any]:
    """``run`` on each database in turn, PostgreSQL on a server started for it."""
    from tests.postgres import PostgresServer

    say = progress or (lambda _m: None)
    out: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        for i, name in enumerate(databases):
            url = None
            if name == "postgresql":
                if "pg" not in out:
                    out["pg"] = stack.enter_context(PostgresServer())
                url = out["pg"].database(f"bench_{i}")
            say(f"database {name}")
            out[f"{i}:{name}"] = run(progress=progress, database_url=url, **kw)
    out.pop("pg", None)
    return {"runs": list(out.values())}


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"control plane on {r.get('database', 'sqlite')} under load while a 5v5 run trains "
        f"({r['cpus']} CPUs, {r['run']['episodes_at_end']['episodes']} episodes so far)",
        "| load | requests | errors | p50 ms | p90 ms | p99 ms | max ms | req/s | reply bytes |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    labels = {
        "poll_whole": "each polls 1/s, whole history",
        "poll_ranges": "each polls 1/s, random episode ranges",
        "flood_whole": "back to back, whole history",
        "flood_ranges": "back to back, random episode ranges",
    }
    for key, m in r["loads"].items():
        q = m["latency_ms"]
        lines.append(
            f"| {m['clients']} clients, {labels[key]} | {m['requests']} | {m['errors']} | "
            f"{q['p50']:.1f} | {q['p90']:.1f} | {q['p99']:.1f} | {q['max']:.1f} | "
            f"{m['requests_per_s']:.0f} | {m['reply_bytes']} |"
        )
    s = r["sse"]
    d = s.get("delay_ms", {})
    lines.append(
        f"SSE: {s.get('episodes', 0)} episodes, delay from worker to client p50 "
        f"{d.get('p50', float('nan')):.0f} ms, p99 {d.get('p99', float('nan')):.0f} ms, "
        f"max {d.get('max', float('nan')):.0f} ms"
    )
    b = r["reply_build"]
    lines.append(
        f"reply build ({b['items']} items): naive from the database {b['naive_ms']:.2f} ms, "
        f"in-memory view {b['ours_ms']:.3f} ms: {b['ratio']:.1f}x"
    )
    w = r["store_rate"]
    lines.append(
        f"poller store rate: {w['stored_per_s']:.0f} episodes/s in rounds of {w['per_round']} "
        f"against {w['produced_per_s']:.1f} made/s by the run: {w['ratio']:.0f}x"
    )
    return "\n".join(lines)


def format_comparison(report: dict[str, Any]) -> str:
    """Every database's report, then PostgreSQL's polling p99 over SQLite's (same run)."""
    runs = report["runs"]
    out = [format_report(r) for r in runs]
    sqlite = [r for r in runs if r["database"] == "sqlite"]
    postgres = [r for r in runs if r["database"] == "postgresql"]
    for i, (lite, pg) in enumerate(zip(sqlite, postgres, strict=False), start=1):
        for key in ("poll_whole", "poll_ranges"):
            a, b = (r["loads"][key]["latency_ms"]["p99"] for r in (pg, lite))
            out.append(
                f"pair {i}, {key} p99: postgresql {a:.1f} ms, sqlite {b:.1f} ms: {a / b:.2f}x"
            )
    return "\n\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0, help="SSE listening time")
    ap.add_argument("--warmup", type=float, default=10.0, help="training before the load (s)")
    ap.add_argument(
        "--databases",
        nargs="+",
        choices=("sqlite", "postgresql"),
        default=["sqlite", "postgresql"],
        help="the databases to measure, in this order (a name again measures it again)",
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = run_databases(
        args.databases,
        seconds=args.seconds,
        warmup=args.warmup,
        clients=args.clients,
        rounds=args.rounds,
        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True),
    )
    print(format_comparison(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
