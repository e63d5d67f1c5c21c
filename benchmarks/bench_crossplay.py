"""A cross-play table of 10 policies: 45 pairs, both sides, 100 battles each, 5v5.

The policies are the six scripted rungs (random, greedy and tactical at full and half
strength) and four learned teams (red and blue of two briefly trained runs, MADDPG vs
MASAC, loaded from their checkpoints as the service loads them). Rows:

* ``ray``: the service's way, one Ray task per pair (``services.jobs.crossplay.pair_task``) on an
  embedded local Ray with one CPU per task;
* ``sequential``: the same pairs one after another in this process (batched core, one
  thread), the peer the Ray row is measured against;
* ``unbatched``: one battle at a time (the naive loop), timed on a sample of battles and
  reported per battle, so its cost for the whole table is an estimate.

    python -m benchmarks.bench_crossplay [--episodes 100] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.bench_env import machine


def _policies(tmp: Path) -> list[dict[str, Any]]:
    """Named policy specs and, for learned ones, their checkpoint files."""
    from agents.run_config import MADDPGTeam, MASACTeam, RunConfig
    from agents.trainer import LocalTrainer

    out: list[dict[str, Any]] = []
    for name in ("random", "greedy", "tactical"):
        for strength in (1.0, 0.5):
            out.append(
                {
                    "name": f"{name}-{strength:g}",
                    "group": "scripted",
                    "policy": {"kind": "scripted", "name": name, "strength": strength},
                    "path": None,
                }
            )
    for seed in (0, 1):
        run = RunConfig(
            name=f"bench-{seed}",
            red=MADDPGTeam(),
            blue=MASACTeam(),
            episodes=8,
            n_battles=4,
            seed=seed,
            checkpoint_every=0,
        )
        trainer = LocalTrainer(run, tmp / f"run{seed}")
        trainer.train()
        path = str(trainer.save_checkpoint())
        for team, algo in (("red", "maddpg"), ("blue", "masac")):
            out.append(
                {
                    "name": f"{algo}-s{seed}",
                    "group": algo,
                    "policy": {"kind": "checkpoint", "run_id": f"r{seed}", "team": team},
                    "path": path,
                }
            )
    return out


def run(
    seconds: float = 0.0,
    warmup: float = 0.0,
    *,
    episodes: int = 100,
    n_policies: int = 10,
    torch_threads: int | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    import ray
    import torch

    from agents.crossplay import play_pair
    from envs.config import ScenarioConfig
    from services.jobs.crossplay import NamedPolicy, launch_pairs
    from services.jobs.policies import build_policy

    say = progress or (lambda _m: None)
    torch.set_num_threads(1)
    cfg = ScenarioConfig()
    tmp = Path(tempfile.mkdtemp(prefix="bench-crossplay-"))
    say("training the learned policies' checkpoints")
    specs = _policies(tmp)[:n_policies]
    pairs = [(i, j) for i in range(len(specs)) for j in range(i + 1, len(specs))]
    js = [NamedPolicy.model_validate({k: s[k] for k in ("name", "group", "policy")}) for s in specs]

    say(f"{len(pairs)} pairs as Ray tasks")
    ray.init(include_dashboard=False, log_to_driver=False)
    try:
        t0 = time.perf_counter()
        refs = list(launch_pairs(js, [x["path"] for x in specs], cfg, episodes, [0], 1.0).values())
        ray_results = ray.get(refs)
        ray_s = time.perf_counter() - t0
        cpus = ray.cluster_resources().get("CPU", 0)
    finally:
        ray.shutdown()

    say("the same pairs one after another in this process")
    built = [build_policy(n.policy, s["path"], cfg) for n, s in zip(js, specs, strict=True)]
    t0 = time.perf_counter()
    seq = [play_pair(built[i], built[j], cfg, episodes, (0,)) for i, j in pairs]
    seq_s = time.perf_counter() - t0
    same = all(
        (r["wins"], r["draws"], r["losses"]) == (s.wins, s.draws, s.losses)
        for r, s in zip(ray_results, seq, strict=True)
    )

    say("one battle at a time, a sample")
    sample = 4
    t0 = time.perf_counter()
    for k in range(sample):
        play_pair(built[1], built[-1], cfg, 1, (k,))  # greedy against a learned team
    per_battle = (time.perf_counter() - t0) / (2 * sample)
    battles = len(pairs) * 2 * episodes
    return {
        "machine": machine(),
        "ray_cpus": cpus,
        "policies": [s["name"] for s in specs],
        "pairs": len(pairs),
        "battles": battles,
        "episodes_per_side": episodes,
        "ray_s": ray_s,
        "sequential_s": seq_s,
        "ray_vs_sequential": seq_s / ray_s,
        "same_results": same,
        "unbatched_s_per_battle": per_battle,
        "unbatched_estimate_s": per_battle * battles,
        "unbatched_vs_ray": per_battle * battles / ray_s,
    }


def format_report(r: dict[str, Any]) -> str:
    return "\n".join(
        [
            f"cross-play of {len(r['policies'])} policies: {r['pairs']} pairs x 2 sides x "
            f"{r['episodes_per_side']} battles = {r['battles']} 5v5 battles",
            f"  ray tasks ({r['ray_cpus']:g} CPUs): {r['ray_s']:.1f} s",
            f"  sequential, batched, one process: {r['sequential_s']:.1f} s "
            f"(ray {r['ray_vs_sequential']:.2f}x faster; same results: {r['same_results']})",
            f"  one battle at a time: {r['unbatched_s_per_battle'] * 1000:.0f} ms per battle, "
            f"about {r['unbatched_estimate_s']:.0f} s for the table "
            f"({r['unbatched_vs_ray']:.0f}x the ray row)",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--policies", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = run(
        episodes=args.episodes,
        n_policies=args.policies,
        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True),
    )
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
