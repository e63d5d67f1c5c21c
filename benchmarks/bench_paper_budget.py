"""The full paper budget through the Ray pipeline: wall time, and the final teams against greedy.

    python -m benchmarks.bench_paper_budget --preset paper-maddpg --out runs/bench-paper-maddpg

Runs a preset (6000 episodes of 100 steps, 5 vs 5, Table 1's settings) with the distributed
trainer on this machine's embedded Ray, times it from the first worker call to the final
checkpoint (actor start-up reported apart), then plays each learned team greedily against
greedy pursuit on 100 battles per side and prints one JSON line with the time, the
throughput, the policy lag, the samples-per-insert ratio held and the win rates with their
95% intervals.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from agents import checkpoint, run_folder
from agents.evaluate import LearnerPolicy, evaluate
from agents.run_config import PRESETS, RunConfig, preset
from agents.teams import make_learner, team_spec
from envs.scripted import make_policy
from services.runtime.coordinator import RunCoordinator


def against_greedy(run: RunConfig, ckpt: Path, episodes: int) -> dict[str, object]:
    payload = checkpoint.load(ckpt)
    greedy = make_policy("greedy")
    out: dict[str, object] = {}
    for team in ("red", "blue"):
        state = payload["teams"].get(team)
        if state is None:
            continue
        tc = run.team(team)
        learner = make_learner(tc.config, team_spec(run.scenario, team), seed=0, device="cpu")  # type: ignore[union-attr]
        learner.load_state_dict(state)
        ev = evaluate(LearnerPolicy(learner), greedy, run.scenario, episodes, seeds=(7,))
        total = ev.total
        out[team] = {
            "wins": total.wins,
            "draws": total.draws,
            "losses": total.losses,
            "win_rate": total.win_rate,
            "win_rate_ci95": total.interval("wins"),
        }
    return out


def copy_figures(run_dir: Path, figures: Path, prefix: str) -> None:
    figures.mkdir(parents=True, exist_ok=True)
    for name in ("reward.png", "win_rate.png", "bench_paper_budget.json"):
        target = figures / f"{prefix}-{name.replace('bench_paper_budget', 'report')}"
        shutil.copyfile(run_dir / name, target)
        print(f"wrote {target}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="paper-maddpg")
    ap.add_argument("--episodes", type=int, default=None, help="override (default: the preset's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument(
        "--figures",
        type=Path,
        default=None,
        help="also copy the run's reward and win-rate figures and the report here "
        "(as ray-<preset>-*.png / .json; docs/figures for the docs)",
    )
    args = ap.parse_args(argv)
    from services.runtime.ray_runtime import ensure_ray

    values = preset(args.preset).model_dump(mode="json")
    values["distributed"]["workers"] = args.workers
    if args.episodes is not None:
        values["episodes"] = args.episodes
    run = RunConfig.model_validate(values)
    t0 = time.perf_counter()
    resources = ensure_ray()
    coordinator = RunCoordinator(run, args.out)
    coordinator.start()
    startup = time.perf_counter() - t0
    result = coordinator.run()
    wall = time.perf_counter() - t0 - startup
    torch.set_num_threads(2)
    final = run_folder.path_for(args.out, result.episodes)
    report = {
        "preset": args.preset,
        "date": time.strftime("%Y-%m-%d"),
        "cpus": resources.get("CPU"),
        "episodes": result.episodes,
        "env_steps": result.env_steps,
        "startup_s": round(startup, 1),
        "train_wall_s": round(wall, 1),
        "env_steps_per_s": result.env_steps / wall,
        "updates": result.updates,
        "policy_lag": result.policy_lag,
        "samples_per_insert": {
            t: {"held": v["held"], "target": v["target"]}
            for t, v in result.samples_per_insert.items()
        },
        "learner_time": result.learner_time,
        "worker_time": result.worker_time,
        "final_training_win_rates": result.win_rates,
        "vs_greedy": against_greedy(run, final, args.eval_episodes),
    }
    print(json.dumps(report))
    (args.out / "bench_paper_budget.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}/bench_paper_budget.json", file=sys.stderr)
    if args.figures is not None:
        copy_figures(args.out, args.figures, f"ray-{args.preset}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
