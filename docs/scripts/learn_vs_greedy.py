"""Train a 5 vs 5 team against greedy pursuit for the paper's episode budget and report it.

    .venv/bin/python docs/scripts/learn_vs_greedy.py --algorithm masac --out runs/vs-greedy
    .venv/bin/python docs/scripts/learn_vs_greedy.py --algorithm maddpg --recipe learning-test

Trains red (MADDPG or MASAC, the paper's network sizes and learning rates, with a learning
cadence that fits a CPU) against the scripted ``greedy`` rung for 6000 episodes (Table 1's
budget), then evaluates the final team greedily against greedy pursuit on 200 battles per
seed and writes ``docs/figures/vs-greedy-<algorithm>-{reward,win_rate}.png`` and a JSON
summary next to them (``--figures`` elsewhere for a trial run).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import torch

from agents import run_folder
from agents.config import PAPER_TABLE_1, MADDPGConfig, MASACConfig
from agents.evaluate import EvalResult, LearnerPolicy, evaluate
from agents.metrics import read_metrics
from agents.plots import reward_figure, win_rate_figure
from agents.run_config import MADDPGTeam, MASACTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import RewardConfig, ScenarioConfig
from envs.scripted import make_policy

FIGURES = Path(__file__).resolve().parents[1] / "figures"


# "paper": Table 1's networks, learning rates, discount, tau and batch with a denser learning
# cadence (the paper's one update per 200 steps gives 3000 updates in 6000 episodes; one per 64
# gives about 9400, which a 2-core CPU runs in well under an hour).  "learning-test": what
# made the small learning tests reach 90% against random (tests/test_learning.py): learning
# rates 1e-3, gamma 0.98, the boundary reward term, more battles at once and one update per
# 32 environment steps (about 18,700).  "batched": the learning tests' recipe with twice
# their update ratio (256 battles at once, batch 256, 8 updates per 128 steps: about 37,500
# updates in 6000 episodes).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": dict(learner={"update_every": 64}, n_battles=32, boundary=0.0),
    "learning-test": dict(
        learner={"update_every": 32, "actor_lr": 1e-3, "critic_lr": 1e-3, "gamma": 0.98},
        n_battles=64,
        boundary=0.5,
    ),
    "batched": dict(
        learner={
            "update_every": 128,
            "updates_per_round": 8,
            "batch_size": 256,
            "warmup_steps": 3000,
            "actor_lr": 1e-3,
            "critic_lr": 1e-3,
            "gamma": 0.98,
        },
        maddpg={"noise_decay_steps": 600_000},
        n_battles=256,
        boundary=0.5,
    ),
}


def recipe_team(algorithm: str, recipe: str = "paper") -> MADDPGTeam | MASACTeam:
    """A fresh team with ``recipe``'s settings (also the results report's best response)."""
    table = {
        **PAPER_TABLE_1,
        "updates_per_round": 1,
        "warmup_steps": 5000,
        "critic_input": "team",
        "share_parameters": True,
        **RECIPES[recipe]["learner"],
    }
    if algorithm == "maddpg":
        return MADDPGTeam(config=MADDPGConfig(**table, **RECIPES[recipe].get("maddpg", {})))
    return MASACTeam(config=MASACConfig(**table))


def run_name(name: str, limit: int = 100) -> str:
    """``name`` if it fits a run name, else its head and a hash of the whole, so that two
    long names stay apart."""
    if len(name) <= limit:
        return name
    return f"{name[: limit - 9]}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"


def field_value(text: str) -> Any:
    """A ``FIELD=VALUE`` flag's value: a comma-separated list becomes a list (for tuple
    fields such as ``teacher_dims=turn,thrust``); anything else stays text for the config's
    own validation."""
    return text.split(",") if "," in text else text


def typed(value: Any) -> Any:
    """A flag's text as the JSON value it spells (``true``, ``0.5``, ``3``), since configs
    refuse text for booleans and numbers; other text (``bfloat16``) stays text."""
    if isinstance(value, list):
        return [typed(v) for v in value]
    try:
        parsed = json.loads(value)
    except (TypeError, json.JSONDecodeError):
        return value
    return parsed if isinstance(parsed, bool | int | float) else value


def name_part(value: Any) -> str:
    return "+".join(map(str, value)) if isinstance(value, list | tuple) else str(value)


def run_config(
    algorithm: str,
    episodes: int,
    seed: int,
    recipe: str = "paper",
    rewards: dict[str, float] | None = None,
    learner: dict[str, Any] | None = None,
    curriculum: tuple[float, int] | None = None,
    scenario: dict[str, Any] | None = None,
    checkpoint_every: int = 1000,
) -> RunConfig:
    """The run; ``rewards`` overrides reward weights of the training scenario,
    ``learner`` fields of the learner's config (validated like any config), and
    ``curriculum = (start, steps)`` ramps greedy's strength from ``start`` to 1 over
    ``steps`` environment steps (the rest of its moves random); ``scenario`` overrides
    scenario fields, in training and evaluation alike."""
    r = RECIPES[recipe]
    team = recipe_team(algorithm, recipe)
    if learner:
        fields = {k: typed(v) for k, v in learner.items()}
        config = type(team.config).model_validate({**team.config.model_dump(), **fields})
        team = team.model_copy(update={"config": config})
    return RunConfig(
        name=run_name(
            f"vs-greedy-{algorithm}"
            + ("" if recipe == "paper" else f"-{recipe}")
            + "".join(f"-{k}{v:g}" for k, v in sorted((rewards or {}).items()))
            + "".join(f"-{k}-{name_part(v)}" for k, v in sorted((learner or {}).items()))
            + ("" if curriculum is None else f"-ramp{curriculum[0]:g}-{curriculum[1]}")
            + "".join(f"-{k}-{v}" for k, v in sorted((scenario or {}).items()))
            + ("" if episodes == 6000 else f"-e{episodes}")
            + ("" if seed == 0 else f"-s{seed}")
        ),
        scenario=ScenarioConfig(
            **{k: typed(v) for k, v in (scenario or {}).items()},
            rewards=RewardConfig(**{"boundary": r["boundary"], **(rewards or {})}),
        ),
        red=team,
        blue=ScriptedTeam(
            name="greedy",
            strength_start=None if curriculum is None else curriculum[0],
            ramp_steps=0 if curriculum is None else curriculum[1],
        ),
        episodes=episodes,
        n_battles=r["n_battles"],
        seed=seed,
        checkpoint_every=checkpoint_every,
        replay={"capacity": 1_000_000},
    )


# The evaluation battles: red plays them greedily against the greedy rung as blue.
EVALUATION: dict[str, Any] = dict(episodes=200, seeds=(1001, 1002), both_sides=False)


def greedy_baseline(scenario: ScenarioConfig) -> EvalResult:
    """Greedy itself as red on the evaluation's battles: the yardstick a learned red team is
    compared with battle for battle (the same spawns), since a set of 400 battles is not
    even between the sides (greedy against itself won 172 and lost 141 of these)."""
    return evaluate(make_policy("greedy"), make_policy("greedy"), scenario, **EVALUATION)


def evaluate_checkpoints(paths: list[Path], seeds: tuple[int, ...]) -> Iterator[dict[str, Any]]:
    """Each checkpoint's red team (on its run's scenario) against greedy on 200 battles per
    seed, then greedy itself as red on the same battles (one line per scenario)."""
    from agents import checkpoint
    from services.jobs.policies import checkpoint_policy

    greedy = make_policy("greedy")
    baselines: dict[str, ScenarioConfig] = {}
    for path in paths:
        scenario = RunConfig.model_validate_json(checkpoint.load(path)["run_config"]).scenario
        red = checkpoint_policy(path, "red", scenario)
        ev = evaluate(red, greedy, scenario, episodes=200, seeds=seeds, both_sides=False)
        yield {"red": str(path), **cast(dict[str, Any], ev.as_dict()["total"])}
        baselines.setdefault(scenario.model_dump_json(), scenario)
    for scenario in baselines.values():
        ev = evaluate(greedy, greedy, scenario, episodes=200, seeds=seeds, both_sides=False)
        total = cast(dict[str, Any], ev.as_dict()["total"])
        yield {"red": "greedy", "action_mode": scenario.action_mode, **total}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithm", choices=("maddpg", "masac"), default="masac")
    ap.add_argument("--episodes", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--recipe", choices=sorted(RECIPES), default="paper")
    ap.add_argument("--out", type=Path, default=Path("runs/vs-greedy"))
    ap.add_argument("--figures", type=Path, default=FIGURES, help="where figures go")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument(
        "--checkpoint-every",
        type=int,
        default=1000,
        help="episodes between checkpoints (each records the training wall time, for curves)",
    )
    ap.add_argument(
        "--reward",
        action="append",
        default=[],
        metavar="TERM=WEIGHT",
        help="override a training reward weight (envs.config.RewardConfig), e.g. closing=0",
    )
    ap.add_argument(
        "--learner",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a learner config field, e.g. precision=bfloat16 split_critic_input=true",
    )
    ap.add_argument(
        "--scenario",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a scenario field (envs.config.ScenarioConfig), e.g. slot_order=nearest",
    )
    ap.add_argument(
        "--curriculum",
        nargs=2,
        metavar=("START", "STEPS"),
        help="ramp greedy's strength from START to 1 over STEPS environment steps",
    )
    ap.add_argument(
        "--evaluate",
        nargs="+",
        type=Path,
        metavar="CHECKPOINT",
        help="train nothing: evaluate these checkpoints' red teams against greedy, and greedy "
        "itself, on 200 battles per --eval-seeds seed; one JSON line each",
    )
    ap.add_argument(
        "--eval-seeds", type=int, nargs=2, default=(1001, 2), metavar=("FIRST", "COUNT")
    )
    args = ap.parse_args()
    if args.evaluate:
        torch.set_num_threads(args.threads)
        first, count = args.eval_seeds
        for line in evaluate_checkpoints(args.evaluate, tuple(range(first, first + count))):
            print(json.dumps(line), flush=True)
        return
    rewards = {k: float(v) for k, v in (item.split("=", 1) for item in args.reward)}
    learner = {k: field_value(v) for k, v in (item.split("=", 1) for item in args.learner)}
    scenario = dict(item.split("=", 1) for item in args.scenario)
    ramp = None if args.curriculum is None else (float(args.curriculum[0]), int(args.curriculum[1]))
    torch.set_num_threads(args.threads)
    run = run_config(
        args.algorithm,
        args.episodes,
        args.seed,
        args.recipe,
        rewards,
        learner,
        ramp,
        scenario,
        checkpoint_every=args.checkpoint_every,
    )
    out = args.out / run.name
    t0 = time.perf_counter()
    trainer = LocalTrainer(run, out)
    result = trainer.train()
    wall = time.perf_counter() - t0
    red = trainer.teams["red"].learner
    assert red is not None
    ev = evaluate(LearnerPolicy(red), make_policy("greedy"), run.scenario, **EVALUATION)
    baseline = greedy_baseline(run.scenario)
    rows = read_metrics(out / run_folder.METRICS)
    name = run.name
    title = f"{args.algorithm.upper()} red vs greedy blue, 5 vs 5"
    reward_figure(rows, args.figures / f"{name}-reward.png", title=title)
    win_rate_figure(rows, args.figures / f"{name}-win_rate.png", title=title)
    summary = {
        "algorithm": args.algorithm,
        "episodes": result.episodes,
        "env_steps": result.env_steps,
        "updates": result.updates,
        "wall_seconds": round(wall, 1),
        "final_training_window": result.win_rates,
        "evaluation_vs_greedy": ev.as_dict(),
        "greedy_as_red_on_the_same_battles": baseline.as_dict(),
        "run_config": run.model_dump(mode="json"),
    }
    (args.figures / f"{name}.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "run_config"}, indent=2))


if __name__ == "__main__":
    main()
