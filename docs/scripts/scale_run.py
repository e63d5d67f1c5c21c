"""A 20 vs 20 run through the Ray pipeline, with the replay's memory per transition measured.

    python docs/scripts/scale_run.py --minutes 6 --out runs/scale/20v20
    python docs/scripts/scale_run.py --n 20 --obs-k 8 --capacity 100000 --minutes 6

Trains MASAC red against the greedy rung at ``--n`` vs ``--n`` (nearest ``--obs-k`` slots,
or every UAV with ``--obs-k 0``) through
``services.runtime.coordinator.RunCoordinator``: one rollout worker, one replay shard, one
learner, as ``swarm train --config`` does.  Every ``--every``
seconds it reads the replay shard's stored transitions (``stats``) and its process's resident
memory (``VmRSS`` of ``/proc/<pid>/status``), and at the end prints one JSON line: the
transitions stored, ``ReplayBuffer.bytes_per_transition`` for the scenario, the measured
resident growth per stored transition between the first and last reading, the episodes,
steps and updates, and the win rate over the last episodes.  ``docs/replay.md`` quotes it.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agents.replay import ReplayBuffer  # noqa: E402
from agents.run_config import RunConfig  # noqa: E402
from envs import core  # noqa: E402
from envs.config import ScenarioConfig  # noqa: E402


def rss_bytes(pid: int) -> int:
    """Resident memory of a process on this machine (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def scale_run(n: int, obs_k: int | None, capacity: int, minutes: float, every: float) -> RunConfig:
    return RunConfig.model_validate(
        {
            "name": f"scale-{n}v{n}",
            "scenario": ScenarioConfig(n_red=n, n_blue=n, obs_k=obs_k).model_dump(),
            "red": {
                "kind": "masac",
                "config": {"hidden": [128, 128], "batch_size": 256, "warmup_steps": 2000},
            },
            "blue": {"kind": "scripted", "name": "greedy"},
            "episodes": 10**6,
            "n_battles": 32,
            "replay": {"capacity": capacity},
            "checkpoint_every": 0,
            "distributed": {"workers": 1, "worker_cpus": 1.0, "learner_cpus": 1.0},
        }
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="UAVs per side")
    ap.add_argument("--obs-k", type=int, default=8, help="nearest k slots (0: every UAV)")
    ap.add_argument("--capacity", type=int, default=100_000, help="replay capacity")
    ap.add_argument("--minutes", type=float, default=6.0, help="wall-clock budget")
    ap.add_argument("--every", type=float, default=15.0, help="seconds between readings")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "scale")
    args = ap.parse_args(argv)

    import ray

    from services.runtime.coordinator import RunCoordinator

    run = scale_run(args.n, args.obs_k or None, args.capacity, args.minutes, args.every)
    tb = core.tables(run.scenario)
    a = run.scenario.n_agents
    per = ReplayBuffer.bytes_per_transition(a, tb.obs_dim, tb.state_dim)
    coordinator = RunCoordinator(run, args.out / run.name)
    readings: list[dict[str, float]] = []
    deadline = time.monotonic() + 60.0 * args.minutes

    def watch() -> None:
        while not coordinator.finished:
            if coordinator.shards:
                try:
                    (pid,) = coordinator.shard_pids()
                    size = ray.get(coordinator.shards[0].stats.remote())["size"]
                    readings.append({"t": time.monotonic(), "size": size, "rss": rss_bytes(pid)})
                except Exception as exc:  # noqa: BLE001 - a reading lost as the run ends
                    print(f"reading skipped: {exc!r}", file=sys.stderr)
            if time.monotonic() > deadline:
                coordinator.stop(f"time limit of {args.minutes} min")
                return
            time.sleep(args.every)

    threading.Thread(target=watch, daemon=True).start()
    result = coordinator.run()
    filled = [r for r in readings if r["size"] > 0]
    first, last = (filled[0], filled[-1]) if len(filled) >= 2 else (None, None)
    growth = (
        (last["rss"] - first["rss"]) / (last["size"] - first["size"])
        if first and last and last["size"] > first["size"]
        else None
    )
    report = {
        "scenario": f"{args.n}v{args.n}",
        "obs_k": args.obs_k or None,
        "agents": a,
        "obs_dim": tb.obs_dim,
        "state_dim": tb.state_dim,
        "bytes_per_transition": per,
        "capacity": args.capacity,
        "reserved_bytes": per * args.capacity,
        "stored": filled[-1]["size"] if filled else 0,
        "rss_first": first["rss"] if first else None,
        "rss_last": last["rss"] if last else None,
        "rss_growth_per_transition": growth,
        "episodes": result.episodes,
        "env_steps": result.env_steps,
        "updates": result.updates,
        "win_rates": result.win_rates,
        "wall_s": result.wall_s,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
