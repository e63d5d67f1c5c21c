"""End-to-end throughput of the on-policy (MAPPO) pipeline beside the paper-maddpg pipeline.

The rows run the real presets through the real Ray pipeline in the same process, one after
the other, on the same machine (actor start-up is not timed): ``paper-maddpg`` (the paper's
Table 1 MADDPG in self-play, 16 battles per rollout loop, learner-bound),
``mappo-vs-greedy`` (MAPPO red, the MLP with its noise capped, against the greedy rung, 256
battles per loop, one update per 32-step segment), the same preset with the set encoder in
place of the MLP, and ``mappo-vs-tactical`` (the same MLP against the tactical rung).  Each
is given an episode budget that takes about ``seconds`` of wall time.

For each pipeline the report gives environment steps per second, the ratio of MAPPO's to
paper-maddpg's, and where the time goes, measured inside the actors:

* rollout workers: the learners' networks (``inference``), the scripted team's decisions
  (``scripted``), the simulator (``simulation``: step, observations, global state) and
  sending what they made (``transfer``: replay inserts or segment puts), as shares of their
  calls' wall time, and how busy they were;
* learners: updating (``update``) and waiting for or fetching data (``wait``), as shares of
  the run's wall time.

The busier side limits the pipeline (a side near 100% busy is the bottleneck; a worker's
``transfer`` does not count as busy, since for the off-policy pipelines it is mostly time
blocked in the replay's rate limiter, waiting for the learners); the single-
process trainer on ``mappo-vs-greedy`` is the last row, for the cost of the distribution.

    python -m benchmarks.bench_onpolicy [--seconds S] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.run_config import MAPPO_SLOTS, RunConfig, preset

# Measured on this project's 2-core machines (benchmarks/RESULTS.md): mean episode length
# and steps/s, to size each row's episode budget to about ``seconds``.
ROWS = {
    "paper-maddpg": {"steps_per_s": 1_200.0, "episode_steps": 95.0},
    "mappo-vs-greedy": {"steps_per_s": 14_000.0, "episode_steps": 75.0},  # the MLP, capped
    "mappo-vs-greedy, network=slots, slot_width=32": {
        "steps_per_s": 4_500.0,
        "episode_steps": 75.0,
    },
    "mappo-vs-tactical": {"steps_per_s": 12_000.0, "episode_steps": 100.0},  # the MLP, capped
}


def _budget(name: str, seconds: float, battles: int) -> int:
    row = ROWS[name]
    episodes = int(seconds * row["steps_per_s"] / row["episode_steps"])
    return max(episodes, 2 * battles)


def _run(
    name: str,
    seconds: float,
    *,
    local: bool = False,
    battles: int | None = None,
    red: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One pipeline on preset ``name``; ``red`` overrides fields of its red team's config."""
    from services.runtime.coordinator import RunCoordinator

    values = preset(name).model_dump(mode="json")
    if red:
        values["red"]["config"].update(red)
        name = f"{name}, " + ", ".join(f"{k}={v}" for k, v in red.items())
    if battles is not None:  # smaller loops, for the smoke test
        values["n_battles"] = battles
    values.update(episodes=_budget(name, seconds, values["n_battles"]), checkpoint_every=0)
    run = RunConfig.model_validate(values)
    if local:
        from agents.trainer import LocalTrainer

        trainer = LocalTrainer(run)
        t0 = time.perf_counter()
        res = trainer.train()
        wall = time.perf_counter() - t0
        seconds_in = dict(trainer.runner.seconds)
        return {
            "pipeline": f"{name}, single process",
            "env_steps": res.env_steps,
            "wall_s": wall,
            "env_steps_per_s": res.env_steps / wall,
            "worker_shares": {k: v / wall for k, v in seconds_in.items()},
            "worker_busy": sum(seconds_in.values()) / wall,
            "learner_shares": {},
        }
    c = RunCoordinator(run)
    c.start()  # process spawn and imports are not timed
    t0 = time.perf_counter()
    r = c.run()
    wall = time.perf_counter() - t0
    wt = r.worker_time
    call = max(wt.get("call_s", 0.0), 1e-9)
    parts = ("inference_s", "scripted_s", "simulation_s", "transfer_s")
    shares = {p[:-2]: wt.get(p, 0.0) / call for p in parts}
    learners = {
        team: {"update": t["update_s"] / wall, "wait": t["wait_s"] / wall}
        for team, t in r.learner_time.items()
    }
    workers = run.distributed.workers
    return {
        "pipeline": name,
        "env_steps": r.env_steps,
        "wall_s": wall,
        "env_steps_per_s": r.env_steps / wall,
        "workers": workers,
        "worker_shares": shares,
        "worker_busy": call / (wall * workers),
        "learner_shares": learners,
        "policy_lag_p50": r.policy_lag.get("p50"),
        "segments": r.segments,
    }


def run(
    seconds: float = 60.0,
    warmup: float = 0.0,
    *,
    torch_threads: int | None = None,
    progress: Callable[[str], None] = lambda m: None,
    battles: int | None = None,
) -> dict[str, Any]:
    """The two pipelines and MAPPO in one process, about ``seconds`` each (``battles``
    overrides the presets' battles per rollout loop)."""
    del warmup, torch_threads  # actors set one torch thread each; start-up is excluded
    from services.runtime.ray_runtime import ensure_ray

    resources = ensure_ray()
    rows = []
    for name, local, red in (
        ("paper-maddpg", False, None),
        ("mappo-vs-greedy", False, None),
        ("mappo-vs-greedy", False, MAPPO_SLOTS),  # the set encoder in place of the MLP
        ("mappo-vs-tactical", False, None),
        ("mappo-vs-greedy", True, None),
    ):
        rows.append(_run(name, seconds, local=local, battles=battles, red=red))
        progress(f"{rows[-1]['pipeline']}: {rows[-1]['env_steps_per_s']:,.0f} env steps/s")
    base = rows[0]["env_steps_per_s"]
    return {
        "cpus": resources.get("CPU", 0.0),
        "rows": rows,
        "mappo_vs_paper_maddpg": rows[1]["env_steps_per_s"] / base,
        "mappo_slots_vs_paper_maddpg": rows[2]["env_steps_per_s"] / base,
        "mappo_tactical_vs_paper_maddpg": rows[3]["env_steps_per_s"] / base,
    }


def _limit(row: dict[str, Any]) -> str:
    """The busier side: the learners' update share against the workers' working share (their
    calls less ``transfer``, which is mostly waiting on the replay's rate limiter)."""
    learner = max((t["update"] for t in row["learner_shares"].values()), default=0.0)
    worker = row["worker_busy"] * (1.0 - row["worker_shares"].get("transfer", 0.0))
    if not row["learner_shares"]:
        return "one process (all in series)"
    if learner >= worker:
        return f"learner update ({learner:.0%} busy)"
    return f"rollout workers ({worker:.0%} working, less transfer)"


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"On {r['cpus']:g} CPUs; MAPPO pipeline / paper-maddpg pipeline: "
        f"{r['mappo_vs_paper_maddpg']:.2f}x (mappo-vs-greedy, the MLP), "
        f"{r['mappo_slots_vs_paper_maddpg']:.2f}x (the set encoder), "
        f"{r['mappo_tactical_vs_paper_maddpg']:.2f}x (mappo-vs-tactical, the MLP)",
        "",
        "| pipeline | env steps/s | vs paper-maddpg | worker time: inference / scripted / "
        "simulation / transfer | learner update / wait | limited by |",
        "|---|---:|---:|---|---|---|",
    ]
    base = r["rows"][0]["env_steps_per_s"]
    for row in r["rows"]:
        w = row["worker_shares"]
        shares = " / ".join(
            f"{w.get(k, 0.0):.0%}" for k in ("inference", "scripted", "simulation", "transfer")
        )
        learner = (
            "; ".join(
                f"{team} {t['update']:.0%} / {t['wait']:.0%}"
                for team, t in row["learner_shares"].items()
            )
            or "-"
        )
        lines.append(
            f"| {row['pipeline']} | {row['env_steps_per_s']:,.0f} | "
            f"{row['env_steps_per_s'] / base:.2f}x | {shares} | {learner} | {_limit(row)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall time per pipeline (s)")
    ap.add_argument("--json", type=Path, default=None, help="write the report here")
    args = ap.parse_args(argv)
    report = run(args.seconds, progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    print(format_report(report))
    if args.json is not None:
        import json

        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
