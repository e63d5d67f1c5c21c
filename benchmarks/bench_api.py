"""The control plane under load while a run trains: metrics latency and SSE delivery delay.

A real ``swarm serve`` (embedded Ray, SQLite) trains a 5v5 MASAC-vs-MADDPG run with two
rollout workers on this machine while:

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
run's items from SQLite and parsing them for every request (what a handler without the
in-memory view would do), against the view's build, per reply.

    python -m benchmarks.bench_api [--clients 100] [--rounds 10] [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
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


def _naive_vs_view(db: Path, run_id: str, repeats: int) -> dict[str, Any]:
    """Per reply: rebuild from SQLite (naive) against the in-memory view (ours)."""
    from services.control.run_views import RunView, _columns, dumps
    from services.control.store import Store

    store = Store(f"sqlite:///{db}")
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


def run(
    seconds: float = 20.0,
    warmup: float = 10.0,
    *,
    clients: int = 100,
    rounds: int = 10,
    min_episodes: int = 32,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    from agents.run_config import preset
    from tests.serving import Server

    say = progress or (lambda _m: None)
    tmp = Path(tempfile.mkdtemp(prefix="bench-api-"))
    server = Server(tmp / "runs").start()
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
        peer = _naive_vs_view(server.data_dir / "swarm.db", run_id, repeats=20)
        server.post(f"{base[len(server.url) :]}/stop")
    finally:
        server.stop()
    return {
        "machine": machine(),
        "cpus": os.cpu_count(),
        "run": {"preset": "masac-vs-maddpg", "workers": 2, "episodes_at_end": progress_now},
        "loads": loads,
        "sse": holder,
        "reply_build": peer,
    }


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"control plane under load while a 5v5 run trains ({r['cpus']} CPUs, "
        f"{r['run']['episodes_at_end']['episodes']} episodes so far)",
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
        f"reply build ({b['items']} items): naive from SQLite {b['naive_ms']:.2f} ms, "
        f"in-memory view {b['ours_ms']:.3f} ms: {b['ratio']:.1f}x"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0, help="SSE listening time")
    ap.add_argument("--warmup", type=float, default=10.0, help="training before the load (s)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = run(
        args.seconds,
        args.warmup,
        clients=args.clients,
        rounds=args.rounds,
        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True),
    )
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
