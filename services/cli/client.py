"""The CLI client of the control plane: submit, list, inspect, watch, scale and stop runs.

    swarm submit --preset masac-vs-maddpg --episodes 500     # prints the new run's id
    swarm submit run.json --submission-id nightly-7          # a RunConfig file, idempotent
    swarm runs --state running
    swarm status RUN_ID
    swarm watch RUN_ID                                       # live lines of win rate, reward
    swarm scale RUN_ID 3
    swarm stop RUN_ID

Every command talks to ``--server`` (default ``$SWARM_SERVER`` or http://127.0.0.1:8000)
with ``--token`` (default ``$SWARM_TOKEN``).  Exit codes: 0 done, 1 the server could not be
reached or failed, 2 the server refused the request (its reason is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from services.cli.registry import UsageError, _int_between, command, load_json_object

DEFAULT_SERVER = "http://127.0.0.1:8000"


class Refused(Exception):
    """The server answered 4xx: the message is its reason."""


def _client_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--server",
        default=os.environ.get("SWARM_SERVER", DEFAULT_SERVER),
        metavar="URL",
        help=f"control plane address (default $SWARM_SERVER or {DEFAULT_SERVER})",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("SWARM_TOKEN"),
        metavar="TOKEN",
        help="bearer token (default $SWARM_TOKEN)",
    )
    p.add_argument("--json", action="store_true", help="print the server's JSON reply")


def _detail_text(body: Any) -> str:
    detail = body.get("detail") if isinstance(body, dict) else body
    if isinstance(detail, list):
        return "; ".join(
            f"{'.'.join(str(x) for x in d.get('loc', []) if x != 'body')}: {d.get('msg')}"
            for d in detail
        )
    return str(detail)


def request(args: argparse.Namespace, method: str, path: str, **kwargs: Any) -> Any:
    """One call to the control plane; 4xx replies raise Refused with the server's reason."""
    import httpx

    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    try:
        reply = httpx.request(
            method, args.server.rstrip("/") + path, headers=headers, timeout=60, **kwargs
        )
    except httpx.HTTPError as exc:
        raise OSError(f"cannot reach the control plane at {args.server}: {exc}") from None
    if 400 <= reply.status_code < 500:
        try:
            body = reply.json()
        except ValueError:
            body = reply.text
        raise Refused(f"{reply.status_code}: {_detail_text(body)}")
    if reply.status_code >= 500:
        raise OSError(f"the control plane failed ({reply.status_code}): {reply.text[:300]}")
    return reply.json()


def _guarded(run: Any) -> Any:
    """Refusals become exit code 2 with the server's reason on stderr."""

    def wrapper(args: argparse.Namespace) -> int:
        """The command, with a refusal of the server printed as one line (exit 2)."""
        try:
            return int(run(args))
        except Refused as exc:
            print(f"swarm {args.command}: refused: {exc}", file=sys.stderr)
            return 2

    wrapper.__doc__ = run.__doc__
    return wrapper


def _print(args: argparse.Namespace, body: Any, text: str) -> None:
    print(json.dumps(body, indent=2) if args.json else text)


def run_line(run: dict[str, Any]) -> str:
    """One run as a line of ``swarm runs``: id, state, name, algorithms, progress, win rates."""
    p = run["progress"]
    rates = p.get("win_rates") or {}
    algos = f"{run['config']['red']['kind']} vs {run['config']['blue']['kind']}"
    return (
        f"{run['id']}  {run['state']:<9}  {run['name'][:24]:<24}  {algos:<18}  "
        f"{p.get('episodes', 0)}/{p.get('target_episodes', 0)} ep  "
        f"red {rates.get('red', 0):.0%} blue {rates.get('blue', 0):.0%} "
        f"draw {rates.get('draw', 0):.0%}  workers {p.get('workers', 0)}"
    )


# --------------------------------------------------------------------------------------------
# swarm submit


def _submit_arguments(p: argparse.ArgumentParser) -> None:
    from agents.run_config import PRESETS

    p.add_argument("file", nargs="?", type=Path, metavar="FILE", help="a RunConfig JSON file")
    p.add_argument("--preset", choices=sorted(PRESETS), help="a named run configuration")
    p.add_argument("--episodes", type=_int_between(1, 100_000_000), metavar="N")
    p.add_argument("--workers", type=_int_between(1, 1024), metavar="N")
    p.add_argument("--seed", type=_int_between(0, 2**32 - 1), metavar="N")
    p.add_argument("--name", metavar="NAME", help="override the run's name")
    p.add_argument("--submission-id", metavar="KEY", help="idempotency key")
    _client_arguments(p)


@command("submit", help="submit a training run to a control plane", add_arguments=_submit_arguments)
@_guarded
def submit(args: argparse.Namespace) -> int:
    """Submit a run (a RunConfig file or a preset, with overrides) and print its id."""
    from agents.run_config import preset

    if (args.file is None) == (args.preset is None):
        raise UsageError("FILE", "give either a RunConfig file or --preset NAME")
    if args.preset is not None:
        values = preset(args.preset).model_dump(mode="json")
    else:
        values = load_json_object(args.file, "FILE", "RunConfig fields")
    for flag in ("episodes", "seed", "name"):
        if getattr(args, flag) is not None:
            values[flag] = getattr(args, flag)
    if args.workers is not None:
        values.setdefault("distributed", {})["workers"] = args.workers
    body: dict[str, Any] = {"config": values}
    if args.submission_id:
        body["submission_id"] = args.submission_id
    run = request(args, "POST", "/runs", json=body)
    _print(args, run, f"{run['id']}  submitted ({run['state']}): {args.server}/#run={run['id']}")
    return 0


# --------------------------------------------------------------------------------------------
# swarm runs / status


def _runs_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--state",
        action="append",
        choices=("pending", "running", "succeeded", "failed", "stopped"),
        help="only runs in this state (repeatable)",
    )
    p.add_argument("--limit", type=_int_between(1, 1000), default=50, metavar="N")
    _client_arguments(p)


@command("runs", help="list the control plane's runs", add_arguments=_runs_arguments)
@_guarded
def runs(args: argparse.Namespace) -> int:
    """List runs, newest first: id, state, name, algorithms, progress, win rates."""
    params: dict[str, Any] = {"limit": args.limit}
    if args.state:
        params["state"] = args.state
    page = request(args, "GET", "/runs", params=params)
    lines = [run_line(r) for r in page["data"]]
    lines.append(f"{len(page['data'])} of {page['count']} runs")
    _print(args, page, "\n".join(lines))
    return 0


def _id_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_id", metavar="ID", help="the run's id")
    _client_arguments(p)


@command("status", help="show one run's state and latest metrics", add_arguments=_id_arguments)
@_guarded
def status(args: argparse.Namespace) -> int:
    """Show a run: state, progress, win rates, rewards, throughput, policy lag."""
    run = request(args, "GET", f"/runs/{args.run_id}")
    lines = [run_line(run)]
    if run["reason"]:
        lines.append(f"reason: {run['reason']}")
    latest = run.get("latest") or {}
    ep, tp = latest.get("episode") or {}, latest.get("throughput") or {}
    if ep:
        lines.append(
            f"episode {ep['episode']}: mean reward red {_num(ep.get('red_mean_reward'))} "
            f"blue {_num(ep.get('blue_mean_reward'))}"
        )
    if tp:
        lines.append(
            f"throughput: {_num(tp.get('env_steps_per_s'))} env steps/s, policy lag p50 "
            f"{_num(tp.get('policy_lag_p50'))} p95 {_num(tp.get('policy_lag_p95'))}"
        )
    _print(args, run, "\n".join(lines))
    return 0


def _num(x: Any) -> str:
    return "-" if x is None else f"{x:.4g}"


# --------------------------------------------------------------------------------------------
# swarm watch


def events(args: argparse.Namespace, run_id: str, after: int = 0) -> Iterator[tuple[str, Any]]:
    """(event, data) pairs of the run's Server-Sent Events stream, until it ends."""
    import httpx

    headers = {"Last-Event-ID": str(after)} if after else {}
    if args.token:  # a server with accounts guards reads too
        headers["Authorization"] = f"Bearer {args.token}"
    url = f"{args.server.rstrip('/')}/runs/{run_id}/events"
    try:
        with httpx.stream("GET", url, headers=headers, timeout=None) as reply:
            if reply.status_code >= 400:
                reply.read()
                raise Refused(f"{reply.status_code}: {_detail_text(reply.json())}")
            kind, data = "message", list[str]()
            for line in reply.iter_lines():
                if line == "":
                    if data:
                        yield kind, json.loads("\n".join(data))
                    kind, data = "message", []
                elif line.startswith("event:"):
                    kind = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].strip())
    except httpx.HTTPError as exc:
        raise OSError(f"cannot reach the control plane at {args.server}: {exc}") from None


@command("watch", help="follow a run: live win rates and rewards", add_arguments=_id_arguments)
@_guarded
def watch(args: argparse.Namespace) -> int:
    """Print a line per finished episode (win rates, mean rewards) until the run ends."""
    for kind, data in events(args, args.run_id):
        if kind == "episode":
            print(
                f"episode {data['episode']}: red wins {data['red_win_rate']:.0%} "
                f"blue wins {data['blue_win_rate']:.0%} draws {data['draw_rate']:.0%} | "
                f"mean reward red {_num(data.get('red_mean_reward'))} "
                f"blue {_num(data.get('blue_mean_reward'))}",
                flush=True,
            )
        elif kind in ("log", "state"):
            print(f"[{kind}] {data.get('text') or data.get('state')}", flush=True)
        elif kind == "end":
            break
    run = request(args, "GET", f"/runs/{args.run_id}")
    print(f"run {run['id']} {run['state']}" + (f": {run['reason']}" if run["reason"] else ""))
    return 0 if run["state"] == "succeeded" else 1


# --------------------------------------------------------------------------------------------
# swarm scale / stop


def _scale_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_id", metavar="ID", help="the run's id")
    p.add_argument("workers", type=_int_between(1, 1024), metavar="N", help="rollout workers")
    _client_arguments(p)


@command("scale", help="change a running run's rollout workers", add_arguments=_scale_arguments)
@_guarded
def scale(args: argparse.Namespace) -> int:
    """Ask a running run for N rollout workers (refused beyond what the cluster can place)."""
    run = request(args, "POST", f"/runs/{args.run_id}/scale", json={"workers": args.workers})
    _print(args, run, f"{run['id']}: scaling to {args.workers} workers")
    return 0


@command("stop", help="stop a run", add_arguments=_id_arguments)
@_guarded
def stop(args: argparse.Namespace) -> int:
    """Stop a run (it writes a final checkpoint); a pending run never starts."""
    run = request(args, "POST", f"/runs/{args.run_id}/stop")
    _print(args, run, f"{run['id']}: stop requested ({run['state']})")
    return 0


@command("league", help="show a league run's opponent pool", add_arguments=_id_arguments)
@_guarded
def league(args: argparse.Namespace) -> int:
    """Print a league run's pool: each member's sampling weight, battles, and the learning
    team's wins, draws and losses against it, then the pool's joins and leaves."""
    body = request(args, "GET", f"/runs/{args.run_id}/league")
    _print(args, body, league_text(body))
    return 0


def league_text(body: dict[str, Any]) -> str:
    """A run's opponent pool as the table ``swarm league`` prints."""
    lines = [
        f"run {body['run_id']}: league at episode {body['episode']} ({body['sampler']} sampler)",
        f"{'member':<20} {'kind':<9} {'weight':>7} {'games':>7} {'W':>6} {'D':>6} {'L':>6}"
        f" {'score':>6}",
    ]
    for m in body["members"]:
        lines.append(
            f"{m['id']:<20} {m['kind']:<9} {m['weight']:>7.3f} {m['games']:>7} {m['wins']:>6}"
            f" {m['draws']:>6} {m['losses']:>6} {m['score']:>6.3f}"
        )
    for e in body.get("events", [])[-10:]:
        why = f" ({e['reason']})" if e.get("reason") else ""
        lines.append(f"episode {e['episode']}: {e['member']} {e['event']}{why}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# swarm crossplay


def _crossplay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, metavar="FILE", help="a cross-play request (JSON)")
    p.add_argument("--no-wait", action="store_true", help="print the id and return")
    _client_arguments(p)


@command(
    "crossplay",
    help="play every pair of a set of policies; print the table and ratings",
    add_arguments=_crossplay_arguments,
)
@_guarded
def crossplay(args: argparse.Namespace) -> int:
    """Submit a cross-play table (policies: scripted rungs and run checkpoints), wait for it,
    print the payoff table (row's win rate - loss rate), the ratings and the equilibrium."""
    import time

    body = load_json_object(args.file, "FILE", "cross-play request fields")
    job = request(args, "POST", "/crossplay", json=body)
    if args.no_wait:
        _print(args, job, f"{job['id']}  submitted: {job['result']['pairs_total']} pairs")
        return 0
    while job["state"] == "running":
        time.sleep(1.0)
        job = request(args, "GET", f"/crossplay/{job['id']}")
    if job["state"] != "succeeded":
        print(f"cross-play {job['id']} {job['state']}: {job['reason']}", file=sys.stderr)
        return 1
    _print(args, job, crossplay_text(job["result"]))
    return 0


def crossplay_text(result: dict[str, Any]) -> str:
    """A cross-play table as text: the row policy's payoff against each column."""
    names = result["table"]["names"]
    width = max(len(n) for n in names)
    lines = ["payoff of the row policy (win rate - loss rate):"]
    lines.append(" " * (width + 2) + " ".join(f"{n[:8]:>8}" for n in names))
    for name, row in zip(names, result["table"]["payoff"], strict=True):
        cells = " ".join("       -" if v is None else f"{v:+8.2f}" for v in row)
        lines.append(f"{name:<{width}}  {cells}")
    lines.append("ratings (mu - 3 sigma, best first):")
    for r in result["ratings"]:
        lines.append(f"  {r['name']:<{width}}  {r['ordinal']:7.2f}  (mu {r['mu']:.2f})")
    eq = result["equilibrium"]["rows"]
    support = ", ".join(f"{k} {v:.2f}" for k, v in eq.items() if v > 1e-6)
    lines.append(f"meta-game equilibrium: {support}")
    for pop in result.get("populations", []):
        lines.append(f"{pop['rows_group']} against {pop['cols_group']}: value {pop['value']:+.3f}")
    return "\n".join(lines)
