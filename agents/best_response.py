"""Approximate exploitability: train a fresh best response against a frozen team.

    result = best_response(target, learner=MASACTeam(), scenario=cfg, episodes=2000)
    result.vs_target["win_rate"], result.reward_gap, result.target_self_play["win_rate"]

The target (a frozen checkpoint team or a scripted rung) plays blue and never changes; a new
learner plays red and trains against it for a fixed budget with the single-process trainer.
Then the learner, acting greedily, plays the target on both sides (``agents.crossplay``):
its win rate and the mean reward gap (its team's return minus the target's) are a lower
bound on how well the target can be exploited, so an upper-bound *estimate* of the target's
exploitability at that budget.  The target's own result against itself (its win rate in
self-play, on the same seeds) is the baseline: a best response that cannot beat it has found
nothing to exploit.

Any policy's result against the target is a valid lower bound, so the best response may be
the best of several stages of its training: with ``snapshots=k`` the budget is trained in
``k`` equal legs, after each the learner plays the target on the *selection* seeds (disjoint
from the evaluation seeds, so the choice does not bias the reported numbers), and the stage
with the highest payoff there (win rate minus loss rate; the reward gap breaks ties) is the
one evaluated.  An off-policy learner's greedy strength swings from one stage to the next
against a fixed opponent; picking a stage on held-out battles reports the best it found.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from agents.crossplay import play_pair
from agents.evaluate import LearnerPolicy
from agents.run_config import FrozenTeam, LearningTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import RewardConfig, ScenarioConfig


@dataclass(frozen=True)
class BestResponseResult:
    target: dict[str, Any]  # the target's team config
    learner: str  # maddpg, masac, mappo or ippo
    episodes: int
    env_steps: int
    wall_s: float
    vs_target: dict[str, Any]  # the trained learner against the target, both sides
    untrained_vs_target: dict[str, Any]  # the same network before training, same battles
    target_self_play: dict[str, Any]  # the target against itself, same battles
    reward_gap: float  # mean (learner's team return - target's) per battle, trained
    train_rewards: dict[str, Any] | None = None  # the learner's own reward shaping, if any
    # One row per training stage when ``snapshots > 1``: its episode count and its result on
    # the selection seeds; ``chosen_episode`` is the stage that was evaluated.
    snapshots: list[dict[str, Any]] | None = None
    chosen_episode: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def target_policy(target: FrozenTeam | ScriptedTeam, scenario: ScenarioConfig) -> Any:
    from agents.teams import load_frozen, team_spec
    from envs.scripted import make_policy

    if isinstance(target, ScriptedTeam):
        return make_policy(target.name, strength=target.strength)
    return LearnerPolicy(load_frozen(target, team_spec(scenario, target.team)))


def best_response(
    target: FrozenTeam | ScriptedTeam,
    learner: LearningTeam,
    scenario: ScenarioConfig,
    episodes: int,
    *,
    n_battles: int = 16,
    seed: int = 0,
    eval_episodes: int = 100,
    eval_seeds: tuple[int, ...] = (1000,),
    out_dir: str | Path | None = None,
    train_rewards: RewardConfig | None = None,
    snapshots: int = 1,
    select_seeds: tuple[int, ...] = (7000,),
) -> BestResponseResult:
    """Train ``learner`` as red against the frozen ``target`` as blue, then measure it.

    ``train_rewards`` shapes the learner's training reward (for example the boundary term of
    ``docs/environment.md``); the battles are the same, and every evaluation, the reward gap
    included, uses ``scenario``'s own reward.  ``snapshots > 1`` evaluates the best of that
    many training stages, chosen on ``select_seeds`` (module docstring).
    """
    if not 1 <= snapshots <= episodes:
        raise ValueError(f"snapshots must be between 1 and episodes ({episodes}), got {snapshots}")
    if snapshots > 1 and set(select_seeds) & set(eval_seeds):
        raise ValueError(
            f"select_seeds must not share a seed with eval_seeds {eval_seeds}, got {select_seeds}"
        )
    trained_on = scenario
    if train_rewards is not None:
        trained_on = ScenarioConfig.model_validate(
            {**scenario.model_dump(), "rewards": train_rewards.model_dump()}
        )
    run = RunConfig(
        name="best-response",
        scenario=trained_on,
        red=learner,
        blue=target,
        episodes=episodes,
        n_battles=n_battles,
        seed=seed,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, out_dir)
    red = trainer.teams["red"].learner
    assert red is not None
    them = target_policy(target, scenario)
    untrained = play_pair(LearnerPolicy(red), them, scenario, eval_episodes, eval_seeds)
    t0 = time.perf_counter()
    stages: list[dict[str, Any]] = []
    best: tuple[tuple[float, float], dict[str, Any]] | None = None
    chosen: int | None = None
    for leg in range(1, snapshots + 1):
        result = trainer.train(stop_at=episodes * leg // snapshots)
        if snapshots == 1:
            break
        sel = play_pair(LearnerPolicy(red), them, scenario, eval_episodes, select_seeds)
        score = (sel.payoff, sel.reward_diff)
        stages.append({"episode": trainer.episodes, **sel.as_dict()})
        if best is None or score > best[0]:  # copies: training updates the weights in place
            best = (score, {k: v.copy() for k, v in red.get_weights().items()})
            chosen = trainer.episodes
    wall = time.perf_counter() - t0
    if best is not None:
        red.set_weights(best[1])
    trained = play_pair(LearnerPolicy(red), them, scenario, eval_episodes, eval_seeds)
    itself = play_pair(them, target_policy(target, scenario), scenario, eval_episodes, eval_seeds)
    return BestResponseResult(
        target=target.model_dump(mode="json"),
        learner=learner.kind,
        episodes=result.episodes,
        env_steps=result.env_steps,
        wall_s=wall,
        vs_target=trained.as_dict(),
        untrained_vs_target=untrained.as_dict(),
        target_self_play=itself.as_dict(),
        reward_gap=trained.reward_diff,
        train_rewards=None if train_rewards is None else train_rewards.model_dump(mode="json"),
        snapshots=stages or None,
        chosen_episode=chosen,
    )
