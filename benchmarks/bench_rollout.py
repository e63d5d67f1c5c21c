"""What a teacher rung costs the rollout: ``python -m benchmarks.bench_rollout [--seconds S]``.

Steps ``BattleRunner`` (the loop both the local trainer and the Ray rollout workers run) with
a MADDPG red team acting with exploration against greedy blue, 5 vs 5 with the heading
autopilot and nearest-first slots, 256 battles at once: once without a teacher (the plain
rollout, the baseline) and once with each rung as red's teacher (``LearnerConfig.teacher``),
whose labels are computed every step beside the team's own actions; and once with tactical
as a teacher whose weight has decayed to 0 (``teacher_decay_steps``), which labels nothing
and should cost what the plain rollout does.  Rows alternate and each is measured
``repeats`` times, the best kept, since these machines are noisy; the ratios are each
teacher's steps per second over the plain rollout's.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.config import MADDPGConfig
from agents.rollout import BattleRunner
from agents.run_config import MADDPGTeam, ScriptedTeam
from agents.teams import build_controller
from benchmarks.bench_env import add_torch_threads, machine, write_json
from envs.config import ScenarioConfig

DECAYED = ", decayed"  # a teacher row whose imitation weight has fallen to 0
TEACHERS: tuple[str | None, ...] = (None, "greedy", "tactical", "tactical" + DECAYED)
SCENARIO = ScenarioConfig(action_mode="heading", slot_order="nearest")


def runner(teacher: str | None, battles: int, cfg: ScenarioConfig = SCENARIO) -> BattleRunner:
    decayed = teacher is not None and teacher.endswith(DECAYED)
    rung = None if teacher is None else teacher.removesuffix(DECAYED)
    config = MADDPGConfig(teacher=rung, teacher_decay_steps=1 if decayed else 0)  # type: ignore[arg-type]
    red = build_controller(MADDPGTeam(config=config), cfg, "red", seed=0, device="cpu")
    if decayed:
        assert red.learner is not None
        red.learner.observe_env_steps(1)  # past the decay's end: the weight is 0
    teams = {
        "red": red,
        "blue": build_controller(ScriptedTeam(name="greedy"), cfg, "blue", seed=1),
    }
    rngs = np.random.default_rng(0), np.random.default_rng(1)
    return BattleRunner(cfg, teams, battles, reset_rng=rngs[0], act_rng=rngs[1])


def steps_per_second(r: BattleRunner, seconds: float, warmup: float) -> float:
    end = time.perf_counter() + warmup
    while time.perf_counter() < end:
        r.step()
    start, n = time.perf_counter(), 0
    while n == 0 or time.perf_counter() - start < seconds:
        r.step()
        n += 1
    return n / (time.perf_counter() - start)


def run(
    seconds: float = 3.0,
    warmup: float = 0.5,
    *,
    battles: int = 256,
    repeats: int = 3,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Best of ``repeats`` alternating measurements per teacher; a JSON-ready report."""
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    best: dict[str, float] = {}
    for _ in range(repeats):
        for teacher in TEACHERS:
            name = teacher or "none"
            if progress is not None:
                progress(f"rollout, teacher {name}")
            rate = steps_per_second(runner(teacher, battles), seconds, warmup)
            best[name] = max(best.get(name, 0.0), rate)
    rows = [
        {
            "teacher": name,
            "battles": battles,
            "steps_per_s": rate,
            "battle_steps_per_s": rate * battles,
            "ms_per_step": 1000.0 / rate,
        }
        for name, rate in best.items()
    ]
    ratios = [
        {"teacher": name, "vs_plain": best[name] / best["none"]} for name in best if name != "none"
    ]
    return {
        "machine": {**machine(), "torch_threads": torch.get_num_threads()},
        "config": {"battles": battles, "repeats": repeats, "seconds": seconds, "agents": 10},
        "rows": rows,
        "ratios": ratios,
    }


def format_report(report: dict[str, Any]) -> str:
    cfg = report["config"]
    lines = [
        f"Rollout steps of {cfg['battles']} battles (5 vs 5, MADDPG red exploring, greedy blue), "
        f"best of {cfg['repeats']}, {report['machine']['torch_threads']} torch threads",
        "",
        f"| {'teacher':<17} | {'steps/s':>8} | {'battle-steps/s':>14} | {'ms/step':>8} |",
        f"|{'-' * 19}|{'-' * 9}:|{'-' * 15}:|{'-' * 9}:|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['teacher']:<17} | {r['steps_per_s']:>8.1f} | {r['battle_steps_per_s']:>14,.0f} "
            f"| {r['ms_per_step']:>8.2f} |"
        )
    lines.append("")
    for q in report["ratios"]:
        lines.append(
            f"teacher {q['teacher']} / no teacher: {q['vs_plain']:.2f}x the steps per second"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=0.5, help="warm-up per row (s)")
    ap.add_argument("--battles", type=int, default=256)
    ap.add_argument("--json", default=None, help="write the report here")
    add_torch_threads(ap)
    args = ap.parse_args(argv)
    report = run(args.seconds, args.warmup, battles=args.battles, torch_threads=args.torch_threads)
    print(format_report(report))
    if args.json:
        write_json(report, Path(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
