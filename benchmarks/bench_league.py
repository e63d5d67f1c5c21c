"""What a league costs the rollout: steps per second against a pool of 16 beside one opponent.

The rollout loop of ``league-mappo`` (MAPPO red, 256 battles of 5 vs 5, exploring and
recording its segments, as a worker runs it; without the preset's teacher, whose labels a
taught run computes whatever its opponent) is timed against:

* ``fixed-greedy``: one fixed opponent, the greedy rung (``mappo-vs-greedy``'s);
* ``fixed-tactical``: one fixed opponent, the tactical rung (the strongest anchor, the one a
  run aimed at it would train against);
* ``fixed-snapshot``: one fixed opponent, a frozen MAPPO team (a self-play opponent);
* ``league16``: a pool of 16 members, the three scripted anchors, 12 snapshots of red and
  red itself, each battle against its own member drawn by the preset's shares.

Rows are timed in interleaved rounds (each row once per round, ``rounds`` rounds) so that the
machine's drift hits them alike; the report gives each row's env steps/s over all its
rounds, the league's steps/s as a share of each fixed row's, and where the league's step
time goes (simulation, the learning team's inference, the opponents' decisions).

    python -m benchmarks.bench_league [--seconds S] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

TARGET = 0.15  # issue 18: a 16-member league costs the rollout at most 15%


def _runner(opponent: str, n_battles: int, seed: int = 0) -> Any:
    import torch

    from agents.league import League
    from agents.rollout import BattleRunner
    from agents.run_config import LeagueTeam, MAPPOTeam, ScriptedTeam, preset
    from agents.teams import build_controller, league_controller, team_seed

    torch.set_num_threads(1)
    run = preset("league-mappo").model_copy(update={"n_battles": n_battles})
    cfg = run.scenario
    # The pool's cost is the question: red without the preset's teacher, whose labels (the
    # tactical rung on every battle each step) a taught run pays whatever blue is.
    assert isinstance(run.red, MAPPOTeam)
    untaught = run.red.config.model_copy(update={"teacher": None})
    red_team = run.red.model_copy(update={"config": untaught})
    red = build_controller(red_team, cfg, "red", seed=team_seed(seed, "red"))
    assert red.learner is not None
    rng = np.random.default_rng(seed)
    if opponent in ("fixed-greedy", "fixed-tactical"):
        rung = opponent.removeprefix("fixed-")
        blue = build_controller(ScriptedTeam(name=rung), cfg, "blue", seed=1)
    else:
        size = 16
        league_cfg = run.blue
        assert isinstance(league_cfg, LeagueTeam)
        league_cfg = league_cfg.model_copy(update={"max_members": size})
        league = League(league_cfg)
        base = red.learner.get_weights()
        for k in range(size - 1 - len(league_cfg.anchors)):  # distinct weights per snapshot
            weights = {n: w + rng.normal(0, 0.05, w.shape).astype(w.dtype) for n, w in base.items()}
            league.offer(10_000 * (k + 1), weights)
        blue = league_controller(league_cfg, cfg, red, n_battles)
        probs = league.probabilities()
        if opponent == "fixed-snapshot":  # one frozen MAPPO team plays every battle, alone
            probs = {league.by_kind("snapshot")[0].id: 1.0}  # in the player: no stacked pass
        blue.league.sync(probs, league.playable)
    return BattleRunner(
        cfg,
        {"red": red, "blue": blue},
        n_battles,
        reset_rng=np.random.default_rng([seed, 1]),
        act_rng=np.random.default_rng(seed),
        record_transitions=False,
        segment_steps=run.segment_steps,
    )


def _time(runner: Any, seconds: float) -> tuple[int, float]:
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        runner.step(explore=True)
        runner.take_segments()
        steps += runner.n_battles
    return steps, time.perf_counter() - t0


ROWS = ("fixed-greedy", "fixed-tactical", "fixed-snapshot", "league16")
FIXED = ROWS[:-1]


def run(
    seconds: float = 5.0,
    warmup: float = 1.0,
    *,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
    n_battles: int = 256,
    rounds: int = 3,
) -> dict[str, Any]:
    from benchmarks.bench_env import machine

    runners = {name: _runner(name, n_battles) for name in ROWS}
    for runner in runners.values():
        _time(runner, warmup)
        for k in runner.seconds:
            runner.seconds[k] = 0.0
    totals = {name: [0, 0.0] for name in ROWS}
    for r in range(rounds):
        for name, runner in runners.items():
            steps, dt = _time(runner, seconds / rounds)
            totals[name][0] += steps
            totals[name][1] += dt
            if progress:
                progress(f"round {r + 1}/{rounds} {name}: {steps / dt:,.0f} env steps/s")
    rows: list[dict[str, Any]] = [
        {
            "id": name,
            "env_steps": steps,
            "seconds": dt,
            "env_steps_per_s": steps / dt,
            "shares": {
                k: v / max(sum(runners[name].seconds.values()), 1e-9)
                for k, v in runners[name].seconds.items()
            },
        }
        for name, (steps, dt) in totals.items()
    ]
    by = {r["id"]: r for r in rows}
    league = by["league16"]["env_steps_per_s"]
    costs = {f"league16 vs {base}": 1.0 - league / by[base]["env_steps_per_s"] for base in FIXED}
    return {
        "machine": machine(),
        "n_battles": n_battles,
        "rounds": rounds,
        "rows": rows,
        "costs": costs,
        "target": TARGET,
    }


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"league rollout cost ({report['n_battles']} battles of league-mappo's 5 vs 5, "
        f"{report['rounds']} interleaved rounds)",
        f"{'row':<16} {'env steps/s':>12}   simulation / inference / opponents",
    ]
    for r in report["rows"]:
        s = r["shares"]
        lines.append(
            f"{r['id']:<16} {r['env_steps_per_s']:>12,.0f}   {s['simulation']:.0%} / "
            f"{s['inference']:.0%} / {s['scripted']:.0%}"
        )
    for name, cost in report["costs"].items():
        verdict = "meets" if cost <= report["target"] else "misses"
        lines.append(
            f"{name}: costs {cost:.1%} of the steps/s ({verdict} the {report['target']:.0%} bar)"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="timed seconds per row")
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--battles", type=int, default=256)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = run(
        args.seconds,
        args.warmup,
        n_battles=args.battles,
        rounds=args.rounds,
        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True),
    )
    print(format_report(report))
    if args.json is not None:
        import json

        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
